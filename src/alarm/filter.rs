//! Causal per-axis filters: a 1-pole high-pass that removes the sensor offset (and gravity on z), and
//! an optional 2nd-order Butterworth low-pass. Coefficients come from the sensor's nominal rate, so the
//! output depends only on the sample values: replaying a recording gives bit-identical results.

use std::f64::consts::PI;

/// 1-pole high-pass, `y[n] = a·(y[n−1] + x[n] − x[n−1])`, `a = RC/(RC + dt)`.
#[derive(Debug, Clone, Copy)]
pub struct HighPass {
    a: f64,
    x_prev: f64,
    y_prev: f64,
    primed: bool,
}

impl HighPass {
    /// A high-pass with corner `corner_hz` for samples `dt_s` apart.
    pub fn new(corner_hz: f64, dt_s: f64) -> HighPass {
        let rc_s = 1.0 / (2.0 * PI * corner_hz);
        HighPass {
            a: rc_s / (rc_s + dt_s),
            x_prev: 0.0,
            y_prev: 0.0,
            primed: false,
        }
    }

    /// Filters one value. The first value primes the filter and yields 0, so a constant offset never
    /// appears at the output.
    pub fn step(&mut self, x: f64) -> f64 {
        if !self.primed {
            self.primed = true;
            self.x_prev = x;
            self.y_prev = 0.0;
            return 0.0;
        }
        let y = self.a * (self.y_prev + x - self.x_prev);
        self.x_prev = x;
        self.y_prev = y;
        y
    }

    /// Forgets the state (after a long gap); the next value primes again.
    pub fn reset(&mut self) {
        self.primed = false;
    }
}

/// 2nd-order Butterworth low-pass (bilinear transform, RBJ cookbook coefficients), transposed
/// direct form II.
#[derive(Debug, Clone, Copy)]
pub struct LowPass {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
    z1: f64,
    z2: f64,
}

impl LowPass {
    /// A low-pass with corner `corner_hz` for a sample rate `rate_hz` (corner below Nyquist).
    pub fn new(corner_hz: f64, rate_hz: f64) -> LowPass {
        let w0 = 2.0 * PI * corner_hz / rate_hz;
        let (sin, cos) = w0.sin_cos();
        let alpha = sin / (2.0 * std::f64::consts::FRAC_1_SQRT_2);
        let a0 = 1.0 + alpha;
        LowPass {
            b0: (1.0 - cos) / 2.0 / a0,
            b1: (1.0 - cos) / a0,
            b2: (1.0 - cos) / 2.0 / a0,
            a1: -2.0 * cos / a0,
            a2: (1.0 - alpha) / a0,
            z1: 0.0,
            z2: 0.0,
        }
    }

    /// Filters one value.
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b0 * x + self.z1;
        self.z1 = self.b1 * x - self.a1 * y + self.z2;
        self.z2 = self.b2 * x - self.a2 * y;
        y
    }

    /// Clears the state.
    pub fn reset(&mut self) {
        self.z1 = 0.0;
        self.z2 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steady-state gain of a filter for a sine of `freq_hz` sampled at `rate_hz`.
    fn gain(mut f: impl FnMut(f64) -> f64, freq_hz: f64, rate_hz: f64) -> f64 {
        let n = (rate_hz * 200.0) as usize;
        let mut peak: f64 = 0.0;
        for i in 0..n {
            let t = i as f64 / rate_hz;
            let y = f((2.0 * PI * freq_hz * t).sin());
            if i > n / 2 {
                peak = peak.max(y.abs());
            }
        }
        peak
    }

    #[test]
    fn highpass_removes_offset_and_passes_quake_band() {
        let mut hp = HighPass::new(0.1, 0.01);
        // A constant offset (gravity on z) gives exactly zero.
        for _ in 0..1000 {
            assert_eq!(hp.step(980.665), 0.0);
        }
        // 1-pole high-pass magnitude |H| = f/sqrt(f² + fc²) for f ≫ sampling effects:
        // at 0.1 Hz (the corner) 0.707, at 1 Hz 0.995; tolerance 1 % for discretisation.
        let mut hp = HighPass::new(0.1, 0.01);
        let g = gain(|x| hp.step(x), 1.0, 100.0);
        assert!((g - 0.995).abs() < 0.01, "{g}");
        let mut hp = HighPass::new(0.1, 0.01);
        let g = gain(|x| hp.step(x), 0.1, 100.0);
        assert!((g - 0.707).abs() < 0.01, "{g}");
    }

    #[test]
    fn lowpass_is_butterworth() {
        // Butterworth 2nd order: |H| = 1/sqrt(1 + (f/fc)^4) (analogue prototype; the bilinear
        // transform warps frequency near Nyquist, so test well below it), tolerance 2 %.
        for (f, want) in [
            (1.0, 1.0),
            (25.0, std::f64::consts::FRAC_1_SQRT_2),
            (50.0, 1.0 / 17f64.sqrt()),
        ] {
            let mut lp = LowPass::new(25.0, 1000.0);
            let g = gain(|x| lp.step(x), f, 1000.0);
            assert!((g - want).abs() / want < 0.02, "f {f}: {g} vs {want}");
        }
    }
}
