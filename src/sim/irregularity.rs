//! Track irregularity: the German high-speed spectra (low and high interference) and seeded samples
//! of the four irregularities by the trigonometric series (model.md §2).
//!
//! A sample is generated once on a uniform grid along the track and evaluated at each wheel's own
//! position by cubic (Catmull–Rom) interpolation, so the time loop never sums the series.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::SimError;
use super::config::{in_range, positive};

/// Cut-off frequency Ω_c of the German spectra, rad/m (model.md §2.1).
pub const OMEGA_C: f64 = 0.8246;
/// Ω_r, rad/m.
pub const OMEGA_R: f64 = 0.0206;
/// Ω_s, rad/m.
pub const OMEGA_S: f64 = 0.4380;
/// Half distance b between rail contact points used by the cross-level spectrum, m.
pub const HALF_GAUGE_B_M: f64 = 0.75;

/// Which spectrum the track follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spectrum {
    /// German high-speed spectrum, low interference (the seed paper's choice).
    GermanLow,
    /// German high-speed spectrum, high interference.
    GermanHigh,
    /// A perfectly smooth track.
    None,
}

/// Irregularity settings (`track.toml`, `[irregularity]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IrregularityParams {
    /// The spectrum.
    pub spectrum: Spectrum,
    /// Shortest wavelength of the band, m.
    pub min_wavelength_m: f64,
    /// Longest wavelength of the band, m.
    pub max_wavelength_m: f64,
    /// Number of terms N of the trigonometric series.
    pub terms: usize,
    /// Grid step of the stored sample, m (at most a tenth of the shortest wavelength).
    pub grid_step_m: f64,
}

impl IrregularityParams {
    /// Checks the band, term count and grid step.
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        positive(file, "irregularity.min_wavelength_m", self.min_wavelength_m)?;
        positive(file, "irregularity.max_wavelength_m", self.max_wavelength_m)?;
        if self.max_wavelength_m <= self.min_wavelength_m {
            return Err(SimError::config(
                file,
                "irregularity.max_wavelength_m",
                self.max_wavelength_m,
                "must exceed min_wavelength_m",
            ));
        }
        in_range(
            file,
            "irregularity.terms",
            self.terms as f64,
            16.0,
            100_000.0,
        )?;
        positive(file, "irregularity.grid_step_m", self.grid_step_m)?;
        if self.grid_step_m > self.min_wavelength_m / 6.0 {
            return Err(SimError::config(
                file,
                "irregularity.grid_step_m",
                self.grid_step_m,
                "must be at most min_wavelength_m / 6 for accurate interpolation",
            ));
        }
        Ok(())
    }
}

/// The spectrum coefficients (A_v, A_a, A_g) in m·rad, or `None` for a smooth track.
fn coefficients(spectrum: Spectrum) -> Option<(f64, f64, f64)> {
    match spectrum {
        Spectrum::GermanLow => Some((4.032e-7, 2.119e-7, 0.532e-7)),
        Spectrum::GermanHigh => Some((10.80e-7, 6.125e-7, 1.032e-7)),
        Spectrum::None => None,
    }
}

/// One-sided PSDs at spatial circular frequency Ω (rad/m): `[vertical m²/(rad/m), alignment
/// m²/(rad/m), cross level rad²/(rad/m), gauge m²/(rad/m)]` (model.md §2.1).
pub fn psd(spectrum: Spectrum, omega: f64) -> [f64; 4] {
    let Some((av, aa, ag)) = coefficients(spectrum) else {
        return [0.0; 4];
    };
    let w2 = omega * omega;
    let c2 = OMEGA_C * OMEGA_C;
    let base = c2 / ((w2 + OMEGA_R * OMEGA_R) * (w2 + c2));
    let sw = w2 / (w2 + OMEGA_S * OMEGA_S);
    [
        av * base,
        aa * base,
        av / (HALF_GAUGE_B_M * HALF_GAUGE_B_M) * base * sw,
        ag * base * sw,
    ]
}

/// The analytic rms of each irregularity over a wavelength band, by Simpson integration of
/// [`psd`] (σ² = ∫S dΩ, one-sided; model.md §2.3).
pub fn analytic_rms(spectrum: Spectrum, min_wavelength_m: f64, max_wavelength_m: f64) -> [f64; 4] {
    let lo = 2.0 * std::f64::consts::PI / max_wavelength_m;
    let hi = 2.0 * std::f64::consts::PI / min_wavelength_m;
    // Integrate in log Ω, where the spectrum is smooth: ∫S dΩ = ∫S(e^u) e^u du.
    let n = 20_000;
    let (ul, uh) = (lo.ln(), hi.ln());
    let h = (uh - ul) / n as f64;
    let mut acc = [0.0; 4];
    for i in 0..=n {
        let u = ul + h * i as f64;
        let w = u.exp();
        let wt = if i == 0 || i == n {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        let s = psd(spectrum, w);
        for c in 0..4 {
            acc[c] += wt * s[c] * w;
        }
    }
    acc.map(|a| (a * h / 3.0).sqrt())
}

/// A sample of the four irregularities on a uniform grid along the track.
#[derive(Debug, Clone)]
pub struct Profile {
    s0_m: f64,
    step_m: f64,
    /// `[vertical m, alignment m, cross level rad, gauge m]` per grid point.
    data: Vec<[f64; 4]>,
}

impl Profile {
    /// A smooth (all-zero) profile.
    pub fn smooth() -> Profile {
        Profile {
            s0_m: 0.0,
            step_m: 1.0,
            data: vec![[0.0; 4]; 4],
        }
    }

    /// Generates the sample over `[s_start_m, s_start_m + length_m]` with the given seed. The phases
    /// depend only on the seed and term count, so two ranges with the same seed agree where they
    /// overlap (up to rounding).
    pub fn generate(
        params: &IrregularityParams,
        seed: u64,
        s_start_m: f64,
        length_m: f64,
        step_m: f64,
    ) -> Profile {
        let points = ((length_m / step_m).ceil() as usize).max(1) + 4;
        let s0 = s_start_m - 2.0 * step_m;
        let mut data = vec![[0.0; 4]; points];
        if params.spectrum == Spectrum::None {
            return Profile {
                s0_m: s0,
                step_m,
                data,
            };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = params.terms;
        let two_pi = 2.0 * std::f64::consts::PI;
        let lo = two_pi / params.max_wavelength_m;
        let hi = two_pi / params.min_wavelength_m;
        let dw = (hi - lo) / n as f64;
        // Draw all phases first (channel-major) so they do not depend on the grid.
        let mut phases = vec![[0.0f64; 4]; n];
        for phase in phases.iter_mut() {
            for p in phase.iter_mut() {
                *p = rng.random::<f64>() * two_pi;
            }
        }
        for (k, phase) in phases.iter().enumerate() {
            let w = lo + (k as f64 + 0.5) * dw;
            let s = psd(params.spectrum, w);
            let amp = s.map(|sc| (2.0 * sc * dw).sqrt());
            let (rs, rc) = (w * step_m).sin_cos();
            // Rotate a phasor along the grid; re-anchor it exactly every 512 points.
            let mut cs = [0.0f64; 4];
            let mut sn = [0.0f64; 4];
            for (i, row) in data.iter_mut().enumerate() {
                if i % 512 == 0 {
                    let s_i = s0 + step_m * i as f64;
                    for c in 0..4 {
                        let (si, ci) = (w * s_i + phase[c]).sin_cos();
                        cs[c] = ci;
                        sn[c] = si;
                    }
                }
                for c in 0..4 {
                    row[c] += amp[c] * cs[c];
                    let cn = cs[c] * rc - sn[c] * rs;
                    sn[c] = sn[c] * rc + cs[c] * rs;
                    cs[c] = cn;
                }
            }
        }
        Profile {
            s0_m: s0,
            step_m,
            data,
        }
    }

    /// The four irregularities at track position `s_m` (Catmull–Rom interpolation; constant outside
    /// the sampled range).
    #[inline(always)]
    pub fn at(&self, s_m: f64) -> [f64; 4] {
        let u = (s_m - self.s0_m) / self.step_m;
        // Interior points i with i-1 and i+2 in range: 1 ..= len-3.
        let hi = self.data.len() - 3;
        let (i, t) = if u <= 1.0 {
            (1, 0.0)
        } else if u >= (hi + 1) as f64 {
            (hi, 1.0)
        } else {
            // u > 1 here, so the truncating cast is the floor (without a libm call).
            let i = (u as usize).clamp(1, hi);
            (i, u - i as f64)
        };
        let (p0, p1, p2, p3) = (
            &self.data[i - 1],
            &self.data[i],
            &self.data[i + 1],
            &self.data[i + 2],
        );
        let t2 = t * t;
        let t3 = t2 * t;
        let mut out = [0.0; 4];
        for c in 0..4 {
            out[c] = 0.5
                * (2.0 * p1[c]
                    + (p2[c] - p0[c]) * t
                    + (2.0 * p0[c] - 5.0 * p1[c] + 4.0 * p2[c] - p3[c]) * t2
                    + (3.0 * p1[c] - p0[c] - 3.0 * p2[c] + p3[c]) * t3);
        }
        out
    }

    /// The grid step, m.
    pub fn step_m(&self) -> f64 {
        self.step_m
    }

    /// The raw grid samples with their positions, for export and tests.
    pub fn samples(&self) -> impl Iterator<Item = (f64, [f64; 4])> + '_ {
        self.data
            .iter()
            .enumerate()
            .map(|(i, r)| (self.s0_m + self.step_m * i as f64, *r))
    }
}
