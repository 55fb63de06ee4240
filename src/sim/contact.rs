//! Wheel–rail contact forces: Hertz normal force with separation (the approach coefficient from the
//! profile tables of [`super::profile`]), creep forces with a relaxation length and Kalker's linear
//! coefficients (longitudinal, lateral and spin), saturated by the Shen–Hedrick–Elkins law, and a
//! lateral backstop beyond the tabulated flange contact.
//!
//! Creep is carried by a tangential-deflection state per wheel: u̇ = r − (V/σ)·u, F_lin = −(f/σ)·u,
//! so that in steady rolling F_lin = −f·ξ exactly as Kalker's linear theory (ξ = r/V), while at low
//! speed and standstill the contact sticks elastically instead of the creep damping f/V growing
//! without bound. Shen, Hedrick & Elkins (1983) then scale the linear resultant F_R to
//! μN·(x − x²/3 + x³/27) with x = F_R/(μN), and to μN beyond x = 3 (full slip; the state is clipped
//! there so that the contact slips instead of storing displacement).

use serde::{Deserialize, Serialize};

use super::SimError;
use super::config::{in_range, positive};
use super::profile::ProfileParams;

/// Contact parameters (`track.toml`, `[contact]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// Friction coefficient μ.
    pub friction_coefficient: f64,
    /// Creep relaxation length σ, m (the tangential contact flexibility: k_t = f/σ).
    pub relaxation_length_m: f64,
    /// Lateral stiffness of the rail beyond the tabulated flange contact (flange climbing region), N/m.
    pub flange_backstop_stiffness_n_per_m: f64,
    /// The wheel and rail profiles and the track geometry that places them.
    pub profiles: ProfileParams,
}

impl ContactParams {
    /// Checks every value.
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        in_range(
            file,
            "contact.friction_coefficient",
            self.friction_coefficient,
            0.01,
            1.0,
        )?;
        in_range(
            file,
            "contact.relaxation_length_m",
            self.relaxation_length_m,
            1e-4,
            1.0,
        )?;
        positive(
            file,
            "contact.flange_backstop_stiffness_n_per_m",
            self.flange_backstop_stiffness_n_per_m,
        )?;
        self.profiles.validate(file)
    }
}

/// Hertz normal force for compression `delta_m`: (δ/G)^{3/2}, zero in separation.
#[inline]
pub fn hertz_force(delta_m: f64, g: f64) -> f64 {
    hertz_force_and_cbrt(delta_m, g).0
}

/// [`hertz_force`] and its cube root N^{1/3} = (δ/G)^{1/2}, the square root the force is made of
/// (the creep coefficients scale with N^{2/3}).
#[inline(always)]
pub fn hertz_force_and_cbrt(delta_m: f64, g: f64) -> (f64, f64) {
    if delta_m > 0.0 {
        let r = delta_m / g;
        let root = r.sqrt();
        (r * root, root)
    } else {
        (0.0, 0.0)
    }
}

/// Compression for a given normal load: δ = G·N^{2/3}.
pub fn hertz_compression(load_n: f64, g: f64) -> f64 {
    g * load_n.powf(2.0 / 3.0)
}

/// Linearised Hertz stiffness at load N: dN/dδ = 1.5·N^{1/3}/G.
pub fn hertz_stiffness(load_n: f64, g: f64) -> f64 {
    1.5 * load_n.cbrt() / g
}

/// Flange force on the wheelset from the rail of `side` (+1 left, −1 right), for the lateral
/// position `dy_m` of the wheelset relative to that rail: a spring after the clearance, pushing back.
#[inline(always)]
pub fn flange_force(side: f64, dy_m: f64, clearance_m: f64, stiffness: f64) -> f64 {
    let pen = side * dy_m - clearance_m;
    if pen > 0.0 {
        -side * stiffness * pen
    } else {
        0.0
    }
}

/// Shen–Hedrick–Elkins saturation factor ε for a linear resultant `f_r` under limit `mu_n` = μN:
/// the saturated resultant is ε·f_r.
#[inline(always)]
pub fn she_factor(f_r: f64, mu_n: f64) -> f64 {
    if f_r <= 0.0 || mu_n <= 0.0 {
        return if mu_n <= 0.0 { 0.0 } else { 1.0 };
    }
    let x = f_r / mu_n;
    if x >= 3.0 {
        1.0 / x
    } else {
        1.0 - x / 3.0 + x * x / 27.0
    }
}

/// Precomputed creep-state update for a constant speed.
#[derive(Debug, Clone, Copy)]
pub struct CreepUpdate {
    decay: f64,
    gain: f64,
    inv_sigma: f64,
    mu: f64,
}

impl CreepUpdate {
    /// For speed `speed_m_s` and time step `dt_s` (exact exponential update of the relaxation).
    pub fn new(p: &ContactParams, speed_m_s: f64, dt_s: f64) -> CreepUpdate {
        let sigma = p.relaxation_length_m;
        let a = speed_m_s / sigma;
        let (decay, gain) = if a * dt_s > 1e-12 {
            let d = (-a * dt_s).exp();
            (d, (1.0 - d) / a)
        } else {
            (1.0, dt_s)
        };
        CreepUpdate {
            decay,
            gain,
            inv_sigma: 1.0 / sigma,
            mu: p.friction_coefficient,
        }
    }

    /// Advances the tangential deflections `u = [u_x, u_y]` of one wheel with the creepage rates
    /// `rate = [V·ξ_x, V·ξ_y]` and returns the creep forces `[F_x, F_y]` on the wheel under normal load
    /// `n`, for Kalker coefficients `f11`, `f22` (N) and the spin term `spin_fy` = −f23·φ (N, not
    /// relaxed).
    #[inline(always)]
    pub fn step(
        &self,
        u: &mut [f64; 2],
        rate: [f64; 2],
        n: f64,
        f11: f64,
        f22: f64,
        spin_fy: f64,
    ) -> [f64; 2] {
        if n <= 0.0 {
            *u = [0.0, 0.0];
            return [0.0, 0.0];
        }
        u[0] = self.decay * u[0] + self.gain * rate[0];
        u[1] = self.decay * u[1] + self.gain * rate[1];
        let fx = -f11 * self.inv_sigma * u[0];
        let fy = -f22 * self.inv_sigma * u[1] + spin_fy;
        let f_r = (fx * fx + fy * fy).sqrt();
        let mu_n = self.mu * n;
        let eps = she_factor(f_r, mu_n);
        if f_r > 3.0 * mu_n {
            // Full slip: the contact does not store more deflection than saturation needs.
            let clip = 3.0 * mu_n / f_r;
            u[0] *= clip;
            u[1] *= clip;
        }
        [eps * fx, eps * fy]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ContactParams {
        ContactParams {
            friction_coefficient: 0.3,
            relaxation_length_m: 0.03,
            flange_backstop_stiffness_n_per_m: 1.5e7,
            profiles: crate::sim::profile::tests_params(),
        }
    }

    /// Hertz: F = (δ/G)^{3/2} inverts δ = G·N^{2/3}; no force in separation.
    #[test]
    fn hertz_inverse() {
        let g = 5.0e-8;
        let d = hertz_compression(62_000.0, g);
        assert!((hertz_force(d, g) / 62_000.0 - 1.0).abs() < 1e-12);
        assert!((hertz_stiffness(62_000.0, g) * d / 62_000.0 - 1.5).abs() < 1e-12);
        assert_eq!(hertz_force(-1e-6, g), 0.0);
    }

    /// Shen–Hedrick–Elkins (1983): ε → 1 for small creep (linear Kalker), the saturated force is
    /// continuous at x = 3 (μN) and never exceeds μN.
    #[test]
    fn she_law() {
        assert!((she_factor(1e-6, 1.0) - 1.0).abs() < 1e-6);
        let at3 = 3.0 * she_factor(3.0, 1.0);
        assert!((at3 - 1.0).abs() < 1e-12);
        for k in 1..100 {
            let f = 0.1 * k as f64;
            assert!(f * she_factor(f, 1.0) <= 1.0 + 1e-12);
        }
    }

    /// Steady rolling: the relaxation model converges to linear Kalker F = −f22·ξ, and saturates
    /// at μN.
    #[test]
    fn creep_steady_state_and_saturation() {
        let p = params();
        let v = 50.0;
        let cu = CreepUpdate::new(&p, v, 1e-4);
        let mut u = [0.0; 2];
        let xi = 1e-6;
        let mut f = [0.0; 2];
        for _ in 0..2000 {
            f = cu.step(&mut u, [0.0, v * xi], 61_700.0, 1.0e7, 0.9e7, 0.0);
        }
        assert!((f[1] / (-0.9e7 * xi) - 1.0).abs() < 1e-3, "{f:?}");
        let mut u = [0.0; 2];
        for _ in 0..2000 {
            f = cu.step(&mut u, [0.0, v * 0.05], 61_700.0, 1.0e7, 0.9e7, 0.0);
        }
        assert!((f[1].abs() / (0.3 * 61_700.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn flange_only_after_clearance() {
        assert_eq!(flange_force(1.0, 0.007, 0.008, 1e7), 0.0);
        assert!((flange_force(1.0, 0.009, 0.008, 1e7) + 1e4).abs() < 1e-6);
        assert!((flange_force(-1.0, -0.010, 0.008, 1e7) - 2e4).abs() < 1e-6);
        assert_eq!(flange_force(-1.0, 0.010, 0.008, 1e7), 0.0);
        let _ = params();
    }
}
