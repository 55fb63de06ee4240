//! Plain data types shared by every module: what a sensor measured, what signalling reported, and what the
//! alarm engine decided. No I/O, no wire layout: `io` and `record` translate these to and from bytes.

use serde::{Deserialize, Serialize};

/// Nanoseconds since the UNIX epoch, the one time base of the whole system.
pub type TimeNs = u64;

/// Status bits carried by an acceleration sample (ABI v1, DESIGN.md §4).
pub mod sample_status {
    /// The sensor reports that at least one axis is saturated.
    pub const SATURATED: u32 = 1 << 0;
    /// The sensor's self-test failed.
    pub const SELF_TEST_FAILED: u32 = 1 << 1;
    /// The sensor's clock is not synchronised.
    pub const CLOCK_UNSYNCED: u32 = 1 << 2;
}

/// Flag bits carried by a train report (ABI v1, DESIGN.md §4).
pub mod train_flags {
    /// The train is inside the protected zone.
    pub const IN_ZONE: u32 = 1 << 0;
    /// Direction: 0 up, 1 down.
    pub const DIRECTION_DOWN: u32 = 1 << 1;
    /// The train has left the zone; the engine forgets it.
    pub const LEFT_ZONE: u32 = 1 << 2;
}

/// One three-axis acceleration sample in the track frame (x along, y lateral, z up), in Gal.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AccelSample {
    /// Sample time, ns since the UNIX epoch (sensor time, or kernel receive time for CAN).
    pub t_ns: TimeNs,
    /// Sensor identifier, as configured in `[[sensor]]`.
    pub sensor_id: u32,
    /// Per-sensor sequence number; wraps at the wire width (u32 on iceoryx2, u8 on CAN).
    pub seq: u32,
    /// Acceleration `[x, y, z]` in Gal (cm/s²).
    pub accel_gal: [f32; 3],
    /// Bit set of [`sample_status`].
    pub status: u32,
}

/// One report of a train's position and speed from the signalling input.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainReport {
    /// Report time, ns since the UNIX epoch.
    pub t_ns: TimeNs,
    /// Position along the line, m (informative; the engine does not use it).
    pub position_m: f64,
    /// Train identifier.
    pub train_id: u32,
    /// Speed, km/h.
    pub speed_kmh: f32,
    /// Bit set of [`train_flags`].
    pub flags: u32,
}

/// Brake-alarm state on the wire: 1 raised, 0 cleared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AlarmState {
    /// The alarm was cleared (released after quiet and reset).
    Cleared = 0,
    /// The alarm was raised.
    Raised = 1,
}

/// The train id used for the section alarm, raised when no train is known in the zone.
pub const SECTION_TRAIN_ID: u32 = 0;

/// A brake-alarm event as published (DESIGN.md §4, `railquake/alarm`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BrakeAlarm {
    /// When the alarm was published, ns since the UNIX epoch (filled in by the publisher).
    pub t_ns: TimeNs,
    /// Timestamp of the sample that caused the change.
    pub sample_t_ns: TimeNs,
    /// Episode the alarm belongs to.
    pub episode_id: u64,
    /// Train concerned, or [`SECTION_TRAIN_ID`] for the section alarm.
    pub train_id: u32,
    /// Sensor whose sample decided the vote.
    pub sensor_id: u32,
    /// Alarm level: 0 is the brake alarm (EAT), higher numbers are the configured extra levels.
    pub level: u32,
    /// Raised or cleared.
    pub state: AlarmState,
    /// The voted PGA metric at the decision, Gal.
    pub pga_gal: f32,
    /// The threshold that applied, Gal.
    pub threshold_gal: f32,
    /// The speed used for the threshold, km/h (the line maximum for a stale or unknown train).
    pub speed_kmh: f32,
}

/// Operating mode published in the status heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Mode {
    /// All configured sensors healthy, vote as configured.
    Normal = 0,
    /// Some sensors lost: the vote is degraded but alarms still work.
    Degraded = 1,
    /// No healthy sensor left: the section is in fail-safe (an alarm is latched).
    Failed = 2,
}

/// The status heartbeat content (DESIGN.md §4, `railquake/status`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// When the status was produced, ns since the UNIX epoch.
    pub t_ns: TimeNs,
    /// Operating mode.
    pub mode: Mode,
    /// Sensors currently healthy.
    pub healthy_sensors: u32,
    /// Sensors configured.
    pub configured_sensors: u32,
    /// Votes required now (k of the effective k-of-n).
    pub vote_k: u32,
    /// Voters now (n of the effective k-of-n).
    pub vote_n: u32,
    /// Alarms currently raised (latched).
    pub active_alarms: u32,
    /// Trains currently known in the zone.
    pub trains_in_zone: u32,
    /// Hash of the validated config.
    pub config_hash: u64,
    /// Hash of the EAT table in use.
    pub eat_hash: u64,
    /// Total samples rejected (NaN, absurd, bad status, out of order).
    pub rejected_samples: u64,
    /// Total sequence gaps seen.
    pub sequence_gaps: u64,
    /// Total input faults (bad frames, bus errors, overflows, link losses).
    pub input_faults: u64,
    /// Where the EAT table came from: 0 paper, 1 table, 2 simulate.
    pub eat_source: u32,
    /// First 16 hex digits of the sim-cache key as a number (0 unless simulated).
    pub eat_cache_key: u64,
}

/// Standard gravity, Gal per g.
pub const GAL_PER_G: f64 = 980.665;
