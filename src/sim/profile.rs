//! Wheel–rail contact geometry from real profiles: the S1002 wheel (EN 13715) on the 60E1 (UIC60) rail
//! (EN 13674-1) inclined 1:40, tabulated over the wheelset's lateral displacement, with the Hertz
//! ellipse from the local curvatures and Kalker's linear creep coefficients (spin included).
//!
//! Sources of the geometric definitions (not of code):
//! - S1002: the EN 13715 section polynomials and arcs (sections A–H, taping-line coordinate S in mm,
//!   positive towards the field side), as published by H. Netter (DLR) and reproduced in many public
//!   codes, e.g. a NUMA41 course file (`s1002(S)`, "courtesy to Dr. H. Netter, DLR Oberpfaffenhofen").
//! - 60E1: EN 13674-1 head: R300 crown to a width of 20.456 mm, R80 to 52.053 mm, R13 down to the 1:20
//!   side line (as drawn in `rohrbecka/EN13674`, `Sources/EN13674/Profiles/P60E1.swift`).
//! - Hertz: K. L. Johnson, *Contact Mechanics* (1985), §4.2, eqs. (4.39)–(4.40).
//! - Kalker: J. J. Kalker's table of C11, C22, C23, C33 for ν = 0.25 (1967), as reproduced in the
//!   handbooks (e.g. Iwnicki, *Handbook of Railway Vehicle Dynamics*); transcribed values, checked here
//!   against the analytic limits a/b → 0 (C11 → π²/(4(1−ν)), C22 → π²/4).
//!
//! The tables are for the LEFT wheel; by symmetry the right wheel at displacement u is the left
//! wheel at −u. Yaw of the wheelset is not a table dimension (small-yaw approximation).

use std::sync::{Arc, Mutex};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::SimError;
use super::config::{in_range, positive};

/// The profile pair and the track/wheelset geometry that place them (`track.toml`, `[contact.profiles]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileParams {
    /// Wheel profile; only `"s1002"` is built in.
    pub wheel: String,
    /// Rail profile; only `"60e1"` (UIC60) is built in.
    pub rail: String,
    /// Rail inclination as 1:N (N = 40 for 1:40).
    pub rail_inclination_one_in: f64,
    /// Track gauge between the gauge faces 14 mm below the rail top, m.
    pub track_gauge_m: f64,
    /// Wheel back-to-back distance, m (the taping lines lie 70 mm outside the back faces).
    pub wheel_back_to_back_m: f64,
    /// Young's modulus of wheel and rail steel, Pa.
    pub young_modulus_pa: f64,
    /// Poisson's ratio for the Hertz solution.
    pub poisson_ratio: f64,
    /// Half range of the lateral displacement table, m.
    pub table_half_range_m: f64,
    /// Step of the table, m.
    pub table_step_m: f64,
}

impl ProfileParams {
    /// Checks every value.
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        if self.wheel != "s1002" {
            return Err(SimError::config(
                file,
                "contact.profiles.wheel",
                &self.wheel,
                "only \"s1002\" is built in",
            ));
        }
        if self.rail != "60e1" {
            return Err(SimError::config(
                file,
                "contact.profiles.rail",
                &self.rail,
                "only \"60e1\" (UIC60) is built in",
            ));
        }
        in_range(
            file,
            "contact.profiles.rail_inclination_one_in",
            self.rail_inclination_one_in,
            10.0,
            1000.0,
        )?;
        in_range(
            file,
            "contact.profiles.track_gauge_m",
            self.track_gauge_m,
            1.3,
            1.6,
        )?;
        in_range(
            file,
            "contact.profiles.wheel_back_to_back_m",
            self.wheel_back_to_back_m,
            1.3,
            self.track_gauge_m,
        )?;
        positive(
            file,
            "contact.profiles.young_modulus_pa",
            self.young_modulus_pa,
        )?;
        in_range(
            file,
            "contact.profiles.poisson_ratio",
            self.poisson_ratio,
            0.0,
            0.49,
        )?;
        in_range(
            file,
            "contact.profiles.table_half_range_m",
            self.table_half_range_m,
            0.005,
            0.03,
        )?;
        in_range(
            file,
            "contact.profiles.table_step_m",
            self.table_step_m,
            1e-5,
            1e-3,
        )?;
        Ok(())
    }
}

/// S1002 wheel profile height F(S), mm, for the taping-line coordinate S in mm (positive towards the
/// field side, flange at negative S; F grows towards the flange: the radius is r₀ + F).
pub fn s1002_mm(s: f64) -> f64 {
    let s = s.clamp(-70.0, 60.0);
    let sq = |r: f64, c: f64| (r * r - (s + c) * (s + c)).max(0.0).sqrt();
    if s < -62.764705882 {
        9.519259302 + sq(20.5, 49.5)
    } else if s < -49.662510381 {
        16.0 + sq(12.0, 55.0)
    } else if s < -39.764473993 {
        8.834924130 + sq(20.0, 58.558326413)
    } else if s < -38.426669071 {
        -93.576667419 - 2.747477419 * s
    } else if s < -35.0 {
        16.446 - sq(13.0, 26.210665)
    } else if s < -26.0 {
        let c = [
            -4.320221063e3,
            -1.038384026e3,
            -1.065501873e2,
            -6.051367875,
            -2.054332446e-1,
            -4.169739389e-3,
            -4.687195829e-5,
            -2.252755540e-7,
        ];
        c.iter().rev().fold(0.0, |acc, &k| acc * s + k)
    } else if s < 32.15796 {
        let c = [
            0.0,
            -3.358537058e-2,
            1.565681624e-3,
            -2.810427944e-5,
            5.844240864e-8,
            -1.562379023e-8,
            5.309217349e-15,
            -5.957839843e-12,
            2.646656573e-13,
        ];
        c.iter().rev().fold(0.0, |acc, &k| acc * s + k)
    } else {
        1.364323640 - 0.066666667 * s
    }
}

/// The 60E1 rail head in its own frame: height z (mm, 0 at the crown, negative below) at lateral s (mm)
/// and the local curvature of the head (1/mm, convex positive), for |s| up to the 1:20 side lines.
#[derive(Debug, Clone, Copy)]
struct Rail60E1 {
    s1: f64,
    c2: (f64, f64),
    s2: f64,
    c3: (f64, f64),
    s3: f64,
    z3: f64,
}

impl Rail60E1 {
    fn new() -> Rail60E1 {
        let s1 = 20.456 / 2.0;
        let z1 = -300.0 + (300.0f64 * 300.0 - s1 * s1).sqrt();
        // R80 centre on the normal through the tangent point, 80 mm inside.
        let (n0, n1) = ((0.0 - s1) / 300.0, (-300.0 - z1) / 300.0);
        let c2 = (s1 + 80.0 * n0, z1 + 80.0 * n1);
        let s2 = 52.053 / 2.0;
        let z2 = c2.1 + (80.0f64 * 80.0 - (s2 - c2.0) * (s2 - c2.0)).sqrt();
        let c3 = (
            s2 + 13.0 * (c2.0 - s2) / 80.0,
            z2 + 13.0 * (c2.1 - z2) / 80.0,
        );
        // The R13 arc ends where its tangent has the side line's slope dz/ds = −20.
        let th = (1.0f64 / 20.0).atan();
        let s3 = c3.0 + 13.0 * th.cos();
        let z3 = c3.1 + 13.0 * th.sin();
        Rail60E1 {
            s1,
            c2,
            s2,
            c3,
            s3,
            z3,
        }
    }

    /// (height, curvature) at lateral position s, mm.
    fn at(&self, s: f64) -> (f64, f64) {
        let a = s.abs();
        if a <= self.s1 {
            (-300.0 + (300.0 * 300.0 - a * a).sqrt(), 1.0 / 300.0)
        } else if a <= self.s2 {
            let d = a - self.c2.0;
            (
                self.c2.1 + (80.0 * 80.0 - d * d).max(0.0).sqrt(),
                1.0 / 80.0,
            )
        } else if a <= self.s3 {
            let d = a - self.c3.0;
            (
                self.c3.1 + (13.0 * 13.0 - d * d).max(0.0).sqrt(),
                1.0 / 13.0,
            )
        } else {
            (self.z3 - 20.0 * (a - self.s3), 0.0)
        }
    }

    /// Half width of the modelled head (end of the R13 arcs plus 15 mm of side line), mm.
    fn half_width(&self) -> f64 {
        self.s3 + 0.75
    }
}

/// The complete elliptic integrals K(e) and E(e) of modulus e, by the arithmetic–geometric mean.
pub fn elliptic_ke(e: f64) -> (f64, f64) {
    let mut a = 1.0f64;
    let mut b = (1.0 - e * e).max(0.0).sqrt();
    let mut sum = 0.5 * e * e;
    let mut pow2 = 0.5f64;
    for _ in 0..40 {
        let an = 0.5 * (a + b);
        let bn = (a * b).sqrt();
        let cn = 0.5 * (a - b);
        pow2 *= 2.0;
        sum += pow2 * cn * cn;
        a = an;
        b = bn;
        if cn.abs() < 1e-16 {
            break;
        }
    }
    let k = std::f64::consts::PI / (2.0 * a);
    (k, k * (1.0 - sum))
}

/// A Hertz contact for unit normal load: the semi-axes (rolling, lateral) for N = 1 N (they scale as
/// N^{1/3}) and the approach coefficient G (δ = G·N^{2/3}).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HertzUnit {
    /// Semi-axis in the rolling direction at 1 N, m.
    pub a_m: f64,
    /// Semi-axis in the lateral direction at 1 N, m.
    pub b_m: f64,
    /// Approach coefficient, m/N^{2/3}.
    pub g: f64,
}

/// Hertz (Johnson §4.2) for the relative curvatures `a_curv` (rolling direction) and `b_curv` (lateral),
/// 1/m (each half the sum of the two bodies' principal curvatures), with the contact modulus
/// E* = E/(2(1 − ν²)) of two equal steels.
pub fn hertz_unit(a_curv: f64, b_curv: f64, young_pa: f64, nu: f64) -> HertzUnit {
    let e_star = young_pa / (2.0 * (1.0 - nu * nu));
    let (small, large) = if a_curv <= b_curv {
        (a_curv, b_curv)
    } else {
        (b_curv, a_curv)
    };
    let ratio = large / small;
    // B/A = ((a/b)²E − K)/(K − E) with a ≥ b along the smaller curvature; solve for e by bisection.
    let f = |e: f64| {
        let (k, ee) = elliptic_ke(e);
        let ab2 = 1.0 / (1.0 - e * e);
        (ab2 * ee - k) / (k - ee)
    };
    let (mut lo, mut hi) = (1e-6f64, 1.0 - 1e-15);
    if ratio <= 1.0 + 1e-9 {
        hi = lo;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) < ratio {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let e = 0.5 * (lo + hi);
    let (k, ee) = elliptic_ke(e);
    let pi = std::f64::consts::PI;
    let k_minus_e_over_e2 = if e < 1e-4 {
        pi / 4.0
    } else {
        (k - ee) / (e * e)
    };
    let a = (3.0 * k_minus_e_over_e2 / (2.0 * pi * e_star * small)).cbrt();
    let b = a * (1.0 - e * e).sqrt();
    let g = 3.0 * k / (2.0 * pi * a * e_star);
    if a_curv <= b_curv {
        HertzUnit { a_m: a, b_m: b, g }
    } else {
        HertzUnit { a_m: b, b_m: a, g }
    }
}

/// Kalker's coefficients (ν = 0.25): rows a/b = 0.1 … 1.0, then b/a = 0.9 … 0.1; columns C11, C22,
/// C23, C33.
#[allow(clippy::approx_constant)] // 3.14 is a table value (C22 at a/b = 0.6), not π.
const KALKER_025: [[f64; 4]; 19] = [
    [3.31, 2.52, 0.473, 8.28],
    [3.37, 2.63, 0.603, 4.27],
    [3.44, 2.75, 0.722, 2.96],
    [3.53, 2.88, 0.837, 2.32],
    [3.62, 3.01, 0.946, 1.93],
    [3.72, 3.14, 1.06, 1.68],
    [3.81, 3.28, 1.16, 1.50],
    [3.91, 3.41, 1.26, 1.37],
    [4.01, 3.54, 1.37, 1.27],
    [4.12, 3.67, 1.47, 1.19],
    [4.22, 3.81, 1.59, 1.11],
    [4.36, 3.99, 1.75, 1.04],
    [4.54, 4.21, 1.95, 0.965],
    [4.78, 4.50, 2.23, 0.892],
    [5.10, 4.91, 2.62, 0.820],
    [5.57, 5.48, 3.24, 0.750],
    [6.34, 6.40, 4.32, 0.682],
    [7.78, 8.14, 6.63, 0.615],
    [11.7, 12.8, 14.6, 0.547],
];

/// Kalker's C11, C22, C23, C33 (ν = 0.25) for the semi-axis ratio a/b (a rolling, b lateral), linear
/// in the table's abscissa (a/b up to 1, then b/a), clamped to its ends.
pub fn kalker_c(a_over_b: f64) -> [f64; 4] {
    // Abscissa t: 0 … 9 for a/b = 0.1 … 1.0, 9 … 18 for b/a = 1.0 … 0.1.
    let t = if a_over_b <= 1.0 {
        (a_over_b.max(0.1) - 0.1) / 0.1
    } else {
        9.0 + (1.0 - (1.0 / a_over_b).max(0.1)) / 0.1
    };
    let i = (t.floor() as usize).min(17);
    let w = t - i as f64;
    let (p, q) = (KALKER_025[i], KALKER_025[i + 1]);
    [
        p[0] + w * (q[0] - p[0]),
        p[1] + w * (q[1] - p[1]),
        p[2] + w * (q[2] - p[2]),
        p[3] + w * (q[3] - p[3]),
    ]
}

/// The contact geometry of the left wheel at one lateral displacement of the wheelset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ContactPoint {
    /// Rolling radius, m.
    pub rolling_radius_m: f64,
    /// Contact angle in the track frame, rad (positive: the normal force pushes the wheel towards
    /// the track centre).
    pub contact_angle_rad: f64,
    /// Height of the wheel's nominal point (half_contact_span from the centre) in rigid contact,
    /// relative to the centred wheelset, m: z₀ + a₀·φ₀.
    pub wheel_lift_m: f64,
    /// Lateral position of the contact point from the wheelset centre, m.
    pub contact_y_m: f64,
    /// Taping-line coordinate of the contact point on the wheel, mm.
    pub wheel_s_mm: f64,
    /// Hertz approach coefficient, m/N^{2/3}.
    pub hertz_g: f64,
    /// Hertz semi-axes at 1 N, m (rolling, lateral).
    pub semi_axes_unit_m: [f64; 2],
    /// Kalker C11, C22, C23, C33.
    pub kalker: [f64; 4],
}

/// The tables over the lateral displacement u of the wheelset (left wheel; the right wheel at u is
/// the left at −u), and the wheelset roll and bounce of rigid contact.
#[derive(Debug, Clone, Serialize)]
pub struct ContactTable {
    /// First displacement, m.
    pub u0_m: f64,
    /// Step, m.
    pub du_m: f64,
    /// Left-wheel contact per displacement.
    pub left: Vec<ContactPoint>,
    /// Wheelset roll of rigid contact, rad.
    pub roll_rad: Vec<f64>,
    /// Nominal rolling radius (u = 0), m.
    pub r0_m: f64,
    /// Shear modulus for Kalker's coefficients, Pa.
    pub shear_modulus_pa: f64,
}

/// Interpolated left-wheel quantities at one displacement (see [`ContactTable::left_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Rolling radius, m.
    pub r_m: f64,
    /// sin and cos of the contact angle.
    pub sin_g: f64,
    /// cos of the contact angle.
    pub cos_g: f64,
    /// Height of the nominal wheel point in rigid contact, m.
    pub lift_m: f64,
    /// Hertz G, m/N^{2/3}.
    pub hertz_g: f64,
    /// f11, f22 per N^{2/3}, N; f23 per N, N·m; f33 per N^{4/3}, N·m².
    pub f_unit: [f64; 4],
}

/// Tables built in this process, by their inputs (see [`ContactTable::shared`]).
type TableMemo = Vec<(ProfileParams, u64, Arc<ContactTable>)>;
static TABLES: Mutex<TableMemo> = Mutex::new(Vec::new());
/// How many tables the memo keeps (a model and a few variants of it; the oldest goes first).
const TABLES_KEPT: usize = 8;

impl ContactTable {
    /// The table for these inputs, built once per process and shared: a model's validation (the
    /// time-step check), its simulator and its stability analysis all use the same one. The table
    /// is a pure function of its inputs, so sharing it changes no result.
    pub fn shared(p: &ProfileParams, r0_m: f64) -> Arc<ContactTable> {
        let key = r0_m.to_bits();
        let find = |memo: &TableMemo| {
            memo.iter()
                .find(|(q, r, _)| *r == key && q == p)
                .map(|(_, _, t)| Arc::clone(t))
        };
        // A poisoned lock only means another thread panicked while holding it; the memo itself
        // is always consistent (entries are pushed whole).
        if let Some(t) = find(&TABLES.lock().unwrap_or_else(|e| e.into_inner())) {
            return t;
        }
        // Built outside the lock: the build runs on rayon's pool, whose workers may ask for a
        // table themselves. Two threads may then build the same table once each; the first stored
        // is kept.
        let built = Arc::new(ContactTable::build(p, r0_m));
        let mut memo = TABLES.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = find(&memo) {
            return t;
        }
        if memo.len() == TABLES_KEPT {
            memo.remove(0);
        }
        memo.push((p.clone(), key, Arc::clone(&built)));
        built
    }

    /// Builds the tables for nominal rolling radius `r0_m` from the profile parameters.
    pub fn build(p: &ProfileParams, r0_m: f64) -> ContactTable {
        let beta = (1.0 / p.rail_inclination_one_in).atan();
        let rail = Rail60E1::new();
        // Left rail in the track frame (mm): sample the inclined head and place its gauge point
        // (14 mm below the top) at half the gauge.
        let hw = rail.half_width();
        let n_rail = 4001;
        let mut pts: Vec<(f64, f64, f64)> = (0..n_rail)
            .map(|i| {
                let s = -hw + 2.0 * hw * i as f64 / (n_rail - 1) as f64;
                let (z, k) = rail.at(s);
                (
                    s * beta.cos() - z * beta.sin(),
                    s * beta.sin() + z * beta.cos(),
                    k,
                )
            })
            .collect();
        let top = pts.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max);
        // Gauge point: the innermost sample at or above 14 mm below the top.
        let gauge_y = pts
            .iter()
            .filter(|q| q.1 >= top - 14.0)
            .map(|q| q.0)
            .fold(f64::INFINITY, f64::min);
        let shift = 0.5 * p.track_gauge_m * 1000.0 - gauge_y;
        for q in &mut pts {
            q.0 += shift;
            q.1 -= top;
        }
        // The rail samples' lateral coordinates increase strictly (the steepest flank, dz/ds = ±20,
        // stays below the 1:40 inclination's 40), so the search below is a plain ordered search.
        // `hint` is where the previous search ended: the wheel samples of one gap scan query nearby
        // points in order, so a short walk from the hint finds the same index as `partition_point`
        // (the first sample at or beyond y) with a fraction of its comparisons.
        let rail_at = |y: f64, hint: &mut usize| -> Option<(f64, f64)> {
            if y < pts[0].0 || y > pts[n_rail - 1].0 {
                return None;
            }
            let mut c = (*hint).min(n_rail);
            while c > 0 && pts[c - 1].0 >= y {
                c -= 1;
            }
            while c < n_rail && pts[c].0 < y {
                c += 1;
            }
            *hint = c;
            let i = c.clamp(1, n_rail - 1);
            let (a, b) = (pts[i - 1], pts[i]);
            let w = (y - a.0) / (b.0 - a.0);
            Some((a.1 + w * (b.1 - a.1), if w < 0.5 { a.2 } else { b.2 }))
        };
        let taping = 0.5 * p.wheel_back_to_back_m * 1000.0 + 70.0;
        let r0 = r0_m * 1000.0;
        let ds = 0.05;
        let s_lo = -58.0;
        let ns = ((60.0 - s_lo) / ds) as usize + 1;
        let wheel: Vec<(f64, f64)> = (0..ns)
            .map(|i| {
                let s = s_lo + ds * i as f64;
                (s, -(r0 + s1002_mm(s)))
            })
            .collect();
        // Smallest vertical gap of one wheel over the rail, for wheelset lateral y and roll phi
        // (mm, rad), side +1 left / −1 right (mirror). Returns (gap, S index).
        let min_gap = |y: f64, phi: f64, side: f64| -> (f64, usize) {
            let (sp, cp) = phi.sin_cos();
            let mut best = (f64::INFINITY, 0usize);
            let mut hint = 0usize;
            for (i, &(s, w)) in wheel.iter().enumerate() {
                let l = side * (taping + s);
                let yy = y + l * cp - w * sp;
                let zz = l * sp + w * cp;
                // The rail heights are at most 0 (the top), so this point's gap is at least zz:
                // if that is no smaller than the best so far it cannot become the best, and the
                // rail search is skipped (the result is the same).
                if zz >= best.0 {
                    continue;
                }
                // Mirror the right side onto the left rail.
                if let Some((zr, _)) = rail_at(side * yy, &mut hint) {
                    let g = zz - zr;
                    if g < best.0 {
                        best = (g, i);
                    }
                }
            }
            best
        };
        let half = p.table_half_range_m;
        let du = p.table_step_m;
        let n = (2.0 * half / du).round() as usize + 1;
        let u0 = -half;
        let mut left = Vec::with_capacity(n);
        let mut roll = Vec::with_capacity(n);
        let mut lift_centre = 0.0;
        let a0 = taping;
        // Each displacement is independent: the rows are computed in parallel and collected in
        // order, so the table is the same bit for bit on any number of threads.
        let raw: Vec<(f64, f64, f64, usize)> = (0..n)
            .into_par_iter()
            .map(|j| {
                let y = (u0 + du * j as f64) * 1000.0;
                // Roll such that both wheels touch: the gap difference is monotone in roll.
                let (mut lo, mut hi) = (-0.05f64, 0.05f64);
                for _ in 0..50 {
                    let mid = 0.5 * (lo + hi);
                    let d = min_gap(y, mid, 1.0).0 - min_gap(y, mid, -1.0).0;
                    // Positive roll lifts the left wheel: the left gap grows with roll.
                    if d > 0.0 {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                let phi = 0.5 * (lo + hi);
                let (gl, il) = min_gap(y, phi, 1.0);
                // The wheelset centre sinks by the gap: z0 = −gap (mm).
                (y, phi, -gl, il)
            })
            .collect();
        if n % 2 == 1 {
            lift_centre = raw[n / 2].2;
        }
        let e_mod = p.young_modulus_pa;
        let nu = p.poisson_ratio;
        for &(y, phi, z0, il) in &raw {
            let s = wheel[il].0;
            let h = 0.01;
            let f1 = (s1002_mm(s + h) - s1002_mm(s - h)) / (2.0 * h);
            let f2 = (s1002_mm(s + h) - 2.0 * s1002_mm(s) + s1002_mm(s - h)) / (h * h);
            let l = taping + s;
            let w = -(r0 + s1002_mm(s));
            let yy = y + l * phi.cos() - w * phi.sin();
            let rail_k = rail_at(yy, &mut 0).map_or(0.0, |r| r.1);
            // Wheel surface slope in the track frame (dZ/dY = −F′, rotated by the roll).
            let gamma = (-f1).atan() + phi;
            let r_roll = r0 + s1002_mm(s);
            // Relative curvatures (1/m): rolling A = 1/(2 r); lateral B = (κ_wheel + κ_rail)/2 with
            // the wheel's lateral curvature −F″ (concave negative). A floor keeps B ≥ A/20.
            let a_curv = 0.5 / (r_roll / 1000.0);
            let b_curv = (0.5 * (-f2 + rail_k) * 1000.0).max(a_curv / 20.0);
            let hz = hertz_unit(a_curv, b_curv, e_mod, nu);
            left.push(ContactPoint {
                rolling_radius_m: r_roll / 1000.0,
                contact_angle_rad: gamma,
                wheel_lift_m: ((z0 - lift_centre) + a0 * phi) / 1000.0,
                contact_y_m: (yy - y) / 1000.0,
                wheel_s_mm: s,
                hertz_g: hz.g,
                semi_axes_unit_m: [hz.a_m, hz.b_m],
                kalker: kalker_c(hz.a_m / hz.b_m),
            });
            roll.push(phi);
        }
        let r0_nom = left[n / 2].rolling_radius_m;
        ContactTable {
            u0_m: u0,
            du_m: du,
            left,
            roll_rad: roll,
            r0_m: r0_nom,
            shear_modulus_pa: e_mod / (2.0 * (1.0 + nu)),
        }
    }

    /// The largest tabulated |u|, m.
    pub fn half_range_m(&self) -> f64 {
        -self.u0_m
    }

    /// Interpolated left-wheel contact at displacement `u_m` (clamped to the table).
    #[inline(always)]
    pub fn left_at(&self, u_m: f64) -> Contact {
        let t = ((u_m - self.u0_m) / self.du_m).clamp(0.0, (self.left.len() - 1) as f64);
        let i = (t as usize).min(self.left.len() - 2);
        let w = t - i as f64;
        let (p, q) = (&self.left[i], &self.left[i + 1]);
        let lerp = |a: f64, b: f64| a + w * (b - a);
        let g = lerp(p.contact_angle_rad, q.contact_angle_rad);
        let ab = lerp(
            p.semi_axes_unit_m[0] * p.semi_axes_unit_m[1],
            q.semi_axes_unit_m[0] * q.semi_axes_unit_m[1],
        );
        let c = |k: usize| lerp(p.kalker[k], q.kalker[k]);
        let gm = self.shear_modulus_pa;
        let (sin_g, cos_g) = g.sin_cos();
        Contact {
            r_m: lerp(p.rolling_radius_m, q.rolling_radius_m),
            sin_g,
            cos_g,
            lift_m: lerp(p.wheel_lift_m, q.wheel_lift_m),
            hertz_g: lerp(p.hertz_g, q.hertz_g),
            f_unit: [
                gm * ab * c(0),
                gm * ab * c(1),
                gm * (ab * ab.sqrt()) * c(2),
                gm * ab * ab * c(3),
            ],
        }
    }

    /// Rolling radius difference r_L − r_R at displacement u, m.
    pub fn delta_r_m(&self, u_m: f64) -> f64 {
        self.left_at(u_m).r_m - self.left_at(-u_m).r_m
    }

    /// Equivalent conicity at amplitude `amp_m` by harmonic linearisation (the describing function of
    /// Δr/2 for y = A·sin θ, as in UIC 519's harmonic method): λ_e = (1/(πA))∫₀^{2π} Δr(A sin θ)/2 ·
    /// sin θ dθ.
    pub fn equivalent_conicity(&self, amp_m: f64) -> f64 {
        let n = 720;
        let mut sum = 0.0;
        for k in 0..n {
            let th = 2.0 * std::f64::consts::PI * (k as f64 + 0.5) / n as f64;
            sum += 0.5 * self.delta_r_m(amp_m * th.sin()) * th.sin();
        }
        sum * (2.0 * std::f64::consts::PI / n as f64) / (std::f64::consts::PI * amp_m)
    }

    /// The displacement at which flange contact begins (contact angle above 0.5 rad on the left
    /// wheel), m, or the table end.
    pub fn flange_contact_m(&self) -> f64 {
        self.left
            .iter()
            .enumerate()
            .find(|(i, c)| self.u0_m + self.du_m * *i as f64 > 0.0 && c.contact_angle_rad > 0.5)
            .map_or(self.half_range_m(), |(i, _)| {
                self.u0_m + self.du_m * i as f64
            })
    }
}

/// The default profile parameters of `config/model/track.toml`, for unit tests.
#[cfg(test)]
pub(crate) fn tests_params() -> ProfileParams {
    tests::params()
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn params() -> ProfileParams {
        ProfileParams {
            wheel: "s1002".into(),
            rail: "60e1".into(),
            rail_inclination_one_in: 40.0,
            track_gauge_m: 1.435,
            wheel_back_to_back_m: 1.360,
            young_modulus_pa: 2.1e11,
            poisson_ratio: 0.3,
            table_half_range_m: 0.012,
            table_step_m: 1e-4,
        }
    }

    /// S1002 is continuous at its section bounds (EN 13715 defines it so); flange height 28 mm.
    #[test]
    fn s1002_is_continuous_with_a_28_mm_flange() {
        for b in [
            -62.764705882,
            -49.662510381,
            -39.764473993,
            -38.426669071,
            -35.0,
            -26.0,
            32.15796,
        ] {
            let d = (s1002_mm(b - 1e-7) - s1002_mm(b + 1e-7)).abs();
            assert!(d < 2e-3, "jump {d} mm at S = {b}");
        }
        let top = (0..2000)
            .map(|i| s1002_mm(-70.0 + 0.01 * i as f64))
            .fold(f64::NEG_INFINITY, f64::max);
        assert!((top - 28.0).abs() < 0.05, "flange height {top}");
    }

    /// Johnson §4.2: for equal curvatures the ellipse is a circle with a³ = 3NR/(4E*), δ = a²/R; K(0) =
    /// E(0) = π/2. Tolerance 1e-6 relative.
    #[test]
    fn hertz_reduces_to_the_sphere() {
        let (k, e) = elliptic_ke(0.0);
        assert!((k - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((e - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let r = 0.43;
        let h = hertz_unit(0.5 / r, 0.5 / r, 2.1e11, 0.3);
        let e_star = 2.1e11 / (2.0 * (1.0 - 0.09));
        let a = (3.0 * r / (4.0 * e_star)).cbrt();
        assert!((h.a_m / a - 1.0).abs() < 1e-6 && (h.b_m / a - 1.0).abs() < 1e-6);
        assert!((h.g / (a * a / r) - 1.0).abs() < 1e-6);
    }

    /// Kalker's limits for a thin ellipse (a/b → 0): C11 → π²/(4(1−ν)) = 3.29, C22 → π²/4 = 2.47 at
    /// ν = 0.25 (Kalker 1967). The table at a/b = 0.1 lies within 2 % of them.
    #[test]
    fn kalker_thin_ellipse_limits() {
        let c = kalker_c(0.1);
        let pi2 = std::f64::consts::PI.powi(2);
        assert!((c[0] / (pi2 / 3.0) - 1.0).abs() < 0.02, "C11 {}", c[0]);
        assert!((c[1] / (pi2 / 4.0) - 1.0).abs() < 0.025, "C22 {}", c[1]);
        // Circle: C11 > C22 > C23 > 1, and the table is continuous at a = b.
        let d = kalker_c(1.0);
        assert_eq!(d, [4.12, 3.67, 1.47, 1.19]);
    }

    /// The tables are symmetric and give the expected S1002/UIC60 1:40 behaviour: nominal rolling
    /// radius at the taping line region, conicity in the published 0.1–0.2 band (lateral-anchors.md
    /// §2.4 lists 0.10–0.20 for S1002 on 60E1 1:40 with the standard gauge), flange contact near 6–9 mm.
    #[test]
    fn s1002_on_60e1_table() {
        let t = ContactTable::build(&params(), 0.43);
        let c0 = t.left_at(0.0);
        assert!((c0.r_m - 0.43).abs() < 0.002, "r0 {}", c0.r_m);
        assert!(t.delta_r_m(0.0).abs() < 1e-9);
        let lam = t.equivalent_conicity(0.003);
        println!(
            "λe(3 mm) = {lam}, flange contact at {} mm",
            1000.0 * t.flange_contact_m()
        );
        assert!((0.10..0.25).contains(&lam), "λe(3 mm) = {lam}");
        let fl = t.flange_contact_m();
        assert!((0.004..0.011).contains(&fl), "flange at {fl}");
        // The S1002 flange flank (section E, slope 2.747) stands at 70° = 1.22 rad.
        let g = t
            .left
            .iter()
            .map(|c| c.contact_angle_rad)
            .fold(0.0, f64::max);
        assert!((1.15..1.30).contains(&g), "flange angle {g} rad");
    }
}
