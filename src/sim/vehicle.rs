//! The 31-DOF vehicle: a car body and two bogies (lateral, bounce, roll, pitch, yaw) and four wheelsets
//! (lateral, bounce, roll, yaw), joined by primary and secondary springs and dampers in three
//! directions at their lever arms and heights (model.md §1).
//!
//! Coordinates are small displacements of each body's centre of gravity in the track frame (x forward,
//! y left, z up) with rotations φ (roll, about x), θ (pitch, about y), ψ (yaw, about z). The mass
//! matrix is diagonal in these coordinates, which Zhai's explicit method exploits. Each body has five
//! slots `[y, z, φ, θ, ψ]`; a wheelset's pitch slot (its spin) is locked.

use serde::{Deserialize, Serialize};

use super::config::{non_negative, positive};
use super::{GRAVITY_M_PER_S2, SimError};

/// Bodies per vehicle: car body, 2 bogies, 4 wheelsets.
pub const BODIES: usize = 7;
/// Slots per body.
pub const SLOTS: usize = 5;
/// State slots per vehicle.
pub const VEHICLE_SLOTS: usize = BODIES * SLOTS;
/// Real degrees of freedom per vehicle (wheelset pitch is not one).
pub const VEHICLE_DOF: usize = 31;
/// Slot index of lateral displacement.
pub const Y: usize = 0;
/// Slot index of vertical displacement.
pub const Z: usize = 1;
/// Slot index of roll.
pub const ROLL: usize = 2;
/// Slot index of pitch.
pub const PITCH: usize = 3;
/// Slot index of yaw.
pub const YAW: usize = 4;
/// Index of the first wheelset body.
pub const FIRST_WHEELSET: usize = 3;

/// Vehicle parameters (`vehicle.toml`). Every value carries its source in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Which published set these values stand in for, shown in reports.
    pub parameter_set: String,
    /// Car body mass, kg.
    pub car_body_mass_kg: f64,
    /// Bogie frame mass, kg.
    pub bogie_mass_kg: f64,
    /// Wheelset mass, kg.
    pub wheelset_mass_kg: f64,
    /// Car body roll inertia, kg·m².
    pub car_body_roll_inertia_kg_m2: f64,
    /// Car body pitch inertia, kg·m².
    pub car_body_pitch_inertia_kg_m2: f64,
    /// Car body yaw inertia, kg·m².
    pub car_body_yaw_inertia_kg_m2: f64,
    /// Bogie roll inertia, kg·m².
    pub bogie_roll_inertia_kg_m2: f64,
    /// Bogie pitch inertia, kg·m².
    pub bogie_pitch_inertia_kg_m2: f64,
    /// Bogie yaw inertia, kg·m².
    pub bogie_yaw_inertia_kg_m2: f64,
    /// Wheelset roll inertia, kg·m².
    pub wheelset_roll_inertia_kg_m2: f64,
    /// Wheelset yaw inertia, kg·m².
    pub wheelset_yaw_inertia_kg_m2: f64,
    /// Wheelset spin (axle) inertia, kg·m², for the gyroscopic roll–yaw coupling.
    pub wheelset_spin_inertia_kg_m2: f64,
    /// Primary longitudinal stiffness per axle box, N/m.
    pub primary_longitudinal_stiffness_n_per_m: f64,
    /// Primary lateral stiffness per axle box, N/m.
    pub primary_lateral_stiffness_n_per_m: f64,
    /// Primary vertical stiffness per axle box, N/m.
    pub primary_vertical_stiffness_n_per_m: f64,
    /// Primary lateral damping per axle box, N·s/m.
    pub primary_lateral_damping_n_s_per_m: f64,
    /// Primary vertical damping per axle box, N·s/m.
    pub primary_vertical_damping_n_s_per_m: f64,
    /// Secondary longitudinal stiffness per air spring, N/m.
    pub secondary_longitudinal_stiffness_n_per_m: f64,
    /// Secondary lateral stiffness per air spring, N/m.
    pub secondary_lateral_stiffness_n_per_m: f64,
    /// Secondary vertical stiffness per air spring, N/m.
    pub secondary_vertical_stiffness_n_per_m: f64,
    /// Secondary vertical damping per side, N·s/m.
    pub secondary_vertical_damping_n_s_per_m: f64,
    /// Secondary lateral damper (one per bogie): damping below the knee velocity, N·s/m.
    pub secondary_lateral_damper_low_speed_damping_n_s_per_m: f64,
    /// Secondary lateral damper: knee velocity of the bilinear curve, m/s.
    pub secondary_lateral_damper_knee_velocity_m_per_s: f64,
    /// Secondary lateral damper: damping above the knee velocity, N·s/m.
    pub secondary_lateral_damper_high_speed_damping_n_s_per_m: f64,
    /// Secondary lateral damper: series stiffness of the Maxwell element, N/m.
    pub secondary_lateral_damper_series_stiffness_n_per_m: f64,
    /// Yaw damper (one per side per bogie): damping below the blow-off velocity, N·s/m.
    pub yaw_damper_low_speed_damping_n_s_per_m: f64,
    /// Yaw damper: blow-off (knee) velocity, m/s.
    pub yaw_damper_knee_velocity_m_per_s: f64,
    /// Yaw damper: damping above the blow-off velocity, N·s/m.
    pub yaw_damper_high_speed_damping_n_s_per_m: f64,
    /// Yaw damper: series stiffness of the Maxwell element, N/m.
    pub yaw_damper_series_stiffness_n_per_m: f64,
    /// Lateral bump stop (one per bogie, car body to bogie): free gap, m.
    pub lateral_bump_stop_clearance_m: f64,
    /// Lateral bump stop: relative displacements of the force–deflection points, m (ascending).
    pub lateral_bump_stop_displacement_m: Vec<f64>,
    /// Lateral bump stop: forces at those points, N (ascending).
    pub lateral_bump_stop_force_n: Vec<f64>,
    /// Anti-roll bar (one per bogie): moment per relative car-body–bogie roll, N·m/rad.
    pub anti_roll_bar_stiffness_n_m_per_rad: f64,
    /// Half distance between bogie centres, m.
    pub half_bogie_spacing_m: f64,
    /// Half wheelbase, m.
    pub half_wheelbase_m: f64,
    /// Nominal rolling radius, m.
    pub wheel_radius_m: f64,
    /// Half lateral distance of the wheel–rail contact points, m.
    pub half_contact_span_m: f64,
    /// Half lateral span of the primary springs, m.
    pub half_primary_span_m: f64,
    /// Half lateral span of the secondary springs, m.
    pub half_secondary_span_m: f64,
    /// Half lateral span of the yaw dampers, m.
    pub half_yaw_damper_span_m: f64,
    /// Height of the car-body CG above the secondary suspension, m.
    pub body_cg_above_secondary_m: f64,
    /// Height of the secondary suspension above the bogie CG, m.
    pub secondary_above_bogie_cg_m: f64,
    /// Height of the bogie CG above the wheelset centre, m.
    pub bogie_cg_above_wheelset_m: f64,
    /// Depth of the floor (acceleration measuring point) below the car-body CG, m.
    pub floor_below_body_cg_m: f64,
    /// Distance between the centres of consecutive cars, m.
    pub car_length_m: f64,
}

impl VehicleParams {
    /// Checks every value (masses and stiffnesses must be positive, dampers non-negative, geometry
    /// consistent).
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        let pos = [
            ("car_body_mass_kg", self.car_body_mass_kg),
            ("bogie_mass_kg", self.bogie_mass_kg),
            ("wheelset_mass_kg", self.wheelset_mass_kg),
            (
                "car_body_roll_inertia_kg_m2",
                self.car_body_roll_inertia_kg_m2,
            ),
            (
                "car_body_pitch_inertia_kg_m2",
                self.car_body_pitch_inertia_kg_m2,
            ),
            (
                "car_body_yaw_inertia_kg_m2",
                self.car_body_yaw_inertia_kg_m2,
            ),
            ("bogie_roll_inertia_kg_m2", self.bogie_roll_inertia_kg_m2),
            ("bogie_pitch_inertia_kg_m2", self.bogie_pitch_inertia_kg_m2),
            ("bogie_yaw_inertia_kg_m2", self.bogie_yaw_inertia_kg_m2),
            (
                "wheelset_roll_inertia_kg_m2",
                self.wheelset_roll_inertia_kg_m2,
            ),
            (
                "wheelset_yaw_inertia_kg_m2",
                self.wheelset_yaw_inertia_kg_m2,
            ),
            (
                "wheelset_spin_inertia_kg_m2",
                self.wheelset_spin_inertia_kg_m2,
            ),
            (
                "secondary_lateral_damper_series_stiffness_n_per_m",
                self.secondary_lateral_damper_series_stiffness_n_per_m,
            ),
            (
                "secondary_lateral_damper_knee_velocity_m_per_s",
                self.secondary_lateral_damper_knee_velocity_m_per_s,
            ),
            (
                "yaw_damper_series_stiffness_n_per_m",
                self.yaw_damper_series_stiffness_n_per_m,
            ),
            (
                "yaw_damper_knee_velocity_m_per_s",
                self.yaw_damper_knee_velocity_m_per_s,
            ),
            (
                "lateral_bump_stop_clearance_m",
                self.lateral_bump_stop_clearance_m,
            ),
            (
                "primary_longitudinal_stiffness_n_per_m",
                self.primary_longitudinal_stiffness_n_per_m,
            ),
            (
                "primary_lateral_stiffness_n_per_m",
                self.primary_lateral_stiffness_n_per_m,
            ),
            (
                "primary_vertical_stiffness_n_per_m",
                self.primary_vertical_stiffness_n_per_m,
            ),
            (
                "secondary_longitudinal_stiffness_n_per_m",
                self.secondary_longitudinal_stiffness_n_per_m,
            ),
            (
                "secondary_lateral_stiffness_n_per_m",
                self.secondary_lateral_stiffness_n_per_m,
            ),
            (
                "secondary_vertical_stiffness_n_per_m",
                self.secondary_vertical_stiffness_n_per_m,
            ),
            ("half_bogie_spacing_m", self.half_bogie_spacing_m),
            ("half_wheelbase_m", self.half_wheelbase_m),
            ("wheel_radius_m", self.wheel_radius_m),
            ("half_contact_span_m", self.half_contact_span_m),
            ("half_primary_span_m", self.half_primary_span_m),
            ("half_secondary_span_m", self.half_secondary_span_m),
            ("car_length_m", self.car_length_m),
        ];
        for (k, v) in pos {
            positive(file, k, v)?;
        }
        let nonneg = [
            (
                "primary_lateral_damping_n_s_per_m",
                self.primary_lateral_damping_n_s_per_m,
            ),
            (
                "primary_vertical_damping_n_s_per_m",
                self.primary_vertical_damping_n_s_per_m,
            ),
            (
                "secondary_vertical_damping_n_s_per_m",
                self.secondary_vertical_damping_n_s_per_m,
            ),
            (
                "secondary_lateral_damper_low_speed_damping_n_s_per_m",
                self.secondary_lateral_damper_low_speed_damping_n_s_per_m,
            ),
            (
                "secondary_lateral_damper_high_speed_damping_n_s_per_m",
                self.secondary_lateral_damper_high_speed_damping_n_s_per_m,
            ),
            (
                "yaw_damper_low_speed_damping_n_s_per_m",
                self.yaw_damper_low_speed_damping_n_s_per_m,
            ),
            (
                "yaw_damper_high_speed_damping_n_s_per_m",
                self.yaw_damper_high_speed_damping_n_s_per_m,
            ),
            (
                "anti_roll_bar_stiffness_n_m_per_rad",
                self.anti_roll_bar_stiffness_n_m_per_rad,
            ),
            ("half_yaw_damper_span_m", self.half_yaw_damper_span_m),
            ("body_cg_above_secondary_m", self.body_cg_above_secondary_m),
            (
                "secondary_above_bogie_cg_m",
                self.secondary_above_bogie_cg_m,
            ),
            ("bogie_cg_above_wheelset_m", self.bogie_cg_above_wheelset_m),
            ("floor_below_body_cg_m", self.floor_below_body_cg_m),
        ];
        for (k, v) in nonneg {
            non_negative(file, k, v)?;
        }
        let (bx, bf) = (
            &self.lateral_bump_stop_displacement_m,
            &self.lateral_bump_stop_force_n,
        );
        if bx.len() != bf.len() || bx.is_empty() {
            return Err(SimError::config(
                file,
                "lateral_bump_stop_force_n",
                format!("{} values", bf.len()),
                &format!(
                    "needs one force per lateral_bump_stop_displacement_m point ({}), at least one",
                    bx.len()
                ),
            ));
        }
        let mut prev = (self.lateral_bump_stop_clearance_m, 0.0);
        for (i, (&x, &f)) in bx.iter().zip(bf.iter()).enumerate() {
            if !(x.is_finite() && f.is_finite() && x > prev.0 && f > prev.1) {
                return Err(SimError::config(
                    file,
                    &format!("lateral_bump_stop_displacement_m[{i}]"),
                    x,
                    "points must rise strictly in displacement (beyond the clearance) and in force",
                ));
            }
            prev = (x, f);
        }
        if self.half_wheelbase_m >= self.half_bogie_spacing_m {
            return Err(SimError::config(
                file,
                "half_wheelbase_m",
                self.half_wheelbase_m,
                "must be smaller than half_bogie_spacing_m",
            ));
        }
        if self.car_length_m < 2.0 * (self.half_bogie_spacing_m + self.half_wheelbase_m) {
            return Err(SimError::config(
                file,
                "car_length_m",
                self.car_length_m,
                "must be at least the distance between the outer axles of one car",
            ));
        }
        Ok(())
    }

    /// Static load of one wheel, N: (M_c/8 + M_t/4 + M_w/2)·g (model.md §1.7).
    pub fn static_wheel_load_n(&self) -> f64 {
        (self.car_body_mass_kg / 8.0 + self.bogie_mass_kg / 4.0 + self.wheelset_mass_kg / 2.0)
            * GRAVITY_M_PER_S2
    }

    /// Distance from a car's front axle to its rear axle, m.
    pub fn axle_span_m(&self) -> f64 {
        2.0 * (self.half_bogie_spacing_m + self.half_wheelbase_m)
    }
}

/// A spring–damper set between a point of body `a` and a point of body `b` (offsets from each CG).
#[derive(Debug, Clone, Copy)]
struct Link {
    a: usize,
    ra: [f64; 3],
    b: usize,
    rb: [f64; 3],
    k: [f64; 3],
    c: [f64; 3],
}

/// A bilinear (blow-off) damper force–velocity curve: `low` up to the knee velocity, `high` beyond.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bilinear {
    /// Damping below the knee, N·s/m.
    pub low_n_s_per_m: f64,
    /// Knee (blow-off) velocity, m/s.
    pub knee_m_per_s: f64,
    /// Damping above the knee, N·s/m.
    pub high_n_s_per_m: f64,
}

impl Bilinear {
    /// Damper force at velocity `v_m_s`, N (odd in v).
    pub fn force_n(&self, v_m_s: f64) -> f64 {
        let a = v_m_s.abs();
        let f = if a <= self.knee_m_per_s {
            self.low_n_s_per_m * a
        } else {
            self.low_n_s_per_m * self.knee_m_per_s + self.high_n_s_per_m * (a - self.knee_m_per_s)
        };
        f.copysign(v_m_s)
    }

    /// The inverse: the damper velocity that carries force `f_n`, m/s. A zero damping means no
    /// damper (the element carries no force), so the velocity is then 0 and the spring relaxes
    /// through the caller's state reset instead.
    #[inline(always)]
    pub fn velocity_m_s(&self, f_n: f64) -> f64 {
        let a = f_n.abs();
        let f_knee = self.low_n_s_per_m * self.knee_m_per_s;
        let v = if a <= f_knee {
            a / self.low_n_s_per_m
        } else {
            self.knee_m_per_s + (a - f_knee) / self.high_n_s_per_m
        };
        v.copysign(f_n)
    }
}

/// A damper in series with a spring (Maxwell element) along one direction between a point of body
/// `a` and a point of body `b`. Its state is the damper elongation u; the force is k_s·(Δ − u) and
/// the damper moves at the velocity that carries it, u̇ = c⁻¹(F) (explicit update, stable while
/// k_s/c_high·Δt ≪ 1, checked with the time step).
#[derive(Debug, Clone, Copy)]
pub struct Maxwell {
    a: usize,
    ra: [f64; 3],
    b: usize,
    rb: [f64; 3],
    dir: usize,
    /// Series stiffness, N/m.
    pub series_stiffness_n_per_m: f64,
    /// The damper's force–velocity curve.
    pub curve: Bilinear,
}

impl Maxwell {
    /// The largest relaxation rate k_s/c of the element, 1/s.
    pub fn relaxation_rate_per_s(&self) -> f64 {
        let c = self.curve.low_n_s_per_m.min(self.curve.high_n_s_per_m);
        if c > 0.0 {
            self.series_stiffness_n_per_m / c
        } else {
            0.0
        }
    }
}

/// The lateral bump stop between car body and bogie: a piecewise-linear force after a free gap.
#[derive(Debug, Clone)]
struct BumpStop {
    /// Relative displacements, m, starting at the clearance (force 0 there).
    x_m: Vec<f64>,
    /// Forces, N.
    f_n: Vec<f64>,
    /// Height of the stop relative to the car-body CG, m.
    body_point: f64,
    /// Height of the stop relative to the bogie CG, m.
    bogie_point: f64,
}

impl BumpStop {
    /// Force for relative displacement `d_m`, N (odd; the last slope continues beyond the table).
    fn force_n(&self, d_m: f64) -> f64 {
        let a = d_m.abs();
        if a <= self.x_m[0] {
            return 0.0;
        }
        let n = self.x_m.len();
        let mut i = 1;
        while i < n - 1 && a > self.x_m[i] {
            i += 1;
        }
        let (x0, x1, f0, f1) = (self.x_m[i - 1], self.x_m[i], self.f_n[i - 1], self.f_n[i]);
        (f0 + (f1 - f0) * (a - x0) / (x1 - x0)).copysign(d_m)
    }

    /// The steepest slope, N/m.
    fn max_slope(&self) -> f64 {
        self.x_m
            .windows(2)
            .zip(self.f_n.windows(2))
            .map(|(x, f)| (f[1] - f[0]) / (x[1] - x[0]))
            .fold(0.0, f64::max)
    }
}

/// The precomputed geometry and inverse masses of one vehicle.
#[derive(Debug, Clone)]
pub struct VehicleLayout {
    links: Vec<Link>,
    /// The Maxwell dampers (yaw dampers, secondary lateral dampers); each carries one state, the
    /// damper's own elongation.
    pub maxwell: Vec<Maxwell>,
    bump_stop: BumpStop,
    anti_roll_n_m_per_rad: f64,
    spin_inertia_kg_m2: f64,
    /// Inverse generalised mass per slot (0 for the locked wheelset pitch).
    pub inv_mass: [f64; VEHICLE_SLOTS],
    /// Longitudinal position of each body relative to the car centre, m (positive forward).
    pub body_x_m: [f64; BODIES],
    /// Static equilibrium on a rigid, smooth track: vertical slot values, m.
    pub static_z_m: [f64; BODIES],
    /// Half contact span, m.
    pub half_contact_span_m: f64,
    /// Rolling radius, m.
    pub wheel_radius_m: f64,
    /// Floor depth below the car-body CG, m.
    pub floor_below_body_cg_m: f64,
}

/// The slots of body `b` (0 car body, 1–2 bogies, 3–6 wheelsets) of a vehicle's state. One bounds
/// check per body: the step loop reads and writes a body's five slots through the array.
#[inline(always)]
pub fn body(x: &[f64], b: usize) -> &[f64; SLOTS] {
    &x.as_chunks::<SLOTS>().0[b]
}

/// The slots of body `b` of a vehicle's state (or force vector), mutable.
#[inline(always)]
pub fn body_mut(x: &mut [f64], b: usize) -> &mut [f64; SLOTS] {
    &mut x.as_chunks_mut::<SLOTS>().0[b]
}

/// Displacement of the point `r` of a body with slots `x` ([`body`]): d = u + θ × r.
#[inline(always)]
pub fn point_motion(x: &[f64; SLOTS], r: &[f64; 3]) -> [f64; 3] {
    let (y, z, roll, pitch, yaw) = (x[Y], x[Z], x[ROLL], x[PITCH], x[YAW]);
    [
        pitch * r[2] - yaw * r[1],
        y + yaw * r[0] - roll * r[2],
        z + roll * r[1] - pitch * r[0],
    ]
}

/// Adds the generalised forces of a force `f` acting at point `r` of a body to its slots `out`
/// ([`body_mut`]).
#[inline(always)]
pub fn apply_force(out: &mut [f64; SLOTS], r: &[f64; 3], f: &[f64; 3]) {
    out[Y] += f[1];
    out[Z] += f[2];
    out[ROLL] += r[1] * f[2] - r[2] * f[1];
    out[PITCH] += r[2] * f[0] - r[0] * f[2];
    out[YAW] += r[0] * f[1] - r[1] * f[0];
}

impl VehicleLayout {
    /// Builds the layout from validated parameters, with the contact compression `hertz_static_m`
    /// of the static wheel load.
    #[allow(clippy::needless_range_loop)] // Body indices are the physics numbering.
    pub fn new(p: &VehicleParams, hertz_static_m: f64) -> VehicleLayout {
        let lc = p.half_bogie_spacing_m;
        let lt = p.half_wheelbase_m;
        let mut body_x_m = [0.0; BODIES];
        body_x_m[1] = lc;
        body_x_m[2] = -lc;
        body_x_m[3] = lc + lt;
        body_x_m[4] = lc - lt;
        body_x_m[5] = -lc + lt;
        body_x_m[6] = -lc - lt;
        let mut links = Vec::new();
        let mut maxwell = Vec::new();
        for bogie in 1..=2 {
            for side in [1.0, -1.0] {
                links.push(Link {
                    a: 0,
                    ra: [
                        body_x_m[bogie],
                        side * p.half_secondary_span_m,
                        -p.body_cg_above_secondary_m,
                    ],
                    b: bogie,
                    rb: [
                        0.0,
                        side * p.half_secondary_span_m,
                        p.secondary_above_bogie_cg_m,
                    ],
                    k: [
                        p.secondary_longitudinal_stiffness_n_per_m,
                        p.secondary_lateral_stiffness_n_per_m,
                        p.secondary_vertical_stiffness_n_per_m,
                    ],
                    c: [0.0, 0.0, p.secondary_vertical_damping_n_s_per_m],
                });
                maxwell.push(Maxwell {
                    a: 0,
                    ra: [
                        body_x_m[bogie],
                        side * p.half_yaw_damper_span_m,
                        -p.body_cg_above_secondary_m,
                    ],
                    b: bogie,
                    rb: [
                        0.0,
                        side * p.half_yaw_damper_span_m,
                        p.secondary_above_bogie_cg_m,
                    ],
                    dir: 0,
                    series_stiffness_n_per_m: p.yaw_damper_series_stiffness_n_per_m,
                    curve: Bilinear {
                        low_n_s_per_m: p.yaw_damper_low_speed_damping_n_s_per_m,
                        knee_m_per_s: p.yaw_damper_knee_velocity_m_per_s,
                        high_n_s_per_m: p.yaw_damper_high_speed_damping_n_s_per_m,
                    },
                });
            }
            maxwell.push(Maxwell {
                a: 0,
                ra: [body_x_m[bogie], 0.0, -p.body_cg_above_secondary_m],
                b: bogie,
                rb: [0.0, 0.0, p.secondary_above_bogie_cg_m],
                dir: 1,
                series_stiffness_n_per_m: p.secondary_lateral_damper_series_stiffness_n_per_m,
                curve: Bilinear {
                    low_n_s_per_m: p.secondary_lateral_damper_low_speed_damping_n_s_per_m,
                    knee_m_per_s: p.secondary_lateral_damper_knee_velocity_m_per_s,
                    high_n_s_per_m: p.secondary_lateral_damper_high_speed_damping_n_s_per_m,
                },
            });
        }
        for ws in 0..4 {
            let bogie = 1 + ws / 2;
            let body = FIRST_WHEELSET + ws;
            let dx = body_x_m[body] - body_x_m[bogie];
            for side in [1.0, -1.0] {
                links.push(Link {
                    a: bogie,
                    ra: [
                        dx,
                        side * p.half_primary_span_m,
                        -p.bogie_cg_above_wheelset_m,
                    ],
                    b: body,
                    rb: [0.0, side * p.half_primary_span_m, 0.0],
                    k: [
                        p.primary_longitudinal_stiffness_n_per_m,
                        p.primary_lateral_stiffness_n_per_m,
                        p.primary_vertical_stiffness_n_per_m,
                    ],
                    c: [
                        0.0,
                        p.primary_lateral_damping_n_s_per_m,
                        p.primary_vertical_damping_n_s_per_m,
                    ],
                });
            }
        }
        let mut inv_mass = [0.0; VEHICLE_SLOTS];
        let bodies = [
            (
                0,
                p.car_body_mass_kg,
                p.car_body_roll_inertia_kg_m2,
                p.car_body_pitch_inertia_kg_m2,
                p.car_body_yaw_inertia_kg_m2,
            ),
            (
                1,
                p.bogie_mass_kg,
                p.bogie_roll_inertia_kg_m2,
                p.bogie_pitch_inertia_kg_m2,
                p.bogie_yaw_inertia_kg_m2,
            ),
            (
                2,
                p.bogie_mass_kg,
                p.bogie_roll_inertia_kg_m2,
                p.bogie_pitch_inertia_kg_m2,
                p.bogie_yaw_inertia_kg_m2,
            ),
        ];
        for (b, m, ix, iy, iz) in bodies {
            let s = b * SLOTS;
            inv_mass[s + Y] = 1.0 / m;
            inv_mass[s + Z] = 1.0 / m;
            inv_mass[s + ROLL] = 1.0 / ix;
            inv_mass[s + PITCH] = 1.0 / iy;
            inv_mass[s + YAW] = 1.0 / iz;
        }
        for ws in 0..4 {
            let s = (FIRST_WHEELSET + ws) * SLOTS;
            inv_mass[s + Y] = 1.0 / p.wheelset_mass_kg;
            inv_mass[s + Z] = 1.0 / p.wheelset_mass_kg;
            inv_mass[s + ROLL] = 1.0 / p.wheelset_roll_inertia_kg_m2;
            inv_mass[s + YAW] = 1.0 / p.wheelset_yaw_inertia_kg_m2;
        }
        // Static equilibrium: each wheel sinks by the Hertz compression, each primary and secondary
        // spring carries its share of the weight above it.
        let g = GRAVITY_M_PER_S2;
        let zw = -hertz_static_m;
        let zt = zw
            - (p.car_body_mass_kg / 8.0 + p.bogie_mass_kg / 4.0) * g
                / p.primary_vertical_stiffness_n_per_m;
        let zc = zt - p.car_body_mass_kg / 4.0 * g / p.secondary_vertical_stiffness_n_per_m;
        let static_z_m = [zc, zt, zt, zw, zw, zw, zw];
        let mut bump_x_m = vec![p.lateral_bump_stop_clearance_m];
        bump_x_m.extend_from_slice(&p.lateral_bump_stop_displacement_m);
        let mut bump_f_n = vec![0.0];
        bump_f_n.extend_from_slice(&p.lateral_bump_stop_force_n);
        VehicleLayout {
            links,
            maxwell,
            bump_stop: BumpStop {
                x_m: bump_x_m,
                f_n: bump_f_n,
                body_point: -p.body_cg_above_secondary_m,
                bogie_point: p.secondary_above_bogie_cg_m,
            },
            anti_roll_n_m_per_rad: p.anti_roll_bar_stiffness_n_m_per_rad,
            spin_inertia_kg_m2: p.wheelset_spin_inertia_kg_m2,
            inv_mass,
            body_x_m,
            static_z_m,
            half_contact_span_m: p.half_contact_span_m,
            wheel_radius_m: p.wheel_radius_m,
            floor_below_body_cg_m: p.floor_below_body_cg_m,
        }
    }

    /// Adds the suspension forces of one vehicle (state slices `x`, `v` of [`VEHICLE_SLOTS`]) to `f`.
    #[inline(always)]
    pub fn suspension_forces(&self, x: &[f64], v: &[f64], f: &mut [f64]) {
        for l in &self.links {
            let da = point_motion(body(x, l.a), &l.ra);
            let db = point_motion(body(x, l.b), &l.rb);
            let va = point_motion(body(v, l.a), &l.ra);
            let vb = point_motion(body(v, l.b), &l.rb);
            let fb = [
                l.k[0] * (da[0] - db[0]) + l.c[0] * (va[0] - vb[0]),
                l.k[1] * (da[1] - db[1]) + l.c[1] * (va[1] - vb[1]),
                l.k[2] * (da[2] - db[2]) + l.c[2] * (va[2] - vb[2]),
            ];
            apply_force(body_mut(f, l.b), &l.rb, &fb);
            apply_force(body_mut(f, l.a), &l.ra, &[-fb[0], -fb[1], -fb[2]]);
        }
    }

    /// Adds the nonlinear suspension forces of one vehicle to `f`: the Maxwell dampers (advancing
    /// their states `mx`, one per [`VehicleLayout::maxwell`] element, by `dt_s`), the lateral bump
    /// stops, the anti-roll bars, and the wheelsets' gyroscopic roll–yaw coupling at spin rate
    /// `spin_rad_s` = V/r₀ (I_x·φ̈ = M_x + I_y·Ω·ψ̇, I_z·ψ̈ = M_z − I_y·Ω·φ̇).
    #[inline(always)]
    pub fn nonlinear_forces(
        &self,
        x: &[f64],
        v: &[f64],
        mx: &mut [f64],
        dt_s: f64,
        spin_rad_s: f64,
        f: &mut [f64],
    ) {
        for (e, u) in self.maxwell.iter().zip(mx.iter_mut()) {
            let d =
                point_motion(body(x, e.a), &e.ra)[e.dir] - point_motion(body(x, e.b), &e.rb)[e.dir];
            let force = e.series_stiffness_n_per_m * (d - *u);
            *u += dt_s * e.curve.velocity_m_s(force);
            let mut fb = [0.0; 3];
            fb[e.dir] = force;
            apply_force(body_mut(f, e.b), &e.rb, &fb);
            fb[e.dir] = -force;
            apply_force(body_mut(f, e.a), &e.ra, &fb);
        }
        let bs = &self.bump_stop;
        for bogie in 1..=2 {
            let sb = bogie * SLOTS;
            let ra = [self.body_x_m[bogie], 0.0, bs.body_point];
            let rb = [0.0, 0.0, bs.bogie_point];
            let d = point_motion(body(x, 0), &ra)[1] - point_motion(body(x, bogie), &rb)[1];
            let force = bs.force_n(d);
            if force != 0.0 {
                apply_force(body_mut(f, bogie), &rb, &[0.0, force, 0.0]);
                apply_force(body_mut(f, 0), &ra, &[0.0, -force, 0.0]);
            }
            let m_roll = self.anti_roll_n_m_per_rad * (x[ROLL] - x[sb + ROLL]);
            f[sb + ROLL] += m_roll;
            f[ROLL] -= m_roll;
        }
        let h = self.spin_inertia_kg_m2 * spin_rad_s;
        for ws in 0..4 {
            let s = (FIRST_WHEELSET + ws) * SLOTS;
            f[s + ROLL] += h * v[s + YAW];
            f[s + YAW] -= h * v[s + ROLL];
        }
    }

    /// Highest rate `k/m` and `c/m` of the suspension seen by any slot, for the time-step check.
    pub fn stiffest_rates(&self) -> (f64, f64) {
        let mut kd = [0.0f64; VEHICLE_SLOTS];
        let mut cd = [0.0f64; VEHICLE_SLOTS];
        for l in &self.links {
            for (body, r) in [(l.a, l.ra), (l.b, l.rb)] {
                let s = body * SLOTS;
                // Diagonal stiffness contributions of each direction at the point.
                for dir in 0..3 {
                    let mut unit = [0.0; 3];
                    unit[dir] = 1.0;
                    let mut g = [0.0; VEHICLE_SLOTS];
                    apply_force(body_mut(&mut g, body), &r, &unit);
                    for i in 0..SLOTS {
                        kd[s + i] += l.k[dir] * g[s + i] * g[s + i];
                        cd[s + i] += l.c[dir] * g[s + i] * g[s + i];
                    }
                }
            }
        }
        let kb = self.bump_stop.max_slope();
        let springs = self
            .maxwell
            .iter()
            .map(|e| (e.a, e.ra, e.b, e.rb, e.dir, e.series_stiffness_n_per_m))
            .chain((1..=2).map(|b| {
                (
                    0,
                    [self.body_x_m[b], 0.0, self.bump_stop.body_point],
                    b,
                    [0.0, 0.0, self.bump_stop.bogie_point],
                    1,
                    kb,
                )
            }));
        for (a, ra, b, rb, dir, k) in springs {
            for (body, r) in [(a, ra), (b, rb)] {
                let s = body * SLOTS;
                let mut unit = [0.0; 3];
                unit[dir] = 1.0;
                let mut g = [0.0; VEHICLE_SLOTS];
                apply_force(body_mut(&mut g, body), &r, &unit);
                for i in 0..SLOTS {
                    kd[s + i] += k * g[s + i] * g[s + i];
                }
            }
        }
        let mut wk = 0.0f64;
        let mut wc = 0.0f64;
        for i in 0..VEHICLE_SLOTS {
            wk = wk.max(kd[i] * self.inv_mass[i]);
            wc = wc.max(cd[i] * self.inv_mass[i]);
        }
        (wk, wc)
    }
}
