//! Linear stability of one vehicle on rigid straight track: the vehicle linearised about its central
//! running position, as a first-order state-space matrix, and its eigenvalues over speed, which give
//! the linear critical (hunting) speed, the hunting frequency and the car-body modes.
//!
//! Degrees of freedom: the car body and both bogie frames with lateral, bounce, roll, pitch and yaw;
//! each wheelset with lateral and yaw (its bounce and roll follow the rigid rails). Primary and
//! secondary suspension are linear springs and dampers at the lever arms and heights of
//! `vehicle.toml`, assembled here independently of [`super::vehicle`] (it is a check of that model).
//! Yaw dampers and the secondary lateral dampers may be Maxwell elements (a damper in series with its
//! stiffness), each adding one internal state. Wheel–rail forces are linear Kalker creep (f11, f22,
//! and optionally the spin terms f23, f33) with the equivalent conicity λ, and the lateral
//! gravitational stiffness from the contact-angle parameter (or given directly).
//!
//! Creepages of a wheelset at speed V (wheel side s = +1 left, −1 right, contact at ±a0):
//! ξx = −s(λy/r0 + a0ψ̇/V), ξy = ẏ/V − ψ, ξsp = ψ̇/V − εy/(a0 r0); Fx = −f11ξx, Fy = −f22ξy − f23ξsp,
//! Mz = f23ξy − f33ξsp (Kalker linear theory, model.md §3.2; the convention of the simulator's engine).
//!
//! A standing car ([`StabilityModel::standing`]) has its wheelsets fixed to the rails (at rest the
//! contact sticks), i.e. the car body and bogies on the primary and secondary suspension: its modes
//! are the car-body modes a standing-car shaker test measures.

use nalgebra::{Complex, DMatrix, DVector, linalg::Schur};

use super::profile::ContactTable;
use super::vehicle::{
    BODIES, FIRST_WHEELSET, PITCH, ROLL, SLOTS, VEHICLE_SLOTS, VehicleParams, Y, YAW, Z,
    apply_force, body, body_mut, point_motion,
};
use super::{Model, SimError};

/// Amplitude of the wheelset's lateral motion at which the contact geometry is linearised, m (the
/// 3 mm of UIC 519's equivalent conicity).
pub const EQUIVALENT_CONICITY_AMPLITUDE_M: f64 = 0.003;

/// A damper, optionally in series with a spring (a Maxwell element).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Maxwell {
    /// Damping coefficient, N·s/m (0 for no damper).
    pub damping_n_s_per_m: f64,
    /// Series stiffness, N/m (`None`: a pure damper, infinitely stiff mounts).
    pub series_stiffness_n_per_m: Option<f64>,
}

impl Maxwell {
    /// A pure viscous damper.
    pub fn pure(damping_n_s_per_m: f64) -> Maxwell {
        Maxwell {
            damping_n_s_per_m,
            series_stiffness_n_per_m: None,
        }
    }
}

/// Everything the linear model needs beyond `vehicle.toml`'s geometry, masses and linear springs.
/// The equivalent conicity and the suspension's series stiffnesses are explicit inputs so that a
/// derived conicity (from real profiles) or a new damper model can be fed in.
#[derive(Debug, Clone, PartialEq)]
pub struct StabilityInputs {
    /// Masses, inertias, stiffnesses, lever arms and heights.
    pub vehicle: VehicleParams,
    /// Equivalent conicity λ.
    pub equivalent_conicity: f64,
    /// Lateral gravitational stiffness of one wheelset, N/m (see [`gravitational_stiffness_n_per_m`]).
    pub gravitational_stiffness_n_per_m: f64,
    /// Contact-angle parameter ε (only enters the spin creepage; 0 without spin creep).
    pub contact_angle_parameter: f64,
    /// Kalker f11 per wheel at the static load, N.
    pub creep_longitudinal_n: f64,
    /// Kalker f22 per wheel at the static load, N.
    pub creep_lateral_n: f64,
    /// Kalker f23 per wheel at the static load, N·m (0: no spin creep).
    pub creep_lateral_spin_n_m: f64,
    /// Kalker f33 per wheel at the static load, N·m² (0: no spin creep).
    pub creep_spin_n_m2: f64,
    /// Yaw damper per side of each bogie (longitudinal, at `half_yaw_damper_span_m`), linearised:
    /// its low-speed (first-stage) damping in series with its mount stiffness.
    pub yaw_damper: Maxwell,
    /// Secondary lateral damper, the total per bogie (lateral, car body to bogie at the secondary
    /// plane), linearised as the yaw damper.
    pub secondary_lateral_damper: Maxwell,
    /// Anti-roll bar per bogie: roll moment per relative car-body–bogie roll, N·m/rad (0: none).
    pub anti_roll_bar_stiffness_n_m_per_rad: f64,
    /// Wheelset spin (axle) inertia for the gyroscopic yaw moment, kg·m² (0: not modelled).
    pub wheelset_spin_inertia_kg_m2: f64,
}

/// Lateral gravitational stiffness of a wheelset, N/m: with contact angles δ = δ0 ± ε·y/a0 the
/// lateral resultant of the two normal forces (each W/2) is −W·ε·y/a0 for small angles
/// [derived; the ε of Wickens' wheelset model, Iwnicki (ed.), Handbook of Railway Vehicle Dynamics,
/// 2006, ch. 7].
pub fn gravitational_stiffness_n_per_m(
    axle_load_n: f64,
    contact_angle_parameter: f64,
    half_contact_span_m: f64,
) -> f64 {
    axle_load_n * contact_angle_parameter / half_contact_span_m
}

impl StabilityInputs {
    /// The inputs of the current model files: the equivalent conicity, contact-angle parameter and
    /// gravitational stiffness of the profile tables (secants over
    /// ±[`EQUIVALENT_CONICITY_AMPLITUDE_M`]), Kalker's f11, f22, f23, f33 of the centred wheelset at
    /// the static wheel load, the Maxwell dampers at their first stage, the anti-roll bar and the
    /// axle spin inertia. The lateral bump stops act only beyond their clearance and do not enter
    /// the linear model.
    pub fn from_model(model: &Model) -> StabilityInputs {
        let v = &model.vehicle;
        let c = &model.track.contact;
        let table = ContactTable::shared(&c.profiles, v.wheel_radius_m);
        let amp = EQUIVALENT_CONICITY_AMPLITUDE_M;
        let p0 = v.static_wheel_load_n();
        let centre = table.left_at(0.0);
        let n23 = p0.powf(2.0 / 3.0);
        // Secant over ±amp of the contact angles: δ_L − δ_R = 2ε·y/a0, and the lateral resultant of
        // the normal forces (N cos δ = P0 on each wheel) −P0·(tan δ_L − tan δ_R).
        let (l, r) = (table.left_at(amp), table.left_at(-amp));
        let (dl, dr) = (l.sin_g.atan2(l.cos_g), r.sin_g.atan2(r.cos_g));
        StabilityInputs {
            vehicle: v.clone(),
            equivalent_conicity: table.equivalent_conicity(amp),
            gravitational_stiffness_n_per_m: p0 * (dl.tan() - dr.tan()) / amp,
            contact_angle_parameter: v.half_contact_span_m * (dl - dr) / (2.0 * amp),
            creep_longitudinal_n: centre.f_unit[0] * n23,
            creep_lateral_n: centre.f_unit[1] * n23,
            creep_lateral_spin_n_m: centre.f_unit[2] * p0,
            creep_spin_n_m2: centre.f_unit[3] * p0.powf(4.0 / 3.0),
            // Small-amplitude linearisation: the first (low-speed) damping stage in series with the
            // mount stiffness.
            yaw_damper: Maxwell {
                damping_n_s_per_m: v.yaw_damper_low_speed_damping_n_s_per_m,
                series_stiffness_n_per_m: Some(v.yaw_damper_series_stiffness_n_per_m),
            },
            secondary_lateral_damper: Maxwell {
                damping_n_s_per_m: v.secondary_lateral_damper_low_speed_damping_n_s_per_m,
                series_stiffness_n_per_m: Some(v.secondary_lateral_damper_series_stiffness_n_per_m),
            },
            anti_roll_bar_stiffness_n_m_per_rad: v.anti_roll_bar_stiffness_n_m_per_rad,
            wheelset_spin_inertia_kg_m2: v.wheelset_spin_inertia_kg_m2,
        }
    }

    /// Checks the inputs the vehicle file does not check.
    pub fn validate(&self) -> Result<(), SimError> {
        let f = "stability inputs";
        self.vehicle.validate(super::config::VEHICLE_FILE)?;
        let finite_nonneg = [
            ("equivalent_conicity", self.equivalent_conicity),
            (
                "gravitational_stiffness_n_per_m",
                self.gravitational_stiffness_n_per_m,
            ),
            ("creep_lateral_spin_n_m", self.creep_lateral_spin_n_m),
            ("creep_spin_n_m2", self.creep_spin_n_m2),
            (
                "anti_roll_bar_stiffness_n_m_per_rad",
                self.anti_roll_bar_stiffness_n_m_per_rad,
            ),
            (
                "wheelset_spin_inertia_kg_m2",
                self.wheelset_spin_inertia_kg_m2,
            ),
            ("yaw_damper", self.yaw_damper.damping_n_s_per_m),
            (
                "secondary_lateral_damper",
                self.secondary_lateral_damper.damping_n_s_per_m,
            ),
        ];
        for (k, v) in finite_nonneg {
            super::config::non_negative(f, k, v)?;
        }
        super::config::positive(f, "creep_longitudinal_n", self.creep_longitudinal_n)?;
        super::config::positive(f, "creep_lateral_n", self.creep_lateral_n)?;
        if !self.contact_angle_parameter.is_finite() {
            return Err(SimError::config(
                f,
                "contact_angle_parameter",
                self.contact_angle_parameter,
                "must be finite",
            ));
        }
        for (k, m) in [
            ("yaw_damper", self.yaw_damper),
            ("secondary_lateral_damper", self.secondary_lateral_damper),
        ] {
            if let Some(ks) = m.series_stiffness_n_per_m {
                super::config::positive(f, &format!("{k}.series_stiffness_n_per_m"), ks)?;
            }
        }
        Ok(())
    }
}

/// One eigenvalue of the state matrix with its frequency and damping ratio.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eigen {
    /// The eigenvalue, 1/s.
    pub lambda: Complex<f64>,
    /// Damped frequency |Im λ|/2π, Hz.
    pub freq_hz: f64,
    /// Damping ratio −Re λ/|λ|.
    pub damping_ratio: f64,
}

impl Eigen {
    fn new(lambda: Complex<f64>) -> Eigen {
        let n = lambda.norm();
        Eigen {
            lambda,
            freq_hz: lambda.im.abs() / (2.0 * std::f64::consts::PI),
            damping_ratio: if n > 0.0 { -lambda.re / n } else { 0.0 },
        }
    }
}

/// A car-body mode, identified by the car body's share of the mode's kinetic energy.
#[derive(Debug, Clone, PartialEq)]
pub struct CarBodyMode {
    /// `lower_sway`, `upper_sway`, `yaw`, `bounce` or `pitch`.
    pub kind: &'static str,
    /// Damped natural frequency, Hz.
    pub freq_hz: f64,
    /// Damping ratio.
    pub damping_ratio: f64,
    /// The car body's share of the mode's kinetic energy.
    pub car_body_energy_share: f64,
}

/// The linear critical speed and what goes unstable there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CriticalSpeed {
    /// Lowest speed at which an eigenvalue's real part reaches zero, km/h (`None`: stable over
    /// the whole search range).
    pub speed_kmh: Option<f64>,
    /// Frequency of the mode that crosses, Hz.
    pub freq_hz: Option<f64>,
    /// Upper end of the search, km/h.
    pub searched_to_kmh: f64,
}

/// The assembled second-order matrices of the linear vehicle, before the speed enters.
#[derive(Debug, Clone)]
pub struct StabilityModel {
    /// Slot (body·SLOTS + slot) of each generalised coordinate.
    dofs: Vec<usize>,
    mass: DVector<f64>,
    k: DMatrix<f64>,
    c: DMatrix<f64>,
    /// Creep and gravitational stiffness (the generalised force is −k_creep·q − c_creep_1·q̇/V).
    k_creep: DMatrix<f64>,
    /// Creep damping at V = 1 m/s (scales with 1/V).
    c_creep_1: DMatrix<f64>,
    /// Gyroscopic yaw–lateral coupling at V = 1 m/s (scales with V).
    c_gyro_1: DMatrix<f64>,
    /// Maxwell elements: elongation row, series stiffness, damping.
    maxwell: Vec<(DVector<f64>, f64, f64)>,
    /// Floor depth below the car-body CG and half bogie spacing (the floor measuring points), m.
    floor_points_m: (f64, f64),
}

/// Body positions along the car relative to its centre, m: car body, bogies, wheelsets.
fn body_x_m(v: &VehicleParams) -> [f64; BODIES] {
    let (lc, lt) = (v.half_bogie_spacing_m, v.half_wheelbase_m);
    [0.0, lc, -lc, lc + lt, lc - lt, -lc + lt, -lc - lt]
}

/// The elongation of a link along direction `dir` (0 x, 1 y, 2 z) as a row over all slots:
/// motion of point `rb` of body `b` minus that of `ra` of body `a`.
fn link_row(a: usize, ra: [f64; 3], b: usize, rb: [f64; 3], dir: usize) -> [f64; VEHICLE_SLOTS] {
    let mut row = [0.0; VEHICLE_SLOTS];
    let mut x = [0.0; VEHICLE_SLOTS];
    for j in 0..VEHICLE_SLOTS {
        x[j] = 1.0;
        let of = j / SLOTS;
        let mut d = 0.0;
        if of == b {
            d += point_motion(body(&x, b), &rb)[dir];
        }
        if of == a {
            d -= point_motion(body(&x, a), &ra)[dir];
        }
        row[j] = d;
        x[j] = 0.0;
    }
    row
}

/// Adds the linear creep and gravitational forces of the wheelset whose slots start at `s` (columns
/// `col`, `usize::MAX` for constrained slots): generalised force −k_creep·q − c_creep_1·q̇/V, and
/// the gyroscopic yaw moment −c_gyro_1·V·q̇.
///
/// Gyroscopic term: the axle spins at V/r0 with angular momentum H = I_spin·V/r0 about y; its roll
/// follows the coned treads on the rails, φ = λ·y/a0, so the yaw equation gains −H·φ̇ =
/// −(I_spin·λ/(r0·a0))·V·ẏ (from M = dH/dt with Ω × H; the roll reaction goes to the rails).
#[allow(clippy::needless_range_loop)] // Slot indices are the physics numbering.
fn add_wheelset_creep(
    inp: &StabilityInputs,
    col: &[usize; VEHICLE_SLOTS],
    s: usize,
    k_creep: &mut DMatrix<f64>,
    c_creep_1: &mut DMatrix<f64>,
    c_gyro_1: &mut DMatrix<f64>,
) {
    let v = &inp.vehicle;
    let (a0, r0) = (v.half_contact_span_m, v.wheel_radius_m);
    let lam = inp.equivalent_conicity;
    let eps = inp.contact_angle_parameter;
    let (f11, f22) = (inp.creep_longitudinal_n, inp.creep_lateral_n);
    let (f23, f33) = (inp.creep_lateral_spin_n_m, inp.creep_spin_n_m2);
    for side in [1.0, -1.0] {
        // Creepages as rows: ξ = dq·q + dv·q̇/V.
        let mut xi_x = ([0.0; VEHICLE_SLOTS], [0.0; VEHICLE_SLOTS]);
        xi_x.0[s + Y] = -side * lam / r0;
        xi_x.1[s + YAW] = -side * a0;
        let mut xi_y = ([0.0; VEHICLE_SLOTS], [0.0; VEHICLE_SLOTS]);
        xi_y.0[s + YAW] = -1.0;
        xi_y.1[s + Y] = 1.0;
        let mut xi_sp = ([0.0; VEHICLE_SLOTS], [0.0; VEHICLE_SLOTS]);
        xi_sp.0[s + Y] = -eps / (a0 * r0);
        xi_sp.1[s + YAW] = 1.0;
        // Forces at the contact point (0, s·a0, −r0) and the spin moment about z.
        let rc = [0.0, side * a0, -r0];
        let mut gx = [0.0; VEHICLE_SLOTS];
        apply_force(body_mut(&mut gx, s / SLOTS), &rc, &[1.0, 0.0, 0.0]);
        let mut gy = [0.0; VEHICLE_SLOTS];
        apply_force(body_mut(&mut gy, s / SLOTS), &rc, &[0.0, 1.0, 0.0]);
        for j in 0..VEHICLE_SLOTS {
            let cj = col[j];
            if cj == usize::MAX {
                continue;
            }
            // Fx = −f11 ξx; Fy = −f22 ξy − f23 ξsp; Mz = f23 ξy − f33 ξsp.
            let fx = (-f11 * xi_x.0[j], -f11 * xi_x.1[j]);
            let fy = (
                -f22 * xi_y.0[j] - f23 * xi_sp.0[j],
                -f22 * xi_y.1[j] - f23 * xi_sp.1[j],
            );
            let mz = (
                f23 * xi_y.0[j] - f33 * xi_sp.0[j],
                f23 * xi_y.1[j] - f33 * xi_sp.1[j],
            );
            for i in 0..VEHICLE_SLOTS {
                let ci = col[i];
                if ci == usize::MAX {
                    continue;
                }
                let gz = if i == s + YAW { 1.0 } else { 0.0 };
                k_creep[(ci, cj)] -= gx[i] * fx.0 + gy[i] * fy.0 + gz * mz.0;
                c_creep_1[(ci, cj)] -= gx[i] * fx.1 + gy[i] * fy.1 + gz * mz.1;
            }
        }
    }
    // The gravitational stiffness, lateral, and the gyroscopic yaw moment.
    let iy = col[s + Y];
    k_creep[(iy, iy)] += inp.gravitational_stiffness_n_per_m;
    c_gyro_1[(col[s + YAW], iy)] += inp.wheelset_spin_inertia_kg_m2 * lam / (r0 * a0);
}

impl StabilityModel {
    /// The running vehicle: wheelsets free in lateral and yaw, on creep forces.
    pub fn running(inp: &StabilityInputs) -> Result<StabilityModel, SimError> {
        Self::build(inp, false)
    }

    /// The standing vehicle: wheelsets fixed to the rails.
    pub fn standing(inp: &StabilityInputs) -> Result<StabilityModel, SimError> {
        Self::build(inp, true)
    }

    #[allow(clippy::needless_range_loop)] // Slot indices are the physics numbering.
    fn build(inp: &StabilityInputs, standing: bool) -> Result<StabilityModel, SimError> {
        inp.validate()?;
        let v = &inp.vehicle;
        let bx = body_x_m(v);
        let mut dofs = Vec::new();
        for body in 0..BODIES {
            let slots: &[usize] = if body < FIRST_WHEELSET {
                &[Y, Z, ROLL, PITCH, YAW]
            } else if standing {
                &[]
            } else {
                &[Y, YAW]
            };
            dofs.extend(slots.iter().map(|s| body * SLOTS + s));
        }
        let n = dofs.len();
        let mut col = [usize::MAX; VEHICLE_SLOTS];
        for (i, &d) in dofs.iter().enumerate() {
            col[d] = i;
        }
        let mut mass = DVector::zeros(n);
        for (i, &d) in dofs.iter().enumerate() {
            let (body, slot) = (d / SLOTS, d % SLOTS);
            mass[i] = match (body, slot) {
                (0, Y | Z) => v.car_body_mass_kg,
                (0, ROLL) => v.car_body_roll_inertia_kg_m2,
                (0, PITCH) => v.car_body_pitch_inertia_kg_m2,
                (0, _) => v.car_body_yaw_inertia_kg_m2,
                (1 | 2, Y | Z) => v.bogie_mass_kg,
                (1 | 2, ROLL) => v.bogie_roll_inertia_kg_m2,
                (1 | 2, PITCH) => v.bogie_pitch_inertia_kg_m2,
                (1 | 2, _) => v.bogie_yaw_inertia_kg_m2,
                (_, Y) => v.wheelset_mass_kg,
                _ => v.wheelset_yaw_inertia_kg_m2,
            };
        }
        let restrict = |row: &[f64; VEHICLE_SLOTS]| DVector::from_fn(n, |i, _| row[dofs[i]]);
        let mut k = DMatrix::zeros(n, n);
        let mut c = DMatrix::zeros(n, n);
        let mut maxwell = Vec::new();
        let mut add = |row: DVector<f64>, kk: f64, cc: f64, mw: Option<Maxwell>| {
            let outer = &row * row.transpose();
            k += &outer * kk;
            c += &outer * cc;
            if let Some(m) = mw
                && m.damping_n_s_per_m > 0.0
            {
                match m.series_stiffness_n_per_m {
                    None => c += &outer * m.damping_n_s_per_m,
                    Some(ks) => maxwell.push((row, ks, m.damping_n_s_per_m)),
                }
            }
        };
        // Secondary suspension and yaw dampers, per bogie and side; the secondary lateral damper and
        // the anti-roll bar, per bogie.
        for bogie in 1..=2 {
            let ra = [bx[bogie], 0.0, -v.body_cg_above_secondary_m];
            let rb = [0.0, 0.0, v.secondary_above_bogie_cg_m];
            add(
                restrict(&link_row(0, ra, bogie, rb, 1)),
                0.0,
                0.0,
                Some(inp.secondary_lateral_damper),
            );
            let mut roll = [0.0; VEHICLE_SLOTS];
            roll[ROLL] = 1.0;
            roll[bogie * SLOTS + ROLL] = -1.0;
            add(
                restrict(&roll),
                inp.anti_roll_bar_stiffness_n_m_per_rad,
                0.0,
                None,
            );
            for side in [1.0, -1.0] {
                let ra = [
                    bx[bogie],
                    side * v.half_secondary_span_m,
                    -v.body_cg_above_secondary_m,
                ];
                let rb = [
                    0.0,
                    side * v.half_secondary_span_m,
                    v.secondary_above_bogie_cg_m,
                ];
                let kk = [
                    v.secondary_longitudinal_stiffness_n_per_m,
                    v.secondary_lateral_stiffness_n_per_m,
                    v.secondary_vertical_stiffness_n_per_m,
                ];
                let cc = [0.0, 0.0, v.secondary_vertical_damping_n_s_per_m];
                for dir in 0..3 {
                    add(
                        restrict(&link_row(0, ra, bogie, rb, dir)),
                        kk[dir],
                        cc[dir],
                        None,
                    );
                }
                let ra = [
                    bx[bogie],
                    side * v.half_yaw_damper_span_m,
                    -v.body_cg_above_secondary_m,
                ];
                let rb = [
                    0.0,
                    side * v.half_yaw_damper_span_m,
                    v.secondary_above_bogie_cg_m,
                ];
                add(
                    restrict(&link_row(0, ra, bogie, rb, 0)),
                    0.0,
                    0.0,
                    Some(inp.yaw_damper),
                );
            }
        }
        // Primary suspension, per wheelset and side.
        for ws in 0..4 {
            let bogie = 1 + ws / 2;
            let body = FIRST_WHEELSET + ws;
            let dx = bx[body] - bx[bogie];
            for side in [1.0, -1.0] {
                let ra = [
                    dx,
                    side * v.half_primary_span_m,
                    -v.bogie_cg_above_wheelset_m,
                ];
                let rb = [0.0, side * v.half_primary_span_m, 0.0];
                let kk = [
                    v.primary_longitudinal_stiffness_n_per_m,
                    v.primary_lateral_stiffness_n_per_m,
                    v.primary_vertical_stiffness_n_per_m,
                ];
                let cc = [
                    0.0,
                    v.primary_lateral_damping_n_s_per_m,
                    v.primary_vertical_damping_n_s_per_m,
                ];
                for dir in 0..3 {
                    add(
                        restrict(&link_row(bogie, ra, body, rb, dir)),
                        kk[dir],
                        cc[dir],
                        None,
                    );
                }
            }
        }
        // Creep and gravitational forces on the wheelsets (generalised force = −K_c q − C_c q̇/V).
        let mut k_creep = DMatrix::zeros(n, n);
        let mut c_creep_1 = DMatrix::zeros(n, n);
        let mut c_gyro_1 = DMatrix::zeros(n, n);
        if !standing {
            for ws in 0..4 {
                add_wheelset_creep(
                    inp,
                    &col,
                    (FIRST_WHEELSET + ws) * SLOTS,
                    &mut k_creep,
                    &mut c_creep_1,
                    &mut c_gyro_1,
                );
            }
        }
        Ok(StabilityModel {
            dofs,
            mass,
            k,
            c,
            k_creep,
            c_creep_1,
            c_gyro_1,
            maxwell,
            floor_points_m: (v.floor_below_body_cg_m, v.half_bogie_spacing_m),
        })
    }

    /// One wheelset of the vehicle (mass, yaw inertia, creep, conicity) held by a rigid frame
    /// through a lateral stiffness and a yaw stiffness: the system of the classical closed-form
    /// critical speed, built with the same creep assembly as the vehicle.
    pub fn wheelset(
        inp: &StabilityInputs,
        lateral_stiffness_n_per_m: f64,
        yaw_stiffness_n_m_per_rad: f64,
    ) -> Result<StabilityModel, SimError> {
        inp.validate()?;
        let s = FIRST_WHEELSET * SLOTS;
        let dofs = vec![s + Y, s + YAW];
        let mut col = [usize::MAX; VEHICLE_SLOTS];
        col[s + Y] = 0;
        col[s + YAW] = 1;
        let v = &inp.vehicle;
        let mass = DVector::from_vec(vec![v.wheelset_mass_kg, v.wheelset_yaw_inertia_kg_m2]);
        let k = DMatrix::from_diagonal(&DVector::from_vec(vec![
            lateral_stiffness_n_per_m,
            yaw_stiffness_n_m_per_rad,
        ]));
        let mut k_creep = DMatrix::zeros(2, 2);
        let mut c_creep_1 = DMatrix::zeros(2, 2);
        let mut c_gyro_1 = DMatrix::zeros(2, 2);
        add_wheelset_creep(inp, &col, s, &mut k_creep, &mut c_creep_1, &mut c_gyro_1);
        Ok(StabilityModel {
            dofs,
            mass,
            k,
            c: DMatrix::zeros(2, 2),
            k_creep,
            c_creep_1,
            c_gyro_1,
            maxwell: Vec::new(),
            floor_points_m: (v.floor_below_body_cg_m, v.half_bogie_spacing_m),
        })
    }

    /// The car-body floor response of the linear model to a uniform sine ground acceleration of
    /// `freq_hz` applied as the inertia load −M·a_g on the car body and bogies (as the simulator's
    /// engine does): the largest amplitude over the two floor points above the bogie centres of the
    /// absolute lateral acceleration per unit lateral ground acceleration, and of the absolute
    /// vertical acceleration per unit vertical ground acceleration.
    pub fn floor_transmissibility(&self, speed_m_s: f64, freq_hz: f64) -> Option<(f64, f64)> {
        let a = self.state_matrix(speed_m_s);
        let n = self.dofs.len();
        let ns = a.nrows();
        let w = 2.0 * std::f64::consts::PI * freq_hz;
        let mut m: DMatrix<Complex<f64>> = a.map(|x| Complex::new(-x, 0.0));
        for i in 0..ns {
            m[(i, i)] += Complex::new(0.0, w);
        }
        let lu = m.lu();
        let (floor, lc) = self.floor_points_m;
        let mut out = [0.0f64; 2];
        for (o, slot) in out.iter_mut().zip([Y, Z]) {
            let b = DVector::from_fn(ns, |i, _| {
                if i >= n && i < 2 * n && self.dofs[i - n] % SLOTS == slot {
                    Complex::new(-1.0, 0.0)
                } else {
                    Complex::new(0.0, 0.0)
                }
            });
            let x = lu.solve(&b)?;
            let acc = |s: usize| {
                self.dofs
                    .iter()
                    .position(|&d| d == s)
                    .map_or(Complex::new(0.0, 0.0), |i| Complex::new(0.0, w) * x[n + i])
            };
            for rx in [lc, -lc] {
                let r = if slot == Y {
                    acc(Y) + acc(YAW) * rx + acc(ROLL) * floor
                } else {
                    acc(Z) - acc(PITCH) * rx
                } + Complex::new(1.0, 0.0);
                *o = o.max(r.norm());
            }
        }
        Some((out[0], out[1]))
    }

    /// Number of generalised coordinates.
    pub fn dof_count(&self) -> usize {
        self.dofs.len()
    }

    /// The first-order state matrix at `speed_m_s` (> 0 for a running model), states
    /// `[q, q̇, Maxwell damper strokes]`.
    pub fn state_matrix(&self, speed_m_s: f64) -> DMatrix<f64> {
        let n = self.dofs.len();
        let nm = self.maxwell.len();
        let ns = 2 * n + nm;
        let mut kt = &self.k + &self.k_creep;
        let ct = if speed_m_s > 0.0 {
            &self.c + &self.c_creep_1 / speed_m_s + &self.c_gyro_1 * speed_m_s
        } else {
            self.c.clone()
        };
        for (row, ks, _) in &self.maxwell {
            kt += row * row.transpose() * *ks;
        }
        let mut a = DMatrix::zeros(ns, ns);
        for i in 0..n {
            a[(i, n + i)] = 1.0;
            let inv_m = 1.0 / self.mass[i];
            for j in 0..n {
                a[(n + i, j)] = -kt[(i, j)] * inv_m;
                a[(n + i, n + j)] = -ct[(i, j)] * inv_m;
            }
        }
        for (e, (row, ks, cd)) in self.maxwell.iter().enumerate() {
            let se = 2 * n + e;
            for i in 0..n {
                a[(n + i, se)] = row[i] * ks / self.mass[i];
                a[(se, i)] = ks / cd * row[i];
            }
            a[(se, se)] = -ks / cd;
        }
        a
    }

    /// Eigenvalues of the state matrix at `speed_m_s`, by the real Schur form.
    pub fn eigenvalues(&self, speed_m_s: f64) -> Result<Vec<Eigen>, SimError> {
        let a = self.state_matrix(speed_m_s);
        let schur = Schur::try_new(a, 1e-13, 100_000).ok_or_else(|| {
            SimError::Usage(format!(
                "stability: the Schur decomposition did not converge at {speed_m_s} m/s"
            ))
        })?;
        Ok(schur
            .complex_eigenvalues()
            .iter()
            .map(|&l| Eigen::new(l))
            .collect())
    }

    /// The eigenvalue with the largest real part at `speed_m_s`.
    pub fn least_stable(&self, speed_m_s: f64) -> Result<Eigen, SimError> {
        let e = self.eigenvalues(speed_m_s)?;
        e.into_iter()
            .max_by(|a, b| a.lambda.re.total_cmp(&b.lambda.re))
            .ok_or_else(|| SimError::Usage("stability: empty model".into()))
    }

    /// The linear critical speed: a scan in `step_kmh` steps from `step_kmh` to `max_kmh`, then a
    /// bisection to 0.01 km/h on the first speed where an eigenvalue has a non-negative real part.
    pub fn critical_speed(&self, max_kmh: f64, step_kmh: f64) -> Result<CriticalSpeed, SimError> {
        let unstable = |kmh: f64| -> Result<(bool, Eigen), SimError> {
            let e = self.least_stable(kmh / 3.6)?;
            Ok((e.lambda.re >= 0.0, e))
        };
        let mut lo = step_kmh;
        if unstable(lo)?.0 {
            return Ok(CriticalSpeed {
                speed_kmh: Some(lo),
                freq_hz: Some(unstable(lo)?.1.freq_hz),
                searched_to_kmh: max_kmh,
            });
        }
        let mut hi = lo;
        loop {
            hi = (hi + step_kmh).min(max_kmh);
            if unstable(hi)?.0 {
                break;
            }
            if hi >= max_kmh {
                return Ok(CriticalSpeed {
                    speed_kmh: None,
                    freq_hz: None,
                    searched_to_kmh: max_kmh,
                });
            }
            lo = hi;
        }
        while hi - lo > 0.01 {
            let mid = 0.5 * (lo + hi);
            if unstable(mid)?.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let e = unstable(hi)?.1;
        Ok(CriticalSpeed {
            speed_kmh: Some(hi),
            freq_hz: Some(e.freq_hz),
            searched_to_kmh: max_kmh,
        })
    }

    /// The right eigenvector of eigenvalue `lambda` of the state matrix `a`, by inverse iteration.
    fn eigenvector(a: &DMatrix<f64>, lambda: Complex<f64>) -> Option<DVector<Complex<f64>>> {
        let ns = a.nrows();
        let shift =
            lambda + Complex::new(1e-9 * (1.0 + lambda.norm()), 1e-9 * (1.0 + lambda.norm()));
        let mut ac: DMatrix<Complex<f64>> = a.map(|x| Complex::new(x, 0.0));
        for i in 0..ns {
            ac[(i, i)] -= shift;
        }
        let lu = ac.lu();
        let mut x = DVector::from_fn(ns, |i, _| Complex::new(1.0 + 0.01 * i as f64, 0.0));
        for _ in 0..3 {
            x = lu.solve(&x)?;
            let norm = x.norm();
            if !(norm.is_finite() && norm > 0.0) {
                return None;
            }
            x /= Complex::new(norm, 0.0);
        }
        Some(x)
    }

    /// The car-body modes at `speed_m_s` (0 for a standing model): oscillatory modes in which the car
    /// body holds more than half the kinetic energy, named by its dominant motion (lateral and roll:
    /// sway, the lower-frequency one lower sway; yaw; bounce; pitch), by ascending frequency.
    pub fn car_body_modes(&self, speed_m_s: f64) -> Result<Vec<CarBodyMode>, SimError> {
        let a = self.state_matrix(speed_m_s);
        let n = self.dofs.len();
        let mut eig = self.eigenvalues(speed_m_s)?;
        eig.retain(|e| e.lambda.im > 1e-6 && e.freq_hz < 5.0);
        eig.sort_by(|x, y| x.freq_hz.total_cmp(&y.freq_hz));
        let mut out = Vec::new();
        let mut sway = 0;
        for e in eig {
            let Some(x) = Self::eigenvector(&a, e.lambda) else {
                continue;
            };
            // Kinetic energy per coordinate: m·|q̇|², q̇ the velocity states.
            let ke: Vec<f64> = (0..n).map(|i| self.mass[i] * x[n + i].norm_sqr()).collect();
            let total: f64 = ke.iter().sum();
            if total <= 0.0 {
                continue;
            }
            let mut body = [0.0f64; SLOTS];
            for (i, &d) in self.dofs.iter().enumerate() {
                if d < SLOTS {
                    body[d] += ke[i] / total;
                }
            }
            let share: f64 = body.iter().sum();
            if share < 0.5 {
                continue;
            }
            let groups = [
                (body[Y] + body[ROLL], "sway"),
                (body[YAW], "yaw"),
                (body[Z], "bounce"),
                (body[PITCH], "pitch"),
            ];
            let mut best = groups[0];
            for g in groups {
                if g.0 > best.0 {
                    best = g;
                }
            }
            let kind = if best.1 == "sway" {
                sway += 1;
                if sway == 1 {
                    "lower_sway"
                } else {
                    "upper_sway"
                }
            } else {
                best.1
            };
            out.push(CarBodyMode {
                kind,
                freq_hz: e.freq_hz,
                damping_ratio: e.damping_ratio,
                car_body_energy_share: share,
            });
        }
        Ok(out)
    }
}

/// What `simulate stability` reports.
#[derive(Debug, Clone, PartialEq)]
pub struct StabilityReport {
    /// The linear critical speed.
    pub critical: CriticalSpeed,
    /// The equivalent conicity used.
    pub equivalent_conicity: f64,
    /// The standing car's car-body modes.
    pub car_body_modes: Vec<CarBodyMode>,
}

/// Upper end of the critical-speed search of [`analyse`], km/h.
pub const SEARCH_MAX_KMH: f64 = 1500.0;
/// Scan step of [`analyse`], km/h.
pub const SEARCH_STEP_KMH: f64 = 5.0;

/// The critical speed of the running vehicle and the car-body modes of the standing one.
pub fn analyse(inp: &StabilityInputs) -> Result<StabilityReport, SimError> {
    let running = StabilityModel::running(inp)?;
    let critical = running.critical_speed(SEARCH_MAX_KMH, SEARCH_STEP_KMH)?;
    let standing = StabilityModel::standing(inp)?;
    Ok(StabilityReport {
        critical,
        equivalent_conicity: inp.equivalent_conicity,
        car_body_modes: standing.car_body_modes(0.0)?,
    })
}

/// Writes the report as one JSON object (stable keys `critical_speed_kmh`, `hunting_freq_hz`,
/// `equivalent_conicity`, `carbody_modes` [{`kind`, `freq_hz`, `damping_ratio`}]) or as text.
pub fn write_report(
    r: &StabilityReport,
    json: bool,
    out: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    if json {
        let modes: Vec<_> = r
            .car_body_modes
            .iter()
            .map(|m| {
                serde_json::json!({
                    "kind": m.kind,
                    "freq_hz": m.freq_hz,
                    "damping_ratio": m.damping_ratio,
                    "car_body_energy_share": m.car_body_energy_share,
                })
            })
            .collect();
        let v = serde_json::json!({
            "critical_speed_kmh": r.critical.speed_kmh,
            "hunting_freq_hz": r.critical.freq_hz,
            "equivalent_conicity": r.equivalent_conicity,
            "searched_to_kmh": r.critical.searched_to_kmh,
            "carbody_modes": modes,
        });
        writeln!(out, "{v}")
    } else {
        match (r.critical.speed_kmh, r.critical.freq_hz) {
            (Some(v), Some(f)) => writeln!(
                out,
                "linear critical speed {v:.1} km/h, hunting frequency {f:.2} Hz (equivalent conicity {})",
                r.equivalent_conicity
            )?,
            _ => writeln!(
                out,
                "stable up to {:.0} km/h (equivalent conicity {})",
                r.critical.searched_to_kmh, r.equivalent_conicity
            )?,
        }
        writeln!(out, "car-body modes of the standing car:")?;
        writeln!(out, "{:<12} {:>8} {:>8}", "kind", "freq_hz", "damping")?;
        for m in &r.car_body_modes {
            writeln!(
                out,
                "{:<12} {:>8.3} {:>8.3}",
                m.kind, m.freq_hz, m.damping_ratio
            )?;
        }
        Ok(())
    }
}
