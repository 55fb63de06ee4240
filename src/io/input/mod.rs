//! The input-adapter contract: every source of samples and train reports (SocketCAN, iceoryx2, replay,
//! the in-memory [`fake`]) yields one closed set of [`InputEvent`]s through [`InputSource`], so one
//! place feeds the engine. Every implementation passes the generic suite in [`conformance`].
//!
//! **Architecture invariant:** `poll` does not allocate; events are handed to a caller's closure
//! one by one, in arrival order.

pub mod conformance;
pub mod fake;

use std::time::Duration;

use thiserror::Error;

use crate::io::can::{BusError, DecodeError};
use crate::types::{AccelSample, TimeNs, TrainReport};

/// Most events one [`InputSource::poll`] call hands over, so a flood cannot starve the caller's
/// other duties (clock ticks, heartbeat).
pub const MAX_EVENTS_PER_POLL: usize = 256;

/// Everything an input adapter can report. Health events carry their own receive time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputEvent {
    /// An acceleration sample; for CAN, `t_ns` is the kernel receive time.
    Accel(AccelSample),
    /// A train report.
    Train(TrainReport),
    /// A frame that could not be decoded (wrong DLC, unknown ID, ...): counted by health.
    BadFrame {
        /// Receive time.
        t_ns: TimeNs,
        /// What was wrong, with the frame's ID and DLC.
        error: DecodeError,
    },
    /// A CAN error frame (bus-off, error-passive, ...): reported to health.
    BusError {
        /// Receive time.
        t_ns: TimeNs,
        /// The error frame's class and detail bytes.
        error: BusError,
    },
    /// The kernel dropped frames because the receive queue was full (`SO_RXQ_OVFL`).
    Overflow {
        /// Receive time of the first frame after the drop.
        t_ns: TimeNs,
        /// Frames dropped since the last report.
        dropped: u32,
    },
    /// The link went away (interface down or removed); the adapter keeps retrying with backoff.
    LinkDown {
        /// When it was noticed.
        t_ns: TimeNs,
        /// The OS error that told us (`ENETDOWN`, `ENODEV`, ...), 0 if none.
        errno: i32,
    },
    /// The link is back and frames flow again.
    LinkUp {
        /// When the reconnect succeeded.
        t_ns: TimeNs,
    },
}

/// Why an input source cannot go on. Link loss is not an error: it is an event, and retried.
#[derive(Debug, Error)]
pub enum InputError {
    /// The producer side is gone for good (the fake's feed dropped, a replay finished).
    #[error("input {name} is closed")]
    Closed {
        /// The source's name.
        name: String,
    },
    /// An I/O error that retrying cannot fix.
    #[error("input {name}: {source}")]
    Io {
        /// The source's name.
        name: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
}

/// One source of input events, polled from the hot-path thread.
pub trait InputSource {
    /// Waits at most `timeout` for the first event, then hands every event that is ready without
    /// waiting (at most [`MAX_EVENTS_PER_POLL`]) to `sink`, in arrival order, and returns how many it
    /// handed over (0 on timeout). Call it in a loop; between calls the source queues in the kernel or
    /// its transport. Must not allocate. An `Err` means the source is finished.
    fn poll(
        &mut self,
        timeout: Duration,
        sink: &mut dyn FnMut(InputEvent),
    ) -> Result<usize, InputError>;

    /// A short name for logs and errors (`can:vcan0`, `fake`).
    fn name(&self) -> &str;
}

/// Nanoseconds since the UNIX epoch now, from the wall clock (0 if the clock is before 1970).
pub fn wall_clock_ns() -> TimeNs {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as TimeNs)
        .unwrap_or(0)
}
