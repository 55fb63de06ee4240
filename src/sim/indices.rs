//! Safety indices as the standards evaluate them: the sliding mean over a distance (Q/P, EN 14363
//! §7.6.3.2.x "2 m sliding mean" of Y/Q and ΣY), the 10 Hz low-pass of car-body accelerations (EN
//! 14363 / TB 10621 practice; a 4th-order Butterworth, low-pass so that the low-frequency ground
//! content stays), the lateral Sperling index (GB/T 5599), and the trackers that remember where and
//! when each maximum occurred.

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
    #[inline(always)]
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

/// A 4th-order Butterworth low-pass (two cascaded biquads, bilinear transform with pre-warping),
/// Direct Form II transposed.
#[derive(Debug, Clone, Copy)]
pub struct Butterworth4 {
    b: [[f64; 3]; 2],
    a: [[f64; 2]; 2],
    z: [[f64; 2]; 2],
}

impl Butterworth4 {
    /// A low-pass at `fc_hz` for sampling step `dt_s`.
    pub fn new(fc_hz: f64, dt_s: f64) -> Butterworth4 {
        let k = (std::f64::consts::PI * fc_hz * dt_s).tan();
        let mut b = [[0.0; 3]; 2];
        let mut a = [[0.0; 2]; 2];
        // Pole pairs of the 4th-order Butterworth: Q = 1/(2 cos(π/8)), 1/(2 cos(3π/8)).
        for (i, th) in [std::f64::consts::PI / 8.0, 3.0 * std::f64::consts::PI / 8.0]
            .iter()
            .enumerate()
        {
            let q = 1.0 / (2.0 * th.cos());
            let norm = 1.0 / (1.0 + k / q + k * k);
            b[i] = [k * k * norm, 2.0 * k * k * norm, k * k * norm];
            a[i] = [2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm];
        }
        Butterworth4 {
            b,
            a,
            z: [[0.0; 2]; 2],
        }
    }

    /// Starts the filter at steady state for input `x` (no start-up transient).
    pub fn prime(&mut self, x: f64) {
        for i in 0..2 {
            // Steady state of DF-II transposed with unit DC gain: y = x.
            self.z[i][1] = self.b[i][2] * x - self.a[i][1] * x;
            self.z[i][0] = self.b[i][1] * x - self.a[i][0] * x + self.z[i][1];
        }
    }

    /// Filters one sample.
    #[inline(always)]
    pub fn push(&mut self, x: f64) -> f64 {
        let mut v = x;
        for i in 0..2 {
            let y = self.b[i][0] * v + self.z[i][0];
            self.z[i][0] = self.b[i][1] * v - self.a[i][0] * y + self.z[i][1];
            self.z[i][1] = self.b[i][2] * v - self.a[i][1] * y;
            v = y;
        }
        v
    }
}

/// The lateral Sperling ride index W_z (GB/T 5599): per spectral line of the acceleration amplitude
/// A_i (**m/s²**) at f_i, W_i = 3.57·(A_i³·F(f_i)/f_i)^{0.1}, with the lateral weighting F = 0.8 f²
/// (0.5–5.4 Hz), 650/f² (5.4–26 Hz), 1 (above); W = (Σ W_i¹⁰)^{1/10} over 0.5–40 Hz. 3.57 is
/// Sperling's 0.896 for amplitudes in cm/s² (Sperling & Betzhold 1956; Garg & Dukkipati, *Dynamics of
/// Railway Vehicle Systems*, 1984, §12.2) rewritten for m/s²: 0.896·100^{0.3} = 3.567. (Until
/// SIM_MODEL_VERSION 2 the code combined 3.57 with cm/s², a factor 100^{0.3} ≈ 3.98 too high.)
/// `acc_m_s2` is sampled every `dt_s`; the spectrum is the DFT of the whole sample (resolution 1/T).
pub fn sperling_lateral(acc_m_s2: &[f64], dt_s: f64) -> f64 {
    let n = acc_m_s2.len();
    if n < 16 {
        return 0.0;
    }
    let t = n as f64 * dt_s;
    let mean = acc_m_s2.iter().sum::<f64>() / n as f64;
    let k_lo = (0.5 * t).ceil().max(1.0) as usize;
    let k_hi = ((40.0 * t).floor() as usize).min(n / 2 - 1);
    let mut sum10 = 0.0;
    for k in k_lo..=k_hi {
        let w = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
        let (mut re, mut im) = (0.0, 0.0);
        // Rotating phasor (recomputed every 64 samples to bound rounding).
        let (sw, cw) = w.sin_cos();
        let (mut c, mut s) = (1.0f64, 0.0f64);
        for (j, &x) in acc_m_s2.iter().enumerate() {
            if j % 64 == 0 {
                let (ss, cc) = (w * j as f64).sin_cos();
                c = cc;
                s = ss;
            }
            re += (x - mean) * c;
            im -= (x - mean) * s;
            let c2 = c * cw - s * sw;
            s = s * cw + c * sw;
            c = c2;
        }
        let amp_m_s2 = 2.0 * (re * re + im * im).sqrt() / n as f64;
        let f = k as f64 / t;
        let weight = if f < 5.4 {
            0.8 * f * f
        } else if f < 26.0 {
            650.0 / (f * f)
        } else {
            1.0
        };
        let wi = 3.57 * (amp_m_s2.powi(3) * weight / f).powf(0.1);
        sum10 += wi.powi(10);
    }
    sum10.powf(0.1)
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
    #[inline(always)]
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

    /// A 4th-order Butterworth passes DC with unit gain, is −3 dB at its cut-off and −24 dB per
    /// octave beyond (−48 dB at 4·fc within 1 dB). Tolerance: 2 % on the −3 dB gain.
    #[test]
    fn butterworth_gain() {
        let dt = 2e-4;
        let gain = |f: f64| {
            let mut b = Butterworth4::new(10.0, dt);
            let n = (4.0 / dt) as usize;
            let mut peak = 0.0f64;
            for k in 0..n {
                let y = b.push((2.0 * std::f64::consts::PI * f * k as f64 * dt).sin());
                if k > n / 2 {
                    peak = peak.max(y.abs());
                }
            }
            peak
        };
        assert!((gain(0.2) - 1.0).abs() < 0.01);
        assert!((gain(10.0) / std::f64::consts::FRAC_1_SQRT_2 - 1.0).abs() < 0.02);
        let db40 = 20.0 * gain(40.0).log10();
        assert!((-49.5..-46.5).contains(&db40), "{db40} dB at 40 Hz");
        let mut b = Butterworth4::new(10.0, dt);
        b.prime(3.0);
        assert!((b.push(3.0) - 3.0).abs() < 1e-9);
    }

    /// Sperling of a pure sine, against Sperling's own form W = 0.896·(b³·F(f)/f)^{0.1} with the
    /// amplitude b in cm/s² (Garg & Dukkipati 1984, §12.2): 0.5 m/s² = 50 cm/s² at 1 Hz, F = 0.8,
    /// W = 0.896·(50³·0.8)^{0.1} = 2.833 ("good" ride is W ≤ 2.5–2.75). Tolerance 0.5 % (the two
    /// published constants agree to 0.1 %; the rest is the DFT of a whole number of periods).
    #[test]
    fn sperling_of_a_sine() {
        let dt = 2e-3;
        let n = 10_000;
        let a: Vec<f64> = (0..n)
            .map(|k| 0.5 * (2.0 * std::f64::consts::PI * 1.0 * k as f64 * dt).sin())
            .collect();
        let w = sperling_lateral(&a, dt);
        let expect = 0.896 * (50.0f64.powi(3) * 0.8 / 1.0).powf(0.1);
        assert!((expect - 2.833).abs() < 0.001, "{expect}");
        assert!(
            (w / expect - 1.0).abs() < 0.005,
            "W = {w}, expected {expect}"
        );
    }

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
