//! Validation of the track irregularity generator against the German spectra (model.md §2).

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use railquake::sim::irregularity::{IrregularityParams, Profile, Spectrum, analytic_rms, psd};

fn params(spectrum: Spectrum, lo: f64, hi: f64) -> IrregularityParams {
    IrregularityParams {
        spectrum,
        min_wavelength_m: lo,
        max_wavelength_m: hi,
        terms: 1000,
        grid_step_m: 0.1,
    }
}

fn sample_rms(p: &Profile) -> [f64; 4] {
    let mut acc = [0.0; 4];
    let mut n = 0.0;
    for (_, v) in p.samples() {
        for c in 0..4 {
            acc[c] += v[c] * v[c];
        }
        n += 1.0;
    }
    acc.map(|a| (a / n).sqrt())
}

/// model.md §8.1 spot value: S_v(Ω = 0.1) for low interference ≈ 3.81e-5 m²/(rad/m) [derived];
/// tolerance 0.5 % (the value is quoted to 3 digits).
#[test]
fn psd_spot_value() {
    let s = psd(Spectrum::GermanLow, 0.1)[0];
    assert!((s / 3.81e-5 - 1.0).abs() < 5e-3, "{s}");
}

/// The analytic band rms equals model.md §2.3's table (computed there, rounded to 2–3 digits):
/// tolerance 3 %.
#[test]
fn analytic_rms_matches_model_md_table() {
    let cases = [
        (
            Spectrum::GermanLow,
            1.0,
            120.0,
            [2.57e-3, 1.86e-3, 1.21e-3, 0.33e-3],
        ),
        (
            Spectrum::GermanLow,
            2.0,
            80.0,
            [2.07e-3, 1.50e-3, 1.17e-3, 0.32e-3],
        ),
        (
            Spectrum::GermanHigh,
            2.0,
            80.0,
            [3.39e-3, 2.56e-3, 1.92e-3, 0.44e-3],
        ),
    ];
    for (sp, lo, hi, want) in cases {
        let got = analytic_rms(sp, lo, hi);
        for c in 0..4 {
            assert!(
                (got[c] / want[c] - 1.0).abs() < 0.03,
                "{sp:?} {lo}-{hi} channel {c}: {} vs {}",
                got[c],
                want[c]
            );
        }
    }
}

/// A 20 km sample's rms per band is within 3 % of the analytic integral of the PSD (model.md §2.3,
/// issue 3), for each band and each of the four irregularities.
#[test]
fn sample_rms_per_band_within_3_percent() {
    for (sp, lo, hi, seed) in [
        (Spectrum::GermanLow, 1.0, 120.0, 7),
        (Spectrum::GermanLow, 2.0, 80.0, 8),
        (Spectrum::GermanHigh, 2.0, 80.0, 9),
    ] {
        let p = params(sp, lo, hi);
        let prof = Profile::generate(&p, seed, 0.0, 20_000.0, 0.2);
        let got = sample_rms(&prof);
        let want = analytic_rms(sp, lo, hi);
        eprintln!(
            "{sp:?} {lo}-{hi} m: sample/analytic rms = {:?}",
            (0..4)
                .map(|c| format!("{:.4}", got[c] / want[c]))
                .collect::<Vec<_>>()
        );
        for c in 0..4 {
            assert!(
                (got[c] / want[c] - 1.0).abs() < 0.03,
                "{sp:?} {lo}-{hi} channel {c}: {} vs {}",
                got[c],
                want[c]
            );
        }
    }
}

/// Welch PSD (Hann window, 50 % overlap, 2048-point segments) of a 20 km low-interference sample,
/// averaged over third-octave bins, lies within ±20 % of the formula in every bin of 2–30 m
/// wavelength (the estimate of ~40 averaged segments × several DFT lines has a few % scatter; the
/// band allows for the bin-average of a steep spectrum).
#[test]
fn welch_psd_matches_formula() {
    let p = params(Spectrum::GermanLow, 1.0, 150.0);
    let h = 0.25;
    let prof = Profile::generate(&p, 3, 0.0, 20_000.0, h);
    let x: Vec<f64> = prof.samples().map(|(_, v)| v[0]).collect();
    let nseg = 2048;
    let win: Vec<f64> = (0..nseg)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / nseg as f64).cos())
        .collect();
    let wss: f64 = win.iter().map(|w| w * w).sum();
    // Lines up to the shortest checked wavelength (2 m) only.
    let nf = (nseg as f64 * h / 2.0) as usize + 2;
    let mut pxx = vec![0.0; nf];
    let mut count = 0.0;
    let mut start = 0;
    // Precompute the DFT twiddles once per line, then correlate each segment.
    let two_pi = 2.0 * std::f64::consts::PI;
    while start + nseg <= x.len() {
        let seg: Vec<f64> = (0..nseg).map(|i| x[start + i] * win[i]).collect();
        for (j, pj) in pxx.iter_mut().enumerate().skip(1) {
            let (rs, rc) = (two_pi * j as f64 / nseg as f64).sin_cos();
            let (mut c, mut s) = (1.0f64, 0.0f64);
            let (mut re, mut im) = (0.0, 0.0);
            for v in &seg {
                re += v * c;
                im -= v * s;
                let cn = c * rc - s * rs;
                s = s * rc + c * rs;
                c = cn;
            }
            // One-sided PSD per unit Ω (rad/m): 2·h·|X|²/Σw² / (2π).
            *pj += 2.0 * h * (re * re + im * im) / wss / two_pi;
        }
        count += 1.0;
        start += nseg / 2;
    }
    let dw = two_pi / (nseg as f64 * h);
    let mut lo_w = two_pi / 30.0;
    while lo_w < two_pi / 2.0 {
        let hi_w = lo_w * 2f64.powf(1.0 / 3.0);
        let (mut est, mut want, mut n) = (0.0, 0.0, 0.0);
        for (j, pj) in pxx.iter().enumerate().skip(1) {
            let w = j as f64 * dw;
            if w >= lo_w && w < hi_w {
                est += pj / count;
                want += psd(Spectrum::GermanLow, w)[0];
                n += 1.0;
            }
        }
        assert!(n >= 1.0);
        let ratio = est / want;
        eprintln!(
            "welch bin {:.1}-{:.1} m: estimate/formula = {ratio:.3}",
            2.0 * std::f64::consts::PI / hi_w,
            2.0 * std::f64::consts::PI / lo_w
        );
        assert!(
            (ratio - 1.0).abs() < 0.2,
            "bin {lo_w:.3}-{hi_w:.3} rad/m: estimate/formula = {ratio:.3}"
        );
        lo_w = hi_w;
    }
}

/// Deterministic: the same seed gives the same sample, another seed a different one.
#[test]
fn seeded_and_deterministic() {
    let p = params(Spectrum::GermanLow, 1.5, 120.0);
    let a = Profile::generate(&p, 42, 0.0, 500.0, 0.1);
    let b = Profile::generate(&p, 42, 0.0, 500.0, 0.1);
    let c = Profile::generate(&p, 43, 0.0, 500.0, 0.1);
    assert_eq!(a.at(123.45), b.at(123.45));
    assert_ne!(a.at(123.45), c.at(123.45));
}
