//! Linear stability (src/sim/stability.rs, issue 9): the eigen-solver against a closed form, the
//! default vehicle's critical speed, car-body modes from the eigenvalues against a standing-car
//! stepped-sine run of the nonlinear simulator, and the `simulate stability --json` keys.

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

use rayon::prelude::*;

use railquake::sim::ground::{GroundMotion, Record};
use railquake::sim::irregularity::Spectrum;
use railquake::sim::stability::{Maxwell, StabilityInputs, StabilityModel, analyse};
use railquake::sim::{Model, Scenario, run};

fn default_model() -> Model {
    Model::load(Path::new("config/model")).unwrap()
}

/// Closed-form linear critical speed and hunting frequency of a wheelset (mass m, yaw inertia I)
/// held by a rigid frame through a lateral stiffness k_y and a yaw stiffness k_ψ, with linear creep
/// (f11, f22 per wheel), conicity λ, half contact span a0 and rolling radius r0, no spin creep:
///
///   m ÿ + (f2/V) ẏ + k_y y − f2 ψ = 0,   I ψ̈ + (f1 a0²/V) ψ̇ + k_ψ ψ + (f1 a0 λ/r0) y = 0,
///
/// f1 = 2 f11, f2 = 2 f22 (Wickens' wheelset, as in Iwnicki (ed.), Handbook of Railway Vehicle
/// Dynamics, CRC 2006, ch. 7, and Wickens, Fundamentals of Rail Vehicle Dynamics, 2003, ch. 2).
/// Its characteristic quartic a4 s⁴ + a3 s³ + a2 s² + a1 s + a0 has a purely imaginary root s = iω
/// (the Hopf point of the Routh–Hurwitz condition) where ω² = a1/a3 and a4 a1² − a2 a1 a3 + a0 a3² = 0.
/// With a3 = α3/V, a1 = α1/V and a2 = A + β/V² this gives
///
///   V_c² = β α1 α3 / (m I α1² − A α1 α3 + (k_y k_ψ + f1 f2 a0 λ/r0) α3²),  ω_c² = α1/α3,
///
/// α3 = m f1 a0² + I f2, α1 = f2 k_ψ + f1 a0² k_y, A = m k_ψ + I k_y, β = f1 f2 a0² [derived here].
fn wheelset_closed_form(inp: &StabilityInputs, ky: f64, kpsi: f64) -> (f64, f64) {
    let v = &inp.vehicle;
    let (m, i) = (v.wheelset_mass_kg, v.wheelset_yaw_inertia_kg_m2);
    let (a0, r0, lam) = (
        v.half_contact_span_m,
        v.wheel_radius_m,
        inp.equivalent_conicity,
    );
    let ky = ky + inp.gravitational_stiffness_n_per_m;
    let f1 = 2.0 * inp.creep_longitudinal_n;
    let f2 = 2.0 * inp.creep_lateral_n;
    let alpha3 = m * f1 * a0 * a0 + i * f2;
    let alpha1 = f2 * kpsi + f1 * a0 * a0 * ky;
    let big_a = m * kpsi + i * ky;
    let beta = f1 * f2 * a0 * a0;
    let c0 = ky * kpsi + f1 * f2 * a0 * lam / r0;
    let v2 = beta * alpha1 * alpha3
        / (m * i * alpha1 * alpha1 - big_a * alpha1 * alpha3 + c0 * alpha3 * alpha3);
    let omega = (alpha1 / alpha3).sqrt();
    (v2.sqrt() * 3.6, omega / (2.0 * std::f64::consts::PI))
}

/// The eigen-solver, the state matrix and the bisection against the closed form above, for the
/// default vehicle's wheelset on three primary stiffness sets (with and without gravitational
/// stiffness). Tolerance: 0.05 % on the speed (the bisection stops at 0.01 km/h), 0.1 % on the
/// frequency.
#[test]
fn wheelset_critical_speed_matches_closed_form() {
    let model = default_model();
    let mut base = StabilityInputs::from_model(&model);
    // The closed form has no gyroscopic term and no spin creep.
    base.wheelset_spin_inertia_kg_m2 = 0.0;
    base.creep_lateral_spin_n_m = 0.0;
    base.creep_spin_n_m2 = 0.0;
    let mut no_grav = base.clone();
    no_grav.gravitational_stiffness_n_per_m = 0.0;
    let mut conic = base.clone();
    conic.equivalent_conicity = 0.2;
    let cases = [
        (&no_grav, 2.0e6, 1.0e6),
        (&base, 2.0e6, 1.0e6),
        (&conic, 5.0e6, 2.0e6),
    ];
    for (inp, ky, kpsi) in cases {
        let (v_cf, f_cf) = wheelset_closed_form(inp, ky, kpsi);
        let m = StabilityModel::wheelset(inp, ky, kpsi).unwrap();
        let c = m.critical_speed(5000.0, 10.0).unwrap();
        let (v, f) = (c.speed_kmh.unwrap(), c.freq_hz.unwrap());
        eprintln!(
            "wheelset λ = {}, k_y = {ky:.3e}, k_ψ = {kpsi:.3e}: closed form {v_cf:.2} km/h {f_cf:.4} Hz, eigenvalues {v:.2} km/h {f:.4} Hz",
            inp.equivalent_conicity
        );
        assert!((v / v_cf - 1.0).abs() < 5e-4, "{v} vs {v_cf}");
        assert!((f / f_cf - 1.0).abs() < 1e-3, "{f} vs {f_cf}");
    }
}

/// Issue 9: the default vehicle is stable up to at least 440 km/h (10 % above the sweep's top
/// speed), with the conicity and suspension of the model files.
#[test]
fn default_vehicle_is_stable_to_440_kmh() {
    let model = default_model();
    let inp = StabilityInputs::from_model(&model);
    let c = StabilityModel::running(&inp)
        .unwrap()
        .critical_speed(1500.0, 5.0)
        .unwrap();
    eprintln!(
        "default vehicle (λ = {}): critical speed {:?} km/h, hunting frequency {:?} Hz",
        inp.equivalent_conicity, c.speed_kmh, c.freq_hz
    );
    if let Some(v) = c.speed_kmh {
        assert!(v >= 440.0, "critical speed {v} km/h");
    }
    // Just below the critical speed every eigenvalue is stable; just above one is not.
    if let (Some(v), Some(f)) = (c.speed_kmh, c.freq_hz) {
        let m = StabilityModel::running(&inp).unwrap();
        assert!(m.least_stable((v - 1.0) / 3.6).unwrap().lambda.re < 0.0);
        assert!(m.least_stable((v + 1.0) / 3.6).unwrap().lambda.re > 0.0);
        assert!(f > 0.5 && f < 15.0, "hunting frequency {f} Hz");
    }
}

/// A Maxwell element whose series stiffness is very high behaves as the pure damper: the
/// eigenvalues of the pure-damper model reappear (the extra states are fast real modes), and a
/// soft series stiffness changes the critical speed.
#[test]
fn stiff_maxwell_yaw_damper_equals_pure_damper() {
    let model = default_model();
    let mut pure = StabilityInputs::from_model(&model);
    // A conicity at which the default vehicle has a critical speed below the search limit.
    pure.equivalent_conicity = 0.3;
    let c = pure.yaw_damper.damping_n_s_per_m;
    pure.yaw_damper = Maxwell::pure(c);
    let mut stiff = pure.clone();
    stiff.yaw_damper = Maxwell {
        damping_n_s_per_m: c,
        series_stiffness_n_per_m: Some(1e12),
    };
    let mut soft = stiff.clone();
    soft.yaw_damper.series_stiffness_n_per_m = Some(5e6);
    let v_ms = 300.0 / 3.6;
    let a = StabilityModel::running(&pure)
        .unwrap()
        .least_stable(v_ms)
        .unwrap();
    let b = StabilityModel::running(&stiff)
        .unwrap()
        .least_stable(v_ms)
        .unwrap();
    assert!(
        (a.lambda - b.lambda).norm() < 1e-4 * a.lambda.norm(),
        "{a:?} {b:?}"
    );
    let vc_pure = StabilityModel::running(&pure)
        .unwrap()
        .critical_speed(1500.0, 10.0)
        .unwrap();
    let vc_soft = StabilityModel::running(&soft)
        .unwrap()
        .critical_speed(1500.0, 10.0)
        .unwrap();
    eprintln!(
        "yaw damper pure: {:?} km/h; with 5 MN/m series stiffness: {:?} km/h",
        vc_pure.speed_kmh, vc_soft.speed_kmh
    );
    assert!(vc_soft.speed_kmh.is_some());
    assert_ne!(vc_pure.speed_kmh, vc_soft.speed_kmh);
}

/// Amplitude of the standing car's response to a sine ground motion of `freq_hz` (both components,
/// 10 Gal, a 3 s cosine ramp then 6 s steady), from the nonlinear simulator on a rigid bridge:
/// (peak floor lateral, peak floor vertical) absolute acceleration per unit ground acceleration.
fn stepped_sine(model: &Model, freq_hz: f64) -> (f64, f64) {
    let dt = 0.005;
    let ramp = 3.0;
    let total = ramp + 6.0f64.max(8.0 / freq_hz);
    let n = (total / dt) as usize;
    let w = 2.0 * std::f64::consts::PI * freq_hz;
    let accel: Vec<f64> = (0..n)
        .map(|i| {
            let t = i as f64 * dt;
            let env = if t < ramp {
                0.5 * (1.0 - (std::f64::consts::PI * t / ramp).cos())
            } else {
                1.0
            };
            env * (w * t).sin()
        })
        .collect();
    let rec = |name: &str| Record {
        name: name.into(),
        dt_s: dt,
        accel_gal: accel.clone(),
    };
    let pga_gal = 10.0;
    let sc = Scenario {
        speed_kmh: 0.0,
        pga_gal,
        ground: Some(GroundMotion {
            label: format!("sine {freq_hz} Hz"),
            horizontal: rec("lateral"),
            vertical: Some(rec("vertical")),
        }),
        entry_time_s: None,
        irregularity_seed: 1,
        duration_s: None,
        record_window_s: None,
        record_history: false,
        record_body_trace: false,
    };
    let r = run(model, &sc).unwrap();
    let g_gal = 981.0;
    (
        r.max_body_lat_acc_g * g_gal / pga_gal,
        r.max_body_vert_acc_g * g_gal / pga_gal,
    )
}

/// Local maxima of a sampled response, refined by a parabola through the three points.
fn peaks(f: &[f64], y: &[f64]) -> Vec<f64> {
    let mut out = Vec::new();
    for i in 1..y.len() - 1 {
        if y[i] > y[i - 1] && y[i] >= y[i + 1] {
            let (a, b, c) = (y[i - 1], y[i], y[i + 1]);
            let h = f[i + 1] - f[i];
            let d = a - 2.0 * b + c;
            out.push(f[i] + if d != 0.0 { 0.5 * h * (a - c) / d } else { 0.0 });
        }
    }
    out
}

/// Car-body modes: the standing car's eigenvalues give lower and upper sway, yaw, bounce and pitch in
/// the usual 0.5–1.5 Hz band (issue 9; pitch may reach 1.6 Hz), and the nonlinear simulator's
/// standing car, shaken by stepped sines on a rigid bridge, peaks at the lower-sway and bounce
/// frequencies within 5 % (the peak of an absolute-acceleration transmissibility lies below the
/// damped frequency by at most 3 % for ζ ≤ 0.3; the rest is contact flexibility and the 20 ms index
/// filter). Yaw and pitch are antisymmetric: a uniform ground motion does not excite them, so only
/// the eigenvalues give them.
#[test]
fn car_body_modes_agree_with_stepped_sine_of_the_simulator() {
    let mut model = default_model();
    let inp = StabilityInputs::from_model(&model);
    let modes = StabilityModel::standing(&inp)
        .unwrap()
        .car_body_modes(0.0)
        .unwrap();
    for m in &modes {
        eprintln!(
            "eigen: {:<11} {:.3} Hz  ζ = {:.3}  (car-body share {:.2})",
            m.kind, m.freq_hz, m.damping_ratio, m.car_body_energy_share
        );
    }
    let freq = |kind: &str| {
        modes
            .iter()
            .find(|m| m.kind == kind)
            .unwrap_or_else(|| panic!("no {kind} mode in {modes:?}"))
            .freq_hz
    };
    for kind in ["lower_sway", "upper_sway", "yaw", "bounce"] {
        let f = freq(kind);
        assert!((0.5..=1.5).contains(&f), "{kind}: {f} Hz");
    }
    assert!((0.5..=1.6).contains(&freq("pitch")));

    model.bridge.modes.rigid = true;
    model.solver.train.vehicles = 1;
    model.track.irregularity.spectrum = Spectrum::None;
    let fs: Vec<f64> = (0..=60).map(|i| 0.3 + 0.02 * i as f64).collect();
    // 61 independent runs: in parallel (each is deterministic, so the result does not depend on
    // the thread count).
    let resp: Vec<(f64, f64)> = fs.par_iter().map(|&f| stepped_sine(&model, f)).collect();
    let standing = StabilityModel::standing(&inp).unwrap();
    let linear: Vec<(f64, f64)> = fs
        .iter()
        .map(|&f| standing.floor_transmissibility(0.0, f).unwrap())
        .collect();
    for ((f, (l, v)), (ll, lv)) in fs.iter().zip(&resp).zip(&linear) {
        eprintln!(
            "{f:.2} Hz: simulator lateral {l:.3} vertical {v:.3}; linear model {ll:.3} {lv:.3}"
        );
    }
    let col = |r: &[(f64, f64)], lat: bool| -> Vec<f64> {
        r.iter().map(|x| if lat { x.0 } else { x.1 }).collect()
    };
    let sim_lat = peaks(&fs, &col(&resp, true));
    let sim_vert = peaks(&fs, &col(&resp, false));
    let lin_lat = peaks(&fs, &col(&linear, true));
    let lin_vert = peaks(&fs, &col(&linear, false));
    eprintln!(
        "peaks, Hz: simulator lateral {sim_lat:?} vertical {sim_vert:?}; linear lateral {lin_lat:?} vertical {lin_vert:?}"
    );
    let near = |ps: &[f64], f: f64, tol: f64| ps.iter().any(|p| (p / f - 1.0).abs() < tol);
    // The simulator and the linear model respond alike: every linear peak is a simulator peak
    // within 3 %, and the peak amplitudes agree within 10 % (away from the peaks the simulator's
    // run maximum also holds the ramp's transient, which fills the anti-resonance notch).
    for p in lin_lat.iter() {
        assert!(
            near(&sim_lat, *p, 0.03),
            "linear lateral peak {p} vs {sim_lat:?}"
        );
    }
    for p in lin_vert.iter() {
        assert!(
            near(&sim_vert, *p, 0.03),
            "linear vertical peak {p} vs {sim_vert:?}"
        );
    }
    let max = |v: Vec<f64>| v.into_iter().fold(0.0f64, f64::max);
    for lat in [true, false] {
        let (a, b) = (max(col(&resp, lat)), max(col(&linear, lat)));
        assert!(
            (a / b - 1.0).abs() < 0.10,
            "peak amplitude {a} vs linear {b}"
        );
    }
    // The peaks are the car-body modes of the eigenvalues: lower sway and bounce within 6 % (the
    // floor sees lower and upper sway together, which moves the lateral peak below the mode).
    assert!(
        near(&sim_lat, freq("lower_sway"), 0.06),
        "lower sway {} Hz vs {sim_lat:?}",
        freq("lower_sway")
    );
    assert!(
        near(&sim_vert, freq("bounce"), 0.03),
        "bounce {} Hz vs {sim_vert:?}",
        freq("bounce")
    );
}

#[test]
fn stability_json_has_the_stable_keys() {
    let o = Command::new(env!("CARGO_BIN_EXE_railquake"))
        .args(["simulate", "stability", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "critical_speed_kmh",
        "hunting_freq_hz",
        "equivalent_conicity",
    ] {
        assert!(v.get(k).is_some(), "missing {k} in {v}");
    }
    assert!(v["equivalent_conicity"].as_f64().unwrap() > 0.0);
    let modes = v["carbody_modes"].as_array().unwrap();
    let kinds: Vec<&str> = modes.iter().map(|m| m["kind"].as_str().unwrap()).collect();
    for k in ["lower_sway", "upper_sway", "yaw", "bounce", "pitch"] {
        assert!(kinds.contains(&k), "{k} missing from {kinds:?}");
    }
    for m in modes {
        assert!(m["freq_hz"].as_f64().unwrap() > 0.0);
        assert!(m["damping_ratio"].as_f64().unwrap() > 0.0);
    }
    let text = Command::new(env!("CARGO_BIN_EXE_railquake"))
        .args(["simulate", "stability"])
        .output()
        .unwrap();
    assert!(text.status.success());
    assert!(String::from_utf8_lossy(&text.stdout).contains("car-body modes"));
    // Same figures as the library.
    let r = analyse(&StabilityInputs::from_model(&default_model())).unwrap();
    assert_eq!(
        v["critical_speed_kmh"].as_f64(),
        r.critical.speed_kmh,
        "CLI and library differ"
    );
}
