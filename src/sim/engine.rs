//! The coupled run: a train of vehicles on the modal bridge under track irregularity and uniform
//! ground motion, advanced by Zhai's explicit method; the vehicles couple only through the bridge.
//!
//! Formulation (model.md §4): displacements relative to the moving ground; every vehicle body and the
//! bridge carry the inertia load −M·a_g; contact uses relative displacements only. The bridge modes
//! advance every `bridge_substeps` steps; between their updates the deck motion seen by the wheels
//! is extrapolated to second order from the last bridge state, and the wheel loads are averaged over
//! the interval.
//!
//! **Architecture invariant:** after [`Simulator::run`] has sized its buffers, the step loop does not
//! allocate.

use std::time::Instant;

use serde::Serialize;

use super::bridge::BridgeModel;
use super::config::{Model, SIMULATION_FILE};
use super::contact::{
    CreepUpdate, flange_force, hertz_compression, hertz_force_and_cbrt, hertz_stiffness,
};
use super::ground::GroundMotion;
pub use super::indices::{BodyEvent, WheelEvent};
use super::indices::{Butterworth4, MovingMean, Peak, sperling_lateral};
use super::integrator::Zhai;
use super::irregularity::{HALF_GAUGE_B_M, Profile};
use super::profile::ContactTable;
use super::vehicle::{
    FIRST_WHEELSET, PITCH, ROLL, SLOTS, VEHICLE_SLOTS, VehicleLayout, Y, YAW, Z, apply_force, body,
    body_mut,
};
use super::{GAL_IN_M_PER_S2, GRAVITY_M_PER_S2, SimError};

/// Stability margin: the step must satisfy Δt·ω_max ≤ this (Zhai ψ = φ = ½ is stable to 2).
pub const OMEGA_DT_LIMIT: f64 = 1.0;
/// Under a quake a moving train's run starts at most this long before the record, s.
pub const SETTLE_S: f64 = 2.0;
/// Kinetic damping rate of the settle phase, 1/s (critically damps a 0.6 Hz mode).
pub const RELAX_PER_S: f64 = 8.0;
/// Damping margin: c/m·Δt ≤ this (the scheme is stable to 1).
pub const DAMPING_DT_LIMIT: f64 = 0.5;

/// One case to simulate.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Train speed, km/h (0 for a train standing on the bridge).
    pub speed_kmh: f64,
    /// Target horizontal PGA, Gal; both components are scaled by one factor (0 for no quake).
    pub pga_gal: f64,
    /// The unscaled ground motion (`None` for no quake).
    pub ground: Option<GroundMotion>,
    /// Record time at which the front axle reaches the bridge, s. `None` centres the passage on the
    /// horizontal peak (the train is on the bridge during the strong motion).
    pub entry_time_s: Option<f64>,
    /// Seed of the track irregularity.
    pub irregularity_seed: u64,
    /// Optional cap on the simulated duration, s.
    pub duration_s: Option<f64>,
    /// The record times that can act on the train, s, `(from, to)`: under a quake a run starts at
    /// most [`SETTLE_S`] (a standing train: `indices.settle_s`) before `from`, settling into static
    /// equilibrium there, and ends at `to` at the latest. `None`: the whole record.
    pub record_window_s: Option<(f64, f64)>,
    /// Keep time histories.
    pub record_history: bool,
    /// Keep the car-body lateral acceleration trace ([`BodyTrace`]).
    pub record_body_trace: bool,
}

impl Scenario {
    /// A quake-free run at `speed_kmh` with irregularity seed 1.
    pub fn quiet(speed_kmh: f64) -> Scenario {
        Scenario {
            speed_kmh,
            pga_gal: 0.0,
            ground: None,
            entry_time_s: None,
            irregularity_seed: 1,
            duration_s: None,
            record_window_s: None,
            record_history: false,
            record_body_trace: false,
        }
    }
}

/// Sampled time histories of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct History {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Lateral ground acceleration, Gal.
    pub ground_lat_gal: Vec<f64>,
    /// Vertical ground acceleration, Gal.
    pub ground_vert_gal: Vec<f64>,
    /// Largest filtered Q/P over all wheels.
    pub max_qp: Vec<f64>,
    /// Largest filtered |Q| over all wheels, kN.
    pub max_lateral_force_kn: Vec<f64>,
    /// Smallest filtered P over all wheels, kN.
    pub min_wheel_load_kn: Vec<f64>,
    /// Largest filtered absolute car-body lateral acceleration, g.
    pub max_body_lat_acc_g: Vec<f64>,
    /// Largest midspan deflection over the spans (downward positive), mm.
    pub max_midspan_deflection_mm: Vec<f64>,
}

/// Steps between two samples of a [`BodyTrace`]: 1 kHz at the default step, where the 10 Hz
/// low-passed signal's peak is sampled within 1 − cos(π·10/1000) = 0.05 %.
pub const BODY_TRACE_EVERY_STEPS: usize = 5;

/// The signed, 10 Hz low-passed car-body floor lateral accelerations of a run (absolute, g), at
/// every floor point (front and rear of each car, vehicle-major) and every
/// [`BODY_TRACE_EVERY_STEPS`]-th step of the counted time: the signals whose largest magnitude is
/// the car-body index. Runs of one scenario that differ only in the PGA have the same sample
/// times, so the sweep can interpolate between two of them (src/sim/sweep.rs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BodyTrace {
    /// Floor points per sample.
    pub points: usize,
    /// Sample-major: sample `j`, point `p` at `j · points + p`.
    pub samples_g: Vec<f32>,
}

/// The indices of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    /// Largest filtered derailment coefficient Q/P.
    pub max_qp: f64,
    /// Where and when.
    pub max_qp_at: Option<WheelEvent>,
    /// Largest filtered wheel–rail lateral force, kN.
    pub max_lateral_force_kn: f64,
    /// Where and when.
    pub max_lateral_force_at: Option<WheelEvent>,
    /// Largest filtered absolute car-body lateral acceleration at the floor, g.
    pub max_body_lat_acc_g: f64,
    /// Where and when.
    pub max_body_lat_acc_at: Option<BodyEvent>,
    /// Largest filtered absolute car-body vertical acceleration at the floor, g.
    pub max_body_vert_acc_g: f64,
    /// Largest wheel unloading ratio (P₀ − P)/P₀ of the filtered load.
    pub max_unloading_ratio: f64,
    /// Where and when.
    pub max_unloading_at: Option<WheelEvent>,
    /// Whether a wheel's normal force stayed zero for `indices.wheel_lift_min_s` or longer (wheel
    /// lift: the run fails). Q/P is not evaluated while the sliding-mean load is below 5 % of static.
    pub wheel_lift: bool,
    /// Where and when the first wheel lift was complete.
    pub wheel_lift_at: Option<WheelEvent>,
    /// Largest rms over the counted time of the 10 Hz low-passed car-body floor lateral acceleration
    /// (over vehicles and the two floor points), m/s².
    pub body_lat_acc_rms_ms2: f64,
    /// Lateral Sperling index (GB/T 5599) at the floor point with the largest rms.
    pub sperling_lateral: f64,
    /// Settle time before indices count (static equilibrium by dynamic relaxation), s.
    pub settle_s: f64,
    /// Largest lateral displacement of a wheelset relative to the track centre line, mm (flange
    /// contact begins at the flange clearance).
    pub max_wheel_rail_lateral_mm: f64,
    /// Largest downward midspan deflection relative to the ground, mm.
    pub max_midspan_deflection_mm: f64,
    /// The span (1-based) where it occurred.
    pub max_midspan_deflection_span: usize,
    /// Largest absolute vertical deck acceleration at a midspan, m/s².
    pub max_deck_vert_acc_m_s2: f64,
    /// Largest absolute lateral deck acceleration at a midspan, m/s².
    pub max_deck_lat_acc_m_s2: f64,
    /// Static wheel load, kN.
    pub static_wheel_load_kn: f64,
    /// Integration steps taken.
    pub steps: u64,
    /// Integration step, s.
    pub dt_s: f64,
    /// First simulated time (record time), s.
    pub t_start_s: f64,
    /// Last simulated time, s.
    pub t_end_s: f64,
    /// Record time at which the front axle reached the bridge, s.
    pub entry_time_s: f64,
    /// Bridge modes used.
    pub bridge_modes: usize,
    /// Wall-clock time of the step loop, s (informative; never part of a digest).
    pub wall_s: f64,
    /// Time histories, if requested.
    pub history: Option<History>,
    /// The car-body trace, if requested.
    #[serde(skip)]
    pub body_trace: Option<BodyTrace>,
}

impl RunResult {
    /// The physics outputs as bit patterns, for golden digests (wall time excluded).
    pub fn digest_words(&self) -> Vec<u64> {
        vec![
            self.max_qp.to_bits(),
            self.max_lateral_force_kn.to_bits(),
            self.max_body_lat_acc_g.to_bits(),
            self.max_body_vert_acc_g.to_bits(),
            self.max_unloading_ratio.to_bits(),
            self.max_midspan_deflection_mm.to_bits(),
            self.max_deck_vert_acc_m_s2.to_bits(),
            self.max_deck_lat_acc_m_s2.to_bits(),
            self.steps,
        ]
    }
}

/// Checks the time step against the stiffest rates of the model, before any computation.
pub fn check_time_step(model: &Model) -> Result<(), SimError> {
    let sim = Rates::of(model);
    let dt = model.solver.integrator.dt_s;
    let w = sim.omega_max;
    if dt * w > OMEGA_DT_LIMIT {
        return Err(SimError::config(
            SIMULATION_FILE,
            "integrator.dt_s",
            dt,
            &format!(
                "unstable: dt·ω_max = {:.3} > {OMEGA_DT_LIMIT} (ω_max = {w:.0} rad/s, from {}); use dt_s ≤ {:.2e}",
                dt * w,
                sim.omega_source,
                OMEGA_DT_LIMIT / w
            ),
        ));
    }
    if dt * sim.damping_max > DAMPING_DT_LIMIT {
        return Err(SimError::config(
            SIMULATION_FILE,
            "integrator.dt_s",
            dt,
            &format!(
                "unstable: dt·c/m = {:.3} > {DAMPING_DT_LIMIT} (suspension damping); use dt_s ≤ {:.2e}",
                dt * sim.damping_max,
                DAMPING_DT_LIMIT / sim.damping_max
            ),
        ));
    }
    let dtb = dt * model.solver.integrator.bridge_substeps as f64;
    let wb = 2.0 * std::f64::consts::PI * model.bridge.modes.cutoff_hz;
    if !model.bridge.modes.rigid && dtb * wb > OMEGA_DT_LIMIT {
        return Err(SimError::config(
            SIMULATION_FILE,
            "integrator.bridge_substeps",
            model.solver.integrator.bridge_substeps,
            &format!(
                "unstable: the bridge step {dtb:.2e} s times ω_cutoff {wb:.0} rad/s exceeds {OMEGA_DT_LIMIT}"
            ),
        ));
    }
    Ok(())
}

/// The stiffest rates of the model, for the step check.
struct Rates {
    omega_max: f64,
    omega_source: &'static str,
    damping_max: f64,
}

impl Rates {
    fn of(model: &Model) -> Rates {
        let v = &model.vehicle;
        let c = &model.track.contact;
        let table = ContactTable::shared(&c.profiles, v.wheel_radius_m);
        let p0 = v.static_wheel_load_n();
        // Dynamic loads up to 3·P0 raise the Hertz and tangential stiffness; the stiffest contact of
        // the table (smallest G, largest ellipse) bounds both.
        let n_max = 3.0 * p0;
        let g = table
            .left
            .iter()
            .map(|p| p.hertz_g)
            .fold(f64::INFINITY, f64::min);
        let kh = hertz_stiffness(n_max, g);
        let (f11, f22) = table.left.iter().fold((0.0f64, 0.0f64), |acc, p| {
            let ab = p.semi_axes_unit_m[0] * p.semi_axes_unit_m[1];
            let s = table.shear_modulus_pa * ab * n_max.powf(2.0 / 3.0);
            (acc.0.max(s * p.kalker[0]), acc.1.max(s * p.kalker[1]))
        });
        let kt = f22 / c.relaxation_length_m;
        let long = f11 / f22;
        let a0 = v.half_contact_span_m;
        let layout = VehicleLayout::new(v, hertz_compression(p0, g));
        let (ks, cs) = layout.stiffest_rates();
        let cs = layout
            .maxwell
            .iter()
            .map(|e| e.relaxation_rate_per_s())
            .fold(cs, f64::max);
        let cands = [
            (
                2.0 * kh / v.wheelset_mass_kg,
                "Hertz contact, wheelset bounce",
            ),
            (
                2.0 * kh * a0 * a0 / v.wheelset_roll_inertia_kg_m2,
                "Hertz contact, wheelset roll",
            ),
            (
                (2.0 * kt + kh + c.flange_backstop_stiffness_n_per_m) / v.wheelset_mass_kg,
                "tangential contact and flange normal force, wheelset lateral",
            ),
            (
                2.0 * kt * long * a0 * a0 / v.wheelset_yaw_inertia_kg_m2,
                "tangential contact, wheelset yaw",
            ),
            (ks, "suspension"),
        ];
        let mut best = cands[0];
        for cand in cands {
            if cand.0 > best.0 {
                best = cand;
            }
        }
        Rates {
            omega_max: best.0.sqrt(),
            omega_source: best.1,
            damping_max: cs,
        }
    }
}

/// A model prepared for many runs: the bridge modes and vehicle layout are computed once.
#[derive(Debug, Clone)]
pub struct Simulator {
    model: Model,
    bridge: BridgeModel,
    layout: VehicleLayout,
    table: std::sync::Arc<ContactTable>,
    static_approach_m: f64,
    p0_n: f64,
    profiles: std::sync::Arc<ProfileCache>,
}

/// The irregularity samples of the latest runs, by seed and track range: the runs of one EAT sweep
/// job differ only in the PGA, so they cover the same range with the same seed and share one sample
/// instead of each generating it again (the same bits: generation is deterministic).
#[derive(Default)]
struct ProfileCache {
    recent: std::sync::Mutex<std::collections::VecDeque<(ProfileKey, std::sync::Arc<Profile>)>>,
}

impl std::fmt::Debug for ProfileCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kept = self.recent.lock().map_or(0, |r| r.len());
        f.debug_struct("ProfileCache").field("kept", &kept).finish()
    }
}

/// Seed, and the bits of the start and length of the range, m.
type ProfileKey = (u64, u64, u64);

/// Samples kept: a few per worker thread, each a few hundred kB at most.
const PROFILE_CACHE_LEN: usize = 16;

impl ProfileCache {
    /// The sample for `key`, generated by `make` if it is not kept. A lock is held only to look up
    /// and to insert, not while generating.
    fn get(&self, key: ProfileKey, make: impl FnOnce() -> Profile) -> std::sync::Arc<Profile> {
        let lock = || self.recent.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, p)) = lock().iter().find(|(k, _)| *k == key) {
            return p.clone();
        }
        let p = std::sync::Arc::new(make());
        let mut recent = lock();
        if recent.len() >= PROFILE_CACHE_LEN {
            recent.pop_front();
        }
        recent.push_back((key, p.clone()));
        p
    }
}

/// Runs one scenario on a model (prepares the model first; use [`Simulator`] for many runs).
pub fn run(model: &Model, scenario: &Scenario) -> Result<RunResult, SimError> {
    Simulator::new(model)?.run(scenario)
}

const SIDES: [(f64, &str); 2] = [(1.0, "left"), (-1.0, "right")];

impl Simulator {
    /// Validates the model and computes the bridge modes.
    pub fn new(model: &Model) -> Result<Simulator, SimError> {
        model.validate()?;
        let bridge = BridgeModel::build(&model.bridge)?;
        let table =
            ContactTable::shared(&model.track.contact.profiles, model.vehicle.wheel_radius_m);
        let p0_n = model.vehicle.static_wheel_load_n();
        // Centred wheelset: the normal force N0 = P0/cos γ0 carries the static load; its vertical
        // approach is the normal approach / cos γ0.
        let c0 = table.left_at(0.0);
        let static_approach_m = hertz_compression(p0_n / c0.cos_g, c0.hertz_g) / c0.cos_g;
        let layout = VehicleLayout::new(&model.vehicle, static_approach_m);
        Ok(Simulator {
            model: model.clone(),
            bridge,
            layout,
            table,
            static_approach_m,
            p0_n,
            profiles: Default::default(),
        })
    }

    /// The wheel–rail contact geometry tables.
    pub fn contact_table(&self) -> &ContactTable {
        &self.table
    }

    /// The bridge modal model.
    pub fn bridge(&self) -> &BridgeModel {
        &self.bridge
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Length of the train from the first to the last axle, m.
    pub fn train_length_m(&self) -> f64 {
        let v = &self.model.vehicle;
        (self.model.solver.train.vehicles as f64 - 1.0) * v.car_length_m + v.axle_span_m()
    }

    /// Position of wheelset `ws` (0..4) of vehicle `i` behind the front axle, m.
    fn axle_offset_m(&self, i: usize, ws: usize) -> f64 {
        let v = &self.model.vehicle;
        let front = v.half_bogie_spacing_m + v.half_wheelbase_m;
        front + i as f64 * v.car_length_m - self.layout.body_x_m[FIRST_WHEELSET + ws]
    }

    /// Runs one scenario (in the copy compiled for AVX2 where the CPU has it: the same bits).
    pub fn run(&self, sc: &Scenario) -> Result<RunResult, SimError> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { self.run_avx2(sc) };
        }
        self.run_body(sc)
    }

    /// [`Simulator::run`] compiled with AVX2 (wider vectors, no fused multiply–add: the same
    /// operations in the same order, so the same bits as the baseline build).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&self, sc: &Scenario) -> Result<RunResult, SimError> {
        self.run_body(sc)
    }

    /// The step loop, inlined into each compiled copy of [`Simulator::run`].
    // Indexed loops mirror the vehicle/wheelset/slot numbering of the physics.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn run_body(&self, sc: &Scenario) -> Result<RunResult, SimError> {
        let m = &self.model;
        let scen = "scenario";
        if !(sc.speed_kmh.is_finite() && (0.0..=600.0).contains(&sc.speed_kmh)) {
            return Err(SimError::config(
                scen,
                "speed_kmh",
                sc.speed_kmh,
                "must lie in [0, 600]",
            ));
        }
        if !(sc.pga_gal.is_finite() && (0.0..=3000.0).contains(&sc.pga_gal)) {
            return Err(SimError::config(
                scen,
                "pga_gal",
                sc.pga_gal,
                "must lie in [0, 3000]",
            ));
        }
        if let Some(d) = sc.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            return Err(SimError::config(
                scen,
                "duration_s",
                d,
                "must be greater than 0",
            ));
        }
        if let Some((from, to)) = sc.record_window_s
            && !(from.is_finite() && from >= 0.0 && to > from)
        {
            return Err(SimError::config(
                scen,
                "record_window_s",
                format!("({from}, {to})"),
                "must be (from, to) with 0 <= from < to",
            ));
        }
        let gm = match (&sc.ground, sc.pga_gal > 0.0) {
            (Some(g), true) => {
                if g.horizontal.pga_gal() <= 0.0 {
                    return Err(SimError::config(
                        scen,
                        "record",
                        &g.label,
                        "the horizontal component is all zero and cannot be scaled",
                    ));
                }
                Some(g.baseline_corrected().scaled_to(sc.pga_gal))
            }
            (None, true) => {
                return Err(SimError::config(
                    scen,
                    "pga_gal",
                    sc.pga_gal,
                    "a ground motion is needed when pga_gal > 0",
                ));
            }
            _ => None,
        };
        let integ = &m.solver.integrator;
        let dt = integ.dt_s;
        let sub = integ.bridge_substeps;
        let speed = sc.speed_kmh / 3.6;
        let lb = self.bridge.length_m();
        let ltr = self.train_length_m();
        let run_in = m.solver.train.run_in_m;
        let run_out = m.solver.train.run_out_m;
        let gm_len = gm.as_ref().map_or(0.0, GroundMotion::duration_s);
        let (window_from, window_to) = match (&gm, sc.record_window_s) {
            (Some(_), Some(w)) => w,
            _ => (0.0, f64::INFINITY),
        };
        // Timing: front axle at the bridge start at t_entry.
        let (t_entry, t_start, mut t_end, x_front0, lead_s) = if speed > 0.0 {
            let t_entry = match (sc.entry_time_s, &gm) {
                (Some(t), _) => t,
                (None, Some(g)) => g.horizontal.peak_time_s() - 0.5 * (lb + ltr) / speed,
                (None, None) => run_in / speed,
            };
            // Under a quake the run starts at most SETTLE_S before the record (or its window): a
            // slow train is then placed where it is at that time (possibly on the bridge) instead of
            // running the whole quiet approach.
            let mut t_start = t_entry - run_in / speed;
            let mut lead_s = run_in / speed;
            let mut x_front0 = -run_in;
            if gm.is_some() && t_start < window_from - SETTLE_S {
                t_start = window_from - SETTLE_S;
                lead_s = SETTLE_S;
                x_front0 = speed * (t_start - t_entry);
            }
            let t_end = (t_entry + (lb + ltr + run_out) / speed).min(window_to);
            (
                t_entry,
                t_start,
                t_end.max(t_start + lead_s),
                x_front0,
                lead_s,
            )
        } else {
            // A standing train, centred on the bridge, for the record's duration, after settling
            // for `settle_s` into static equilibrium before the record starts.
            let xf = 0.5 * (lb + ltr);
            let settle = m.solver.indices.settle_s;
            (
                f64::NAN,
                window_from - settle,
                if gm.is_some() {
                    gm_len.min(window_to).max(window_from)
                } else {
                    2.0
                },
                xf,
                settle,
            )
        };
        if let Some(d) = sc.duration_s {
            let settle_lead = if speed > 0.0 { 0.0 } else { lead_s };
            t_end = t_end.min(t_start + settle_lead + d);
        }
        let n_steps = ((t_end - t_start) / dt).ceil().max(1.0) as usize;
        let (ag_y, ag_z) = match &gm {
            Some(g) => g.resampled_m_per_s2(t_start, dt, n_steps + 1),
            None => (vec![0.0; n_steps + 1], vec![0.0; n_steps + 1]),
        };
        let nv = m.solver.train.vehicles;
        let x_front = |k: usize| x_front0 + speed * dt * k as f64;
        let x_front_end = x_front(n_steps);
        // Irregularity over the whole distance any wheel covers.
        let profile = if m.track.irregularity.spectrum == super::irregularity::Spectrum::None {
            std::sync::Arc::new(Profile::smooth())
        } else {
            let s0 = x_front0 - ltr - 5.0;
            let length = x_front_end + 5.0 - s0;
            let key = (sc.irregularity_seed, s0.to_bits(), length.to_bits());
            self.profiles.get(key, || {
                Profile::generate(
                    &m.track.irregularity,
                    sc.irregularity_seed,
                    s0,
                    length,
                    m.track.irregularity.grid_step_m,
                )
            })
        };
        // For a moving train the irregularity fades in over half the lead time (the run-in, or the
        // settling time before the record) and the indices count from 80 % of it, so the start-up
        // transient is not reported.
        // Settle: during the first part of the lead the run relaxes dynamically to static equilibrium
        // on the track (irregularity and cross-level included) by kinetic damping of every body
        // velocity (rate RELAX_PER_S), then runs free; indices count only after the settle. A
        // standing train relaxes for 75 % of `settle_s` and counts from the record start; a moving
        // train relaxes over half its lead while the irregularity fades in, and counts from 80 %.
        let (t_ramp, t_relax, t_count) = if speed > 0.0 {
            (0.5 * lead_s, t_start + 0.5 * lead_s, t_start + 0.8 * lead_s)
        } else {
            (0.0, t_start + 0.75 * lead_s, t_start + lead_s)
        };
        let relax_keep = 1.0 - RELAX_PER_S * dt;
        let irr_scale = |k: usize| {
            if t_ramp <= 0.0 {
                return 1.0;
            }
            let u = (dt * k as f64 / t_ramp).min(1.0);
            u * u * (3.0 - 2.0 * u)
        };
        let mut offsets = vec![[0.0f64; 4]; nv];
        for (i, o) in offsets.iter_mut().enumerate() {
            for (ws, oo) in o.iter_mut().enumerate() {
                *oo = self.axle_offset_m(i, ws);
            }
        }

        // State buffers.
        let nslots = nv * VEHICLE_SLOTS;
        let mut xv = vec![0.0; nslots];
        let mut vv = vec![0.0; nslots];
        let mut av = vec![0.0; nslots];
        let mut av_prev = vec![0.0; nslots];
        let mut force = vec![0.0; VEHICLE_SLOTS];
        let mut creep = vec![[0.0f64; 2]; nv * 8];
        let n_mx = self.layout.maxwell.len();
        let mut mx_state = vec![0.0f64; nv * n_mx];
        let nm = self.bridge.mode_count();
        let rows = self.bridge.field_rows();
        let mut q = vec![0.0; nm];
        let mut qd = vec![0.0; nm];
        let mut qa = vec![0.0; nm];
        let mut qa_prev = vec![0.0; nm];
        let mut fmod = vec![0.0; nm];
        let mut fd = vec![0.0; rows];
        let mut fv = vec![0.0; rows];
        let mut fa = vec![0.0; rows];
        let mut cur_d = vec![0.0; rows];
        let mut cur_v = vec![0.0; rows];
        let mut loads = vec![0.0; rows];
        let (gam_y, gam_z) = self.bridge.participation();
        let omega = self.bridge.omega().to_vec();
        let zeta = self.bridge.damping_ratio();
        let flexible = nm > 0;
        let e_track = self.bridge.track_eccentricity_m();
        let h_rail = self.bridge.rail_height_m();
        let a0 = self.layout.half_contact_span_m;
        let r0 = self.layout.wheel_radius_m;
        let con = &m.track.contact;
        let creep_up = CreepUpdate::new(con, speed, dt);
        let table = &*self.table;
        let u_backstop = table.half_range_m();
        let r_roll = table.r0_m;
        let spin_on = speed >= 1.0;
        let inv_speed = if spin_on { 1.0 / speed } else { 0.0 };
        let p0 = self.p0_n;
        let delta_limit = 50.0 * self.static_approach_m;

        // Initial state: static equilibrium on the rigid track, shifted onto the statically deflected
        // deck where wheels stand on the bridge.
        for i in 0..nv {
            for b in 0..7 {
                xv[i * VEHICLE_SLOTS + b * SLOTS + Z] = self.layout.static_z_m[b];
            }
        }
        if flexible {
            for i in 0..nv {
                for ws in 0..4 {
                    let rp = self.bridge.rail_points(x_front(0) - offsets[i][ws]);
                    for (side, _) in SIDES {
                        let e_r = e_track + side * a0;
                        self.bridge
                            .add_rail_load(&mut loads, &rp, -p0, 0.0, -p0 * e_r);
                    }
                }
            }
            self.bridge.field_to_modal(&loads, &mut fmod);
            for n in 0..nm {
                q[n] = fmod[n] / (omega[n] * omega[n]);
            }
            loads.iter_mut().for_each(|l| *l = 0.0);
            self.bridge.modal_to_field(&q, &mut fd);
            cur_d.copy_from_slice(&fd);
        }
        // Place every wheelset on its rails (irregularity and static deck deflection), and the bogies
        // and car bodies on their wheelsets, so that the run starts close to equilibrium.
        for i in 0..nv {
            let base = i * VEHICLE_SLOTS;
            let mut wz = [0.0f64; 4];
            let mut wy = [0.0f64; 4];
            for ws in 0..4 {
                let xw = x_front(0) - offsets[i][ws];
                let irr = profile.at(xw).map(|r| r * irr_scale(0));
                let dm = self.bridge.eval_rail(&fd, &self.bridge.rail_points(xw));
                wz[ws] = dm.w + dm.theta_x * e_track + irr[0];
                wy[ws] = dm.v - dm.theta_x * h_rail + irr[1];
                let s = base + (FIRST_WHEELSET + ws) * SLOTS;
                xv[s + Z] += wz[ws];
                xv[s + Y] = wy[ws];
                xv[s + ROLL] = (HALF_GAUGE_B_M * irr[2] + dm.theta_x * a0) / a0;
            }
            let lt = m.vehicle.half_wheelbase_m;
            let lcb = m.vehicle.half_bogie_spacing_m;
            let mut bz = [0.0f64; 2];
            let mut by = [0.0f64; 2];
            for b in 0..2 {
                let (f, r) = (2 * b, 2 * b + 1);
                bz[b] = 0.5 * (wz[f] + wz[r]);
                by[b] = 0.5 * (wy[f] + wy[r]);
                let s = base + (1 + b) * SLOTS;
                xv[s + Z] += bz[b];
                xv[s + Y] = by[b];
                xv[s + PITCH] = -(wz[f] - wz[r]) / (2.0 * lt);
                xv[s + YAW] = (wy[f] - wy[r]) / (2.0 * lt);
            }
            xv[base + Z] += 0.5 * (bz[0] + bz[1]);
            xv[base + Y] = 0.5 * (by[0] + by[1]);
            xv[base + PITCH] = -(bz[0] - bz[1]) / (2.0 * lcb);
            xv[base + YAW] = (by[0] - by[1]) / (2.0 * lcb);
        }

        // Filters and peaks.
        let ip = &m.solver.indices;
        let win_s = if speed > 0.0 {
            (ip.wheel_window_m / speed).min(ip.wheel_window_max_s)
        } else {
            ip.wheel_window_max_s
        };
        let win = ((win_s / dt).round() as usize).max(1);
        let mut q_filt: Vec<MovingMean> = (0..nv * 8).map(|_| MovingMean::new(win)).collect();
        let mut p_filt: Vec<MovingMean> = (0..nv * 8).map(|_| MovingMean::new(win)).collect();
        for f in &mut p_filt {
            for _ in 0..win {
                f.push(p0);
            }
        }
        let mut body_filt: Vec<Butterworth4> = (0..nv * 4)
            .map(|_| Butterworth4::new(ip.body_lowpass_hz, dt))
            .collect();
        let lift_steps = ((ip.wheel_lift_min_s / dt).round() as usize).max(1);
        let mut zero_steps = vec![0usize; nv * 8];
        let mut lift_at: Option<WheelEvent> = None;
        let mut body_sq = vec![0.0f64; nv * 2];
        let mut body_n = 0usize;
        const SPERLING_EVERY: usize = 10;
        let mut body_trace = sc.record_body_trace.then(|| BodyTrace {
            points: nv * 2,
            samples_g: Vec::with_capacity((n_steps / BODY_TRACE_EVERY_STEPS + 1) * nv * 2),
        });
        let mut body_raw: Vec<Vec<f64>> = (0..nv * 2)
            .map(|_| Vec::with_capacity(n_steps / SPERLING_EVERY + 2))
            .collect();
        let mut peak_qp: Peak<WheelEvent> = Peak::new();
        let mut peak_q: Peak<WheelEvent> = Peak::new();
        let mut peak_unload: Peak<WheelEvent> = Peak::new();
        let mut peak_body: Peak<BodyEvent> = Peak::new();
        let mut peak_body_v = 0.0f64;
        let mut peak_defl = Peak::<usize>::new();
        let mut peak_deck_v = 0.0f64;
        let mut peak_deck_l = 0.0f64;
        let mut wheel_lift = false;
        let mut max_rel_lat = 0.0f64;
        let every = m.solver.indices.history_every_steps;
        let mut hist = if sc.record_history {
            let cap = n_steps / every + 2;
            let mut h = History::default();
            h.t_s.reserve(cap);
            h.ground_lat_gal.reserve(cap);
            h.ground_vert_gal.reserve(cap);
            h.max_qp.reserve(cap);
            h.max_lateral_force_kn.reserve(cap);
            h.min_wheel_load_kn.reserve(cap);
            h.max_body_lat_acc_g.reserve(cap);
            h.max_midspan_deflection_mm.reserve(cap);
            Some(h)
        } else {
            None
        };
        let mid_rows: Vec<usize> = (0..self.bridge.span_count())
            .map(|s| self.bridge.midspan_row(s))
            .collect();
        let mut cur_defl = 0.0f64;

        let mut active = 0..0;
        let wall = Instant::now();
        let zhai = Zhai {
            dt,
            psi: integ.psi,
            phi: integ.phi,
        };
        let zhai_bridge = Zhai {
            dt: dt * sub as f64,
            ..zhai
        };
        let floor = self.layout.floor_below_body_cg_m;
        let lc = m.vehicle.half_bogie_spacing_m;
        // Step k evaluates forces at time t_start + k·dt; k = 0 is the initial state.
        for k in 0..=n_steps {
            let t = t_start + dt * k as f64;
            if k > 0 {
                zhai.predict(&mut xv, &mut vv, &av, &av_prev, k == 1);
                if t < t_relax {
                    vv.iter_mut().for_each(|v| *v *= relax_keep);
                }
            }
            let macro_step = k % sub == 0;
            if flexible {
                if macro_step {
                    if k > 0 {
                        zhai_bridge.predict(&mut q, &mut qd, &qa, &qa_prev, k == sub);
                    }
                    // Only the spans under the train until the next bridge update are needed.
                    let x_ahead = x_front(k) + speed * dt * sub as f64 + 1.0;
                    let x_behind = x_front(k) - ltr - 1.0;
                    active = if x_ahead < 0.0 || x_behind >= lb {
                        0..0
                    } else {
                        self.bridge
                            .span_rows(self.bridge.span_at(x_behind), self.bridge.span_at(x_ahead))
                    };
                    self.bridge
                        .modal_to_fields([&q, &qd], [&mut fd, &mut fv], active.clone());
                    for r in active.clone() {
                        cur_d[r] = fd[r];
                        cur_v[r] = fv[r];
                    }
                } else {
                    let tau = dt * (k % sub) as f64;
                    for r in active.clone() {
                        cur_d[r] = fd[r] + tau * (fv[r] + 0.5 * tau * fa[r]);
                        cur_v[r] = fv[r] + tau * fa[r];
                    }
                }
            }
            let xf = x_front(k);
            let ramp = irr_scale(k);
            let counting = t >= t_count;
            if counting {
                body_n += 1;
            }
            let agy = ag_y[k];
            let agz = ag_z[k];
            let mut step_max_qp = 0.0f64;
            let mut step_max_q = 0.0f64;
            let mut step_min_p = f64::INFINITY;
            let mut step_max_body = 0.0f64;
            for i in 0..nv {
                let base = i * VEHICLE_SLOTS;
                let x = &xv[base..base + VEHICLE_SLOTS];
                let v = &vv[base..base + VEHICLE_SLOTS];
                force.iter_mut().for_each(|f| *f = 0.0);
                self.layout.suspension_forces(x, v, &mut force);
                self.layout.nonlinear_forces(
                    x,
                    v,
                    &mut mx_state[i * n_mx..(i + 1) * n_mx],
                    dt,
                    speed / r0,
                    &mut force,
                );
                for ws in 0..4 {
                    let wb = FIRST_WHEELSET + ws;
                    let (xs, vs) = (body(x, wb), body(v, wb));
                    let xw = xf - offsets[i][ws];
                    let irr = profile.at(xw).map(|r| r * ramp);
                    let rp = self.bridge.rail_points(xw);
                    let on_bridge = flexible && self.bridge.on_bridge(&rp);
                    let (dm, dv) = if on_bridge {
                        (
                            self.bridge.eval_rail(&cur_d, &rp),
                            self.bridge.eval_rail(&cur_v, &rp),
                        )
                    } else {
                        Default::default()
                    };
                    let y_track = dm.v - dm.theta_x * h_rail + irr[1];
                    if counting {
                        max_rel_lat = max_rel_lat.max((xs[Y] - y_track).abs());
                    }
                    let ydot_rail = dv.v - dv.theta_x * h_rail;
                    let mut ws_load = [0.0f64; 3];
                    for (si, (side, side_name)) in SIDES.iter().enumerate() {
                        let side = *side;
                        let e_r = e_track + side * a0;
                        let z_rail =
                            dm.w + dm.theta_x * e_r + irr[0] + side * HALF_GAUGE_B_M * irr[2];
                        let z_wheel = xs[Z] + xs[ROLL] * side * a0;
                        // Contact geometry of this wheel at the wheelset's displacement relative to
                        // the track (the right wheel at u is the left wheel at −u).
                        let u_rel = xs[Y] - y_track;
                        let cg = table.left_at(side * u_rel);
                        let delta = z_rail + cg.lift_m - z_wheel;
                        let wheel = i * 8 + ws * 2 + si;
                        if delta.is_nan() || delta >= delta_limit {
                            return Err(SimError::Diverged {
                                t_s: t,
                                location: format!(
                                    "vehicle {}, wheelset {}, {side_name} wheel",
                                    i + 1,
                                    ws + 1
                                ),
                                what: format!(
                                    "contact compression {delta:.3e} m (static {:.3e} m)",
                                    delta_limit / 50.0
                                ),
                            });
                        }
                        // Normal force along the contact normal: the normal approach is the vertical
                        // approach × cos γ; its lateral component −side·N·sin γ is the gravitational
                        // stiffness on the tread and the flange force at the flange.
                        let (n, n13) = hertz_force_and_cbrt(delta * cg.cos_g, cg.hertz_g);
                        let n23 = n13 * n13;
                        let dy = xs[Y] - (y_track + side * 0.5 * irr[3]);
                        let f_fl = flange_force(
                            side,
                            dy,
                            u_backstop,
                            con.flange_backstop_stiffness_n_per_m,
                        );
                        let rate_y = (vs[Y] - ydot_rail) - speed * xs[YAW];
                        let rate_x = -(speed * (cg.r_m - r_roll) / r_roll + side * a0 * vs[YAW]);
                        // Spin creepage φ = ψ̇/V − side·sin γ/r₀ (only while rolling).
                        let spin = if spin_on {
                            vs[YAW] * inv_speed - side * cg.sin_g / r0
                        } else {
                            0.0
                        };
                        let fc = creep_up.step(
                            &mut creep[wheel],
                            [rate_x, rate_y],
                            n,
                            cg.f_unit[0] * n23,
                            cg.f_unit[1] * n23,
                            -cg.f_unit[2] * n * spin,
                        );
                        let fy = fc[1] + f_fl - side * n * cg.sin_g;
                        let fz = n * cg.cos_g;
                        apply_force(
                            body_mut(&mut force, wb),
                            &[0.0, side * a0, -r0],
                            &[fc[0], fy, fz],
                        );
                        // The wheelset's load on the deck, summed over both wheels.
                        ws_load[0] -= fz;
                        ws_load[1] -= fy;
                        ws_load[2] += -fz * e_r + fy * h_rail;
                        // Indices of this wheel.
                        if n <= 0.0 {
                            zero_steps[wheel] += 1;
                        } else {
                            zero_steps[wheel] = 0;
                        }
                        let qf = q_filt[wheel].push(fy);
                        let pf = p_filt[wheel].push(fz);
                        let ev = || WheelEvent {
                            vehicle: i + 1,
                            wheelset: ws + 1,
                            side: side_name,
                            t_s: t,
                            x_m: xw,
                        };
                        if !counting {
                            continue;
                        }
                        let unload = (p0 - pf) / p0;
                        peak_unload.offer(unload, ev);
                        peak_q.offer(qf.abs() / 1000.0, ev);
                        step_max_q = step_max_q.max(qf.abs());
                        step_min_p = step_min_p.min(pf);
                        if zero_steps[wheel] >= lift_steps && !wheel_lift {
                            wheel_lift = true;
                            lift_at = Some(ev());
                        }
                        if pf > 0.05 * p0 {
                            let qp = qf.abs() / pf;
                            peak_qp.offer(qp, ev);
                            step_max_qp = step_max_qp.max(qp);
                        }
                    }
                    if on_bridge {
                        self.bridge
                            .add_rail_load(&mut loads, &rp, ws_load[0], ws_load[1], ws_load[2]);
                    }
                }
                // Accelerations: M⁻¹F, gravity and the ground-motion inertia load.
                let a = &mut av_prev[base..base + VEHICLE_SLOTS];
                let mut finite = true;
                for j in 0..VEHICLE_SLOTS {
                    let mut acc = force[j] * self.layout.inv_mass[j];
                    let slot = j % SLOTS;
                    if slot == Y {
                        acc -= agy;
                    } else if slot == Z {
                        acc -= GRAVITY_M_PER_S2 + agz;
                    }
                    finite &= acc.is_finite();
                    a[j] = acc;
                }
                if !finite || x.iter().any(|d| d.abs() > 1.0) {
                    return Err(SimError::Diverged {
                        t_s: t,
                        location: format!("vehicle {}", i + 1),
                        what: "non-finite acceleration or displacement beyond 1 m / 1 rad".into(),
                    });
                }
                // Car-body floor accelerations above the bogie centres (absolute).
                for (pi, (rx, name)) in [(lc, "front"), (-lc, "rear")].iter().enumerate() {
                    let ay = a[Y] + a[YAW] * rx + a[ROLL] * floor + agy;
                    let az = a[Z] - a[PITCH] * rx + agz;
                    let ay_f = body_filt[i * 4 + pi].push(ay);
                    let fy = ay_f.abs() / GRAVITY_M_PER_S2;
                    let fz = body_filt[i * 4 + 2 + pi].push(az).abs() / GRAVITY_M_PER_S2;
                    if !counting {
                        continue;
                    }
                    body_sq[i * 2 + pi] += ay_f * ay_f;
                    if k % SPERLING_EVERY == 0 {
                        body_raw[i * 2 + pi].push(ay);
                    }
                    if let Some(tr) = body_trace.as_mut()
                        && k % BODY_TRACE_EVERY_STEPS == 0
                    {
                        tr.samples_g.push((ay_f / GRAVITY_M_PER_S2) as f32);
                    }
                    peak_body.offer(fy, || BodyEvent {
                        vehicle: i + 1,
                        point: name,
                        t_s: t,
                    });
                    peak_body_v = peak_body_v.max(fz);
                    step_max_body = step_max_body.max(fy);
                }
            }
            // The new accelerations were written into `av_prev`; rotate the buffers.
            std::mem::swap(&mut av, &mut av_prev);
            if flexible && macro_step {
                let scale = if k == 0 { 1.0 } else { 1.0 / sub as f64 };
                loads.iter_mut().for_each(|l| *l *= scale);
                self.bridge.field_to_modal(&loads, &mut fmod);
                loads.iter_mut().for_each(|l| *l = 0.0);
                std::mem::swap(&mut qa, &mut qa_prev);
                for n in 0..nm {
                    qa[n] = fmod[n]
                        - 2.0 * zeta * omega[n] * qd[n]
                        - omega[n] * omega[n] * q[n]
                        - gam_y[n] * agy
                        - gam_z[n] * agz;
                    if !qa[n].is_finite() {
                        return Err(SimError::Diverged {
                            t_s: t,
                            location: format!(
                                "bridge mode {} ({:.2} Hz)",
                                n + 1,
                                omega[n] / (2.0 * std::f64::consts::PI)
                            ),
                            what: "non-finite modal acceleration".into(),
                        });
                    }
                }
                if k == 0 {
                    qa_prev.copy_from_slice(&qa);
                }
                self.bridge
                    .modal_to_fields([&qa], [&mut fa], active.clone());
                cur_defl = 0.0;
                for (s, &r) in mid_rows.iter().enumerate() {
                    let w = -self.bridge.modal_row(&q, r);
                    cur_defl = cur_defl.max(w);
                    peak_defl.offer(w * 1000.0, || s + 1);
                    let av = self.bridge.modal_row(&qa, r);
                    let al = self.bridge.modal_row(&qa, r + 2);
                    peak_deck_v = peak_deck_v.max((av + agz).abs());
                    peak_deck_l = peak_deck_l.max((al + agy).abs());
                }
            }
            if let Some(h) = hist.as_mut()
                && k % every == 0
            {
                h.t_s.push(t);
                h.ground_lat_gal.push(agy / GAL_IN_M_PER_S2);
                h.ground_vert_gal.push(agz / GAL_IN_M_PER_S2);
                h.max_qp.push(step_max_qp);
                h.max_lateral_force_kn.push(step_max_q / 1000.0);
                h.min_wheel_load_kn.push(step_min_p / 1000.0);
                h.max_body_lat_acc_g.push(step_max_body);
                h.max_midspan_deflection_mm.push(cur_defl * 1000.0);
            }
        }
        let wall_s = wall.elapsed().as_secs_f64();
        let mut worst = 0usize;
        let mut body_lat_acc_rms_ms2 = 0.0f64;
        for (j, sq) in body_sq.iter().enumerate() {
            let rms = (sq / body_n.max(1) as f64).sqrt();
            if rms > body_lat_acc_rms_ms2 {
                body_lat_acc_rms_ms2 = rms;
                worst = j;
            }
        }
        let sperling_lateral = sperling_lateral(&body_raw[worst], dt * SPERLING_EVERY as f64);
        Ok(RunResult {
            max_qp: peak_qp.value,
            max_qp_at: peak_qp.at,
            max_lateral_force_kn: peak_q.value,
            max_lateral_force_at: peak_q.at,
            max_body_lat_acc_g: peak_body.value,
            max_body_lat_acc_at: peak_body.at,
            max_body_vert_acc_g: peak_body_v,
            max_unloading_ratio: peak_unload.value,
            max_unloading_at: peak_unload.at,
            wheel_lift,
            wheel_lift_at: lift_at,
            body_lat_acc_rms_ms2,
            sperling_lateral,
            settle_s: t_count - t_start,
            max_wheel_rail_lateral_mm: max_rel_lat * 1000.0,
            max_midspan_deflection_mm: peak_defl.value,
            max_midspan_deflection_span: peak_defl.at.unwrap_or(0),
            max_deck_vert_acc_m_s2: peak_deck_v,
            max_deck_lat_acc_m_s2: peak_deck_l,
            static_wheel_load_kn: p0 / 1000.0,
            steps: n_steps as u64,
            dt_s: dt,
            t_start_s: t_start,
            t_end_s: t_start + dt * n_steps as f64,
            entry_time_s: t_entry,
            bridge_modes: nm,
            wall_s,
            history: hist,
            body_trace,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The run compiled for the machine (AVX2 where the CPU has it) gives the bits of the baseline
    /// build, on a moving train over the flexible bridge under a quake: the dispatch must not make a
    /// result depend on the machine. (On a CPU without AVX2 both are the baseline build. The field
    /// transform dispatches on its own inside both; its two copies are compared in bridge.rs.)
    #[test]
    fn the_dispatched_run_has_the_bits_of_the_baseline_build() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/model");
        let mut model = Model::load(&dir).expect("the shipped model loads");
        model.solver.train.vehicles = 2;
        let sim = Simulator::new(&model).expect("the shipped model builds");
        let ground = crate::sim::cli::resolve_ground(&model, "synthetic:hard", None)
            .expect("a synthetic motion");
        let sc = Scenario {
            speed_kmh: 250.0,
            pga_gal: 150.0,
            ground,
            entry_time_s: Some(3.0),
            irregularity_seed: 3,
            duration_s: Some(1.5),
            record_window_s: None,
            record_history: false,
            record_body_trace: false,
        };
        let baseline = sim.run_body(&sc).expect("the baseline run");
        let dispatched = sim.run(&sc).expect("the dispatched run");
        assert_eq!(baseline.digest_words(), dispatched.digest_words());
        assert!(baseline.max_qp > 0.0 && baseline.steps > 1000);
    }
}
