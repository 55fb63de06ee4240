//! Validation of the time integrators on a single degree of freedom against the closed-form
//! solutions (Chopra, Dynamics of Structures, §2.2 free damped vibration and §3.1 harmonic forcing).

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use railquake::sim::integrator::{Newmark, Zhai};

const W: f64 = 2.0 * std::f64::consts::PI; // 1 Hz

/// Free damped vibration x(t) = e^{-ζωt}(x0 cos ω_d t + (v0 + ζω x0)/ω_d sin ω_d t).
fn free_exact(t: f64, zeta: f64) -> f64 {
    let wd = W * (1.0 - zeta * zeta).sqrt();
    (-zeta * W * t).exp() * ((wd * t).cos() + zeta * W / wd * (wd * t).sin())
}

/// Undamped response from rest to F0 sin(Ωt): (F0/k)/(1−r²)·(sin Ωt − r sin ωt).
fn forced_exact(t: f64, big_w: f64) -> f64 {
    let r = big_w / W;
    ((big_w * t).sin() - r * (W * t).sin()) / (1.0 - r * r) / (W * W)
}

/// Newmark average acceleration, dt = T/200, five periods: error < 0.5 % of the initial amplitude.
#[test]
fn newmark_free_damped_matches_closed_form() {
    let zeta = 0.05;
    let dt = 1.0 / 200.0;
    let nm = Newmark::average_acceleration(dt);
    let (m, c, k) = (1.0, 2.0 * zeta * W, W * W);
    let (mut x, mut v) = (1.0, 0.0);
    let mut a = -k * x / m;
    let mut worst = 0.0f64;
    for i in 1..=1000 {
        (x, v, a) = nm.sdof_step((m, c, k), (x, v, a), 0.0);
        worst = worst.max((x - free_exact(i as f64 * dt, zeta)).abs());
    }
    eprintln!("newmark free: max error {worst:.2e} of x0 = 1");
    assert!(worst < 5e-3, "max error {worst}");
}

/// Newmark average acceleration, forced at Ω = 0.6ω from rest, dt = T/200, five periods: error
/// < 0.5 % of the peak response.
#[test]
fn newmark_forced_matches_closed_form() {
    let dt = 1.0 / 200.0;
    let bw = 0.6 * W;
    let nm = Newmark::average_acceleration(dt);
    let (m, c, k) = (1.0, 0.0, W * W);
    let (mut x, mut v, mut a) = (0.0, 0.0, 0.0);
    let mut worst = 0.0f64;
    let mut peak = 0.0f64;
    for i in 1..=1000 {
        let t = i as f64 * dt;
        (x, v, a) = nm.sdof_step((m, c, k), (x, v, a), (bw * t).sin());
        let e = forced_exact(t, bw);
        peak = peak.max(e.abs());
        worst = worst.max((x - e).abs());
    }
    eprintln!("newmark forced: max error {:.2e} of peak", worst / peak);
    assert!(worst < 5e-3 * peak, "max error {worst} of peak {peak}");
}

/// Zhai's explicit method (ψ = φ = ½, Zhai 1996), free damped vibration at dt = T/200 over five
/// periods: error < 1 % of the initial amplitude (it is second order, like Newmark).
#[test]
fn zhai_free_damped_matches_closed_form() {
    let zeta = 0.05;
    let dt = 1.0 / 200.0;
    let (mut x, mut v) = ([1.0], [0.0]);
    let acc = |x: f64, v: f64| -2.0 * zeta * W * v - W * W * x;
    let mut a = [acc(1.0, 0.0)];
    let mut ap = a;
    let mut worst = 0.0f64;
    for i in 1..=1000 {
        Zhai {
            dt,
            psi: 0.5,
            phi: 0.5,
        }
        .predict(&mut x, &mut v, &a, &ap, i == 1);
        ap = a;
        a = [acc(x[0], v[0])];
        worst = worst.max((x[0] - free_exact(i as f64 * dt, zeta)).abs());
    }
    eprintln!("zhai free: max error {worst:.2e} of x0 = 1");
    assert!(worst < 1e-2, "max error {worst}");
}

/// Zhai's method with ψ = φ = ½ is stable for ωΔt < 2 and unstable above (measured here; the
/// engine keeps ωΔt ≤ 1).
#[test]
fn zhai_stability_limit() {
    let grows = |omega_dt: f64| {
        let dt = 1.0;
        let w2 = omega_dt * omega_dt;
        let (mut x, mut v) = ([1.0], [0.0]);
        let mut a = [-w2];
        let mut ap = a;
        for i in 1..=20_000 {
            Zhai {
                dt,
                psi: 0.5,
                phi: 0.5,
            }
            .predict(&mut x, &mut v, &a, &ap, i == 1);
            ap = a;
            a = [-w2 * x[0]];
            if x[0].abs() > 1e3 {
                return true;
            }
        }
        false
    };
    assert!(!grows(1.0));
    assert!(!grows(1.9));
    assert!(grows(2.1));
}
