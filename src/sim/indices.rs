//! Safety indices: the short-duration filter applied before taking maxima, and the trackers that
//! remember where and when each maximum occurred.

use serde::Serialize;

/// A moving mean over a fixed number of samples (the short-duration filter of model.md §3.4).
#[derive(Debug, Clone)]
pub struct MovingMean {
    buf: Vec<f64>,
    pos: usize,
    sum: f64,
    filled: usize,
}

impl MovingMean {
    /// A filter over `n` samples (at least 1).
    pub fn new(n: usize) -> MovingMean {
        MovingMean {
            buf: vec![0.0; n.max(1)],
            pos: 0,
            sum: 0.0,
            filled: 0,
        }
    }

    /// Pushes a sample and returns the mean of the last `n` (or of all, while fewer).
    #[inline]
    pub fn push(&mut self, x: f64) -> f64 {
        self.sum += x - self.buf[self.pos];
        self.buf[self.pos] = x;
        self.pos += 1;
        if self.pos == self.buf.len() {
            self.pos = 0;
            // Re-sum once per window so rounding cannot drift.
            self.sum = self.buf.iter().sum();
        }
        if self.filled < self.buf.len() {
            self.filled += 1;
        }
        self.sum / self.filled as f64
    }
}

/// Where and when a wheel index peaked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WheelEvent {
    /// Vehicle, 1-based from the front.
    pub vehicle: usize,
    /// Wheelset within the vehicle, 1-based from the front.
    pub wheelset: usize,
    /// `"left"` or `"right"`.
    pub side: &'static str,
    /// Time, s (record time; 0 is the record start).
    pub t_s: f64,
    /// Position of that wheel from the bridge start, m.
    pub x_m: f64,
}

/// Where and when a car-body index peaked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BodyEvent {
    /// Vehicle, 1-based from the front.
    pub vehicle: usize,
    /// `"front"` or `"rear"` floor point (above the bogie centre).
    pub point: &'static str,
    /// Time, s.
    pub t_s: f64,
}

/// A running maximum with the event at which it occurred.
#[derive(Debug, Clone, Copy)]
pub struct Peak<E> {
    /// The maximum so far.
    pub value: f64,
    /// Where and when.
    pub at: Option<E>,
}

impl<E: Copy> Peak<E> {
    /// No value yet (maximum 0).
    pub fn new() -> Peak<E> {
        Peak {
            value: 0.0,
            at: None,
        }
    }

    /// Keeps `v` if it is larger; `at` is only built then.
    #[inline]
    pub fn offer(&mut self, v: f64, at: impl FnOnce() -> E) {
        if v > self.value {
            self.value = v;
            self.at = Some(at());
        }
    }
}

impl<E: Copy> Default for Peak<E> {
    fn default() -> Self {
        Peak::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_mean_window() {
        let mut m = MovingMean::new(4);
        assert_eq!(m.push(4.0), 4.0);
        assert_eq!(m.push(0.0), 2.0);
        m.push(0.0);
        m.push(0.0);
        assert_eq!(m.push(8.0), 2.0);
    }
}
