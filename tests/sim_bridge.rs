//! Validation of the bridge model: natural frequencies against the Euler beam formula and the
//! EN 1991-2 window, a moving constant force against Frýba's series, and a sprung mass crossing a
//! span (Biggs / Yang & Yau 1997) against a high-accuracy modal solution.

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use railquake::sim::bridge::{BridgeModel, BridgeParams, ModeKind};
use railquake::sim::integrator::Zhai;

fn default_bridge() -> BridgeParams {
    let text = std::fs::read_to_string("config/model/bridge.toml").unwrap();
    toml::from_str(&text).unwrap()
}

/// One span on (almost) rigid point supports at the shear centre, no damping.
fn single_span(
    length_m: f64,
    e: f64,
    i: f64,
    mass_per_m: f64,
    elements: usize,
    cutoff_hz: f64,
) -> BridgeParams {
    let mut p = default_bridge();
    p.girder.span_count = 1;
    p.girder.span_length_m = length_m;
    p.girder.area_m2 = 1.0;
    p.girder.density_kg_per_m3 = mass_per_m;
    p.girder.secondary_dead_load_kg_per_m = 0.0;
    p.girder.vertical_inertia_m4 = i;
    p.girder.elastic_modulus_pa = e;
    p.girder.elements_per_span = elements;
    p.bearing.vertical_stiffness_n_per_m = 1e14;
    p.bearing.depth_below_shear_centre_m = 0.0;
    p.deck.track_eccentricity_m = 0.0;
    p.modes.cutoff_hz = cutoff_hz;
    p.modes.damping_ratio = 0.0;
    p
}

fn euler_f1(l: f64, ei: f64, m: f64) -> f64 {
    std::f64::consts::PI / (2.0 * l * l) * (ei / m).sqrt()
}

/// First vertical frequency of one 32 m span with the seed paper's section plus 12 t/m against
/// f = (π/2L²)√(EI/m) = 5.14 Hz (model.md §5.5): tolerance 0.5 % (bearing flexibility and the FE
/// discretisation are far below that).
#[test]
fn first_vertical_frequency_matches_euler_beam() {
    let full = default_bridge();
    let m = full.girder_mass_per_m_kg();
    let ei = full.girder.elastic_modulus_pa * full.girder.vertical_inertia_m4;
    let p = single_span(
        32.0,
        full.girder.elastic_modulus_pa,
        full.girder.vertical_inertia_m4,
        m,
        8,
        30.0,
    );
    let b = BridgeModel::build(&p).unwrap();
    let f = b
        .modes()
        .iter()
        .find(|m| m.kind == ModeKind::Vertical)
        .unwrap()
        .freq_hz;
    let want = euler_f1(32.0, ei, m);
    assert!((want - 5.14).abs() < 0.01, "formula gives {want}");
    eprintln!(
        "f_v1: FE {f:.4} Hz, formula {want:.4} Hz, ratio {:.5}",
        f / want
    );
    assert!((f / want - 1.0).abs() < 5e-3, "FE {f} Hz vs {want} Hz");
}

/// The full nine-span model (bearings, piers): every span's first vertical mode lies in the
/// EN 1991-2 window for L = 32 m, 3.03–7.09 Hz (model.md §5.3), and the modes are sorted.
#[test]
fn full_model_vertical_modes_in_en1991_window() {
    let b = BridgeModel::build(&default_bridge()).unwrap();
    let vertical: Vec<f64> = b
        .modes()
        .iter()
        .filter(|m| m.kind == ModeKind::Vertical)
        .map(|m| m.freq_hz)
        .collect();
    assert!(vertical.len() >= 9, "{} vertical modes", vertical.len());
    eprintln!(
        "full model first vertical modes: {:?}",
        vertical[..9]
            .iter()
            .map(|f| format!("{f:.3}"))
            .collect::<Vec<_>>()
    );
    for f in &vertical[..9] {
        assert!((3.03..=7.09).contains(f), "vertical mode at {f} Hz");
    }
    assert!(b.modes().windows(2).all(|w| w[0].freq_hz <= w[1].freq_hz));
    assert!(b.modes().iter().all(|m| m.freq_hz <= 40.0));
    assert!(b.modes().iter().any(|m| m.kind == ModeKind::Lateral));
    assert!(b.modes().iter().any(|m| m.kind == ModeKind::Torsional));
}

/// Frýba's series for the midspan deflection under a constant force P at speed v, normalised by the
/// static PL³/48EI (model.md §5.1): w/w0 = Σ_j 1/(j²(j²−α²))·[sin(jωt) − (α/j)sin(ω_j t)]·sin(jπ/2).
fn fryba_daf(alpha: f64) -> f64 {
    let n_t = 4000;
    let mut best = 0.0f64;
    for it in 0..=n_t {
        // ω t over the forced phase runs from 0 to π.
        let wt = std::f64::consts::PI * it as f64 / n_t as f64;
        let mut s = 0.0;
        for j in 1..=40 {
            let jf = j as f64;
            let sj = (jf * std::f64::consts::PI / 2.0).sin();
            if sj.abs() < 1e-12 {
                continue;
            }
            let wjt = jf * jf * wt / alpha;
            let term = if (jf * jf - alpha * alpha).abs() < 1e-9 {
                // Resonant limit of the first term: (1/2)(sin ωt − ωt cos ωt)/... handled by α ≠ 1 here.
                0.5 * (wt.sin() - wt * wt.cos())
            } else {
                ((jf * wt).sin() - alpha / jf * wjt.sin()) / (jf * jf * (jf * jf - alpha * alpha))
            };
            s += term * sj;
        }
        // w0 = 2PL³/(π⁴EI); static midspan = PL³/48EI, so the ratio is 96/π⁴.
        best = best.max(s * 96.0 / std::f64::consts::PI.powi(4));
    }
    best
}

/// Moving constant force on one simply supported span: the FE modal model integrated by Zhai's
/// method gives the dynamic amplification of Frýba's series within 1 % for α = 0.1 … 1.0, and the
/// series reproduces model.md §5.1's table within 0.5 %.
#[test]
fn moving_force_daf_matches_fryba() {
    let (l, e, i, m): (f64, f64, f64, f64) = (32.0, 34.5e9, 11.201, 34_360.0);
    let p = single_span(l, e, i, m, 16, 600.0);
    let b = BridgeModel::build(&p).unwrap();
    let f1 = euler_f1(l, e * i, m);
    let force = 100e3;
    let w_static = force * l.powi(3) / (48.0 * e * i);
    let table = [
        (0.1, 1.096),
        (0.3, 1.41),
        (0.5, 1.705),
        (0.6, 1.731),
        (0.8, 1.68),
        (1.0, 1.548),
    ];
    let nm = b.mode_count();
    let rows = b.field_rows();
    let mid = b.midspan_row(0);
    for (alpha, tab) in table {
        let series = if alpha == 1.0 {
            fryba_daf(0.999_999)
        } else {
            fryba_daf(alpha)
        };
        assert!(
            (series / tab - 1.0).abs() < 5e-3,
            "series {series} vs table {tab} at α = {alpha}"
        );
        let v = alpha * 2.0 * f1 * l;
        let t_cross = l / v;
        let n = 20_000;
        let dt = t_cross / n as f64;
        let (mut q, mut qd) = (vec![0.0; nm], vec![0.0; nm]);
        let (mut qa, mut qap) = (vec![0.0; nm], vec![0.0; nm]);
        let mut loads = vec![0.0; rows];
        let mut fmod = vec![0.0; nm];
        let mut field = vec![0.0; rows];
        let mut best = 0.0f64;
        let w = b.omega().to_vec();
        for k in 0..=n {
            if k > 0 {
                Zhai {
                    dt,
                    psi: 0.5,
                    phi: 0.5,
                }
                .predict(&mut q, &mut qd, &qa, &qap, k == 1);
            }
            b.modal_to_field(&q, &mut field);
            best = best.max(-field[mid]);
            loads.iter_mut().for_each(|x| *x = 0.0);
            if let Some(pt) = b.locate((v * dt * k as f64).min(l - 1e-9)) {
                b.add_load(&mut loads, &pt, -force, 0.0, 0.0);
            }
            b.field_to_modal(&loads, &mut fmod);
            std::mem::swap(&mut qa, &mut qap);
            for j in 0..nm {
                qa[j] = fmod[j] - w[j] * w[j] * q[j];
            }
            if k == 0 {
                qap.copy_from_slice(&qa);
            }
        }
        let daf = best / w_static;
        eprintln!(
            "alpha {alpha}: FE/Zhai DAF {daf:.4}, Fryba series {series:.4}, table {tab}, error {:.2e}",
            daf / series - 1.0
        );
        assert!(
            (daf / series - 1.0).abs() < 0.01,
            "α = {alpha}: FE/Zhai DAF {daf:.4} vs Frýba {series:.4}"
        );
    }
}

/// Reference solution of the sprung mass on a simply supported beam: 50 analytic sine modes,
/// Newmark average acceleration at dt = 1e-5 s, the rank-one coupling solved by Sherman–Morrison.
/// Returns (midspan deflection, vehicle acceleration) sampled every `every` steps of 1e-5 s.
fn sprung_mass_reference(
    l: f64,
    ei: f64,
    m: f64,
    mv: f64,
    kv: f64,
    v: f64,
) -> (Vec<f64>, Vec<f64>) {
    let nmod = 50;
    let g = 9.81;
    let dt = 1e-5;
    let steps = (l / v / dt).round() as usize;
    let phi = |n: usize, x: f64| {
        (2.0 / (m * l)).sqrt() * ((n as f64) * std::f64::consts::PI * x / l).sin()
    };
    let w2: Vec<f64> = (1..=nmod)
        .map(|n| ((n as f64) * std::f64::consts::PI / l).powi(4) * ei / m)
        .collect();
    let a0 = 4.0 / (dt * dt);
    let a2 = 4.0 / dt;
    // x[0] = z_v, x[1..] = q.
    let mut x = vec![0.0; nmod + 1];
    let mut vel = vec![0.0; nmod + 1];
    let mut acc = vec![0.0; nmod + 1];
    x[0] = -mv * g / kv;
    let mass: Vec<f64> = std::iter::once(mv)
        .chain(std::iter::repeat_n(1.0, nmod))
        .collect();
    let diag: Vec<f64> = std::iter::once(a0 * mv)
        .chain(w2.iter().map(|w| w + a0))
        .collect();
    let mut defl = Vec::new();
    let mut vacc = Vec::new();
    for k in 1..=steps {
        let xp = v * dt * k as f64;
        let u: Vec<f64> = std::iter::once(1.0)
            .chain((1..=nmod).map(|n| -phi(n, xp)))
            .collect();
        let mut rhs: Vec<f64> = (0..=nmod)
            .map(|i| mass[i] * (a0 * x[i] + a2 * vel[i] + acc[i]))
            .collect();
        rhs[0] -= mv * g;
        let dinv_b: Vec<f64> = (0..=nmod).map(|i| rhs[i] / diag[i]).collect();
        let dinv_u: Vec<f64> = (0..=nmod).map(|i| u[i] / diag[i]).collect();
        let ub: f64 = u.iter().zip(&dinv_b).map(|(a, b)| a * b).sum();
        let uu: f64 = u.iter().zip(&dinv_u).map(|(a, b)| a * b).sum();
        let coef = kv * ub / (1.0 + kv * uu);
        for i in 0..=nmod {
            let xn = dinv_b[i] - dinv_u[i] * coef;
            let an = a0 * (xn - x[i]) - a2 * vel[i] - acc[i];
            vel[i] += 0.5 * dt * (acc[i] + an);
            acc[i] = an;
            x[i] = xn;
        }
        if k % 10 == 0 {
            let wmid: f64 = (1..=nmod).map(|n| phi(n, l / 2.0) * x[n]).sum();
            defl.push(-wmid);
            vacc.push(acc[0]);
        }
    }
    (defl, vacc)
}

/// Sprung mass crossing a span, Yang & Yau (1997) / Biggs parameters (model.md §5.2: L = 25 m,
/// E = 2.87 GPa, I = 2.9 m⁴, m = 2303 kg/m, M_v = 5750 kg, k_v = 1595 kN/m, 100 km/h): the FE modal
/// bridge, the deck field and Zhai's method at dt = 1e-4 s (the engine's building blocks) agree with
/// the high-accuracy modal solution within 1 % of the peak midspan deflection and 3 % of the peak
/// vehicle acceleration. The static deflection under M_v·g is 2.21 mm, and the peak lies in the
/// published 2.2–2.9 mm band.
#[test]
fn sprung_mass_matches_high_accuracy_modal_solution() {
    let (l, e, i, m): (f64, f64, f64, f64) = (25.0, 2.87e9, 2.9, 2303.0);
    let (mv, kv, v) = (5750.0, 1595e3, 100.0 / 3.6);
    let g = 9.81;
    assert!((mv * g * l.powi(3) / (48.0 * e * i) / 2.21e-3 - 1.0).abs() < 0.01);
    let (ref_defl, ref_acc) = sprung_mass_reference(l, e * i, m, mv, kv, v);
    let p = single_span(l, e, i, m, 16, 500.0);
    let b = BridgeModel::build(&p).unwrap();
    let nm = b.mode_count();
    let rows = b.field_rows();
    let mid = b.midspan_row(0);
    let dt = 1e-4;
    let steps = (l / v / dt).round() as usize;
    let (mut q, mut qd, mut qa, mut qap) =
        (vec![0.0; nm], vec![0.0; nm], vec![0.0; nm], vec![0.0; nm]);
    let (mut zv, mut vv, mut av, mut avp) = ([-mv * g / kv], [0.0], [0.0], [0.0]);
    let mut field = vec![0.0; rows];
    let mut loads = vec![0.0; rows];
    let mut fmod = vec![0.0; nm];
    let w = b.omega().to_vec();
    let (mut max_err_d, mut peak_d, mut max_err_a, mut peak_a) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for k in 0..=steps {
        if k > 0 {
            Zhai {
                dt,
                psi: 0.5,
                phi: 0.5,
            }
            .predict(&mut q, &mut qd, &qa, &qap, k == 1);
            Zhai {
                dt,
                psi: 0.5,
                phi: 0.5,
            }
            .predict(&mut zv, &mut vv, &av, &avp, k == 1);
        }
        b.modal_to_field(&q, &mut field);
        let x = (v * dt * k as f64).min(l - 1e-9);
        let pt = b.locate(x).unwrap();
        let wb = b.eval(&field, &pt).w;
        let spring = kv * (zv[0] - wb);
        loads.iter_mut().for_each(|x| *x = 0.0);
        b.add_load(&mut loads, &pt, spring, 0.0, 0.0);
        b.field_to_modal(&loads, &mut fmod);
        std::mem::swap(&mut qa, &mut qap);
        for j in 0..nm {
            qa[j] = fmod[j] - w[j] * w[j] * q[j];
        }
        avp = av;
        av = [(-spring - mv * g) / mv];
        if k == 0 {
            qap.copy_from_slice(&qa);
            avp = av;
        }
        // The reference is sampled every 1e-4 s (every 10th step of 1e-5 s), starting at 1e-4 s.
        if k >= 1 && k - 1 < ref_defl.len() {
            let d = -field[mid];
            peak_d = peak_d.max(ref_defl[k - 1].abs());
            max_err_d = max_err_d.max((d - ref_defl[k - 1]).abs());
            peak_a = peak_a.max(ref_acc[k - 1].abs());
            max_err_a = max_err_a.max((av[0] - ref_acc[k - 1]).abs());
        }
    }
    eprintln!(
        "sprung mass: peak deflection {:.4} mm, max error {:.2e} of peak; peak vehicle acc {:.4} m/s2, max error {:.2e} of peak",
        peak_d * 1e3,
        max_err_d / peak_d,
        peak_a,
        max_err_a / peak_a
    );
    assert!(
        (2.2e-3..2.9e-3).contains(&peak_d),
        "peak deflection {peak_d}"
    );
    assert!(
        max_err_d < 0.01 * peak_d,
        "deflection error {max_err_d} of peak {peak_d}"
    );
    assert!(
        max_err_a < 0.03 * peak_a,
        "vehicle acceleration error {max_err_a} of peak {peak_a}"
    );
}
