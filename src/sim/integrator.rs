//! Time integration: Zhai's explicit two-step method (the coupled run) and Newmark-β average
//! acceleration (linear reference solutions), plus the solver settings of `simulation.toml`.
//!
//! Zhai, W. (1996), "Two simple fast integration methods for large-scale dynamic problems in
//! engineering", IJNME 39, 4199–4214 (model.md §7.2):
//! X₊ = X + VΔt + (½+ψ)AΔt² − ψA₋Δt², V₊ = V + (1+φ)AΔt − φA₋Δt; the first step uses ψ = φ = 0.
//! With ψ = φ = ½ it is stable for ωΔt < 2 (undamped) and cΔt/m < 1 (viscous), measured in
//! `tests/sim_integrator.rs`.

use serde::{Deserialize, Serialize};

use super::SimError;
use super::config::{in_range, positive};

/// Integration settings (`[integrator]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegratorParams {
    /// Time step of the vehicle and contact equations, s.
    pub dt_s: f64,
    /// The bridge modal equations advance once every this many steps (multi-rate; 1 = every step).
    pub bridge_substeps: usize,
    /// Zhai's ψ.
    pub psi: f64,
    /// Zhai's φ.
    pub phi: f64,
}

/// Train placement (`[train]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainParams {
    /// Number of vehicles.
    pub vehicles: usize,
    /// Distance the front axle runs on the approach embankment before the bridge, m.
    pub run_in_m: f64,
    /// Distance the rear axle runs past the bridge end before the run stops, m.
    pub run_out_m: f64,
}

/// Index filtering and output (`[indices]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndexParams {
    /// Sliding-mean distance of Q, P (Q/P, lateral force, unloading), m (EN 14363: 2 m).
    pub wheel_window_m: f64,
    /// Longest sliding-mean window in time, s (reached below wheel_window_m/this speed; a standing
    /// train uses it).
    pub wheel_window_max_s: f64,
    /// Low-pass cut-off of the car-body accelerations, Hz (EN 14363 / TB 10621: 10 Hz).
    pub body_lowpass_hz: f64,
    /// A wheel whose normal force stays zero this long has lifted: the run fails, s.
    pub wheel_lift_min_s: f64,
    /// Settle time: dynamic relaxation to static equilibrium before indices count, s (standing train;
    /// a moving train settles during its run-in).
    pub settle_s: f64,
    /// Time histories keep one sample every this many steps.
    pub history_every_steps: usize,
}

/// The content of `simulation.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverParams {
    /// Integrator.
    pub integrator: IntegratorParams,
    /// Train.
    pub train: TrainParams,
    /// Indices.
    pub indices: IndexParams,
}

impl SolverParams {
    /// Checks the settings (the stability of the step is checked against the model in
    /// [`super::engine::check_time_step`]).
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        positive(file, "integrator.dt_s", self.integrator.dt_s)?;
        in_range(
            file,
            "integrator.bridge_substeps",
            self.integrator.bridge_substeps as f64,
            1.0,
            100.0,
        )?;
        in_range(file, "integrator.psi", self.integrator.psi, 0.0, 1.0)?;
        in_range(file, "integrator.phi", self.integrator.phi, 0.0, 1.0)?;
        in_range(
            file,
            "train.vehicles",
            self.train.vehicles as f64,
            1.0,
            32.0,
        )?;
        in_range(file, "train.run_in_m", self.train.run_in_m, 0.0, 10_000.0)?;
        in_range(file, "train.run_out_m", self.train.run_out_m, 0.0, 10_000.0)?;
        positive(file, "indices.wheel_window_m", self.indices.wheel_window_m)?;
        positive(
            file,
            "indices.wheel_window_max_s",
            self.indices.wheel_window_max_s,
        )?;
        in_range(
            file,
            "indices.body_lowpass_hz",
            self.indices.body_lowpass_hz,
            0.5,
            100.0,
        )?;
        positive(
            file,
            "indices.wheel_lift_min_s",
            self.indices.wheel_lift_min_s,
        )?;
        in_range(file, "indices.settle_s", self.indices.settle_s, 0.0, 60.0)?;
        in_range(
            file,
            "indices.history_every_steps",
            self.indices.history_every_steps as f64,
            1.0,
            1e6,
        )?;
        Ok(())
    }
}

/// Zhai's explicit two-step method with step `dt` and parameters ψ, φ.
#[derive(Debug, Clone, Copy)]
pub struct Zhai {
    /// Time step, s.
    pub dt: f64,
    /// ψ.
    pub psi: f64,
    /// φ.
    pub phi: f64,
}

impl Zhai {
    /// Advances `x` and `v` in place from the accelerations `a` (this step) and `a_prev` (last
    /// step). With `first` the A₋ terms are dropped (ψ = φ = 0).
    #[inline(always)]
    pub fn predict(&self, x: &mut [f64], v: &mut [f64], a: &[f64], a_prev: &[f64], first: bool) {
        let dt = self.dt;
        let (psi, phi) = if first {
            (0.0, 0.0)
        } else {
            (self.psi, self.phi)
        };
        let c1 = (0.5 + psi) * dt * dt;
        let c2 = psi * dt * dt;
        let c3 = (1.0 + phi) * dt;
        let c4 = phi * dt;
        for (((xi, vi), ai), api) in x.iter_mut().zip(v.iter_mut()).zip(a).zip(a_prev) {
            *xi += *vi * dt + c1 * ai - c2 * api;
            *vi += c3 * ai - c4 * api;
        }
    }
}

/// Newmark-β constants for average acceleration (β = ¼, γ = ½), model.md §7.1.
#[derive(Debug, Clone, Copy)]
pub struct Newmark {
    /// β.
    pub beta: f64,
    /// γ.
    pub gamma: f64,
    /// Δt, s.
    pub dt: f64,
}

impl Newmark {
    /// Average acceleration with step `dt`.
    pub fn average_acceleration(dt: f64) -> Newmark {
        Newmark {
            beta: 0.25,
            gamma: 0.5,
            dt,
        }
    }

    /// a0 = 1/(βΔt²).
    pub fn a0(&self) -> f64 {
        1.0 / (self.beta * self.dt * self.dt)
    }

    /// a1 = γ/(βΔt).
    pub fn a1(&self) -> f64 {
        self.gamma / (self.beta * self.dt)
    }

    /// One step of a linear SDOF m ẍ + c ẋ + k x = f with `mck = (m, c, k)`: returns (x, v, a) at
    /// the next time, given the current state `(x, v, a)` and the load at the next time.
    pub fn sdof_step(
        &self,
        mck: (f64, f64, f64),
        state: (f64, f64, f64),
        f_next: f64,
    ) -> (f64, f64, f64) {
        let (m, c, k) = mck;
        let (x, v, a) = state;
        let (b, g, dt) = (self.beta, self.gamma, self.dt);
        let k_eff = k + self.a0() * m + self.a1() * c;
        let rhs = f_next
            + m * (self.a0() * x + v / (b * dt) + (1.0 / (2.0 * b) - 1.0) * a)
            + c * (self.a1() * x + (g / b - 1.0) * v + dt * (g / (2.0 * b) - 1.0) * a);
        let xn = rhs / k_eff;
        let an = self.a0() * (xn - x) - v / (b * dt) - (1.0 / (2.0 * b) - 1.0) * a;
        let vn = v + dt * ((1.0 - g) * a + g * an);
        (xn, vn, an)
    }
}
