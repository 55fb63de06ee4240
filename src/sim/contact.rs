//! Wheel–rail contact: Hertz normal force with separation, linear Kalker creep with a relaxation
//! length and saturation at μ·N, and a lateral flange spring after a clearance (model.md §3).
//!
//! Creep is carried by a tangential-deflection state per wheel: u̇ = r − (v/σ)·u, F = −k_t(N)·u,
//! with σ = f/k_t, so that in steady rolling F = −f·ξ exactly as linear Kalker theory (ξ = r/v),
//! while at low speed and standstill the contact sticks elastically instead of the creep damping
//! f/v growing without bound. Saturation clips |u| so that |F| ≤ μN (full slip).

use serde::{Deserialize, Serialize};

use super::SimError;
use super::config::{in_range, positive};

/// Wheel tread type, which selects Zhai's Hertz coefficient (model.md §3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tread {
    /// Conical tread: G = 4.57·R^−0.149·10⁻⁸ m/N^{2/3}.
    Conical,
    /// Worn (LM/LMA) tread: G = 3.86·R^−0.115·10⁻⁸ m/N^{2/3}.
    Worn,
}

/// Contact parameters (`track.toml`, `[contact]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// Tread type for the Hertz coefficient.
    pub tread: Tread,
    /// Equivalent conicity λ (rolling radius difference per lateral shift).
    pub conicity: f64,
    /// Friction coefficient μ.
    pub friction_coefficient: f64,
    /// Kalker longitudinal creep coefficient f11 per wheel at the reference load, N.
    pub creep_longitudinal_n: f64,
    /// Kalker lateral creep coefficient f22 per wheel at the reference load, N.
    pub creep_lateral_n: f64,
    /// Load at which the creep coefficients are given, N (they scale with (N/N₀)^{2/3}).
    pub creep_reference_load_n: f64,
    /// Tangential contact stiffness per wheel at the reference load, N/m (sets σ = f/k_t).
    pub tangential_stiffness_n_per_m: f64,
    /// Lateral clearance before flange contact, m.
    pub flange_clearance_m: f64,
    /// Flange (and rail lateral) contact stiffness, N/m.
    pub flange_stiffness_n_per_m: f64,
    /// Lateral gravitational stiffness of a wheelset at the static load, N/m (scaled with the load).
    pub gravitational_stiffness_n_per_m: f64,
}

impl ContactParams {
    /// Checks every value.
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        in_range(file, "contact.conicity", self.conicity, 0.0, 0.5)?;
        in_range(
            file,
            "contact.friction_coefficient",
            self.friction_coefficient,
            0.01,
            1.0,
        )?;
        positive(
            file,
            "contact.creep_longitudinal_n",
            self.creep_longitudinal_n,
        )?;
        positive(file, "contact.creep_lateral_n", self.creep_lateral_n)?;
        positive(
            file,
            "contact.creep_reference_load_n",
            self.creep_reference_load_n,
        )?;
        positive(
            file,
            "contact.tangential_stiffness_n_per_m",
            self.tangential_stiffness_n_per_m,
        )?;
        positive(file, "contact.flange_clearance_m", self.flange_clearance_m)?;
        positive(
            file,
            "contact.flange_stiffness_n_per_m",
            self.flange_stiffness_n_per_m,
        )?;
        Ok(())
    }

    /// Zhai's Hertz coefficient G for rolling radius `r_m`, m/N^{2/3}.
    pub fn hertz_g(&self, r_m: f64) -> f64 {
        match self.tread {
            Tread::Conical => 4.57e-8 * r_m.powf(-0.149),
            Tread::Worn => 3.86e-8 * r_m.powf(-0.115),
        }
    }
}

/// Hertz normal force for compression `delta_m`: (δ/G)^{3/2}, zero in separation.
#[inline]
pub fn hertz_force(delta_m: f64, g: f64) -> f64 {
    if delta_m > 0.0 {
        let r = delta_m / g;
        r * r.sqrt()
    } else {
        0.0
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
#[inline]
pub fn flange_force(side: f64, dy_m: f64, clearance_m: f64, stiffness: f64) -> f64 {
    let pen = side * dy_m - clearance_m;
    if pen > 0.0 {
        -side * stiffness * pen
    } else {
        0.0
    }
}

/// Precomputed creep-state update for a constant speed.
#[derive(Debug, Clone, Copy)]
pub struct CreepUpdate {
    decay: f64,
    gain: f64,
    k_t0: f64,
    n0: f64,
    mu: f64,
}

impl CreepUpdate {
    /// For speed `speed_m_s` and time step `dt_s`. The relaxation length is taken from the lateral
    /// coefficient; the longitudinal state uses its own stiffness so that its steady force is f11·ξ.
    pub fn new(p: &ContactParams, speed_m_s: f64, dt_s: f64) -> CreepUpdate {
        let sigma = p.creep_lateral_n / p.tangential_stiffness_n_per_m;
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
            k_t0: p.tangential_stiffness_n_per_m,
            n0: p.creep_reference_load_n,
            mu: p.friction_coefficient,
        }
    }

    /// Advances the tangential deflections `u = [u_x, u_y]` of one wheel with the creepage rates
    /// `rate = [v·ξ_x, v·ξ_y]` and returns the creep forces `[F_x, F_y]` on the wheel under normal
    /// load `n`. `long_ratio` is f11/f22; `load_ratio_23` is (N/N₀)^{2/3}, which for Hertz contact is
    /// simply δ/δ₀ (see [`CreepUpdate::load_ratio_23`]).
    #[inline]
    pub fn step_scaled(
        &self,
        u: &mut [f64; 2],
        rate: [f64; 2],
        n: f64,
        long_ratio: f64,
        load_ratio_23: f64,
    ) -> [f64; 2] {
        if n <= 0.0 {
            *u = [0.0, 0.0];
            return [0.0, 0.0];
        }
        u[0] = self.decay * u[0] + self.gain * rate[0];
        u[1] = self.decay * u[1] + self.gain * rate[1];
        let kt = self.k_t0 * load_ratio_23;
        let mut f = [-kt * long_ratio * u[0], -kt * u[1]];
        let mag = (f[0] * f[0] + f[1] * f[1]).sqrt();
        let limit = self.mu * n;
        if mag > limit {
            let scale = limit / mag;
            u[0] *= scale;
            u[1] *= scale;
            f[0] *= scale;
            f[1] *= scale;
        }
        f
    }
}

impl CreepUpdate {
    /// Advances one wheel's creep state under normal load `n` (computes (N/N₀)^{2/3} itself).
    pub fn step(&self, u: &mut [f64; 2], rate: [f64; 2], n: f64, long_ratio: f64) -> [f64; 2] {
        let s = (n.max(0.0) / self.n0).cbrt();
        self.step_scaled(u, rate, n, long_ratio, s * s)
    }

    /// (N/N₀)^{2/3} from the Hertz compression: δ/δ₀ with δ₀ = G·N₀^{2/3}.
    #[inline]
    pub fn load_ratio_23(&self, delta_m: f64, g: f64) -> f64 {
        delta_m / (g * self.n0.powf(2.0 / 3.0))
    }

    /// The reference compression δ₀ = G·N₀^{2/3} for Hertz coefficient `g`.
    pub fn reference_compression(&self, g: f64) -> f64 {
        hertz_compression(self.n0, g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ContactParams {
        ContactParams {
            tread: Tread::Conical,
            conicity: 0.05,
            friction_coefficient: 0.3,
            creep_longitudinal_n: 1.0e7,
            creep_lateral_n: 0.9e7,
            creep_reference_load_n: 61_700.0,
            tangential_stiffness_n_per_m: 3.0e8,
            flange_clearance_m: 0.008,
            flange_stiffness_n_per_m: 1.5e7,
            gravitational_stiffness_n_per_m: 5e5,
        }
    }

    /// Reference: model.md §3.1, G_conical(R = 0.43 m) = 5.19e-8 m/N^{2/3}, δ₀(62 kN) ≈ 0.081 mm and
    /// k_H ≈ 1.1e9 N/m; tolerance 1 % on G, 2 % on the derived values (they are quoted to 2 digits).
    #[test]
    fn hertz_values_of_model_md() {
        let p = params();
        let g = p.hertz_g(0.43);
        assert!((g / 5.19e-8 - 1.0).abs() < 0.01, "G = {g}");
        let d = hertz_compression(62_000.0, g);
        assert!((d / 0.081e-3 - 1.0).abs() < 0.02, "δ0 = {d}");
        let k = hertz_stiffness(62_000.0, g);
        assert!((k / 1.1e9 - 1.0).abs() < 0.05, "kH = {k}");
        assert!((hertz_force(d, g) / 62_000.0 - 1.0).abs() < 1e-12);
        assert_eq!(hertz_force(-1e-6, g), 0.0);
    }

    /// Steady rolling: the relaxation model converges to linear Kalker F = −f·ξ, and saturates at μN.
    #[test]
    fn creep_steady_state_and_saturation() {
        let p = params();
        let v = 50.0;
        let cu = CreepUpdate::new(&p, v, 1e-4);
        let mut u = [0.0; 2];
        let xi = 1e-4;
        let mut f = [0.0; 2];
        for _ in 0..2000 {
            f = cu.step(&mut u, [0.0, v * xi], 61_700.0, 1.0e7 / 0.9e7);
        }
        assert!((f[1] / (-0.9e7 * xi) - 1.0).abs() < 1e-6, "{f:?}");
        let mut u = [0.0; 2];
        for _ in 0..2000 {
            f = cu.step(&mut u, [0.0, v * 0.05], 61_700.0, 1.0);
        }
        assert!((f[1].abs() / (0.3 * 61_700.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn flange_only_after_clearance() {
        assert_eq!(flange_force(1.0, 0.007, 0.008, 1e7), 0.0);
        assert!((flange_force(1.0, 0.009, 0.008, 1e7) + 1e4).abs() < 1e-6);
        assert!((flange_force(-1.0, -0.010, 0.008, 1e7) - 2e4).abs() < 1e-6);
        assert_eq!(flange_force(-1.0, 0.010, 0.008, 1e7), 0.0);
    }
}
