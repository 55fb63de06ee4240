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

use crate::alarm::{Action, AlarmCause, Engine, HealthKind, InputFault};
use crate::config::{Config, InputConfig};
use crate::io::can::{CanCodec, CanInput, CanIoError, CanOutput, SeqWidener};
use crate::io::ice::{self, DaemonPorts, IceError, Input, Qos, ServiceNames};
use crate::io::input::{InputEvent, InputSource};
use crate::io::payload;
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

/// The numeric cause code carried in `BrakeAlarm.reserved` on the wire.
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
}

/// Shared between the hot thread and the shell.
#[derive(Debug, Default)]
struct Shared {
    shutdown: AtomicBool,
    /// Monotonic ns of the hot loop's last iteration (for the watchdog).
    alive_mono_ns: AtomicU64,
    side_dropped: AtomicU64,
}

/// A running daemon: the hot thread and the side thread.
#[derive(Debug)]
pub struct Daemon {
    shared: Arc<Shared>,
    clock: Clock,
    hot: Option<JoinHandle<Result<HotSummary, ServiceError>>>,
    side: Option<JoinHandle<()>>,
}

impl Daemon {
    /// Starts the threads and returns once the services are open (or failed to open).
    pub fn start(cfg: Config, opts: StartOptions) -> Result<Daemon, ServiceError> {
        let clock = Clock::new();
        let shared = Arc::new(Shared::default());
        let (side_tx, side_rx) = sync_channel::<SideEvent>(65_536);
        let side = std::thread::Builder::new()
            .name("rq-side".into())
            .spawn(move || side_loop(side_rx))
            .map_err(|e| ServiceError::Thread {
                name: "rq-side",
                detail: e.to_string(),
            })?;
        let (ready_tx, ready_rx) = sync_channel::<Result<(), String>>(1);
        let hot_shared = Arc::clone(&shared);
        let hot = std::thread::Builder::new()
            .name("rq-hot".into())
            .spawn(move || hot_thread(&cfg, clock, &hot_shared, &side_tx, &ready_tx, &opts))
            .map_err(|e| ServiceError::Thread {
                name: "rq-hot",
                detail: e.to_string(),
            })?;
        let mut d = Daemon {
            shared,
            clock,
            hot: Some(hot),
            side: Some(side),
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(d),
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

fn hot_thread(
    cfg: &Config,
    clock: Clock,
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
        let reset = ResetInput::open(&node, &cfg.iceoryx2.service_prefix)?;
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
    let start_ns = clock.now_ns();
    let first_episode_id = opts.first_episode_id.unwrap_or(start_ns / 1_000_000);
    let recorder = RecorderGuard::start(cfg, opts.record, start_ns);
    let mut hot = Hot {
        engine: Engine::new(cfg, start_ns, first_episode_id),
        clock,
        ports: &ports,
        side,
        recorder: recorder.handle(),
        shared,
        can_out,
        can_pending: [None; CAN_PENDING],
        poll_interval: Duration::from_secs_f64(cfg.iceoryx2.poll_interval_ms / 1000.0),
        heartbeat_ns: (cfg.heartbeat_interval_ms * 1e6) as u64,
        next_heartbeat_ns: 0,
        heartbeat_counter: 0,
        summary: HotSummary {
            samples: 0,
            train_reports: 0,
            alarms_published: 0,
            heartbeats: 0,
            side_dropped: 0,
            latency: opts.latency_capacity.map(|cap| HotLatency {
                alarm_ns: LatencyLog::with_capacity(cap),
                sample_ns: LatencyLog::with_capacity(cap),
            }),
        },
    };
    tracing::info!(
        prefix = %cfg.iceoryx2.service_prefix,
        sensors = cfg.sensors.len(),
        vote = %format!("{}oo{}", cfg.vote_k, cfg.vote_n()),
        eat = cfg.eat.provenance().source.as_str(),
        config_hash = %format!("{:016x}", cfg.config_hash),
        "hot path ready"
    );
    hot.heartbeat(true);
    let _ = ready.send(Ok(()));
    let poll = hot.poll_interval;
    let busy = cfg.iceoryx2.wait == crate::config::WaitMode::BusyPoll;
    if busy || !cans.is_empty() {
        // With CAN inputs the hot thread blocks in the first CAN socket (up to the poll interval),
        // so CAN frames wake it at once and iceoryx2 inputs are polled at least every interval.
        while !shared.shutdown.load(Ordering::Relaxed) {
            if let Err(e) = hot.iteration(&reset, &mut cans, !busy) {
                hot.final_heartbeat();
                return Err(e);
            }
        }
    } else {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| IceError {
                what: "create waitset".into(),
                detail: format!("{e:?}"),
            })?;
        let attach = |l| {
            waitset.attach_notification(l).map_err(|e| IceError {
                what: "attach listener".into(),
                detail: format!("{e:?}"),
            })
        };
        let (accel, train) = ports
            .inputs
            .as_ref()
            .map(|(a, t)| (&a.listener, &t.listener))
            .unzip();
        let _g1 = accel.map(attach).transpose()?;
        let _g2 = train.map(attach).transpose()?;
        let _g3 = attach(&reset.input.listener)?;
        let _tick = waitset.attach_interval(poll).map_err(|e| IceError {
            what: "attach interval".into(),
            detail: format!("{e:?}"),
        })?;
        let mut failure: Option<ServiceError> = None;
        let run = waitset.wait_and_process(|_id| {
            if let Err(e) = hot.iteration(&reset, &mut cans, false) {
                failure = Some(e);
                return CallbackProgression::Stop;
            }
            if shared.shutdown.load(Ordering::Relaxed) {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        if let Some(e) = failure {
            hot.final_heartbeat();
            return Err(e);
        }
        run.map_err(|e| IceError {
            what: "wait on waitset".into(),
            detail: format!("{e:?}"),
        })?;
    }
    hot.final_heartbeat();
    hot.summary.side_dropped = shared.side_dropped.load(Ordering::Relaxed);
    drop(node);
    Ok(hot.summary)
}

/// The operator-reset input: `<prefix>/reset`, an event service; any notification is a reset.
#[derive(Debug)]
struct ResetInput {
    input: Input<u64>,
}

impl ResetInput {
    fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<ResetInput, IceError> {
        Ok(ResetInput {
            input: Input::open(node, &format!("{prefix}/reset"), Qos::default())?,
        })
    }
}

/// Sends an operator reset to a running daemon (`railquake reset`).
pub fn send_reset(prefix: &str) -> Result<(), IceError> {
    let node = ice::node("railquake-reset")?;
    let out = ice::Output::<u64>::open(&node, &format!("{prefix}/reset"), Qos::default())?;
    out.send(1)
}

/// One CAN input of the hot thread.
struct CanPort {
    input: CanInput,
    /// Its index in the config's `[[input]]` list.
    index: u32,
    /// Widens the wire's 8-bit sequence numbers so that wrap-around is not a gap.
    seq: SeqWidener,
}

/// Alarm frames that could not be written to CAN yet (retried every iteration).
const CAN_PENDING: usize = 64;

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
    clock: Clock,
    ports: &'a DaemonPorts,
    /// The episode recorder's queue (never blocks), if recording.
    recorder: Option<RecorderHandle>,
    can_out: Option<CanOutput>,
    can_pending: [Option<crate::types::BrakeAlarm>; CAN_PENDING],
    poll_interval: Duration,
    side: &'a SyncSender<SideEvent>,
    shared: &'a Shared,
    heartbeat_ns: u64,
    next_heartbeat_ns: u64,
    heartbeat_counter: u32,
    summary: HotSummary,
}

impl Hot<'_> {
    /// One pass: drain the inputs (blocking up to the poll interval in the first CAN input if
    /// `block_on_can`), tick, retry CAN writes, heartbeat.
    fn iteration(
        &mut self,
        reset: &ResetInput,
        cans: &mut [CanPort],
        block_on_can: bool,
    ) -> Result<(), ServiceError> {
        if let Some((accel, train)) = &self.ports.inputs {
            accel.drain_events();
            train.drain_events();
            while let Some(r) = train.receive()? {
                let rx = self.clock.now_ns();
                self.summary.train_reports += 1;
                let report = r.into();
                self.engine.handle_train(rx, &report);
                self.flush_actions(rx);
                self.record(RecordMsg::Train { rx_ns: rx, report });
            }
            while let Some(s) = accel.receive()? {
                self.on_sample(s.into());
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
            input.poll(timeout, &mut |ev| self.on_input_event(index, seq, ev))?;
        }
        reset.input.drain_events();
        let mut resets = 0;
        while reset.input.receive()?.is_some() {
            resets += 1;
        }
        let now = self.clock.now_ns();
        if resets > 0 {
            tracing::info!(resets, "operator reset received");
            self.engine.handle_reset(now);
            self.record(RecordMsg::Reset { rx_ns: now });
        }
        self.engine.handle_tick(now);
        self.flush_actions(now);
        self.retry_can();
        self.heartbeat(false);
        self.shared
            .alive_mono_ns
            .store(self.clock.mono_ns(), Ordering::Relaxed);
        Ok(())
    }

    fn on_sample(&mut self, s: crate::types::AccelSample) {
        let rx_mono = self.clock.mono_ns();
        let rx = self.clock.now_ns();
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
        let now = self.clock.now_ns();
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

    /// Retries alarm frames that CAN refused earlier (full queue, link down), oldest first.
    fn retry_can(&mut self) {
        let Some(out) = &mut self.can_out else { return };
        for slot in &mut self.can_pending {
            if let Some(alarm) = slot {
                if out.send_alarm(alarm).is_err() {
                    return;
                }
                *slot = None;
            }
        }
    }

    /// Publishes alarms at once, then hands every action to the side thread. Returns whether an
    /// alarm was published.
    fn flush_actions(&mut self, rx_ns: TimeNs) -> bool {
        let mut published = false;
        while let Some(mut action) = self.engine.poll_action() {
            if let Action::Alarm { alarm, cause } = &mut action {
                alarm.t_ns = self.clock.now_ns();
                let wire = payload::BrakeAlarm::from_alarm(alarm, cause_code(*cause));
                if let Err(e) = self.ports.alarm.send(wire) {
                    // The alarm could not be published: make it loud; the heartbeat stays the
                    // downstream's safety net.
                    tracing::error!(error = %e, train_id = alarm.train_id, "ALARM NOT PUBLISHED");
                } else {
                    self.summary.alarms_published += 1;
                    published = true;
                }
                if let Some(out) = &mut self.can_out
                    && let Err(e) = out.send_alarm(alarm)
                {
                    tracing::error!(error = %e, train_id = alarm.train_id, "alarm frame not written to CAN; retrying");
                    match self.can_pending.iter_mut().find(|p| p.is_none()) {
                        Some(slot) => *slot = Some(*alarm),
                        None => tracing::error!("CAN retry queue full: alarm frame lost on CAN"),
                    }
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
        if let Err(TrySendError::Full(_)) = self.side.try_send(ev) {
            self.shared.side_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn heartbeat(&mut self, force: bool) {
        let now = self.clock.now_ns();
        if !force && now < self.next_heartbeat_ns {
            return;
        }
        self.next_heartbeat_ns = now + self.heartbeat_ns;
        let status = self.engine.status(now);
        self.heartbeat_counter = self.heartbeat_counter.wrapping_add(1);
        let wire = payload::Status::from_status(&status, self.heartbeat_counter);
        if let Err(e) = self.ports.status.send(wire) {
            tracing::error!(error = %e, "heartbeat not published");
        } else {
            self.summary.heartbeats += 1;
        }
        if let Some(out) = &mut self.can_out
            && let Err(e) = out.send_heartbeat(&status)
        {
            tracing::warn!(error = %e, "heartbeat frame not written to CAN");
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
        if self.ports.status.send(wire).is_ok() {
            self.summary.heartbeats += 1;
        }
        if let Some(out) = &mut self.can_out {
            let _ = out.send_final_heartbeat(&status);
        }
        tracing::info!(mode = ?status.mode, active_alarms = status.active_alarms, "last heartbeat published (stopping)");
    }
}

/// The side thread: logs what the engine decided. Runs until the hot thread drops its sender.
///
/// It polls its queue every 2 ms instead of parking in `recv`: a parked receiver makes every
/// `try_send` on the hot thread pay a futex wake-up (measured: alarm path p50 0.3 µs → 12 µs).
fn side_loop(rx: Receiver<SideEvent>) {
    let mut health_logged: u64 = 0;
    loop {
        match rx.try_recv() {
            Ok(SideEvent::Action(a)) => log_action(&a, &mut health_logged),
            Ok(SideEvent::Status(s)) => {
                tracing::trace!(mode = ?s.mode, healthy = s.healthy_sensors, alarms = s.active_alarms, "heartbeat");
            }
            Err(std::sync::mpsc::TryRecvError::Empty) => {
                std::thread::sleep(Duration::from_millis(2))
            }
            Err(std::sync::mpsc::TryRecvError::Disconnected) => return,
        }
    }
}

fn log_action(a: &Action, health_logged: &mut u64) {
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
            // Rejections can come at the sample rate: log the first ones, then every 1000th.
            *health_logged += 1;
            let quiet = *health_logged > 100 && !health_logged.is_multiple_of(1000);
            if !quiet {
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
            tracing::warn!(?kind, train_id, value, "warning");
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
        ..StartOptions::default()
    };
    let mut daemon = Daemon::start(cfg, opts)?;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    let watchdog = sd_notify::watchdog_enabled();
    rt.block_on(async {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .map_err(ServiceError::Runtime)?;
        let period = watchdog.map_or(Duration::from_millis(500), |d| d / 2);
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => { tracing::info!("SIGINT: stopping"); break; }
                _ = term.recv() => { tracing::info!("SIGTERM: stopping"); break; }
                _ = tick.tick() => {
                    if !daemon.is_running() {
                        break;
                    }
                    // Ping systemd only while the hot loop turns; a stuck loop gets us restarted.
                    if watchdog.is_some() && daemon.hot_loop_age() < period * 2 {
                        let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                    }
                }
            }
        }
        Ok::<(), ServiceError>(())
    })?;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    daemon.request_shutdown();
    daemon.join()
}
