//! The bridge: a finite-element model of simply supported box-girder spans on bearings and piers,
//! reduced to its mass-normalised modes below a cut-off frequency, with modal damping.
//!
//! Girders and piers are 3-D Euler–Bernoulli frame elements (Hermite cubic bending, linear axial and
//! torsion, consistent mass). Each girder end rests on two bearings (vertical, lateral and
//! longitudinal springs; the span start is the fixed bearing) on a pier top or an abutment. Pier bases
//! are fixed. Node DOFs are `[u, v, w, θx, θy, θz]` with x along the track, y lateral (left), z up.
//!
//! Span 1's first vertical mode (4.64 Hz with `config/model/bridge.toml`) lies below spans 2–9's
//! (5.06–5.12 Hz) on purpose: the bearings sit 2.1 m below the girder axis, so end rotation moves the
//! bearing point longitudinally. At the abutment the fixed bearing holds it against rigid ground: the
//! span's longitudinal mode (girder mass on 2 × 1 GN/m, ≈ 6.8 Hz) lies above the vertical one and
//! pushes it down; on a pier the fixed bearing rides on the pier's longitudinal flexibility (those
//! modes are at ≈ 2.9 Hz, below) and the vertical mode is pushed up. With the bearings on the axis
//! all spans have 4.98–5.03 Hz, below the 5.14 Hz pinned-beam formula by the vertical flexibility of
//! the 4 × 5 GN/m bearings. OpenSees gives the same (tests/sim_opensees.rs).
//!
//! The deck motion seen by the wheels is carried as a "field" of five beam coordinates per girder
//! node, `[w, dw/dx, v, dv/dx, θx]`, interpolated with the element's own shape functions.

use nalgebra::{DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

use super::SimError;
use super::config::{in_range, non_negative, positive};

/// Girder section and spans (`[girder]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GirderParams {
    /// Number of spans.
    pub span_count: usize,
    /// Span length (bearing to bearing), m.
    pub span_length_m: f64,
    /// Cross-section area, m².
    pub area_m2: f64,
    /// Torsion constant, m⁴.
    pub torsion_constant_m4: f64,
    /// Second moment for vertical bending, m⁴.
    pub vertical_inertia_m4: f64,
    /// Second moment for lateral bending, m⁴.
    pub lateral_inertia_m4: f64,
    /// Density, kg/m³.
    pub density_kg_per_m3: f64,
    /// Young's modulus, Pa.
    pub elastic_modulus_pa: f64,
    /// Poisson's ratio.
    pub poisson_ratio: f64,
    /// Secondary dead load and track mass, kg/m.
    pub secondary_dead_load_kg_per_m: f64,
    /// Polar mass moment of the secondary dead load about the shear centre, kg·m²/m.
    pub secondary_polar_inertia_kg_m2_per_m: f64,
    /// Finite elements per span (even, so a node sits at midspan).
    pub elements_per_span: usize,
}

/// Piers (`[pier]`), one under each interior support.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PierParams {
    /// Height from the fixed base to the bearing seat, m.
    pub height_m: f64,
    /// Cross-section area, m².
    pub area_m2: f64,
    /// Second moment resisting lateral (transverse) bending, m⁴.
    pub lateral_inertia_m4: f64,
    /// Second moment resisting longitudinal bending, m⁴.
    pub longitudinal_inertia_m4: f64,
    /// Torsion constant, m⁴.
    pub torsion_constant_m4: f64,
    /// Density, kg/m³.
    pub density_kg_per_m3: f64,
    /// Young's modulus, Pa.
    pub elastic_modulus_pa: f64,
    /// Poisson's ratio.
    pub poisson_ratio: f64,
    /// Elements per pier.
    pub elements: usize,
}

/// Bearings (`[bearing]`), two per girder end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BearingParams {
    /// Vertical stiffness of one bearing, N/m.
    pub vertical_stiffness_n_per_m: f64,
    /// Lateral stiffness of one bearing, N/m.
    pub lateral_stiffness_n_per_m: f64,
    /// Longitudinal stiffness of one fixed bearing (span start), N/m.
    pub longitudinal_fixed_stiffness_n_per_m: f64,
    /// Longitudinal stiffness of one sliding bearing (span end), N/m.
    pub longitudinal_sliding_stiffness_n_per_m: f64,
    /// Half the lateral distance between the two bearings, m.
    pub half_spacing_m: f64,
    /// Depth of the bearing seat below the girder shear centre, m.
    pub depth_below_shear_centre_m: f64,
}

/// Where the loaded track runs on the deck (`[deck]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeckParams {
    /// Lateral offset of the track centre from the girder centre (positive left), m.
    pub track_eccentricity_m: f64,
    /// Height of the rail top above the girder shear centre, m.
    pub rail_height_above_shear_centre_m: f64,
    /// The continuous rail bridges the slope kinks of the deck at span joints: the rail motion under
    /// a wheel is the Simpson average of the deck over ± this distance (0 = the deck itself), m.
    pub rail_smoothing_half_length_m: f64,
}

/// Modal reduction (`[modes]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeParams {
    /// Modes above this frequency are dropped, Hz.
    pub cutoff_hz: f64,
    /// Modal damping ratio of every kept mode.
    pub damping_ratio: f64,
    /// Treat the bridge as rigid (no modes): a consistency check and a ground-track reference.
    pub rigid: bool,
}

/// The content of `bridge.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeParams {
    /// Girders.
    pub girder: GirderParams,
    /// Piers.
    pub pier: PierParams,
    /// Bearings.
    pub bearing: BearingParams,
    /// Deck geometry.
    pub deck: DeckParams,
    /// Modal reduction.
    pub modes: ModeParams,
}

impl BridgeParams {
    /// Checks every value (a 0 m span, zero stiffness and so on are rejected).
    pub fn validate(&self, file: &str) -> Result<(), SimError> {
        let g = &self.girder;
        in_range(file, "girder.span_count", g.span_count as f64, 1.0, 100.0)?;
        positive(file, "girder.span_length_m", g.span_length_m)?;
        positive(file, "girder.area_m2", g.area_m2)?;
        positive(file, "girder.torsion_constant_m4", g.torsion_constant_m4)?;
        positive(file, "girder.vertical_inertia_m4", g.vertical_inertia_m4)?;
        positive(file, "girder.lateral_inertia_m4", g.lateral_inertia_m4)?;
        positive(file, "girder.density_kg_per_m3", g.density_kg_per_m3)?;
        positive(file, "girder.elastic_modulus_pa", g.elastic_modulus_pa)?;
        in_range(file, "girder.poisson_ratio", g.poisson_ratio, 0.0, 0.49)?;
        non_negative(
            file,
            "girder.secondary_dead_load_kg_per_m",
            g.secondary_dead_load_kg_per_m,
        )?;
        non_negative(
            file,
            "girder.secondary_polar_inertia_kg_m2_per_m",
            g.secondary_polar_inertia_kg_m2_per_m,
        )?;
        if g.elements_per_span < 2
            || !g.elements_per_span.is_multiple_of(2)
            || g.elements_per_span > 64
        {
            return Err(SimError::config(
                file,
                "girder.elements_per_span",
                g.elements_per_span,
                "must be an even number from 2 to 64",
            ));
        }
        let p = &self.pier;
        positive(file, "pier.height_m", p.height_m)?;
        positive(file, "pier.area_m2", p.area_m2)?;
        positive(file, "pier.lateral_inertia_m4", p.lateral_inertia_m4)?;
        positive(
            file,
            "pier.longitudinal_inertia_m4",
            p.longitudinal_inertia_m4,
        )?;
        positive(file, "pier.torsion_constant_m4", p.torsion_constant_m4)?;
        positive(file, "pier.density_kg_per_m3", p.density_kg_per_m3)?;
        positive(file, "pier.elastic_modulus_pa", p.elastic_modulus_pa)?;
        in_range(file, "pier.poisson_ratio", p.poisson_ratio, 0.0, 0.49)?;
        in_range(file, "pier.elements", p.elements as f64, 1.0, 20.0)?;
        let b = &self.bearing;
        positive(
            file,
            "bearing.vertical_stiffness_n_per_m",
            b.vertical_stiffness_n_per_m,
        )?;
        positive(
            file,
            "bearing.lateral_stiffness_n_per_m",
            b.lateral_stiffness_n_per_m,
        )?;
        positive(
            file,
            "bearing.longitudinal_fixed_stiffness_n_per_m",
            b.longitudinal_fixed_stiffness_n_per_m,
        )?;
        non_negative(
            file,
            "bearing.longitudinal_sliding_stiffness_n_per_m",
            b.longitudinal_sliding_stiffness_n_per_m,
        )?;
        positive(file, "bearing.half_spacing_m", b.half_spacing_m)?;
        non_negative(
            file,
            "bearing.depth_below_shear_centre_m",
            b.depth_below_shear_centre_m,
        )?;
        in_range(
            file,
            "deck.track_eccentricity_m",
            self.deck.track_eccentricity_m,
            -20.0,
            20.0,
        )?;
        in_range(
            file,
            "deck.rail_height_above_shear_centre_m",
            self.deck.rail_height_above_shear_centre_m,
            -10.0,
            10.0,
        )?;
        in_range(
            file,
            "deck.rail_smoothing_half_length_m",
            self.deck.rail_smoothing_half_length_m,
            0.0,
            0.25 * self.girder.span_length_m,
        )?;
        positive(file, "modes.cutoff_hz", self.modes.cutoff_hz)?;
        in_range(
            file,
            "modes.damping_ratio",
            self.modes.damping_ratio,
            0.0,
            0.5,
        )?;
        Ok(())
    }

    /// Girder mass per metre including the secondary dead load, kg/m.
    pub fn girder_mass_per_m_kg(&self) -> f64 {
        self.girder.density_kg_per_m3 * self.girder.area_m2
            + self.girder.secondary_dead_load_kg_per_m
    }

    /// Total bridge length, m.
    pub fn length_m(&self) -> f64 {
        self.girder.span_count as f64 * self.girder.span_length_m
    }
}

/// What a mode mostly moves, by the share of its kinetic energy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModeKind {
    /// Girder vertical bending.
    Vertical,
    /// Girder lateral motion (bending or on the piers).
    Lateral,
    /// Girder torsion.
    Torsional,
    /// Girder longitudinal motion on the piers.
    Longitudinal,
    /// Mostly the piers themselves.
    Pier,
}

impl ModeKind {
    /// The name used in JSON output.
    pub fn as_str(self) -> &'static str {
        match self {
            ModeKind::Vertical => "vertical",
            ModeKind::Lateral => "lateral",
            ModeKind::Torsional => "torsional",
            ModeKind::Longitudinal => "longitudinal",
            ModeKind::Pier => "pier",
        }
    }
}

/// Description of one kept mode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModeInfo {
    /// Natural frequency, Hz.
    pub freq_hz: f64,
    /// Dominant motion.
    pub kind: ModeKind,
    /// The span (1-based) holding most of the girder's share of the energy.
    pub span: usize,
}

/// Where a point of the deck lies in the field: the row of the element's first node and the shape
/// function values there.
#[derive(Debug, Clone, Copy)]
pub struct DeckPoint {
    row: usize,
    hermite: [f64; 4],
    linear: [f64; 2],
}

/// The deck motion at a point: vertical `w`, lateral `v` (both at the shear centre) and twist `θx`.
#[derive(Debug, Clone, Copy, Default)]
pub struct DeckMotion {
    /// Vertical displacement, m.
    pub w: f64,
    /// Lateral displacement, m.
    pub v: f64,
    /// Twist, rad.
    pub theta_x: f64,
}

/// Field rows per girder node.
pub const FIELD_ROWS_PER_NODE: usize = 5;

/// The modal bridge used by the coupled run.
#[derive(Debug, Clone)]
pub struct BridgeModel {
    span_count: usize,
    span_length_m: f64,
    elements_per_span: usize,
    element_length_m: f64,
    inv_element_length: f64,
    modes: Vec<ModeInfo>,
    omega: Vec<f64>,
    zeta: f64,
    gamma_y: Vec<f64>,
    gamma_z: Vec<f64>,
    /// Field rows × modes, row-major.
    phi_deck: Vec<f64>,
    girder_mass_per_m_kg: f64,
    track_eccentricity_m: f64,
    rail_height_m: f64,
    rail_smoothing_m: f64,
}

/// The deck points that carry one wheel through the rail, with their weights.
#[derive(Debug, Clone, Copy)]
pub struct RailPoints {
    points: [Option<DeckPoint>; 3],
    weights: [f64; 3],
}

/// Adds a 2-node bar (axial or torsion) to K and M.
fn add_bar(k: &mut DMatrix<f64>, m: &mut DMatrix<f64>, d: [usize; 2], stiff: f64, mass: f64) {
    let ke = [[1.0, -1.0], [-1.0, 1.0]];
    let me = [[2.0, 1.0], [1.0, 2.0]];
    for i in 0..2 {
        for j in 0..2 {
            k[(d[i], d[j])] += stiff * ke[i][j];
            m[(d[i], d[j])] += mass / 6.0 * me[i][j];
        }
    }
}

/// Adds a Hermite bending element on DOFs `[v1, r1, v2, r2]`, where the slope is `sign · r`.
fn add_beam(
    k: &mut DMatrix<f64>,
    m: &mut DMatrix<f64>,
    d: [usize; 4],
    sign: f64,
    ei: f64,
    mass_per_m: f64,
    l: f64,
) {
    let kb = [
        [12.0, 6.0 * l, -12.0, 6.0 * l],
        [6.0 * l, 4.0 * l * l, -6.0 * l, 2.0 * l * l],
        [-12.0, -6.0 * l, 12.0, -6.0 * l],
        [6.0 * l, 2.0 * l * l, -6.0 * l, 4.0 * l * l],
    ];
    let mb = [
        [156.0, 22.0 * l, 54.0, -13.0 * l],
        [22.0 * l, 4.0 * l * l, 13.0 * l, -3.0 * l * l],
        [54.0, 13.0 * l, 156.0, -22.0 * l],
        [-13.0 * l, -3.0 * l * l, -22.0 * l, 4.0 * l * l],
    ];
    let t = [1.0, sign, 1.0, sign];
    let kc = ei / (l * l * l);
    let mc = mass_per_m * l / 420.0;
    for i in 0..4 {
        for j in 0..4 {
            k[(d[i], d[j])] += kc * t[i] * t[j] * kb[i][j];
            m[(d[i], d[j])] += mc * t[i] * t[j] * mb[i][j];
        }
    }
}

/// Adds a spring of stiffness `kk` on the relative displacement `Σ c·x` given as (dof, coefficient).
fn add_spring(k: &mut DMatrix<f64>, row: &[(usize, f64)], kk: f64) {
    for &(i, ci) in row {
        for &(j, cj) in row {
            k[(i, j)] += kk * ci * cj;
        }
    }
}

/// Dot products of one row with N vectors, in four lanes each so the compiler can vectorise them
/// (the lane order is fixed, so results are reproducible).
#[inline(always)]
fn dots<const N: usize>(row: &[f64], v: &[&[f64]; N]) -> [f64; N] {
    let n = row.len();
    let split = n - n % 4;
    let mut out = [0.0f64; N];
    for (o, vj) in out.iter_mut().zip(v.iter()) {
        let vj = &vj[..n];
        let mut acc = [0.0f64; 4];
        for (r4, v4) in row[..split]
            .chunks_exact(4)
            .zip(vj[..split].chunks_exact(4))
        {
            acc[0] += r4[0] * v4[0];
            acc[1] += r4[1] * v4[1];
            acc[2] += r4[2] * v4[2];
            acc[3] += r4[3] * v4[3];
        }
        let mut r = (acc[0] + acc[1]) + (acc[2] + acc[3]);
        for (a, b) in row[split..].iter().zip(&vj[split..]) {
            r += a * b;
        }
        *o = r;
    }
    out
}

/// Hermite shape functions of an element of length `l` at ξ ∈ [0, 1] for `[v1, v1', v2, v2']`.
#[inline(always)]
pub fn hermite(xi: f64, l: f64) -> [f64; 4] {
    let x2 = xi * xi;
    let x3 = x2 * xi;
    [
        1.0 - 3.0 * x2 + 2.0 * x3,
        l * (xi - 2.0 * x2 + x3),
        3.0 * x2 - 2.0 * x3,
        l * (x3 - x2),
    ]
}

impl BridgeModel {
    /// Assembles the finite-element model, solves the generalised eigenproblem and keeps the modes
    /// below the cut-off, mass-normalised.
    pub fn build(p: &BridgeParams) -> Result<BridgeModel, SimError> {
        let g = &p.girder;
        let ns = g.span_count;
        let ne = g.elements_per_span;
        let le = g.span_length_m / ne as f64;
        let girder_nodes = ns * (ne + 1);
        let girder_mass = p.girder_mass_per_m_kg();
        let track_eccentricity_m = p.deck.track_eccentricity_m;
        let rail_height_m = p.deck.rail_height_above_shear_centre_m;
        if p.modes.rigid {
            return Ok(BridgeModel {
                span_count: ns,
                span_length_m: g.span_length_m,
                elements_per_span: ne,
                element_length_m: le,
                inv_element_length: 1.0 / le,
                modes: Vec::new(),
                omega: Vec::new(),
                zeta: p.modes.damping_ratio,
                gamma_y: Vec::new(),
                gamma_z: Vec::new(),
                phi_deck: Vec::new(),
                girder_mass_per_m_kg: girder_mass,
                track_eccentricity_m,
                rail_height_m,
                rail_smoothing_m: p.deck.rail_smoothing_half_length_m,
            });
        }
        let npe = p.pier.elements;
        let piers = ns.saturating_sub(1);
        let n_nodes = girder_nodes + piers * (npe + 1);
        let n = 6 * n_nodes;
        let mut k = DMatrix::<f64>::zeros(n, n);
        let mut m = DMatrix::<f64>::zeros(n, n);
        let gnode = |span: usize, j: usize| span * (ne + 1) + j;
        let pnode = |pier: usize, j: usize| girder_nodes + pier * (npe + 1) + j;

        // Girder elements.
        let e = g.elastic_modulus_pa;
        let gs = e / (2.0 * (1.0 + g.poisson_ratio));
        let polar = g.density_kg_per_m3 * (g.vertical_inertia_m4 + g.lateral_inertia_m4)
            + g.secondary_polar_inertia_kg_m2_per_m;
        for s in 0..ns {
            for el in 0..ne {
                let a = 6 * gnode(s, el);
                let b = 6 * gnode(s, el + 1);
                add_bar(&mut k, &mut m, [a, b], e * g.area_m2 / le, girder_mass * le);
                add_bar(
                    &mut k,
                    &mut m,
                    [a + 3, b + 3],
                    gs * g.torsion_constant_m4 / le,
                    polar * le,
                );
                add_beam(
                    &mut k,
                    &mut m,
                    [a + 1, a + 5, b + 1, b + 5],
                    1.0,
                    e * g.lateral_inertia_m4,
                    girder_mass,
                    le,
                );
                add_beam(
                    &mut k,
                    &mut m,
                    [a + 2, a + 4, b + 2, b + 4],
                    -1.0,
                    e * g.vertical_inertia_m4,
                    girder_mass,
                    le,
                );
            }
        }
        // Pier elements, node 0 at the fixed base.
        let pp = &p.pier;
        let lp = pp.height_m / npe as f64;
        let ep = pp.elastic_modulus_pa;
        let gp = ep / (2.0 * (1.0 + pp.poisson_ratio));
        let mp = pp.density_kg_per_m3 * pp.area_m2;
        let polar_p = pp.density_kg_per_m3 * (pp.lateral_inertia_m4 + pp.longitudinal_inertia_m4);
        for q in 0..piers {
            for el in 0..npe {
                let a = 6 * pnode(q, el);
                let b = 6 * pnode(q, el + 1);
                add_bar(
                    &mut k,
                    &mut m,
                    [a + 2, b + 2],
                    ep * pp.area_m2 / lp,
                    mp * lp,
                );
                add_bar(
                    &mut k,
                    &mut m,
                    [a + 5, b + 5],
                    gp * pp.torsion_constant_m4 / lp,
                    polar_p * lp,
                );
                add_beam(
                    &mut k,
                    &mut m,
                    [a + 1, a + 3, b + 1, b + 3],
                    -1.0,
                    ep * pp.lateral_inertia_m4,
                    mp,
                    lp,
                );
                add_beam(
                    &mut k,
                    &mut m,
                    [a, a + 4, b, b + 4],
                    1.0,
                    ep * pp.longitudinal_inertia_m4,
                    mp,
                    lp,
                );
            }
        }
        // Bearings: support i carries the end of span i-1 (sliding) and the start of span i (fixed).
        let br = &p.bearing;
        let hb = br.depth_below_shear_centre_m;
        for support in 0..=ns {
            let top = if support >= 1 && support < ns {
                Some(6 * pnode(support - 1, npe))
            } else {
                None
            };
            let mut ends = Vec::new();
            if support >= 1 {
                ends.push((
                    6 * gnode(support - 1, ne),
                    br.longitudinal_sliding_stiffness_n_per_m,
                ));
            }
            if support < ns {
                ends.push((
                    6 * gnode(support, 0),
                    br.longitudinal_fixed_stiffness_n_per_m,
                ));
            }
            for (gd, k_long) in ends {
                for side in [1.0, -1.0] {
                    let ry = side * br.half_spacing_m;
                    // Point on the girder at (0, ry, -hb): d = u + θ × r.
                    let mut rx = vec![(gd, 1.0), (gd + 4, -hb), (gd + 5, -ry)];
                    let mut rowy = vec![(gd + 1, 1.0), (gd + 3, hb)];
                    let mut rz = vec![(gd + 2, 1.0), (gd + 3, ry)];
                    if let Some(t) = top {
                        rx.extend([(t, -1.0), (t + 5, ry)]);
                        rowy.push((t + 1, -1.0));
                        rz.extend([(t + 2, -1.0), (t + 3, -ry)]);
                    }
                    add_spring(&mut k, &rx, k_long);
                    add_spring(&mut k, &rowy, br.lateral_stiffness_n_per_m);
                    add_spring(&mut k, &rz, br.vertical_stiffness_n_per_m);
                }
            }
        }
        // Remove the fixed pier-base DOFs.
        let free: Vec<usize> = (0..n)
            .filter(|&d| {
                let node = d / 6;
                !(node >= girder_nodes && (node - girder_nodes).is_multiple_of(npe + 1))
            })
            .collect();
        let nf = free.len();
        let kf = DMatrix::from_fn(nf, nf, |i, j| k[(free[i], free[j])]);
        let mf = DMatrix::from_fn(nf, nf, |i, j| m[(free[i], free[j])]);
        let chol = mf
            .clone()
            .cholesky()
            .ok_or_else(|| SimError::Bridge("mass matrix is not positive definite".into()))?;
        let l = chol.l();
        let x = l
            .solve_lower_triangular(&kf)
            .ok_or_else(|| SimError::Bridge("singular mass factor".into()))?;
        let a = l
            .solve_lower_triangular(&x.transpose())
            .ok_or_else(|| SimError::Bridge("singular mass factor".into()))?;
        let a = (&a + a.transpose()) * 0.5;
        let eig = SymmetricEigen::new(a);
        let two_pi = 2.0 * std::f64::consts::PI;
        let mut order: Vec<usize> = (0..nf)
            .filter(|&i| {
                let lam = eig.eigenvalues[i];
                lam > 0.0 && lam.sqrt() / two_pi <= p.modes.cutoff_hz
            })
            .collect();
        order.sort_by(|&i, &j| {
            eig.eigenvalues[i]
                .total_cmp(&eig.eigenvalues[j])
                .then(i.cmp(&j))
        });
        let nm = order.len();
        let rows = girder_nodes * FIELD_ROWS_PER_NODE;
        let mut phi_deck = vec![0.0; rows * nm];
        let mut omega = Vec::with_capacity(nm);
        let mut gamma_y = Vec::with_capacity(nm);
        let mut gamma_z = Vec::with_capacity(nm);
        let mut modes = Vec::with_capacity(nm);
        let lt = l.transpose();
        for (col, &i) in order.iter().enumerate() {
            let y = eig.eigenvectors.column(i).into_owned();
            let mut phi = lt
                .solve_upper_triangular(&y)
                .ok_or_else(|| SimError::Bridge("singular mass factor".into()))?;
            // Fix the sign so that the largest deck component is positive (reproducible output).
            let mut big = 0.0f64;
            for r in 0..girder_nodes * 6 {
                if phi[r].abs() > big.abs() + 1e-12 {
                    big = phi[r];
                }
            }
            if big < 0.0 {
                phi = -phi;
            }
            let mphi = &mf * &phi;
            let mut gy = 0.0;
            let mut gz = 0.0;
            let mut energy = [0.0f64; 5];
            let mut span_energy = vec![0.0f64; ns];
            for (fi, &d) in free.iter().enumerate() {
                let c = phi[fi] * mphi[fi];
                let node = d / 6;
                let dof = d % 6;
                if dof == 1 {
                    gy += mphi[fi];
                }
                if dof == 2 {
                    gz += mphi[fi];
                }
                if node < girder_nodes {
                    span_energy[node / (ne + 1)] += c;
                    let group = match dof {
                        0 => 3,
                        1 | 5 => 1,
                        2 | 4 => 0,
                        _ => 2,
                    };
                    energy[group] += c;
                } else {
                    energy[4] += c;
                }
            }
            let kind = if energy[3] > 0.5 {
                ModeKind::Longitudinal
            } else {
                let kinds = [
                    ModeKind::Vertical,
                    ModeKind::Lateral,
                    ModeKind::Torsional,
                    ModeKind::Longitudinal,
                    ModeKind::Pier,
                ];
                let mut best = 0;
                for gi in 1..5 {
                    if energy[gi] > energy[best] {
                        best = gi;
                    }
                }
                kinds[best]
            };
            let mut span = 0;
            for s in 1..ns {
                if span_energy[s] > span_energy[span] {
                    span = s;
                }
            }
            // Field rows of the girder nodes: [w, dw/dx = -θy, v, dv/dx = θz, θx].
            for node in 0..girder_nodes {
                let base = 6 * node;
                // Girder nodes come first and are all free, so their free index equals the DOF index.
                let vals = [
                    phi[base + 2],
                    -phi[base + 4],
                    phi[base + 1],
                    phi[base + 5],
                    phi[base + 3],
                ];
                for (r, v) in vals.iter().enumerate() {
                    phi_deck[(node * FIELD_ROWS_PER_NODE + r) * nm + col] = *v;
                }
            }
            let w = eig.eigenvalues[i].sqrt();
            omega.push(w);
            gamma_y.push(gy);
            gamma_z.push(gz);
            modes.push(ModeInfo {
                freq_hz: w / two_pi,
                kind,
                span: span + 1,
            });
        }
        Ok(BridgeModel {
            span_count: ns,
            span_length_m: g.span_length_m,
            elements_per_span: ne,
            element_length_m: le,
            inv_element_length: 1.0 / le,
            modes,
            omega,
            zeta: p.modes.damping_ratio,
            gamma_y,
            gamma_z,
            phi_deck,
            girder_mass_per_m_kg: girder_mass,
            track_eccentricity_m,
            rail_height_m,
            rail_smoothing_m: p.deck.rail_smoothing_half_length_m,
        })
    }

    /// The kept modes, by ascending frequency.
    pub fn modes(&self) -> &[ModeInfo] {
        &self.modes
    }

    /// Number of kept modes.
    pub fn mode_count(&self) -> usize {
        self.omega.len()
    }

    /// Circular frequencies, rad/s.
    pub fn omega(&self) -> &[f64] {
        &self.omega
    }

    /// Modal damping ratio.
    pub fn damping_ratio(&self) -> f64 {
        self.zeta
    }

    /// Modal participation of a uniform lateral and vertical ground acceleration: the modal load is
    /// `-Γ·a_g`.
    pub fn participation(&self) -> (&[f64], &[f64]) {
        (&self.gamma_y, &self.gamma_z)
    }

    /// Girder mass per metre including secondary dead load, kg/m.
    pub fn girder_mass_per_m_kg(&self) -> f64 {
        self.girder_mass_per_m_kg
    }

    /// Bridge length, m.
    pub fn length_m(&self) -> f64 {
        self.span_count as f64 * self.span_length_m
    }

    /// Number of spans.
    pub fn span_count(&self) -> usize {
        self.span_count
    }

    /// Lateral offset of the track centre from the girder centre, m.
    pub fn track_eccentricity_m(&self) -> f64 {
        self.track_eccentricity_m
    }

    /// Height of the rail top above the shear centre, m.
    pub fn rail_height_m(&self) -> f64 {
        self.rail_height_m
    }

    /// Number of field rows (five per girder node).
    pub fn field_rows(&self) -> usize {
        self.span_count * (self.elements_per_span + 1) * FIELD_ROWS_PER_NODE
    }

    /// The field row of the vertical displacement at midspan of span `s` (0-based).
    pub fn midspan_row(&self, s: usize) -> usize {
        (s * (self.elements_per_span + 1) + self.elements_per_span / 2) * FIELD_ROWS_PER_NODE
    }

    /// Locates the deck point at `x_m` from the bridge start; `None` off the bridge.
    #[inline(always)]
    pub fn locate(&self, x_m: f64) -> Option<DeckPoint> {
        if !(x_m >= 0.0 && x_m < self.length_m()) || self.omega.is_empty() {
            return None;
        }
        // Spans are whole numbers of elements, so one scaled position gives both indices.
        let u = x_m * self.inv_element_length;
        let last = self.span_count * self.elements_per_span - 1;
        let e = (u as usize).min(last);
        let span = e / self.elements_per_span;
        let el = e % self.elements_per_span;
        let xi = (u - e as f64).clamp(0.0, 1.0);
        Some(DeckPoint {
            row: (span * (self.elements_per_span + 1) + el) * FIELD_ROWS_PER_NODE,
            hermite: hermite(xi, self.element_length_m),
            linear: [1.0 - xi, xi],
        })
    }

    /// Physical field from modal coordinates: `out[row] = Σ φ[row][n]·q[n]`.
    pub fn modal_to_field(&self, q: &[f64], out: &mut [f64]) {
        let nm = self.omega.len();
        for (r, o) in out.iter_mut().enumerate() {
            let row = &self.phi_deck[r * nm..(r + 1) * nm];
            *o = row.iter().zip(q).map(|(a, b)| a * b).sum();
        }
    }

    /// Physical fields from modal coordinates, `fields[i][row] = Σ φ[row][n]·modal[i][n]`, for the
    /// field rows in `rows` only (the spans under the train); other rows are left as they are.
    pub fn modal_to_fields<const N: usize>(
        &self,
        modal: [&[f64]; N],
        fields: [&mut [f64]; N],
        rows: std::ops::Range<usize>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { self.modal_to_fields_avx2(modal, fields, rows) };
            return;
        }
        self.modal_to_fields_body(modal, fields, rows);
    }

    /// [`BridgeModel::modal_to_fields`] compiled with AVX2: four lanes in one register, the same
    /// operations in the same order (no fused multiply–add), so the same bits.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn modal_to_fields_avx2<const N: usize>(
        &self,
        modal: [&[f64]; N],
        fields: [&mut [f64]; N],
        rows: std::ops::Range<usize>,
    ) {
        self.modal_to_fields_body(modal, fields, rows);
    }

    /// The field transform itself, inlined into each compiled copy.
    #[inline(always)]
    fn modal_to_fields_body<const N: usize>(
        &self,
        modal: [&[f64]; N],
        fields: [&mut [f64]; N],
        rows: std::ops::Range<usize>,
    ) {
        let nm = self.omega.len();
        for r in rows {
            let row = &self.phi_deck[r * nm..(r + 1) * nm];
            let d = dots(row, &modal);
            for i in 0..N {
                fields[i][r] = d[i];
            }
        }
    }

    /// One field row from modal coordinates.
    #[inline(always)]
    pub fn modal_row(&self, q: &[f64], row: usize) -> f64 {
        let nm = self.omega.len();
        self.phi_deck[row * nm..(row + 1) * nm]
            .iter()
            .zip(q)
            .map(|(a, b)| a * b)
            .sum()
    }

    /// The field rows of spans `first..=last` (0-based, clamped to the bridge).
    pub fn span_rows(&self, first: usize, last: usize) -> std::ops::Range<usize> {
        let per_span = (self.elements_per_span + 1) * FIELD_ROWS_PER_NODE;
        let last = last.min(self.span_count - 1);
        let first = first.min(last);
        first * per_span..(last + 1) * per_span
    }

    /// The span index (0-based, clamped) at position `x_m`.
    pub fn span_at(&self, x_m: f64) -> usize {
        if x_m <= 0.0 {
            0
        } else {
            ((x_m / self.span_length_m) as usize).min(self.span_count - 1)
        }
    }

    /// Modal loads from field loads: `f_modal[n] = Σ φ[row][n]·loads[row]` (zero rows skipped).
    /// Inlined so that the step loop's AVX2 copy includes it.
    #[inline(always)]
    pub fn field_to_modal(&self, loads: &[f64], f_modal: &mut [f64]) {
        let nm = self.omega.len();
        f_modal.iter_mut().for_each(|f| *f = 0.0);
        for (r, &l) in loads.iter().enumerate() {
            if l != 0.0 {
                let row = &self.phi_deck[r * nm..(r + 1) * nm];
                for (f, p) in f_modal.iter_mut().zip(row) {
                    *f += p * l;
                }
            }
        }
    }

    /// Interpolates a field at a deck point.
    #[inline(always)]
    pub fn eval(&self, field: &[f64], p: &DeckPoint) -> DeckMotion {
        let a = p.row;
        let b = a + FIELD_ROWS_PER_NODE;
        let h = &p.hermite;
        DeckMotion {
            w: h[0] * field[a] + h[1] * field[a + 1] + h[2] * field[b] + h[3] * field[b + 1],
            v: h[0] * field[a + 2]
                + h[1] * field[a + 3]
                + h[2] * field[b + 2]
                + h[3] * field[b + 3],
            theta_x: p.linear[0] * field[a + 4] + p.linear[1] * field[b + 4],
        }
    }

    /// The deck points under a wheel at `x_m`: the point itself, or with rail smoothing the Simpson
    /// weights 1/6, 4/6, 1/6 at x − a, x, x + a (points off the bridge are the rigid ground).
    #[inline(always)]
    pub fn rail_points(&self, x_m: f64) -> RailPoints {
        let a = self.rail_smoothing_m;
        if a > 0.0 {
            RailPoints {
                points: [self.locate(x_m - a), self.locate(x_m), self.locate(x_m + a)],
                weights: [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0],
            }
        } else {
            RailPoints {
                points: [self.locate(x_m), None, None],
                weights: [1.0, 0.0, 0.0],
            }
        }
    }

    /// Whether any of the points lies on the bridge.
    #[inline]
    pub fn on_bridge(&self, r: &RailPoints) -> bool {
        r.points.iter().any(Option::is_some)
    }

    /// The weighted deck motion under a wheel.
    #[inline(always)]
    pub fn eval_rail(&self, field: &[f64], r: &RailPoints) -> DeckMotion {
        let mut m = DeckMotion::default();
        for (p, w) in r.points.iter().zip(r.weights) {
            if let Some(p) = p {
                let d = self.eval(field, p);
                m.w += w * d.w;
                m.v += w * d.v;
                m.theta_x += w * d.theta_x;
            }
        }
        m
    }

    /// Adds a wheel's load through the rail, with the weights of [`BridgeModel::eval_rail`].
    #[inline(always)]
    pub fn add_rail_load(&self, loads: &mut [f64], r: &RailPoints, fz: f64, fy: f64, mx: f64) {
        for (p, w) in r.points.iter().zip(r.weights) {
            if let Some(p) = p {
                self.add_load(loads, p, w * fz, w * fy, w * mx);
            }
        }
    }

    /// Adds a load at a deck point (vertical force `fz`, lateral force `fy` at the shear centre and a
    /// torque `mx`) to field loads, consistently with [`BridgeModel::eval`].
    #[inline(always)]
    pub fn add_load(&self, loads: &mut [f64], p: &DeckPoint, fz: f64, fy: f64, mx: f64) {
        let a = p.row;
        let b = a + FIELD_ROWS_PER_NODE;
        let h = &p.hermite;
        loads[a] += h[0] * fz;
        loads[a + 1] += h[1] * fz;
        loads[b] += h[2] * fz;
        loads[b + 1] += h[3] * fz;
        loads[a + 2] += h[0] * fy;
        loads[a + 3] += h[1] * fy;
        loads[b + 2] += h[2] * fy;
        loads[b + 3] += h[3] * fy;
        loads[a + 4] += p.linear[0] * mx;
        loads[b + 4] += p.linear[1] * mx;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of the field transform gives the bits of the baseline one (the dispatch must
    /// not change a simulation's result with the machine it runs on).
    #[test]
    fn modal_to_fields_has_the_same_bits_with_and_without_avx2() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/model");
        let model = crate::sim::Model::load(&dir).expect("the shipped model loads");
        let b = BridgeModel::build(&model.bridge).expect("the shipped bridge builds");
        let (nm, rows) = (b.mode_count(), b.field_rows());
        assert!(
            nm > 8 && nm % 4 != 0,
            "{nm} modes: the lanes and the tail are both exercised"
        );
        // Modal coordinates of mixed sizes and signs (a fixed, reproducible sequence).
        let q: Vec<f64> = (0..nm)
            .map(|n| (n as f64 * 0.7).sin() * 10f64.powi(n as i32 % 7 - 6))
            .collect();
        let qd: Vec<f64> = q.iter().map(|x| -3.1 * x + 1e-9).collect();
        let (mut d0, mut v0) = (vec![0.0; rows], vec![0.0; rows]);
        let (mut d1, mut v1) = (vec![0.0; rows], vec![0.0; rows]);
        b.modal_to_fields_body([&q, &qd], [&mut d0, &mut v0], 0..rows);
        b.modal_to_fields([&q, &qd], [&mut d1, &mut v1], 0..rows);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&d0), bits(&d1));
        assert_eq!(bits(&v0), bits(&v1));
        assert!(d0.iter().any(|x| *x != 0.0));
    }
}
