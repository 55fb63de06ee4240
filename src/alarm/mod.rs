//! The sans-IO alarm engine: samples, train reports, ticks and operator resets in, each with its own
//! timestamp; actions out (raise/clear alarm, open/close episode, health and mode changes).
//!
//! **Architecture invariant:** this module reads no clock, opens no socket or file, and does not
//! allocate after [`Engine::new`] except to grow the action queue beyond its initial capacity (which
//! the caller avoids by draining [`Engine::poll_action`] after every call). The live daemon, the replay
//! tool and the tests drive the same engine, so the same inputs give bit-identical decisions.
//!
//! Times: `rx_ns`/`now_ns` arguments are the daemon's receive clock (ns since the UNIX epoch, never
//! going backwards within a run). All windows (coincidence, stale, quiet, episode) use that clock. A
//! sample's own `t_ns` is checked for order and jumps per sensor and reported as `sample_t_ns`.
//!
//! Call order: [`Engine::handle_sample`] / [`Engine::handle_train`] for each input, and
//! [`Engine::handle_tick`] at least every 100 ms (the daemon ticks every poll interval); drain
//! [`Engine::poll_action`] after each call.

mod filter;
pub mod persist;
mod sensor;

use std::collections::VecDeque;

use serde::Serialize;

pub use filter::{HighPass, LowPass};
pub use sensor::FaultKind;
use sensor::SensorState;

use crate::config::{AllFailedPolicy, Config, LevelThreshold};
use crate::eat::EatTable;
use crate::types::{
    AccelSample, AlarmState, BrakeAlarm, Mode, SECTION_TRAIN_ID, Status, TimeNs, TrainReport,
    train_flags,
};

/// Why an alarm changed state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmCause {
    /// k-of-n healthy sensors exceeded the threshold within the coincidence window.
    Exceedance,
    /// A train entered while the section alarm was latched and inherited it.
    InheritedFromSection,
    /// No healthy sensor left (`on_all_sensors_failed = "alarm"`).
    AllSensorsFailed,
    /// Released after the quiet time and a reset (operator or automatic).
    Released,
    /// The train left the zone; its alarm no longer applies.
    TrainLeft,
}

/// A health event of one sensor (also counted in the status).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HealthKind {
    /// A sample for an unknown sensor id (value: the id).
    UnknownSensor,
    /// NaN or infinite value on an axis.
    NotFinite,
    /// |a| beyond `health.max_abs_gal` (value: the magnitude, Gal).
    Absurd,
    /// Sequence jump (value: samples missing).
    Gap,
    /// Same sequence number again: dropped, not counted twice.
    DuplicateSeq,
    /// Older sequence number: dropped.
    OutOfOrderSeq,
    /// Timestamp not after the previous one: dropped.
    OutOfOrderTime,
    /// Timestamp jumped forward more than `health.max_time_jump_s` (value: the jump, s).
    TimeJump,
    /// The sensor reports saturation (start of a saturated run).
    Saturated,
    /// The sensor reports its clock unsynchronised (start of such a run).
    ClockUnsynced,
    /// The sensor's self-test failed.
    SelfTestFailed,
    /// Many old or duplicate samples in a row: the sensor restarted; its sequence and clock are
    /// taken afresh (value: the new sequence number).
    Resync,
}

/// A non-sensor warning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WarningKind {
    /// A train's speed is above the EAT table's range: the last value is used (value: speed).
    SpeedAboveTable,
    /// A train reported a negative, non-finite or absurd speed: line maximum used (value: speed).
    AbsurdSpeed,
    /// More trains than `alarm.max_trains`: the section alarm is evaluated too (value: train id).
    TooManyTrains,
    /// The action queue outgrew its capacity (value: its length): drain it after every call.
    ActionQueueGrew,
    /// An input frame could not be decoded (value: the input index).
    BadFrame,
    /// A CAN error frame (value: the input index).
    BusError,
    /// A CAN controller went bus-off (value: the input index).
    BusOff,
    /// The kernel dropped input frames (value: how many).
    InputOverflow,
    /// An input link went down (value: the input index): the mode is degraded until it is back.
    LinkDown,
    /// An input link is back (value: the input index).
    LinkUp,
}

/// A fault reported by an input adapter (not by a sensor's data).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputFault {
    /// A frame that could not be decoded.
    BadFrame,
    /// A bus error frame; `bus_off` when the controller left the bus.
    BusError {
        /// The controller is bus-off.
        bus_off: bool,
    },
    /// Frames dropped by the kernel.
    Overflow {
        /// How many.
        dropped: u32,
    },
    /// The link went down.
    LinkDown,
    /// The link came back.
    LinkUp,
}

/// Why a train's threshold changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdReason {
    /// First report of the train in the zone.
    Entered,
    /// A new speed report.
    Report,
    /// No report for `train_stale_after_s`: the line maximum applies.
    Stale,
    /// The train left the zone.
    Left,
}

/// What the engine asks its caller to do or record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "action", rename_all = "snake_case")]
pub enum Action {
    /// Publish an alarm change. `alarm.t_ns` is 0: the publisher stamps it when it sends.
    Alarm {
        /// The alarm record.
        alarm: BrakeAlarm,
        /// Why.
        cause: AlarmCause,
    },
    /// An episode opens; the recorder writes from `pre_from_ns` on.
    EpisodeOpened {
        /// Episode id.
        episode_id: u64,
        /// When, receive clock.
        t_ns: TimeNs,
        /// Start of the pre-trigger data.
        pre_from_ns: TimeNs,
        /// Sensor that triggered it (0 for an alarm without a sensor, e.g. fail-safe).
        sensor_id: u32,
        /// Its metric, Gal.
        metric_gal: f64,
    },
    /// An episode closes.
    EpisodeClosed {
        /// Episode id.
        episode_id: u64,
        /// When.
        t_ns: TimeNs,
    },
    /// A sensor health event.
    Health {
        /// When.
        t_ns: TimeNs,
        /// Sensor id.
        sensor_id: u32,
        /// What.
        kind: HealthKind,
        /// A number that goes with it (see [`HealthKind`]).
        value: f64,
    },
    /// A sensor stopped or resumed voting.
    SensorHealth {
        /// When.
        t_ns: TimeNs,
        /// Sensor id.
        sensor_id: u32,
        /// `None` when healthy again.
        fault: Option<FaultKind>,
    },
    /// Operating mode or effective vote changed.
    Mode {
        /// When.
        t_ns: TimeNs,
        /// New mode.
        mode: Mode,
        /// Effective k.
        vote_k: u32,
        /// Effective n (healthy sensors).
        vote_n: u32,
    },
    /// A train's threshold (level 0) changed.
    Threshold {
        /// When.
        t_ns: TimeNs,
        /// Train id.
        train_id: u32,
        /// Speed the train reported, km/h (NaN if none).
        speed_reported_kmh: f32,
        /// Speed used for EAT(V), km/h.
        speed_used_kmh: f32,
        /// EAT at that speed, Gal.
        threshold_gal: f32,
        /// Why.
        reason: ThresholdReason,
    },
    /// A warning that is not about a sensor.
    Warning {
        /// When.
        t_ns: TimeNs,
        /// What.
        kind: WarningKind,
        /// Train concerned (0 if none).
        train_id: u32,
        /// A number that goes with it.
        value: f64,
    },
    /// An operator reset arrived before the quiet time elapsed; the alarm stays latched.
    ResetRefused {
        /// When.
        t_ns: TimeNs,
        /// Train (0 = section).
        train_id: u32,
        /// Level.
        level: u32,
        /// Quiet time still needed, s.
        remaining_s: f64,
    },
}

/// What the engine computed for one sample (for the recorder's `/pga/<sensor>` channel).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SampleOutcome {
    /// The sample was used (not rejected or dropped).
    pub accepted: bool,
    /// The sensor votes (healthy).
    pub voting: bool,
    /// Filtered acceleration `[x, y, z]`, Gal.
    pub filtered_gal: [f64; 3],
    /// Horizontal magnitude, Gal.
    pub horizontal_gal: f64,
    /// 3-D magnitude, Gal.
    pub magnitude_3d_gal: f64,
    /// The compared metric, Gal.
    pub metric_gal: f64,
    /// Running peak of the metric since the episode opened (or since start), Gal.
    pub running_pga_gal: f64,
}

/// Latch state of one alarm level of one slot.
#[derive(Debug, Clone, Copy, Default)]
struct LevelState {
    latched: bool,
    raised_at_ns: TimeNs,
    /// Last time the vote held at the hysteresis level.
    last_active_ns: TimeNs,
    episode_id: u64,
    threshold_gal: f64,
}

/// An alarm target: the section or one train.
#[derive(Debug, Clone)]
struct Slot {
    active: bool,
    train_id: u32,
    speed_reported_kmh: f64,
    speed_used_kmh: f64,
    stale: bool,
    last_rx_ns: TimeNs,
    warned_above_table: bool,
    levels: Vec<LevelState>,
}

impl Slot {
    fn new(n_levels: usize) -> Slot {
        Slot {
            active: false,
            train_id: 0,
            speed_reported_kmh: f64::NAN,
            speed_used_kmh: 0.0,
            stale: false,
            last_rx_ns: 0,
            warned_above_table: false,
            levels: vec![LevelState::default(); n_levels],
        }
    }
}

/// Counters reported in the status and logs.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Counters {
    /// Samples accepted.
    pub samples: u64,
    /// Samples rejected (not finite, absurd) or dropped (duplicate, out of order, unknown sensor).
    pub rejected: u64,
    /// Sequence gaps seen.
    pub gaps: u64,
    /// Samples missing in those gaps.
    pub missing: u64,
    /// Train reports handled.
    pub train_reports: u64,
    /// Input faults (bad frames, bus errors, overflows, link losses).
    pub input_faults: u64,
    /// Alarms raised.
    pub alarms_raised: u64,
}

/// Engine settings taken from the validated config.
#[derive(Debug, Clone)]
struct Settings {
    line_max_speed_kmh: f64,
    absurd_speed_kmh: f64,
    vote_k: u32,
    hysteresis: f64,
    release_ns: u64,
    auto_reset: bool,
    train_stale_ns: u64,
    on_all_failed: AllFailedPolicy,
    levels: Vec<LevelThreshold>,
    trigger_gal: f64,
    pre_ns: u64,
    post_ns: u64,
    config_hash: u64,
}

/// The alarm engine. See the module documentation for its contract.
#[derive(Debug)]
pub struct Engine {
    s: Settings,
    eat: EatTable,
    sensors: Vec<SensorState>,
    /// Sensor id → index + 1 (0 = unknown); ids are at most 0x5FF (validated).
    sensor_index: Vec<u16>,
    /// Slot 0 is the section alarm, slots 1.. are trains.
    slots: Vec<Slot>,
    actions: VecDeque<Action>,
    action_capacity: usize,
    now_ns: TimeNs,
    episode: Option<u64>,
    episode_last_trigger_ns: TimeNs,
    next_episode_id: u64,
    mode: Mode,
    vote_k_eff: u32,
    healthy: u32,
    train_overflow_until_ns: TimeNs,
    /// No time-driven change (stale, release, episode end) can happen before this.
    next_due_ns: TimeNs,
    /// Bit set of inputs whose link is down (input index < 64).
    links_down: u64,
    /// The sim-cache key's first 64 bits (0 unless the table was simulated), for the status.
    eat_cache_key: u64,
    /// Until then, sensors that never delivered a sample do not trigger the fail-safe alarm.
    grace_until_ns: TimeNs,
    counters: Counters,
}

/// Converts seconds to nanoseconds, saturating.
fn s_to_ns(s: f64) -> u64 {
    (s * 1e9).round().clamp(0.0, u64::MAX as f64) as u64
}

impl Engine {
    /// A new engine at time `start_ns`; episodes are numbered from `first_episode_id`.
    /// Sensors count as healthy until they have been silent for their stale time.
    pub fn new(cfg: &Config, start_ns: TimeNs, first_episode_id: u64) -> Engine {
        let levels: Vec<LevelThreshold> = std::iter::once(LevelThreshold::FractionOfEat(1.0))
            .chain(cfg.alarm.levels.iter().map(|l| l.threshold))
            .collect();
        let n_levels = levels.len();
        let mut sensor_index = vec![0u16; 0x600];
        let sensors: Vec<SensorState> = cfg
            .sensors
            .iter()
            .enumerate()
            .map(|(i, sc)| {
                if let Some(slot) = sensor_index.get_mut(sc.id as usize) {
                    *slot = u16::try_from(i + 1).unwrap_or(0);
                }
                SensorState::new(sc, &cfg.alarm, &cfg.health, start_ns)
            })
            .collect();
        let n_slots = 1 + cfg.alarm.max_trains as usize;
        let action_capacity = 64 + 4 * n_slots * n_levels + 4 * sensors.len();
        let s = Settings {
            line_max_speed_kmh: cfg.line_max_speed_kmh,
            absurd_speed_kmh: cfg.absurd_speed_kmh,
            vote_k: cfg.vote_k,
            hysteresis: cfg.alarm.hysteresis_fraction,
            release_ns: s_to_ns(cfg.alarm.release_after_s),
            auto_reset: cfg.alarm.auto_reset,
            train_stale_ns: s_to_ns(cfg.alarm.train_stale_after_s),
            on_all_failed: cfg.alarm.on_all_sensors_failed,
            levels,
            trigger_gal: cfg.record.trigger_gal,
            pre_ns: s_to_ns(cfg.record.pre_s),
            post_ns: s_to_ns(cfg.record.post_s),
            config_hash: cfg.config_hash,
        };
        let healthy = u32::try_from(sensors.len()).unwrap_or(u32::MAX);
        let mut engine = Engine {
            eat: cfg.eat.clone(),
            sensors,
            sensor_index,
            slots: (0..n_slots).map(|_| Slot::new(n_levels)).collect(),
            actions: VecDeque::with_capacity(action_capacity),
            action_capacity,
            now_ns: start_ns,
            episode: None,
            episode_last_trigger_ns: 0,
            next_episode_id: first_episode_id,
            mode: Mode::Normal,
            vote_k_eff: s.vote_k,
            healthy,
            train_overflow_until_ns: 0,
            next_due_ns: 0,
            links_down: 0,
            eat_cache_key: cfg
                .eat
                .provenance()
                .cache_key
                .as_deref()
                .and_then(|k| u64::from_str_radix(k.get(..16)?, 16).ok())
                .unwrap_or(0),
            grace_until_ns: start_ns.saturating_add(s_to_ns(cfg.health.startup_grace_s)),
            counters: Counters::default(),
            s,
        };
        let line_max = engine.s.line_max_speed_kmh;
        let section = &mut engine.slots[0];
        section.active = true;
        section.train_id = SECTION_TRAIN_ID;
        section.speed_used_kmh = line_max;
        engine.refresh_thresholds(0);
        engine
    }

    /// The next action, oldest first.
    pub fn poll_action(&mut self) -> Option<Action> {
        self.actions.pop_front()
    }

    /// Counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The EAT table in use.
    pub fn eat(&self) -> &EatTable {
        &self.eat
    }

    /// The open episode, if any.
    pub fn episode(&self) -> Option<u64> {
        self.episode
    }

    /// The level-0 threshold that currently applies to a train (or the section for
    /// [`SECTION_TRAIN_ID`]), Gal.
    pub fn threshold_gal(&self, train_id: u32) -> Option<f64> {
        self.slot_of(train_id)
            .map(|i| self.slots[i].levels[0].threshold_gal)
    }

    /// Whether an alarm is latched for a train (or the section) at a level.
    pub fn is_latched(&self, train_id: u32, level: u32) -> bool {
        self.slot_of(train_id)
            .and_then(|i| self.slots[i].levels.get(level as usize))
            .is_some_and(|l| l.latched)
    }

    fn slot_of(&self, train_id: u32) -> Option<usize> {
        if train_id == SECTION_TRAIN_ID {
            return Some(0);
        }
        self.slots
            .iter()
            .skip(1)
            .position(|s| s.active && s.train_id == train_id)
            .map(|i| i + 1)
    }

    fn push(&mut self, a: Action) {
        if self.actions.len() == self.action_capacity {
            // Never drop a decision: grow (allocates) and say so once per growth.
            self.action_capacity *= 2;
            let len = self.actions.len() as f64;
            self.actions.push_back(Action::Warning {
                t_ns: self.now_ns,
                kind: WarningKind::ActionQueueGrew,
                train_id: 0,
                value: len,
            });
        }
        self.actions.push_back(a);
    }

    fn advance(&mut self, t_ns: TimeNs) -> TimeNs {
        self.now_ns = self.now_ns.max(t_ns);
        self.now_ns
    }

    /// Feeds one acceleration sample received at `rx_ns`. Time-driven changes that are due (a stale
    /// train or sensor, a release) are applied first, so decisions do not depend on how often the
    /// caller ticks.
    pub fn handle_sample(&mut self, rx_ns: TimeNs, sample: &AccelSample) -> SampleOutcome {
        let now = self.advance(rx_ns);
        if now >= self.next_due_ns {
            self.handle_tick(now);
        }
        let idx = match self.sensor_index.get(sample.sensor_id as usize) {
            Some(&i) if i > 0 => usize::from(i - 1),
            _ => {
                self.counters.rejected += 1;
                self.push(Action::Health {
                    t_ns: now,
                    sensor_id: sample.sensor_id,
                    kind: HealthKind::UnknownSensor,
                    value: f64::from(sample.sensor_id),
                });
                return SampleOutcome::default();
            }
        };
        let mut events = sensor::Events::default();
        let out = self.sensors[idx].ingest(now, sample, &mut events);
        let sensor_id = sample.sensor_id;
        for (kind, value) in events.iter() {
            match kind {
                HealthKind::Gap => {
                    self.counters.gaps += 1;
                    self.counters.missing += value as u64;
                }
                HealthKind::NotFinite
                | HealthKind::Absurd
                | HealthKind::DuplicateSeq
                | HealthKind::OutOfOrderSeq
                | HealthKind::OutOfOrderTime => self.counters.rejected += 1,
                _ => {}
            }
            self.push(Action::Health {
                t_ns: now,
                sensor_id,
                kind,
                value,
            });
        }
        if let Some(change) = events.health_change {
            self.push(Action::SensorHealth {
                t_ns: now,
                sensor_id,
                fault: change,
            });
            self.recompute_mode(now);
        }
        if !out.accepted {
            return out;
        }
        self.counters.samples += 1;
        if !out.voting {
            return out;
        }
        let m = out.metric_gal;
        if m >= self.s.trigger_gal {
            self.trigger_episode(now, sensor_id, m);
        }
        // Quick exit: below every hysteresis level nothing can change.
        if m >= self.min_quiet_threshold() {
            for slot in 0..self.slots.len() {
                if self.slots[slot].active {
                    self.evaluate_slot(slot, now, sample.t_ns, sensor_id, Some(m));
                }
            }
        }
        let mut out = out;
        out.running_pga_gal = self.sensors[idx].running_pga_gal();
        out
    }

    /// Feeds one train report received at `rx_ns`.
    pub fn handle_train(&mut self, rx_ns: TimeNs, report: &TrainReport) {
        let now = self.advance(rx_ns);
        if now >= self.next_due_ns {
            self.handle_tick(now);
        }
        self.counters.train_reports += 1;
        let leaving =
            report.flags & train_flags::LEFT_ZONE != 0 || report.flags & train_flags::IN_ZONE == 0;
        let existing = self.slot_of_train(report.train_id);
        if leaving {
            if let Some(i) = existing {
                self.remove_train(i, now, report.speed_kmh);
            }
            return;
        }
        let reported = f64::from(report.speed_kmh);
        let absurd = !reported.is_finite() || reported < 0.0 || reported > self.s.absurd_speed_kmh;
        if absurd {
            self.push(Action::Warning {
                t_ns: now,
                kind: WarningKind::AbsurdSpeed,
                train_id: report.train_id,
                value: reported,
            });
        }
        let speed_used = if absurd {
            self.s.line_max_speed_kmh
        } else {
            reported
        };
        let (i, entered) = match existing {
            Some(i) => (i, false),
            None => match self.slots.iter().skip(1).position(|s| !s.active) {
                Some(free) => (free + 1, true),
                None => {
                    // No room: protect the train through the section alarm until reports stop.
                    self.train_overflow_until_ns = now.saturating_add(self.s.train_stale_ns);
                    self.push(Action::Warning {
                        t_ns: now,
                        kind: WarningKind::TooManyTrains,
                        train_id: report.train_id,
                        value: f64::from(report.train_id),
                    });
                    return;
                }
            },
        };
        let before = self.slots[i].levels[0].threshold_gal;
        {
            let slot = &mut self.slots[i];
            if entered {
                let n = slot.levels.len();
                *slot = Slot {
                    active: true,
                    train_id: report.train_id,
                    warned_above_table: false,
                    levels: std::mem::take(&mut slot.levels),
                    ..Slot::new(0)
                };
                slot.levels
                    .iter_mut()
                    .for_each(|l| *l = LevelState::default());
                debug_assert_eq!(slot.levels.len(), n);
            }
            slot.speed_reported_kmh = reported;
            slot.speed_used_kmh = speed_used;
            slot.stale = false;
            slot.last_rx_ns = now;
        }
        self.refresh_thresholds(i);
        let after = self.slots[i].levels[0].threshold_gal;
        if entered || (after - before).abs() > 1e-9 {
            let reason = if entered {
                ThresholdReason::Entered
            } else {
                ThresholdReason::Report
            };
            self.push_threshold(i, now, reason);
        }
        if entered {
            self.inherit_section(i, now);
        }
        self.evaluate_slot(i, now, now, 0, None);
    }

    /// Advances time: stale sensors and trains, releases, episode end. Call at least every 100 ms.
    pub fn handle_tick(&mut self, now_ns: TimeNs) {
        let now = self.advance(now_ns);
        let mut changed = false;
        for i in 0..self.sensors.len() {
            if let Some(change) = self.sensors[i].check_stale(now) {
                let sensor_id = self.sensors[i].id();
                self.push(Action::SensorHealth {
                    t_ns: now,
                    sensor_id,
                    fault: change,
                });
                changed = true;
            }
        }
        if changed {
            self.recompute_mode(now);
        }
        for i in 1..self.slots.len() {
            let slot = &self.slots[i];
            if slot.active
                && !slot.stale
                && now.saturating_sub(slot.last_rx_ns) > self.s.train_stale_ns
            {
                let line_max = self.s.line_max_speed_kmh;
                let slot = &mut self.slots[i];
                slot.stale = true;
                slot.speed_used_kmh = line_max;
                self.refresh_thresholds(i);
                self.push_threshold(i, now, ThresholdReason::Stale);
                self.evaluate_slot(i, now, now, 0, None);
            }
        }
        if self.mode == Mode::Failed {
            self.fail_safe(now);
        }
        if self.s.auto_reset {
            self.release_quiet(now, false);
        }
        if let Some(id) = self.episode {
            let quiet = now.saturating_sub(self.episode_last_trigger_ns) >= self.s.post_ns;
            if quiet && !self.any_alarm_active(now) {
                self.episode = None;
                self.push(Action::EpisodeClosed {
                    episode_id: id,
                    t_ns: now,
                });
                for s in &mut self.sensors {
                    s.reset_running_pga();
                }
            }
        }
        self.next_due_ns = self.next_deadline(now);
    }

    /// The earliest time at which a tick can change anything, computed after a full tick. Inputs only
    /// move deadlines later, so this stays a safe lower bound until the next full tick.
    fn next_deadline(&self, now: TimeNs) -> TimeNs {
        let mut due = TimeNs::MAX;
        for s in &self.sensors {
            if let Some(d) = s.stale_deadline() {
                due = due.min(d);
            }
        }
        for slot in self.slots.iter().skip(1).filter(|s| s.active && !s.stale) {
            due = due.min(
                slot.last_rx_ns
                    .saturating_add(self.s.train_stale_ns)
                    .saturating_add(1),
            );
        }
        if self.mode == Mode::Failed && now < self.grace_until_ns {
            due = due.min(self.grace_until_ns);
        }
        // Quiet periods are only extended by inputs, so these are lower bounds too.
        if self.episode.is_some() {
            due = due.min(self.episode_last_trigger_ns.saturating_add(self.s.post_ns));
        }
        for l in self
            .slots
            .iter()
            .flat_map(|s| s.levels.iter())
            .filter(|l| l.latched)
        {
            due = due.min(l.last_active_ns.saturating_add(self.s.release_ns));
        }
        due.max(now)
    }

    /// A fault of input `input` (its index in the config's `[[input]]` list). Link losses make the
    /// mode degraded until the link is back; sensors behind a lost link also go stale on their own.
    pub fn handle_input_fault(&mut self, now_ns: TimeNs, input: u32, fault: InputFault) {
        let now = self.advance(now_ns);
        self.counters.input_faults += 1;
        let bit = 1u64 << input.min(63);
        let (kind, value) = match fault {
            InputFault::BadFrame => (WarningKind::BadFrame, f64::from(input)),
            InputFault::BusError { bus_off: true } => (WarningKind::BusOff, f64::from(input)),
            InputFault::BusError { bus_off: false } => (WarningKind::BusError, f64::from(input)),
            InputFault::Overflow { dropped } => (WarningKind::InputOverflow, f64::from(dropped)),
            InputFault::LinkDown => {
                self.links_down |= bit;
                (WarningKind::LinkDown, f64::from(input))
            }
            InputFault::LinkUp => {
                self.links_down &= !bit;
                (WarningKind::LinkUp, f64::from(input))
            }
        };
        self.push(Action::Warning {
            t_ns: now,
            kind,
            train_id: 0,
            value,
        });
        if matches!(fault, InputFault::LinkDown | InputFault::LinkUp) {
            self.recompute_mode(now);
        }
    }

    /// An operator reset: releases every latched alarm whose quiet time has elapsed; the others
    /// stay latched and each gets a [`Action::ResetRefused`].
    pub fn handle_reset(&mut self, now_ns: TimeNs) {
        let now = self.advance(now_ns);
        self.release_quiet(now, true);
    }

    /// The status heartbeat content at `now_ns`.
    pub fn status(&self, now_ns: TimeNs) -> Status {
        let active_alarms = self
            .slots
            .iter()
            .flat_map(|s| s.levels.iter())
            .filter(|l| l.latched)
            .count();
        Status {
            t_ns: now_ns,
            mode: self.mode,
            healthy_sensors: self.healthy,
            configured_sensors: u32::try_from(self.sensors.len()).unwrap_or(u32::MAX),
            vote_k: if self.healthy == 0 {
                0
            } else {
                self.vote_k_eff
            },
            vote_n: self.healthy,
            active_alarms: u32::try_from(active_alarms).unwrap_or(u32::MAX),
            trains_in_zone: u32::try_from(self.slots.iter().skip(1).filter(|s| s.active).count())
                .unwrap_or(u32::MAX),
            config_hash: self.s.config_hash,
            eat_hash: self.eat.content_hash(),
            rejected_samples: self.counters.rejected,
            sequence_gaps: self.counters.gaps,
            input_faults: self.counters.input_faults,
            eat_source: match self.eat.provenance().source {
                crate::eat::EatSource::Paper => 0,
                crate::eat::EatSource::Table => 1,
                crate::eat::EatSource::Simulate => 2,
            },
            eat_cache_key: self.eat_cache_key,
        }
    }

    fn slot_of_train(&self, train_id: u32) -> Option<usize> {
        self.slots
            .iter()
            .enumerate()
            .skip(1)
            .find(|(_, s)| s.active && s.train_id == train_id)
            .map(|(i, _)| i)
    }

    fn remove_train(&mut self, i: usize, now: TimeNs, speed_kmh: f32) {
        for level in 0..self.slots[i].levels.len() {
            if self.slots[i].levels[level].latched {
                self.clear_level(i, level, now, AlarmCause::TrainLeft);
            }
        }
        let slot = &mut self.slots[i];
        slot.active = false;
        let train_id = slot.train_id;
        self.push(Action::Threshold {
            t_ns: now,
            train_id,
            speed_reported_kmh: speed_kmh,
            speed_used_kmh: f32::NAN,
            threshold_gal: f32::NAN,
            reason: ThresholdReason::Left,
        });
    }

    fn push_threshold(&mut self, i: usize, now: TimeNs, reason: ThresholdReason) {
        let slot = &self.slots[i];
        let a = Action::Threshold {
            t_ns: now,
            train_id: slot.train_id,
            speed_reported_kmh: slot.speed_reported_kmh as f32,
            speed_used_kmh: slot.speed_used_kmh as f32,
            threshold_gal: slot.levels[0].threshold_gal as f32,
            reason,
        };
        self.push(a);
    }

    /// Recomputes the thresholds of a slot from its speed.
    fn refresh_thresholds(&mut self, i: usize) {
        let lookup = self.eat.lookup(self.slots[i].speed_used_kmh);
        if lookup.above_range && !self.slots[i].warned_above_table && i != 0 {
            self.slots[i].warned_above_table = true;
            let (train_id, v) = (self.slots[i].train_id, self.slots[i].speed_used_kmh);
            self.push(Action::Warning {
                t_ns: self.now_ns,
                kind: WarningKind::SpeedAboveTable,
                train_id,
                value: v,
            });
        }
        let eat = lookup.eat_gal;
        for (level, rule) in self.s.levels.iter().enumerate() {
            let t = match *rule {
                LevelThreshold::FractionOfEat(x) => x * eat,
                LevelThreshold::Gal(g) => g,
            };
            // A latched level keeps the threshold it was raised at for its release test.
            let state = &mut self.slots[i].levels[level];
            if !state.latched {
                state.threshold_gal = t;
            } else {
                state.threshold_gal = state.threshold_gal.min(t);
            }
        }
    }

    /// The lowest hysteresis level of any active slot: below it a sample changes nothing.
    fn min_quiet_threshold(&self) -> f64 {
        let mut min = f64::INFINITY;
        for s in self.slots.iter().filter(|s| s.active) {
            for l in &s.levels {
                min = min.min(l.threshold_gal * self.s.hysteresis);
            }
        }
        min
    }

    fn section_evaluable(&self, now: TimeNs) -> bool {
        self.slots.iter().skip(1).all(|s| !s.active) || now < self.train_overflow_until_ns
    }

    /// Healthy sensors whose windowed peak reaches `threshold_gal`.
    fn votes(&self, now: TimeNs, threshold_gal: f64) -> u32 {
        let mut n = 0;
        for s in &self.sensors {
            if s.is_voting() && s.window_peak_gal(now) >= threshold_gal {
                n += 1;
            }
        }
        n
    }

    /// Raises or refreshes the levels of one slot. `metric` is the triggering sample's metric when
    /// called for a sample (used to skip levels it cannot change).
    fn evaluate_slot(
        &mut self,
        i: usize,
        now: TimeNs,
        sample_t_ns: TimeNs,
        sensor_id: u32,
        metric: Option<f64>,
    ) {
        if self.healthy == 0 {
            return;
        }
        let k = self.vote_k_eff;
        let raise_allowed = i != 0 || self.section_evaluable(now);
        for level in 0..self.slots[i].levels.len() {
            let state = self.slots[i].levels[level];
            let t = state.threshold_gal;
            if state.latched {
                let quiet_t = t * self.s.hysteresis;
                if metric.is_none_or(|m| m >= quiet_t) && self.votes(now, quiet_t) >= k {
                    self.slots[i].levels[level].last_active_ns = now;
                }
                continue;
            }
            if !raise_allowed || metric.is_some_and(|m| m < t) {
                continue;
            }
            if self.votes(now, t) >= k {
                let pga = metric.unwrap_or_else(|| self.voted_peak(now));
                self.raise(
                    i,
                    level,
                    now,
                    sample_t_ns,
                    sensor_id,
                    pga,
                    AlarmCause::Exceedance,
                );
            }
        }
    }

    /// The k-th highest windowed peak among voting sensors: the value the vote was decided on.
    /// (k is tracked up to 8; beyond that the 8th highest is reported, a lower bound.)
    fn voted_peak(&self, now: TimeNs) -> f64 {
        let k = (self.vote_k_eff as usize).clamp(1, 8);
        let mut top = [f64::NEG_INFINITY; 8];
        for s in self.sensors.iter().filter(|s| s.is_voting()) {
            let p = s.window_peak_gal(now);
            if p > top[k - 1] {
                // Insert into the descending top-k without allocating.
                let mut i = k - 1;
                while i > 0 && top[i - 1] < p {
                    top[i] = top[i - 1];
                    i -= 1;
                }
                top[i] = p;
            }
        }
        if top[k - 1].is_finite() {
            top[k - 1]
        } else {
            0.0
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn raise(
        &mut self,
        i: usize,
        level: usize,
        now: TimeNs,
        sample_t_ns: TimeNs,
        sensor_id: u32,
        pga_gal: f64,
        cause: AlarmCause,
    ) {
        let episode_id = self.ensure_episode(now, sensor_id, pga_gal);
        let slot = &mut self.slots[i];
        let state = &mut slot.levels[level];
        state.latched = true;
        state.raised_at_ns = now;
        state.last_active_ns = now;
        state.episode_id = episode_id;
        self.counters.alarms_raised += 1;
        let alarm = BrakeAlarm {
            t_ns: 0,
            sample_t_ns,
            episode_id,
            train_id: slot.train_id,
            sensor_id,
            level: u32::try_from(level).unwrap_or(u32::MAX),
            state: AlarmState::Raised,
            pga_gal: pga_gal as f32,
            threshold_gal: state.threshold_gal as f32,
            speed_kmh: slot.speed_used_kmh as f32,
        };
        self.push(Action::Alarm { alarm, cause });
    }

    fn clear_level(&mut self, i: usize, level: usize, now: TimeNs, cause: AlarmCause) {
        let slot = &mut self.slots[i];
        let state = &mut slot.levels[level];
        state.latched = false;
        let alarm = BrakeAlarm {
            t_ns: 0,
            sample_t_ns: now,
            episode_id: state.episode_id,
            train_id: slot.train_id,
            sensor_id: 0,
            level: u32::try_from(level).unwrap_or(u32::MAX),
            state: AlarmState::Cleared,
            pga_gal: 0.0,
            threshold_gal: state.threshold_gal as f32,
            speed_kmh: slot.speed_used_kmh as f32,
        };
        self.push(Action::Alarm { alarm, cause });
        // The threshold may have been held low while latched; recompute it from the speed.
        self.refresh_thresholds(i);
    }

    /// A train that enters while the section alarm is latched inherits every latched level.
    fn inherit_section(&mut self, i: usize, now: TimeNs) {
        for level in 0..self.slots[0].levels.len() {
            let sec = self.slots[0].levels[level];
            if sec.latched && !self.slots[i].levels[level].latched {
                self.raise(i, level, now, now, 0, 0.0, AlarmCause::InheritedFromSection);
                self.slots[i].levels[level].last_active_ns = sec.last_active_ns;
            }
        }
    }

    fn release_quiet(&mut self, now: TimeNs, operator: bool) {
        for i in 0..self.slots.len() {
            if !self.slots[i].active {
                continue;
            }
            for level in 0..self.slots[i].levels.len() {
                let st = self.slots[i].levels[level];
                if !st.latched {
                    continue;
                }
                let quiet_ns = now.saturating_sub(st.last_active_ns);
                let sensors_ok = self.healthy > 0;
                if quiet_ns >= self.s.release_ns && sensors_ok {
                    self.clear_level(i, level, now, AlarmCause::Released);
                } else if operator {
                    let remaining_s = if sensors_ok {
                        (self.s.release_ns - quiet_ns) as f64 / 1e9
                    } else {
                        f64::INFINITY
                    };
                    let train_id = self.slots[i].train_id;
                    self.push(Action::ResetRefused {
                        t_ns: now,
                        train_id,
                        level: u32::try_from(level).unwrap_or(u32::MAX),
                        remaining_s,
                    });
                }
            }
        }
    }

    fn any_alarm_active(&self, now: TimeNs) -> bool {
        self.slots.iter().flat_map(|s| s.levels.iter()).any(|l| {
            l.latched
                && now.saturating_sub(l.last_active_ns) < self.s.release_ns.max(self.s.post_ns)
        })
    }

    fn trigger_episode(&mut self, now: TimeNs, sensor_id: u32, metric_gal: f64) {
        self.ensure_episode(now, sensor_id, metric_gal);
        self.episode_last_trigger_ns = now;
    }

    fn ensure_episode(&mut self, now: TimeNs, sensor_id: u32, metric_gal: f64) -> u64 {
        if let Some(id) = self.episode {
            return id;
        }
        let id = self.next_episode_id;
        self.next_episode_id += 1;
        self.episode = Some(id);
        self.episode_last_trigger_ns = now;
        self.push(Action::EpisodeOpened {
            episode_id: id,
            t_ns: now,
            pre_from_ns: now.saturating_sub(self.s.pre_ns),
            sensor_id,
            metric_gal,
        });
        id
    }

    /// With no healthy sensor, latches the fail-safe alarm (policy `alarm`) — unless it is start-up
    /// and some sensor has not yet delivered a sample while healthy; then the tick at the end of
    /// `health.startup_grace_s` decides.
    fn fail_safe(&mut self, now: TimeNs) {
        if self.s.on_all_failed != AllFailedPolicy::Alarm {
            return;
        }
        if now < self.grace_until_ns && !self.sensors.iter().all(SensorState::has_voted) {
            return;
        }
        for i in 0..self.slots.len() {
            if self.slots[i].active && !self.slots[i].levels[0].latched {
                self.raise(i, 0, now, now, 0, 0.0, AlarmCause::AllSensorsFailed);
            }
        }
    }

    /// Recounts healthy sensors, derives the effective vote (2oo3 → 1oo2 → 1oo1) and the mode, and
    /// re-evaluates every slot under the new vote.
    fn recompute_mode(&mut self, now: TimeNs) {
        let n = u32::try_from(self.sensors.len()).unwrap_or(u32::MAX);
        let h = u32::try_from(self.sensors.iter().filter(|s| s.is_voting()).count())
            .unwrap_or(u32::MAX);
        let k_eff = if h == 0 {
            0
        } else {
            self.s.vote_k.saturating_sub(n - h).max(1)
        };
        let mode = if h == 0 {
            Mode::Failed
        } else if h == n && self.links_down == 0 {
            Mode::Normal
        } else {
            Mode::Degraded
        };
        if h == self.healthy && k_eff == self.vote_k_eff && mode == self.mode {
            return;
        }
        let was_blind = self.mode == Mode::Failed;
        self.healthy = h;
        self.vote_k_eff = k_eff;
        self.mode = mode;
        if was_blind && mode != Mode::Failed {
            // Quiet can only be observed from now on.
            for s in &mut self.slots {
                for l in s.levels.iter_mut().filter(|l| l.latched) {
                    l.last_active_ns = now;
                }
            }
        }
        self.push(Action::Mode {
            t_ns: now,
            mode,
            vote_k: k_eff,
            vote_n: h,
        });
        if mode == Mode::Failed {
            self.fail_safe(now);
            // Keep latched alarms active while blind: quiet cannot be observed.
            for s in &mut self.slots {
                for l in s.levels.iter_mut().filter(|l| l.latched) {
                    l.last_active_ns = now;
                }
            }
            return;
        }
        for i in 0..self.slots.len() {
            if self.slots[i].active {
                self.evaluate_slot(i, now, now, 0, None);
            }
        }
    }
}

#[cfg(test)]
mod tests;
