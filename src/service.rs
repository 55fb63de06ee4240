//! The daemon's wiring: the hot-path thread (receive → decode → engine → publish, one thread, no
//! allocation, no async hop), the side thread that logs what the engine decided, and the tokio shell
//! for signals, the systemd watchdog and shutdown.
//!
//! **Architecture invariants:** the hot thread owns every iceoryx2 port and the engine; it talks to
//! the rest only through bounded queues it never blocks on (a full queue is counted, not waited for).
//! Logging and recording can therefore never delay an alarm.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::prelude::*;

use crate::alarm::persist::LatchedSet;
use crate::alarm::{
    Action, AlarmCause, Engine, EngineSettings, HealthKind, InputFault, WarningKind,
};
use crate::config::{Config, InputConfig};
use crate::io::can::{AlarmQueue, CanCodec, CanInput, CanIoError, CanOutput, SeqWidener};
use crate::io::ice::{self, DaemonPorts, IceError, Qos, ServiceNames};
use crate::io::input::{InputEvent, InputSource};
use crate::io::payload;
use crate::io::telegram::AlarmTable;
use crate::record::{RecordMsg, Recorder, RecorderHandle, RecorderSettings, RecorderThread};
use crate::types::{AlarmState, TimeNs};

/// A failure of the daemon.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// An iceoryx2 failure.
    #[error(transparent)]
    Ice(#[from] IceError),
    /// A thread could not be started or ended abnormally.
    #[error("thread {name}: {detail}")]
    Thread {
        /// Thread name.
        name: &'static str,
        /// What happened.
        detail: String,
    },
    /// The tokio runtime could not be built or a signal handler installed.
    #[error("runtime: {0}")]
    Runtime(#[source] std::io::Error),
    /// A CAN interface could not be opened.
    #[error(transparent)]
    Can(#[from] CanIoError),
    /// A CAN ID map is unusable (config validation normally catches this first).
    #[error("CAN ids: {0}")]
    CanIds(String),
    /// An input adapter ended for good.
    #[error(transparent)]
    Input(#[from] crate::io::input::InputError),
    /// A config, model or sim-cache path others can write (src/trust.rs).
    #[error(transparent)]
    Trust(#[from] crate::trust::TrustError),
}

/// The daemon's clock: UNIX time at start plus monotonic time since, so it never jumps.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    base_ns: u64,
    start: Instant,
}

impl Clock {
    /// Reads the wall clock once.
    pub fn new() -> Clock {
        let base_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        Clock {
            base_ns,
            start: Instant::now(),
        }
    }

    /// ns since the UNIX epoch, monotonic.
    pub fn now_ns(&self) -> TimeNs {
        self.base_ns + self.mono_ns()
    }

    /// ns since this clock was made.
    pub fn mono_ns(&self) -> u64 {
        u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

impl Default for Clock {
    fn default() -> Self {
        Clock::new()
    }
}

/// The numeric cause code carried in `BrakeAlarm.cause` on the wire.
pub fn cause_code(c: AlarmCause) -> u32 {
    match c {
        AlarmCause::Exceedance => 0,
        AlarmCause::InheritedFromSection => 1,
        AlarmCause::AllSensorsFailed => 2,
        AlarmCause::Released => 3,
        AlarmCause::TrainLeft => 4,
    }
}

/// What the hot thread hands to the side thread (all `Copy`, so sending never allocates).
#[derive(Debug, Clone, Copy)]
pub enum SideEvent {
    /// An engine action; alarms carry their publish time in `alarm.t_ns`.
    Action(Action),
    /// A heartbeat that was published.
    Status(crate::types::Status),
    /// Something the hot thread did or met that only needs a log line.
    Hot(HotEvent),
}

/// What the hot thread would have logged: it writes no log line itself (a blocked stderr or
/// journald must never delay an alarm), the side thread does.
#[derive(Debug, Clone, Copy)]
pub enum HotEvent {
    /// The daemon itself did not run for `gap_ns` (SIGSTOP, a frozen VM or cgroup): the gap was
    /// held back from the engine's clock, so the buffered inputs count as on time.
    Stall {
        /// Time between two iterations, ns.
        gap_ns: u64,
    },
    /// An iceoryx2 receive failed (counted as an input fault).
    ReceiveError {
        /// `accel`, `train` or `reset`.
        service: &'static str,
        /// What iceoryx2 said.
        error: iceoryx2::port::ReceiveError,
    },
    /// CAN began refusing alarm frames (logged once per outage, not per attempt).
    CanRefusing {
        /// Alarm changes waiting in the ordered queue.
        waiting: usize,
        /// Changes lost because the queue was full.
        lost: u64,
        /// What the CAN output has done so far.
        stats: Option<crate::io::can::CanOutputStats>,
    },
    /// CAN takes alarm frames again after a refusal.
    CanRecovered {
        /// What the CAN output has done so far.
        stats: Option<crate::io::can::CanOutputStats>,
    },
    /// An alarm telegram could not be published on iceoryx2.
    TelegramNotPublished {
        /// Its train (0 = section).
        train_id: u32,
        /// 0 change, 1 cyclic repetition.
        kind: u32,
    },
    /// A heartbeat could not be published on iceoryx2.
    HeartbeatNotPublished,
    /// A heartbeat frame could not be written to CAN.
    HeartbeatNotOnCan,
    /// The last heartbeat (mode "stopping") went out.
    Stopping {
        /// The mode before stopping.
        mode: crate::types::Mode,
        /// Alarms raised at the stop.
        active_alarms: u32,
    },
    /// An operator reset was answered.
    Reset {
        /// The answer.
        answer: ResetAnswer,
        /// Whether the answer reached the requester.
        answered: bool,
    },
}

/// A preallocated log of latencies, ns. Pushing never allocates; beyond capacity values are only
/// counted.
#[derive(Debug)]
pub struct LatencyLog {
    /// The values recorded, in order.
    pub values: Vec<u64>,
    /// Values that did not fit.
    pub overflow: u64,
}

impl LatencyLog {
    /// A log with room for `capacity` values.
    pub fn with_capacity(capacity: usize) -> LatencyLog {
        LatencyLog {
            values: Vec::with_capacity(capacity),
            overflow: 0,
        }
    }

    fn push(&mut self, v: u64) {
        if self.values.len() < self.values.capacity() {
            self.values.push(v);
        } else {
            self.overflow += 1;
        }
    }
}

/// Latencies measured inside the hot thread on the monotonic clock.
#[derive(Debug)]
pub struct HotLatency {
    /// Sample received → every resulting alarm published, for samples that raised or cleared an
    /// alarm.
    pub alarm_ns: LatencyLog,
    /// Sample received → engine done (and its alarms published), for every sample.
    pub sample_ns: LatencyLog,
}

/// What the hot thread reports when it ends.
#[derive(Debug)]
pub struct HotSummary {
    /// Samples received.
    pub samples: u64,
    /// Train reports received.
    pub train_reports: u64,
    /// Alarm changes published.
    pub alarms_published: u64,
    /// Heartbeats published.
    pub heartbeats: u64,
    /// Side events dropped because the side queue was full.
    pub side_dropped: u64,
    /// Stalls of the daemon detected (and held back from the engine's clock).
    pub stalls: u64,
    /// iceoryx2 receive failures (each an input fault).
    pub receive_errors: u64,
    /// Latencies, if requested.
    pub latency: Option<HotLatency>,
}

/// Options of [`Daemon::start`].
#[derive(Debug, Default)]
pub struct StartOptions {
    /// Episode ids start here (default: the start time in seconds × 1000).
    pub first_episode_id: Option<u64>,
    /// Record hot-path latencies into logs of this capacity (benchmarks).
    pub latency_capacity: Option<usize>,
    /// Record episodes to MCAP in `cfg.record.dir` (the daemon and the demo do; tests opt in).
    pub record: bool,
    /// Keep latched alarms in `cfg.alarm.latched_file` and restore them at start (the daemon
    /// does; tests opt in).
    pub persist: bool,
}

/// Shared between the hot thread and the shell.
#[derive(Debug, Default)]
struct Shared {
    shutdown: AtomicBool,
    /// Monotonic ns of the hot loop's last iteration (for the watchdog).
    alive_mono_ns: AtomicU64,
    side_dropped: AtomicU64,
    /// Alarm changes the persistence thread could not take (its queue was full).
    persist_dropped: AtomicU64,
}

/// A running daemon: the hot thread and the side thread.
#[derive(Debug)]
pub struct Daemon {
    shared: Arc<Shared>,
    clock: Clock,
    hot: Option<JoinHandle<Result<HotSummary, ServiceError>>>,
    side: Option<JoinHandle<()>>,
    persist: Option<JoinHandle<()>>,
    recorder: Option<RecorderGuard>,
}

impl Daemon {
    /// Starts the threads and returns once the services are open (or failed to open).
    pub fn start(cfg: Config, opts: StartOptions) -> Result<Daemon, ServiceError> {
        let clock = Clock::new();
        let shared = Arc::new(Shared::default());
        // The recorder (and its recovery of leftovers, which logs) starts here, not on the hot
        // thread: the hot thread writes no log line.
        let start_ns = clock.now_ns();
        let recorder = RecorderGuard::start(&cfg, opts.record, start_ns);
        let recorder_handle = recorder.handle();
        let (restore, persist_tx, persist) = if opts.persist {
            let path = cfg.alarm.latched_file.clone();
            let restore = load_latched(&path);
            let (tx, rx) = sync_channel::<Action>(PERSIST_QUEUE);
            let initial = restore.clone();
            let t = std::thread::Builder::new()
                .name("rq-persist".into())
                .spawn(move || persist_loop(&path, initial, rx))
                .map_err(|e| ServiceError::Thread {
                    name: "rq-persist",
                    detail: e.to_string(),
                })?;
            (restore, Some(tx), Some(t))
        } else {
            (LatchedSet::new(), None, None)
        };
        let (side_tx, side_rx) = sync_channel::<SideEvent>(65_536);
        let side_interval = Duration::from_secs_f64(HEALTH_LOG_INTERVAL_S);
        let side = std::thread::Builder::new()
            .name("rq-side".into())
            .spawn(move || side_loop(side_rx, side_interval))
            .map_err(|e| ServiceError::Thread {
                name: "rq-side",
                detail: e.to_string(),
            })?;
        let (ready_tx, ready_rx) = sync_channel::<Result<(), String>>(1);
        let hot_shared = Arc::clone(&shared);
        let ready_line = ReadyLine::new(&cfg);
        let hot = std::thread::Builder::new()
            .name(HOT_THREAD_NAME.into())
            .spawn(move || {
                let start = HotStart {
                    clock,
                    start_ns,
                    recorder: recorder_handle,
                    restore,
                    persist: persist_tx,
                };
                hot_thread(&cfg, start, &hot_shared, &side_tx, &ready_tx, &opts)
            })
            .map_err(|e| ServiceError::Thread {
                name: "rq-hot",
                detail: e.to_string(),
            })?;
        let mut d = Daemon {
            shared,
            clock,
            hot: Some(hot),
            side: Some(side),
            persist,
            recorder: Some(recorder),
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {
                ready_line.log();
                Ok(d)
            }
            Ok(Err(_)) | Err(_) => {
                // The hot thread ended: its own error says why.
                match d.join() {
                    Err(e) => Err(e),
                    Ok(_) => Err(ServiceError::Thread {
                        name: "rq-hot",
                        detail: "ended before it was ready".into(),
                    }),
                }
            }
        }
    }

    /// Asks the threads to stop; the hot thread publishes a last heartbeat with mode "stopping".
    pub fn request_shutdown(&self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
    }

    /// Whether the hot thread is still running.
    pub fn is_running(&self) -> bool {
        self.hot.as_ref().is_some_and(|h| !h.is_finished())
    }

    /// Monotonic age of the hot loop's last iteration.
    pub fn hot_loop_age(&self) -> Duration {
        let last = self.shared.alive_mono_ns.load(Ordering::Relaxed);
        Duration::from_nanos(self.clock.mono_ns().saturating_sub(last))
    }

    /// Waits for both threads (after [`Daemon::request_shutdown`], or after a failure).
    pub fn join(&mut self) -> Result<HotSummary, ServiceError> {
        let hot = self.hot.take().ok_or(ServiceError::Thread {
            name: "rq-hot",
            detail: "already joined".into(),
        })?;
        let result = hot.join().map_err(|_| ServiceError::Thread {
            name: "rq-hot",
            detail: "panicked".into(),
        })?;
        // The recorder finishes its files once the hot thread (its only producer) has ended; so
        // does the persistence thread.
        drop(self.recorder.take());
        if let Some(p) = self.persist.take() {
            let _ = p.join();
        }
        // The hot thread dropped its sender; the side thread drains and ends.
        if let Some(side) = self.side.take() {
            let _ = side.join();
        }
        result
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if self.hot.is_some() {
            self.request_shutdown();
            let _ = self.join();
        }
    }
}

/// The name of the hot thread (tests that watch it, e.g. for allocations, find it by this name).
pub const HOT_THREAD_NAME: &str = "rq-hot";

/// Health and warning log lines are rate-limited to one per sensor (or train) and kind per this
/// interval, with the count of the ones folded into it.
pub const HEALTH_LOG_INTERVAL_S: f64 = 10.0;

/// What the hot thread gets from [`Daemon::start`].
struct HotStart {
    clock: Clock,
    start_ns: TimeNs,
    recorder: Option<RecorderHandle>,
    /// Latched alarms of the previous run.
    restore: LatchedSet,
    /// The persistence thread's queue of alarm changes, if persisting.
    persist: Option<SyncSender<Action>>,
}

/// The "hot path ready" log line, prepared before the hot thread starts and written by the caller
/// of [`Daemon::start`] once the hot thread is ready.
struct ReadyLine {
    prefix: String,
    sensors: usize,
    vote: String,
    eat: &'static str,
    config_hash: u64,
}

impl ReadyLine {
    fn new(cfg: &Config) -> ReadyLine {
        ReadyLine {
            prefix: cfg.iceoryx2.service_prefix.clone(),
            sensors: cfg.sensors.len(),
            vote: format!("{}oo{}", cfg.vote_k, cfg.vote_n()),
            eat: cfg.eat.provenance().source.as_str(),
            config_hash: cfg.config_hash,
        }
    }

    fn log(&self) {
        tracing::info!(
            prefix = %self.prefix,
            sensors = self.sensors,
            vote = %self.vote,
            eat = self.eat,
            config_hash = %format!("{:016x}", self.config_hash),
            "hot path ready"
        );
    }
}

fn hot_thread(
    cfg: &Config,
    start: HotStart,
    shared: &Shared,
    side: &SyncSender<SideEvent>,
    ready: &SyncSender<Result<(), String>>,
    opts: &StartOptions,
) -> Result<HotSummary, ServiceError> {
    let setup = || -> Result<_, ServiceError> {
        let node = ice::node("railquake-daemon")?;
        let names = ServiceNames::new(&cfg.iceoryx2.service_prefix);
        let with_ice = cfg.inputs.contains(&InputConfig::Iceoryx2);
        let ports = DaemonPorts::open(&node, &names, Qos::from(&cfg.iceoryx2), with_ice)?;
        let reset = ResetServer::open(&node, &cfg.iceoryx2.service_prefix)?;
        let mut cans = Vec::new();
        for (index, input) in cfg.inputs.iter().enumerate() {
            if let InputConfig::Can { can, ids } = input {
                let codec =
                    CanCodec::new(ids.clone()).map_err(|e| ServiceError::CanIds(e.to_string()))?;
                let input = CanInput::open(can.clone(), codec)?;
                cans.push(CanPort {
                    input,
                    index: u32::try_from(index).unwrap_or(u32::MAX),
                    seq: SeqWidener::new(),
                });
            }
        }
        let can_out = match &cfg.can_output {
            Some(o) => {
                let codec = CanCodec::new(o.ids.clone())
                    .map_err(|e| ServiceError::CanIds(e.to_string()))?;
                Some(CanOutput::open(&o.iface, codec)?)
            }
            None => None,
        };
        Ok((node, ports, reset, cans, can_out))
    };
    let (node, ports, reset, mut cans, can_out) = match setup() {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return Err(e);
        }
    };
    let HotStart {
        clock,
        start_ns,
        recorder,
        restore,
        persist,
    } = start;
    let first_episode_id = opts.first_episode_id.unwrap_or(start_ns / 1_000_000);
    let poll_interval = Duration::from_secs_f64(cfg.iceoryx2.poll_interval_ms / 1000.0);
    let ice_input = cfg
        .inputs
        .iter()
        .position(|i| *i == InputConfig::Iceoryx2)
        .map_or(0, |i| u32::try_from(i).unwrap_or(u32::MAX));
    let mut hot = Hot {
        engine: Engine::new(EngineSettings::from(cfg), start_ns, first_episode_id),
        clock,
        engine_clock: EngineClock::new(&clock, poll_interval),
        ice_input,
        ports: &ports,
        side,
        persist,
        recorder,
        shared,
        can_out,
        can_queue: AlarmQueue::new(alarm_capacity(cfg)),
        can_refusing: false,
        alarm_table: AlarmTable::new(
            alarm_capacity(cfg),
            (cfg.alarm_repeat_ms * 1e6) as u64,
            (cfg.alarm_linger_ms * 1e6) as u64,
        ),
        alarm_seq: 0,
        poll_interval,
        heartbeat_ns: (cfg.heartbeat_interval_ms * 1e6) as u64,
        next_heartbeat_ns: 0,
        heartbeat_counter: 0,
        summary: HotSummary {
            samples: 0,
            train_reports: 0,
            alarms_published: 0,
            heartbeats: 0,
            side_dropped: 0,
            stalls: 0,
            receive_errors: 0,
            latency: opts.latency_capacity.map(|cap| HotLatency {
                alarm_ns: LatencyLog::with_capacity(cap),
                sample_ns: LatencyLog::with_capacity(cap),
            }),
        },
    };
    // Alarms latched before a restart are latched again and published before anything else.
    hot.engine.restore_latched(start_ns, &restore);
    drop(restore);
    hot.flush_actions(start_ns);
    hot.heartbeat(true);
    let _ = ready.send(Ok(()));
    let busy = cfg.iceoryx2.wait == crate::config::WaitMode::BusyPoll;
    // With CAN inputs the hot thread blocks in the first CAN socket (up to the poll interval), so
    // CAN frames wake it at once and iceoryx2 inputs are polled at least every interval. Otherwise
    // it sleeps in `ppoll` on the iceoryx2 listeners (not iceoryx2's WaitSet: that allocates on
    // every wake-up and returns for good when a wait is interrupted, e.g. by SIGSTOP/SIGCONT).
    let block_on_can = !busy && !cans.is_empty();
    let mut waiter = if busy || block_on_can {
        None
    } else {
        Some(Waiter::new(&ports, poll_interval))
    };
    // Only a stop request (or a CAN input that ended for good) ends this loop; an iceoryx2 input
    // or publish failure is counted and published by the engine, never a reason to stop.
    while !shared.shutdown.load(Ordering::Relaxed) {
        if let Err(e) = hot.iteration(&reset, &mut cans, block_on_can) {
            hot.final_heartbeat();
            return Err(e);
        }
        if let Some(w) = &mut waiter {
            w.wait();
        }
    }
    hot.final_heartbeat();
    hot.summary.side_dropped = shared.side_dropped.load(Ordering::Relaxed);
    drop(node);
    Ok(hot.summary)
}

/// Sleeps on the iceoryx2 listeners' file descriptors with `ppoll`, up to the poll interval, with a
/// fixed array (no allocation). An interrupted wait (EINTR, e.g. after SIGSTOP/SIGCONT) is an
/// ordinary wake-up.
struct Waiter {
    fds: [libc::pollfd; 2],
    n: usize,
    timeout: libc::timespec,
    poll_interval: Duration,
}

impl Waiter {
    fn new(ports: &DaemonPorts, poll_interval: Duration) -> Waiter {
        let mut fds = [libc::pollfd {
            fd: -1,
            events: 0,
            revents: 0,
        }; 2];
        let mut n = 0;
        if let Some((accel, train)) = &ports.inputs {
            for l in [&accel.listener, &train.listener] {
                // SAFETY: the descriptor stays owned by the listener, which outlives the waiter
                // (both live until the hot thread ends); it is only polled here.
                let fd = unsafe { l.file_descriptor().native_handle() };
                fds[n] = libc::pollfd {
                    fd,
                    events: libc::POLLIN,
                    revents: 0,
                };
                n += 1;
            }
        }
        Waiter {
            fds,
            n,
            timeout: libc::timespec {
                tv_sec: libc::time_t::try_from(poll_interval.as_secs()).unwrap_or(1),
                tv_nsec: libc::c_long::from(poll_interval.subsec_nanos()),
            },
            poll_interval,
        }
    }

    fn wait(&mut self) {
        for f in &mut self.fds {
            f.revents = 0;
        }
        // SAFETY: `fds` holds `n` initialised pollfd entries; the timeout outlives the call.
        let r = unsafe {
            libc::ppoll(
                self.fds.as_mut_ptr(),
                self.n as libc::nfds_t,
                &self.timeout,
                std::ptr::null(),
            )
        };
        if r < 0 && std::io::Error::last_os_error().raw_os_error() != Some(libc::EINTR) {
            // Not expected; sleep the interval instead of spinning (the inputs are polled anyway).
            std::thread::sleep(self.poll_interval);
        }
    }
}

/// The engine's clock: the daemon's clock minus the time the daemon itself did not run.
///
/// The hot thread reads it for every engine input and at least once per iteration, so two
/// consecutive reads are normally at most a poll interval apart (the wait) plus the work between
/// them. A gap far longer (SIGSTOP, a debugger, a frozen VM or cgroup, heavy preemption) means the
/// daemon did not run while inputs were buffered, wherever the pause fell (in the wait or in the
/// middle of an iteration). That gap is held back from the engine's time, so the buffered samples
/// are ingested as if they had arrived on time and no sensor or train looks stale because of the
/// daemon's own pause. The engine times are the receive times handed to the recorder, so
/// `replay --offline` replays the same decisions.
#[derive(Debug)]
struct EngineClock {
    /// Total time held back, ns.
    held_ns: u64,
    /// Monotonic time of the last read.
    last_mono_ns: u64,
    /// A gap longer than this is a stall of the daemon.
    stall_ns: u64,
    /// The part of a gap that is normal (the wait), ns.
    normal_ns: u64,
    /// The longest stall detected since the last [`EngineClock::take_stall`].
    pending_stall_ns: Option<u64>,
}

impl EngineClock {
    fn new(clock: &Clock, poll_interval: Duration) -> EngineClock {
        let poll_ns = u64::try_from(poll_interval.as_nanos()).unwrap_or(u64::MAX);
        EngineClock {
            held_ns: 0,
            last_mono_ns: clock.mono_ns(),
            stall_ns: poll_ns.saturating_mul(10).max(STALL_MIN_NS),
            normal_ns: poll_ns,
            pending_stall_ns: None,
        }
    }

    /// The engine's time, ns since the UNIX epoch; holds back a stall since the last read.
    fn now_ns(&mut self, clock: &Clock) -> TimeNs {
        let mono = clock.mono_ns();
        let gap = mono.saturating_sub(self.last_mono_ns);
        if gap > self.stall_ns {
            self.held_ns = self.held_ns.saturating_add(gap - self.normal_ns);
            self.pending_stall_ns = Some(self.pending_stall_ns.map_or(gap, |g| g.max(gap)));
        }
        self.last_mono_ns = mono;
        clock
            .base_ns
            .saturating_add(mono)
            .saturating_sub(self.held_ns)
    }

    /// The stall detected since the last call, if any.
    fn take_stall(&mut self) -> Option<u64> {
        self.pending_stall_ns.take()
    }
}

/// A stall at least this long is logged as a warning (shorter ones at debug level), ms.
const STALL_WARN_MS: f64 = 100.0;

/// Below this gap between iterations (or ten poll intervals, if longer) the daemon is taken to
/// have run normally: 20 ms, a tenth of the shortest default stale time (20 periods at 100 Hz).
const STALL_MIN_NS: u64 = 20_000_000;

/// The answer to an operator reset (`<prefix>/reset`, iceoryx2 request-response). 32 bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ResetAnswer")]
pub struct ResetAnswer {
    /// When the daemon answered, ns since the UNIX epoch.
    pub t_ns: u64,
    /// For a refusal: the quiet time still needed by the alarm that needs the longest, s.
    pub remaining_quiet_s: f64,
    /// [`RESET_ACCEPTED`] or [`RESET_REFUSED`].
    pub result: u32,
    /// Alarms released by this reset.
    pub released: u32,
    /// Alarms still latched after it.
    pub still_latched: u32,
    /// Zero.
    pub reserved: u32,
}

/// The operator reset request (`<prefix>/reset`). 16 bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ResetRequest")]
pub struct ResetRequest {
    /// When it was sent, ns since the UNIX epoch.
    pub t_ns: u64,
    /// Zero.
    pub reserved: u64,
}

/// [`ResetAnswer::result`]: no alarm is latched any more (released now, or none was latched).
pub const RESET_ACCEPTED: u32 = 0;
/// [`ResetAnswer::result`]: at least one alarm stays latched (not quiet long enough).
pub const RESET_REFUSED: u32 = 1;

type ResetService = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    ResetRequest,
    (),
    ResetAnswer,
    (),
>;

/// The operator-reset server: `<prefix>/reset`, request-response; every request is answered.
struct ResetServer {
    _service: ResetService,
    server: iceoryx2::port::server::Server<ipc::Service, ResetRequest, (), ResetAnswer, ()>,
}

impl std::fmt::Debug for ResetServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ResetServer")
    }
}

fn reset_service_name(prefix: &str) -> Result<ServiceName, IceError> {
    let name = format!("{prefix}/reset");
    ServiceName::new(&name).map_err(|e| IceError {
        what: format!("use service name {name:?}"),
        detail: format!("{e:?}"),
    })
}

impl ResetServer {
    fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<ResetServer, IceError> {
        let name = reset_service_name(prefix)?;
        let service = node
            .service_builder(&name)
            .request_response::<ResetRequest, ResetAnswer>()
            .max_clients(16)
            .open_or_create()
            .map_err(|e| IceError {
                what: format!("open or create request-response service {prefix}/reset"),
                detail: format!("{e:?}"),
            })?;
        let server = service.server_builder().create().map_err(|e| IceError {
            what: format!("create reset server on {prefix}/reset"),
            detail: format!("{e:?}"),
        })?;
        Ok(ResetServer {
            _service: service,
            server,
        })
    }
}

/// Why `railquake reset` got no answer.
#[derive(Debug, thiserror::Error)]
pub enum ResetError {
    /// No daemon serves `<prefix>/reset` (or it did not answer in time).
    #[error("no daemon answered on {service} within {timeout_s} s")]
    NoDaemon {
        /// The service name.
        service: String,
        /// How long we waited, s.
        timeout_s: f64,
    },
    /// An iceoryx2 failure.
    #[error(transparent)]
    Ice(#[from] IceError),
}

/// Sends an operator reset to a running daemon (`railquake reset`) and waits up to `timeout` for
/// its answer.
pub fn send_reset(prefix: &str, timeout: Duration) -> Result<ResetAnswer, ResetError> {
    let service_name = format!("{prefix}/reset");
    let no_daemon = || ResetError::NoDaemon {
        service: service_name.clone(),
        timeout_s: timeout.as_secs_f64(),
    };
    let node = ice::node("railquake-reset")?;
    let name = reset_service_name(prefix)?;
    // `open`, not `open_or_create`: without a daemon there is no service.
    let Ok(service) = node
        .service_builder(&name)
        .request_response::<ResetRequest, ResetAnswer>()
        .open()
    else {
        return Err(no_daemon());
    };
    let client = service.client_builder().create().map_err(|e| IceError {
        what: format!("create reset client on {service_name}"),
        detail: format!("{e:?}"),
    })?;
    let deadline = Instant::now() + timeout;
    let t_ns = Clock::new().now_ns();
    let pending = client
        .send_copy(ResetRequest { t_ns, reserved: 0 })
        .map_err(|e| IceError {
            what: format!("send reset request on {service_name}"),
            detail: format!("{e:?}"),
        })?;
    loop {
        match pending.receive() {
            Ok(Some(answer)) => return Ok(*answer),
            Ok(None) => {}
            Err(e) => {
                return Err(IceError {
                    what: format!("receive reset answer on {service_name}"),
                    detail: format!("{e:?}"),
                }
                .into());
            }
        }
        if Instant::now() >= deadline {
            return Err(no_daemon());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Alarm changes queued for the persistence thread.
const PERSIST_QUEUE: usize = 1024;

/// Reads the latched alarms of the previous run. No file: none. An unreadable or invalid file: the
/// section brake alarm is latched (we cannot know what was latched, so fail-safe), and the file is
/// kept as `<file>.bad` for inspection.
fn load_latched(path: &std::path::Path) -> LatchedSet {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return LatchedSet::new(),
        Err(e) => {
            tracing::error!(path = %path.display(), error = %e, "latched alarms unreadable: the section brake alarm starts latched");
            return fail_safe_latched();
        }
    };
    match LatchedSet::from_json(&text) {
        Ok(set) => {
            if !set.alarms().is_empty() {
                tracing::warn!(path = %path.display(), alarms = set.alarms().len(), "alarms latched before the restart are latched again");
            }
            set
        }
        Err(e) => {
            let mut bad = path.as_os_str().to_owned();
            bad.push(".bad");
            let _ = std::fs::rename(path, &bad);
            tracing::error!(path = %path.display(), error = %e, "latched alarms invalid (kept as .bad): the section brake alarm starts latched");
            fail_safe_latched()
        }
    }
}

fn fail_safe_latched() -> LatchedSet {
    let mut set = LatchedSet::new();
    set.apply(&Action::Alarm {
        alarm: crate::types::BrakeAlarm {
            t_ns: 0,
            sample_t_ns: 0,
            episode_id: 0,
            train_id: crate::types::SECTION_TRAIN_ID,
            sensor_id: 0,
            level: 0,
            state: AlarmState::Raised,
            pga_gal: 0.0,
            threshold_gal: 0.0,
            speed_kmh: 0.0,
        },
        cause: AlarmCause::AllSensorsFailed,
    });
    set
}

/// The persistence thread: keeps the set of latched alarms from the alarm changes the hot thread
/// hands it, and rewrites the file (temporary file, fsync, rename, fsync of the directory) at
/// every change. Runs until the hot thread drops its sender.
fn persist_loop(path: &std::path::Path, mut set: LatchedSet, rx: Receiver<Action>) {
    // Write once at start: the file then says what this run has latched (the restored alarms).
    if let Err(e) = write_latched(path, &set) {
        tracing::error!(path = %path.display(), error = %e, "latched alarms not written: a restart would forget them");
    }
    while let Ok(a) = rx.recv() {
        if set.apply(&a)
            && let Err(e) = write_latched(path, &set)
        {
            tracing::error!(path = %path.display(), error = %e, "latched alarms not written: a restart would forget them");
        }
    }
}

fn write_latched(path: &std::path::Path, set: &LatchedSet) -> std::io::Result<()> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir)?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(set.to_json().as_bytes())?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    std::fs::File::open(&dir)?.sync_all()
}

/// One CAN input of the hot thread.
struct CanPort {
    input: CanInput,
    /// Its index in the config's `[[input]]` list.
    index: u32,
    /// Widens the wire's 8-bit sequence numbers so that wrap-around is not a gap.
    seq: SeqWidener,
}

/// How many distinct (train, level) alarms the engine can hold: every train slot and the section,
/// at the brake level and each extra level. Sizes the telegram table and the CAN queue.
fn alarm_capacity(cfg: &Config) -> usize {
    (cfg.alarm.engine.max_trains as usize + 1) * (cfg.alarm.levels.len() + 1)
}

/// The episode recorder of a running daemon: recovers leftovers and starts the recorder thread;
/// on drop (every way out of the hot thread) asks it to finish its files and waits for it.
struct RecorderGuard(Option<(RecorderHandle, RecorderThread)>);

impl RecorderGuard {
    fn start(cfg: &Config, enabled: bool, engine_start_ns: TimeNs) -> RecorderGuard {
        if !enabled {
            return RecorderGuard(None);
        }
        match crate::record::recover_dir(&cfg.record.dir) {
            Ok(r) => {
                for f in &r.files {
                    tracing::warn!(from = %f.from.display(), to = ?f.to, messages = f.messages, "recovered an episode file left by a previous run");
                }
            }
            Err(e) => {
                tracing::error!(error = %crate::record::error_chain(&e), "episode recovery failed; leftover .part files stay")
            }
        }
        let settings =
            RecorderSettings::from_config(cfg, env!("CARGO_PKG_VERSION"), engine_start_ns);
        match Recorder::spawn(settings) {
            Ok(r) => RecorderGuard(Some(r)),
            Err(e) => {
                // Recording is not worth failing the alarm path for.
                tracing::error!(error = %crate::record::error_chain(&e), "episode recorder not started: episodes will not be recorded");
                RecorderGuard(None)
            }
        }
    }

    fn handle(&self) -> Option<RecorderHandle> {
        self.0.as_ref().map(|(h, _)| h.clone())
    }
}

impl std::fmt::Debug for RecorderGuard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "RecorderGuard(recording)"
        } else {
            "RecorderGuard(off)"
        })
    }
}

impl Drop for RecorderGuard {
    fn drop(&mut self) {
        if let Some((h, t)) = self.0.take() {
            h.shutdown();
            match t.join() {
                Ok(s) => {
                    tracing::info!(files = s.files.len(), stats = ?s.stats, "episode recorder stopped")
                }
                Err(e) => {
                    tracing::error!(error = %crate::record::error_chain(&e), "episode recorder failed")
                }
            }
        }
    }
}

/// The hot thread's state.
struct Hot<'a> {
    engine: Engine,
    /// The daemon's clock: wire timestamps (alarm and heartbeat `t_ns`).
    clock: Clock,
    /// The engine's time: the daemon's clock without its own stalls (every engine input).
    engine_clock: EngineClock,
    /// Index of the iceoryx2 input in the config's `[[input]]` list (for its input faults).
    ice_input: u32,
    ports: &'a DaemonPorts,
    /// The episode recorder's queue (never blocks), if recording.
    recorder: Option<RecorderHandle>,
    can_out: Option<CanOutput>,
    /// Alarm changes CAN refused, latest state per alarm, written in order before anything else.
    can_queue: AlarmQueue,
    /// CAN is refusing alarm frames (logged once per outage, not per attempt).
    can_refusing: bool,
    /// The current state of every alarm, repeated as the cyclic alarm telegram.
    alarm_table: AlarmTable,
    /// Sequence number of the last telegram on `<prefix>/alarm`.
    alarm_seq: u32,
    poll_interval: Duration,
    side: &'a SyncSender<SideEvent>,
    /// Alarm changes for the persistence thread (never blocks; a full queue is counted).
    persist: Option<SyncSender<Action>>,
    shared: &'a Shared,
    heartbeat_ns: u64,
    next_heartbeat_ns: u64,
    heartbeat_counter: u32,
    summary: HotSummary,
}

impl Hot<'_> {
    /// The engine's time now.
    fn engine_now(&mut self) -> TimeNs {
        self.engine_clock.now_ns(&self.clock)
    }

    /// One pass: drain the inputs (blocking up to the poll interval in the first CAN input if
    /// `block_on_can`), answer resets, tick, retry CAN writes, heartbeat. Only a CAN input that
    /// ended for good is an error; iceoryx2 receive failures are counted input faults.
    fn iteration(
        &mut self,
        reset: &ResetServer,
        cans: &mut [CanPort],
        block_on_can: bool,
    ) -> Result<(), ServiceError> {
        // A stall in the wait shows here, one in the middle of the last iteration showed there.
        self.engine_now();
        if let Some((accel, train)) = &self.ports.inputs {
            accel.drain_events();
            train.drain_events();
            loop {
                match train.subscriber.receive() {
                    Ok(Some(r)) => {
                        let rx = self.engine_now();
                        self.summary.train_reports += 1;
                        let report = (*r).into();
                        drop(r);
                        self.engine.handle_train(rx, &report);
                        self.flush_actions(rx);
                        self.record(RecordMsg::Train { rx_ns: rx, report });
                    }
                    Ok(None) => break,
                    Err(error) => {
                        self.receive_fault("train", error);
                        break;
                    }
                }
            }
            loop {
                match accel.subscriber.receive() {
                    Ok(Some(s)) => {
                        let sample = (*s).into();
                        drop(s);
                        self.on_sample(sample);
                    }
                    Ok(None) => break,
                    Err(error) => {
                        self.receive_fault("accel", error);
                        break;
                    }
                }
            }
        }
        for (i, port) in cans.iter_mut().enumerate() {
            let timeout = if block_on_can && i == 0 {
                self.poll_interval
            } else {
                Duration::ZERO
            };
            let CanPort { input, index, seq } = port;
            let index = *index;
            // A CAN input that ended for good (not a transient error: those are input events)
            // ends the hot thread with that error: a non-zero exit, and systemd restarts us.
            input.poll(timeout, &mut |ev| self.on_input_event(index, seq, ev))?;
        }
        self.answer_resets(reset);
        let now = self.engine_now();
        self.engine.handle_tick(now);
        self.flush_actions(now);
        self.retry_can();
        self.heartbeat(false);
        self.shared
            .alive_mono_ns
            .store(self.clock.mono_ns(), Ordering::Relaxed);
        if let Some(gap_ns) = self.engine_clock.take_stall() {
            self.summary.stalls += 1;
            self.to_side(SideEvent::Hot(HotEvent::Stall { gap_ns }));
        }
        // The last read before the wait.
        self.engine_now();
        Ok(())
    }

    /// A failed iceoryx2 receive: an input fault of the iceoryx2 input, published and counted; the
    /// rest of that subscriber's queue is read on the next iteration.
    fn receive_fault(&mut self, service: &'static str, error: iceoryx2::port::ReceiveError) {
        self.summary.receive_errors += 1;
        let now = self.engine_now();
        self.engine
            .handle_input_fault(now, self.ice_input, InputFault::BadFrame);
        self.flush_actions(now);
        self.record(RecordMsg::InputFault {
            rx_ns: now,
            input: self.ice_input,
            fault: InputFault::BadFrame,
        });
        self.to_side(SideEvent::Hot(HotEvent::ReceiveError { service, error }));
    }

    /// Answers every pending operator reset: accepted (nothing stays latched) or refused with the
    /// quiet time still needed.
    fn answer_resets(&mut self, reset: &ResetServer) {
        loop {
            let request = match reset.server.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return,
                Err(error) => {
                    self.to_side(SideEvent::Hot(HotEvent::ReceiveError {
                        service: "reset",
                        error,
                    }));
                    return;
                }
            };
            let now = self.engine_now();
            let before = self.engine.latched_count();
            self.engine.handle_reset(now);
            self.record(RecordMsg::Reset { rx_ns: now });
            let after = self.engine.latched_count();
            let answer = ResetAnswer {
                t_ns: self.clock.now_ns(),
                remaining_quiet_s: self.engine.remaining_quiet_s(now),
                result: if after == 0 {
                    RESET_ACCEPTED
                } else {
                    RESET_REFUSED
                },
                released: before.saturating_sub(after),
                still_latched: after,
                reserved: 0,
            };
            self.flush_actions(now);
            let answered = request.send_copy(answer).is_ok();
            self.to_side(SideEvent::Hot(HotEvent::Reset { answer, answered }));
        }
    }

    fn on_sample(&mut self, s: crate::types::AccelSample) {
        let rx_mono = self.clock.mono_ns();
        let rx = self.engine_now();
        self.summary.samples += 1;
        let outcome = self.engine.handle_sample(rx, &s);
        let published = self.flush_actions(rx);
        self.record(RecordMsg::Sample {
            rx_ns: rx,
            sample: s,
            outcome,
        });
        if let Some(lat) = &mut self.summary.latency {
            let done = self.clock.mono_ns() - rx_mono;
            lat.sample_ns.push(done);
            if published {
                lat.alarm_ns.push(done);
            }
        }
    }

    fn on_input_event(&mut self, input: u32, seq: &mut SeqWidener, ev: InputEvent) {
        let now = self.engine_now();
        let fault = match ev {
            InputEvent::Accel(mut s) => {
                s.seq = seq.widen(s.sensor_id, s.seq);
                self.on_sample(s);
                return;
            }
            InputEvent::Train(r) => {
                self.summary.train_reports += 1;
                self.engine.handle_train(now, &r);
                self.flush_actions(now);
                self.record(RecordMsg::Train {
                    rx_ns: now,
                    report: r,
                });
                return;
            }
            InputEvent::BadFrame { .. } => InputFault::BadFrame,
            InputEvent::BusError { error, .. } => InputFault::BusError {
                bus_off: error.is_bus_off(),
            },
            InputEvent::Overflow { dropped, .. } => InputFault::Overflow { dropped },
            InputEvent::LinkDown { .. } => InputFault::LinkDown,
            InputEvent::LinkUp { .. } => InputFault::LinkUp,
        };
        self.engine.handle_input_fault(now, input, fault);
        self.flush_actions(now);
        self.record(RecordMsg::InputFault {
            rx_ns: now,
            input,
            fault,
        });
    }

    /// Retries alarm frames that CAN refused earlier (full queue, link down), oldest change first,
    /// each alarm's latest state only.
    fn retry_can(&mut self) {
        let Some(out) = &mut self.can_out else { return };
        if self.can_queue.is_empty() {
            return;
        }
        let ok = self
            .can_queue
            .flush(&mut |a: &crate::types::BrakeAlarm| out.send_alarm(a))
            .is_ok();
        self.note_can(ok);
    }

    /// Logs the start and the end of a CAN refusal, not every refused attempt.
    fn note_can(&mut self, ok: bool) {
        if ok != self.can_refusing {
            return;
        }
        self.can_refusing = !ok;
        let stats = self.can_out.as_ref().map(CanOutput::stats);
        let ev = if ok {
            HotEvent::CanRecovered { stats }
        } else {
            HotEvent::CanRefusing {
                waiting: self.can_queue.len(),
                lost: self.can_queue.lost(),
                stats,
            }
        };
        self.to_side(SideEvent::Hot(ev));
    }

    /// Publishes one alarm telegram on `<prefix>/alarm`: the next sequence number, the active
    /// count, the CRC. Returns whether it was sent.
    fn publish_telegram(
        &mut self,
        alarm: &crate::types::BrakeAlarm,
        cause: u32,
        kind: u32,
    ) -> bool {
        let mut wire = payload::BrakeAlarm::from_alarm(alarm, cause);
        wire.t_ns = self.clock.now_ns();
        wire.seq = self.alarm_seq.wrapping_add(1);
        wire.kind = kind;
        wire.active_alarms = self.alarm_table.active();
        match self.ports.alarm.send(wire.seal()) {
            Ok(()) => {
                self.alarm_seq = wire.seq;
                true
            }
            Err(_) => {
                self.to_side(SideEvent::Hot(HotEvent::TelegramNotPublished {
                    train_id: alarm.train_id,
                    kind,
                }));
                false
            }
        }
    }

    /// The cyclic alarm state telegram: when due, every alarm of the table (raised, or cleared
    /// within the linger time) once on iceoryx2 and once on CAN (unless CAN still has changes
    /// waiting: those go first, and carry the same latest states).
    fn cyclic_telegram(&mut self) {
        let now = self.clock.now_ns();
        if !self.alarm_table.cycle_due(now) {
            return;
        }
        for i in 0..self.alarm_table.entries().len() {
            let e = self.alarm_table.entries()[i];
            self.publish_telegram(&e.alarm, e.cause, payload::ALARM_KIND_CYCLIC);
        }
        if let Some(out) = &mut self.can_out
            && self.can_queue.is_empty()
        {
            let mut ok = true;
            for e in self.alarm_table.entries() {
                if out.send_alarm(&e.alarm).is_err() {
                    ok = false;
                    break;
                }
            }
            self.note_can(ok);
        }
    }

    /// Publishes alarms at once, then hands every action to the side thread. Returns whether an
    /// alarm was published.
    fn flush_actions(&mut self, rx_ns: TimeNs) -> bool {
        let mut published = false;
        while let Some(mut action) = self.engine.poll_action() {
            if let Action::Alarm { alarm, cause } = &mut action {
                alarm.t_ns = self.clock.now_ns();
                let code = cause_code(*cause);
                self.alarm_table.apply(alarm, code, alarm.t_ns);
                if self.publish_telegram(alarm, code, payload::ALARM_KIND_CHANGE) {
                    self.summary.alarms_published += 1;
                    published = true;
                }
                if let Some(out) = &mut self.can_out {
                    // Behind any change still waiting, never ahead of it (issue 10 item 1).
                    let ok = self
                        .can_queue
                        .submit(*alarm, &mut |a: &crate::types::BrakeAlarm| {
                            out.send_alarm(a)
                        })
                        .is_ok();
                    self.note_can(ok);
                }
                if alarm.state == AlarmState::Raised {
                    // A raised alarm makes the next heartbeat immediate.
                    self.next_heartbeat_ns = 0;
                }
            }
            self.to_side(SideEvent::Action(action));
            self.record(RecordMsg::Action { rx_ns, action });
        }
        published
    }

    /// Hands a message to the episode recorder (never blocks; a full queue is a counted gap).
    fn record(&self, msg: RecordMsg) {
        if let Some(r) = &self.recorder {
            r.send(msg);
        }
    }

    fn to_side(&self, ev: SideEvent) {
        if let (SideEvent::Action(a @ Action::Alarm { .. }), Some(p)) = (&ev, &self.persist)
            && let Err(TrySendError::Full(_)) = p.try_send(*a)
        {
            self.shared.persist_dropped.fetch_add(1, Ordering::Relaxed);
        }
        if let Err(TrySendError::Full(_)) = self.side.try_send(ev) {
            self.shared.side_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn heartbeat(&mut self, force: bool) {
        self.cyclic_telegram();
        let now = self.clock.now_ns();
        if !force && now < self.next_heartbeat_ns {
            return;
        }
        self.next_heartbeat_ns = now + self.heartbeat_ns;
        let status = self.engine.status(now);
        self.heartbeat_counter = self.heartbeat_counter.wrapping_add(1);
        let mut wire = payload::Status::from_status(&status, self.heartbeat_counter);
        wire.alarm_seq = self.alarm_seq;
        if self.ports.status.send(wire).is_err() {
            self.to_side(SideEvent::Hot(HotEvent::HeartbeatNotPublished));
        } else {
            self.summary.heartbeats += 1;
        }
        if let Some(out) = &mut self.can_out
            && out.send_heartbeat(&status).is_err()
        {
            self.to_side(SideEvent::Hot(HotEvent::HeartbeatNotOnCan));
        }
        self.to_side(SideEvent::Status(status));
        self.record(RecordMsg::Status(status));
    }

    fn final_heartbeat(&mut self) {
        let now = self.clock.now_ns();
        let status = self.engine.status(now);
        self.heartbeat_counter = self.heartbeat_counter.wrapping_add(1);
        let mut wire = payload::Status::from_status(&status, self.heartbeat_counter);
        wire.mode = payload::MODE_STOPPING;
        wire.alarm_seq = self.alarm_seq;
        if self.ports.status.send(wire).is_ok() {
            self.summary.heartbeats += 1;
        }
        if let Some(out) = &mut self.can_out {
            let _ = out.send_final_heartbeat(&status);
        }
        self.to_side(SideEvent::Hot(HotEvent::Stopping {
            mode: status.mode,
            active_alarms: status.active_alarms,
        }));
    }
}

/// The side thread: logs what the engine and the hot thread did. Runs until the hot thread drops
/// its sender.
///
/// It polls its queue every 2 ms instead of parking in `recv`: a parked receiver makes every
/// `try_send` on the hot thread pay a futex wake-up (measured: alarm path p50 0.3 µs → 12 µs).
fn side_loop(rx: Receiver<SideEvent>, interval: Duration) {
    let mut limiter = LogLimiter::new(interval);
    loop {
        match rx.try_recv() {
            Ok(SideEvent::Action(a)) => log_action(&a, &mut limiter, Instant::now()),
            Ok(SideEvent::Status(s)) => {
                tracing::trace!(mode = ?s.mode, healthy = s.healthy_sensors, alarms = s.active_alarms, "heartbeat");
            }
            Ok(SideEvent::Hot(ev)) => log_hot(&ev, &mut limiter, Instant::now()),
            Err(std::sync::mpsc::TryRecvError::Empty) => {
                limiter.flush(Instant::now(), log_repeated);
                std::thread::sleep(Duration::from_millis(2))
            }
            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                limiter.flush_all(log_repeated);
                return;
            }
        }
    }
}

/// What a rate-limited line is about: a class (health, warning, receive error), the sensor or
/// train or input it concerns, and its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LogKey {
    /// `health`, `warning`, `receive`.
    pub class: &'static str,
    /// Sensor id, train id or input index.
    pub id: u32,
    /// The kind, by its name.
    pub kind: &'static str,
}

#[derive(Debug)]
struct LimitEntry {
    key: LogKey,
    since: Instant,
    suppressed: u64,
}

/// Rate limit of repeated log lines: the first line of a key is written at once, the following
/// ones within the interval are only counted, and when the interval ends one line gives the count.
/// At most [`LogLimiter::MAX_KEYS`] keys are tracked; beyond that (many unknown sensor ids) all
/// other keys of a class share one entry with id `u32::MAX` and kind `other`.
#[derive(Debug)]
pub struct LogLimiter {
    interval: Duration,
    entries: Vec<LimitEntry>,
}

impl LogLimiter {
    /// Keys tracked one by one.
    pub const MAX_KEYS: usize = 256;

    /// A limiter with this interval.
    pub fn new(interval: Duration) -> LogLimiter {
        LogLimiter {
            interval,
            entries: Vec::new(),
        }
    }

    /// Whether a line for `key` at `now` is to be written (else it is counted).
    pub fn admit(&mut self, key: LogKey, now: Instant) -> bool {
        let known = self.entries.iter().any(|e| e.key == key);
        let key = if known || self.entries.len() < Self::MAX_KEYS {
            key
        } else {
            LogKey {
                id: u32::MAX,
                kind: "other",
                ..key
            }
        };
        match self.entries.iter_mut().find(|e| e.key == key) {
            Some(e) => {
                e.suppressed += 1;
                false
            }
            None => {
                self.entries.push(LimitEntry {
                    key,
                    since: now,
                    suppressed: 0,
                });
                true
            }
        }
    }

    /// Reports (through `out`) the keys whose interval ended with lines folded, and forgets every
    /// key whose interval ended, so that its next line is written at once.
    pub fn flush(&mut self, now: Instant, mut out: impl FnMut(LogKey, u64, Duration)) {
        let interval = self.interval;
        self.entries.retain(|e| {
            let elapsed = now.saturating_duration_since(e.since);
            if elapsed < interval {
                return true;
            }
            if e.suppressed > 0 {
                out(e.key, e.suppressed, elapsed);
            }
            false
        });
    }

    /// Reports every key with folded lines (at exit).
    pub fn flush_all(&mut self, mut out: impl FnMut(LogKey, u64, Duration)) {
        let now = Instant::now();
        for e in self.entries.drain(..) {
            if e.suppressed > 0 {
                out(e.key, e.suppressed, now.saturating_duration_since(e.since));
            }
        }
    }
}

fn log_repeated(key: LogKey, count: u64, over: Duration) {
    tracing::warn!(
        class = key.class,
        id = key.id,
        kind = key.kind,
        count,
        over_s = over.as_secs_f64(),
        "repeated lines folded"
    );
}

fn log_hot(ev: &HotEvent, limiter: &mut LogLimiter, now: Instant) {
    match *ev {
        HotEvent::Stall { gap_ns } => {
            // Preemption of some 20-100 ms is common on a loaded machine; longer is worth a
            // warning (SIGSTOP, a debugger, a frozen VM or cgroup).
            let gap_ms = gap_ns as f64 / 1e6;
            if gap_ms >= STALL_WARN_MS {
                tracing::warn!(
                    gap_ms,
                    "the daemon did not run (stopped or frozen): this gap is not counted against sensors or trains"
                );
            } else {
                tracing::debug!(
                    gap_ms,
                    "the daemon did not run: gap held back from the engine's clock"
                );
            }
        }
        HotEvent::ReceiveError { service, error } => {
            let key = LogKey {
                class: "receive",
                id: 0,
                kind: service,
            };
            if limiter.admit(key, now) {
                tracing::warn!(
                    service,
                    ?error,
                    "iceoryx2 receive failed: counted as an input fault"
                );
            }
        }
        HotEvent::CanRefusing {
            waiting,
            lost,
            stats,
        } => tracing::error!(
            waiting,
            lost,
            ?stats,
            "alarm frames not written to CAN; retrying with backoff"
        ),
        HotEvent::CanRecovered { stats } => {
            tracing::info!(?stats, "CAN takes alarm frames again")
        }
        HotEvent::TelegramNotPublished { train_id, kind } => {
            let key = LogKey {
                class: "telegram",
                id: train_id,
                kind: if kind == 0 { "change" } else { "cyclic" },
            };
            if limiter.admit(key, now) {
                tracing::error!(train_id, kind, "ALARM TELEGRAM NOT PUBLISHED on iceoryx2");
            }
        }
        HotEvent::HeartbeatNotPublished => {
            let key = LogKey {
                class: "heartbeat",
                id: 0,
                kind: "iceoryx2",
            };
            if limiter.admit(key, now) {
                tracing::error!("heartbeat not published on iceoryx2");
            }
        }
        HotEvent::HeartbeatNotOnCan => {
            let key = LogKey {
                class: "heartbeat",
                id: 0,
                kind: "can",
            };
            if limiter.admit(key, now) {
                tracing::warn!("heartbeat frame not written to CAN");
            }
        }
        HotEvent::Stopping {
            mode,
            active_alarms,
        } => tracing::info!(?mode, active_alarms, "last heartbeat published (stopping)"),
        HotEvent::Reset { answer, answered } => {
            if answer.result == RESET_ACCEPTED {
                tracing::info!(
                    released = answer.released,
                    answered,
                    "operator reset accepted"
                );
            } else {
                tracing::warn!(
                    released = answer.released,
                    still_latched = answer.still_latched,
                    remaining_quiet_s = answer.remaining_quiet_s,
                    answered,
                    "operator reset refused: not quiet long enough"
                );
            }
        }
    }
}

fn health_kind_name(k: HealthKind) -> &'static str {
    match k {
        HealthKind::UnknownSensor => "unknown_sensor",
        HealthKind::NotFinite => "not_finite",
        HealthKind::Absurd => "absurd",
        HealthKind::Gap => "gap",
        HealthKind::DuplicateSeq => "duplicate_seq",
        HealthKind::OutOfOrderSeq => "out_of_order_seq",
        HealthKind::OutOfOrderTime => "out_of_order_time",
        HealthKind::TimeJump => "time_jump",
        HealthKind::Saturated => "saturated",
        HealthKind::ClockUnsynced => "clock_unsynced",
        HealthKind::SelfTestFailed => "self_test_failed",
        HealthKind::Resync => "resync",
        // Kinds added later share a key until they get their own name here.
        #[allow(unreachable_patterns)]
        _ => "other",
    }
}

fn warning_kind_name(k: WarningKind) -> &'static str {
    match k {
        WarningKind::SpeedAboveTable => "speed_above_table",
        WarningKind::AbsurdSpeed => "absurd_speed",
        WarningKind::TooManyTrains => "too_many_trains",
        WarningKind::ActionQueueGrew => "action_queue_grew",
        WarningKind::BadFrame => "bad_frame",
        WarningKind::BusError => "bus_error",
        WarningKind::BusOff => "bus_off",
        WarningKind::InputOverflow => "input_overflow",
        WarningKind::LinkDown => "link_down",
        WarningKind::LinkUp => "link_up",
        #[allow(unreachable_patterns)]
        _ => "other",
    }
}

fn log_action(a: &Action, limiter: &mut LogLimiter, now: Instant) {
    match *a {
        Action::Alarm { alarm, cause } => match alarm.state {
            AlarmState::Raised => tracing::warn!(
                train_id = alarm.train_id,
                level = alarm.level,
                pga_gal = alarm.pga_gal,
                threshold_gal = alarm.threshold_gal,
                speed_kmh = alarm.speed_kmh,
                sensor_id = alarm.sensor_id,
                episode_id = alarm.episode_id,
                ?cause,
                latency_us = (alarm.t_ns.saturating_sub(alarm.sample_t_ns)) as f64 / 1e3,
                "brake alarm raised"
            ),
            AlarmState::Cleared => tracing::info!(
                train_id = alarm.train_id,
                level = alarm.level,
                ?cause,
                "alarm cleared"
            ),
        },
        Action::EpisodeOpened {
            episode_id,
            sensor_id,
            metric_gal,
            ..
        } => {
            tracing::info!(episode_id, sensor_id, metric_gal, "episode opened");
        }
        Action::EpisodeClosed { episode_id, .. } => tracing::info!(episode_id, "episode closed"),
        Action::Health {
            sensor_id,
            kind,
            value,
            ..
        } => {
            // Rejections can come at the sample rate: one line per sensor and kind per interval.
            let key = LogKey {
                class: "health",
                id: sensor_id,
                kind: health_kind_name(kind),
            };
            if limiter.admit(key, now) {
                match kind {
                    HealthKind::Gap => tracing::info!(sensor_id, missing = value, "sequence gap"),
                    _ => tracing::warn!(sensor_id, ?kind, value, "sensor health event"),
                }
            }
        }
        Action::SensorHealth {
            sensor_id, fault, ..
        } => match fault {
            Some(f) => tracing::warn!(sensor_id, fault = ?f, "sensor stops voting"),
            None => tracing::info!(sensor_id, "sensor votes again"),
        },
        Action::Mode {
            mode,
            vote_k,
            vote_n,
            ..
        } => {
            tracing::warn!(?mode, vote = %format!("{vote_k}oo{vote_n}"), "mode changed");
        }
        Action::Threshold {
            train_id,
            speed_used_kmh,
            threshold_gal,
            reason,
            ..
        } => {
            tracing::debug!(
                train_id,
                speed_used_kmh,
                threshold_gal,
                ?reason,
                "threshold"
            );
        }
        Action::Warning {
            kind,
            train_id,
            value,
            ..
        } => {
            let key = LogKey {
                class: "warning",
                id: train_id,
                kind: warning_kind_name(kind),
            };
            if limiter.admit(key, now) {
                tracing::warn!(?kind, train_id, value, "warning");
            }
        }
        Action::ResetRefused {
            train_id,
            level,
            remaining_s,
            ..
        } => {
            tracing::warn!(
                train_id,
                level,
                remaining_s,
                "reset refused: not quiet long enough"
            );
        }
    }
}

/// `railquake run`: starts the daemon, tells systemd it is ready, pings the watchdog while the hot
/// loop is alive, and stops on SIGINT/SIGTERM with a last heartbeat.
pub fn run(cfg: Config) -> Result<HotSummary, ServiceError> {
    crate::trust::check(&cfg)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(ServiceError::Runtime)?;
    let opts = StartOptions {
        record: true,
        persist: true,
        ..StartOptions::default()
    };
    let mut daemon = Daemon::start(cfg, opts)?;
    let _ = sd_notify::notify(&[
        sd_notify::NotifyState::Ready,
        sd_notify::NotifyState::Status("running: EAT(V) loaded, hot path ready"),
    ]);
    let watchdog = sd_notify::watchdog_enabled();
    let stop = rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .map_err(ServiceError::Runtime)?;
        let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
            .map_err(ServiceError::Runtime)?;
        let period = watchdog.map_or(Duration::from_millis(500), |d| d / 2);
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        // Only SIGTERM and SIGINT stop the daemon; anything else that ends the hot thread is a
        // failure (a non-zero exit, so that systemd restarts it).
        loop {
            tokio::select! {
                _ = int.recv() => { tracing::info!("SIGINT: stopping"); return Ok(true); }
                _ = term.recv() => { tracing::info!("SIGTERM: stopping"); return Ok(true); }
                _ = tick.tick() => {
                    if !daemon.is_running() {
                        return Ok(false);
                    }
                    // Ping systemd only while the hot loop turns; a stuck loop gets us restarted.
                    if watchdog.is_some() && daemon.hot_loop_age() < period * 2 {
                        let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                    }
                }
            }
        }
    });
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    daemon.request_shutdown();
    let summary = daemon.join();
    match stop {
        Ok(true) => summary,
        Ok(false) => {
            let detail = match &summary {
                Ok(_) => "ended without a stop request".to_string(),
                Err(e) => e.to_string(),
            };
            tracing::error!(%detail, "the hot thread ended: the daemon stops with an error");
            Err(summary.err().unwrap_or(ServiceError::Thread {
                name: "rq-hot",
                detail,
            }))
        }
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(id: u32) -> LogKey {
        LogKey {
            class: "health",
            id,
            kind: "not_finite",
        }
    }

    #[test]
    fn limiter_writes_one_line_per_key_and_interval_then_the_count() {
        let t0 = Instant::now();
        let mut l = LogLimiter::new(Duration::from_secs(10));
        // 200 events a second for one second: one line, 199 folded.
        let written = (0..200)
            .filter(|i| l.admit(key(1), t0 + Duration::from_millis(5 * i)))
            .count();
        assert_eq!(written, 1);
        let mut folded = Vec::new();
        l.flush(t0 + Duration::from_secs(5), |k, n, _| folded.push((k, n)));
        assert!(folded.is_empty(), "the interval has not ended");
        l.flush(t0 + Duration::from_secs(10), |k, n, _| folded.push((k, n)));
        assert_eq!(folded, vec![(key(1), 199)]);
        // The next event after the interval is written at once again.
        assert!(l.admit(key(1), t0 + Duration::from_secs(11)));
    }

    #[test]
    fn limiter_memory_is_bounded_for_many_unknown_ids() {
        let t0 = Instant::now();
        let mut l = LogLimiter::new(Duration::from_secs(10));
        let written = (0..10_000u32).filter(|&id| l.admit(key(id), t0)).count();
        // One line per tracked key, one for all the others together.
        assert_eq!(written, LogLimiter::MAX_KEYS + 1);
        assert_eq!(l.entries.len(), LogLimiter::MAX_KEYS + 1);
    }
}
