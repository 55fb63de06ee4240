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

use crate::alarm::{Action, AlarmCause, Engine, HealthKind};
use crate::config::Config;
use crate::io::ice::{self, DaemonPorts, IceError, Input, Qos, ServiceNames};
use crate::io::payload;
use crate::record::{RecordMsg, Recorder, RecorderHandle, RecorderSettings, RecorderThread};
use crate::types::{AlarmState, Mode, TimeNs};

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
        let ports = DaemonPorts::open(&node, &names, Qos::from(&cfg.iceoryx2))?;
        let reset = ResetInput::open(&node, &cfg.iceoryx2.service_prefix)?;
        Ok((node, ports, reset))
    };
    let (node, ports, reset) = match setup() {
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
    let poll = Duration::from_secs_f64(cfg.iceoryx2.poll_interval_ms / 1000.0);
    if cfg.iceoryx2.wait == crate::config::WaitMode::BusyPoll {
        while !shared.shutdown.load(Ordering::Relaxed) {
            hot.iteration(&reset)?;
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
        let _g1 = attach(&ports.accel.listener)?;
        let _g2 = attach(&ports.train.listener)?;
        let _g3 = attach(&reset.input.listener)?;
        let _tick = waitset.attach_interval(poll).map_err(|e| IceError {
            what: "attach interval".into(),
            detail: format!("{e:?}"),
        })?;
        let mut failure: Option<ServiceError> = None;
        let run = waitset.wait_and_process(|_id| {
            if let Err(e) = hot.iteration(&reset) {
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
                tracing::error!(error = %e, "episode recovery failed; leftover .part files stay")
            }
        }
        let settings =
            RecorderSettings::from_config(cfg, env!("CARGO_PKG_VERSION"), engine_start_ns);
        match Recorder::spawn(settings) {
            Ok(r) => RecorderGuard(Some(r)),
            Err(e) => {
                // Recording is not worth failing the alarm path for.
                tracing::error!(error = %e, "episode recorder not started: episodes will not be recorded");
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
                Err(e) => tracing::error!(error = %e, "episode recorder failed"),
            }
        }
    }
}

/// The hot thread's state.
struct Hot<'a> {
    engine: Engine,
    clock: Clock,
    ports: &'a DaemonPorts,
    side: &'a SyncSender<SideEvent>,
    /// The episode recorder's queue (never blocks), if recording.
    recorder: Option<RecorderHandle>,
    shared: &'a Shared,
    heartbeat_ns: u64,
    next_heartbeat_ns: u64,
    heartbeat_counter: u32,
    summary: HotSummary,
}

impl Hot<'_> {
    /// One pass: drain both inputs, tick, heartbeat.
    fn iteration(&mut self, reset: &ResetInput) -> Result<(), ServiceError> {
        self.ports.accel.drain_events();
        self.ports.train.drain_events();
        while let Some(r) = self.ports.train.receive()? {
            let rx = self.clock.now_ns();
            self.summary.train_reports += 1;
            let report = r.into();
            self.engine.handle_train(rx, &report);
            self.record(RecordMsg::Train { rx_ns: rx, report });
            self.flush_actions(None, rx);
        }
        while let Some(s) = self.ports.accel.receive()? {
            let rx_mono = self.clock.mono_ns();
            let rx = self.clock.now_ns();
            self.summary.samples += 1;
            let sample = s.into();
            let outcome = self.engine.handle_sample(rx, &sample);
            let published = self.flush_actions(Some(rx_mono), rx);
            self.record(RecordMsg::Sample {
                rx_ns: rx,
                sample,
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
        self.flush_actions(None, now);
        self.heartbeat(false);
        self.shared
            .alive_mono_ns
            .store(self.clock.mono_ns(), Ordering::Relaxed);
        Ok(())
    }

    /// Publishes alarms at once, then hands every action to the side thread. Returns whether an
    /// alarm was published.
    fn flush_actions(&mut self, _rx_mono: Option<u64>, rx_ns: TimeNs) -> bool {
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
        tracing::info!(mode = ?status.mode, active_alarms = status.active_alarms, "last heartbeat published (stopping)");
    }
}

/// The side thread: logs what the engine decided. Runs until the hot thread drops its sender.
fn side_loop(rx: Receiver<SideEvent>) {
    let mut last_mode = Mode::Normal;
    let mut health_logged: u64 = 0;
    while let Ok(ev) = rx.recv() {
        match ev {
            SideEvent::Action(a) => log_action(&a, &mut health_logged),
            SideEvent::Status(s) => {
                if s.mode != last_mode {
                    last_mode = s.mode;
                }
                tracing::trace!(mode = ?s.mode, healthy = s.healthy_sensors, alarms = s.active_alarms, "heartbeat");
            }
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
