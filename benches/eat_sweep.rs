//! The cold EAT sweep of config/paper.toml — the paper's full grid (21 speeds × 13 PGAs, 4 bisection
//! steps) over its six ground motions — on all cores rayon finds, then the warm start (sim-cache hit
//! to table ready). Prints the wall times, the run count, and where the time goes (per speed, per
//! ground motion, the slowest jobs).
//!
//! `cargo bench --bench eat_sweep`; `EAT_BENCH_SPEEDS=200,350` restricts the speeds for a short run.
//! The cold sweep never reads the cache; it writes its entry to the paper config's `cache_dir`
//! (target/sim-cache-paper, not committed), so that `railquake simulate eat --config
//! config/paper.toml --report DIR` afterwards draws the same result without recomputing.
//! Issue 11's targets: cold ≤ 60 s on the two-core development machine, warm ≤ 10 ms. The sweep
//! makes only the runs that decide the answer (src/sim/sweep.rs); "runs" below counts simulations.

#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Instant;

use railquake::eat::{cache, report, simulate};
use railquake::sim::sweep::{Evaluator, Indices};

/// Times every run of the wrapped evaluator.
struct Timed<'a> {
    inner: &'a dyn Evaluator,
    /// (speed km/h, record, PGA Gal, wall s).
    runs: Mutex<Vec<(f64, usize, f64, f64)>>,
}

impl Evaluator for Timed<'_> {
    fn evaluate(&self, speed_kmh: f64, record: usize, pga_gal: f64) -> Result<Indices, String> {
        let t = Instant::now();
        let r = self.inner.evaluate(speed_kmh, record, pga_gal);
        let s = t.elapsed().as_secs_f64();
        self.runs
            .lock()
            .unwrap()
            .push((speed_kmh, record, pga_gal, s));
        r
    }
    fn records(&self) -> usize {
        self.inner.records()
    }
    fn record_name(&self, record: usize) -> String {
        self.inner.record_name(record)
    }
}

#[path = "support/paper_spec.rs"]
mod paper_spec;

fn main() {
    let spec = paper_spec::paper_spec();
    let threads = rayon::current_num_threads();
    println!(
        "eat_sweep: {} speeds x {} PGAs x {} ground motions, {} bisection steps, {threads} threads",
        spec.sweep.speeds_kmh.len(),
        spec.sweep.pga_grid_gal.len(),
        spec.motions.len(),
        spec.sweep.bisection_steps
    );

    // Cold: model, key (hashes every record file), ground motions, sweep, derivation, store.
    let t0 = Instant::now();
    let model = simulate::load_model(&spec).unwrap();
    let key = simulate::cache_key(&spec, &model).unwrap();
    let eval = simulate::evaluator(&spec, &model).unwrap();
    let setup_s = t0.elapsed().as_secs_f64();
    let timed = Timed {
        inner: &eval,
        runs: Mutex::new(Vec::new()),
    };
    let last = std::sync::atomic::AtomicUsize::new(0);
    let progress = |done: usize, total: usize| {
        let decile = done * 10 / total.max(1);
        if last.fetch_max(decile, std::sync::atomic::Ordering::Relaxed) < decile {
            eprintln!("  {done}/{total} jobs, {:.0} s", t0.elapsed().as_secs_f64());
        }
    };
    let result = simulate::compute(&spec, &timed, &progress, t0).unwrap();
    cache::store(
        &spec.cache_dir,
        &key,
        railquake::sim::SIM_MODEL_VERSION,
        &result,
    )
    .unwrap();
    let cold_s = t0.elapsed().as_secs_f64();
    let runs = timed.runs.into_inner().unwrap();
    let run_s: f64 = runs.iter().map(|r| r.3).sum();
    println!(
        "cold sweep: {cold_s:.1} s wall ({setup_s:.2} s setup), {} runs, {run_s:.1} s of run time \
         ({:.2} s/run, parallel efficiency {:.0} %)",
        runs.len(),
        run_s / runs.len().max(1) as f64,
        100.0 * run_s / (cold_s * threads as f64)
    );

    // Warm: a hit, from the spec to the table ready (key hashing included).
    let t1 = Instant::now();
    let warm = simulate::resolve(&spec, &|_, _| {}).unwrap();
    let warm_ms = t1.elapsed().as_secs_f64() * 1e3;
    println!(
        "warm start (sim-cache {:?} to table ready): {warm_ms:.1} ms",
        warm.cache
    );

    // Where the time goes.
    let mut by_speed: BTreeMap<i64, (usize, f64)> = BTreeMap::new();
    let mut by_record: BTreeMap<usize, (usize, f64)> = BTreeMap::new();
    let mut by_job: BTreeMap<(i64, usize), (usize, f64)> = BTreeMap::new();
    for &(v, r, _, s) in &runs {
        let vk = v.round() as i64;
        for e in [
            by_speed.entry(vk).or_default(),
            by_record.entry(r).or_default(),
            by_job.entry((vk, r)).or_default(),
        ] {
            e.0 += 1;
            e.1 += s;
        }
    }
    println!("run time by speed (km/h: runs, s, share):");
    for (v, (n, s)) in &by_speed {
        println!(
            "  {v:>4}: {n:>4} runs {s:>8.1} s {:>5.1} %",
            100.0 * s / run_s
        );
    }
    println!("run time by ground motion:");
    for (r, (n, s)) in &by_record {
        println!(
            "  {:<48} {n:>4} runs {s:>8.1} s {:>5.1} %",
            report::short_name(&eval.record_name(*r)),
            100.0 * s / run_s
        );
    }
    let mut jobs: Vec<_> = by_job.into_iter().collect();
    jobs.sort_by(|a, b| b.1.1.total_cmp(&a.1.1));
    println!("slowest (speed, ground motion) jobs:");
    for ((v, r), (n, s)) in jobs.iter().take(8) {
        println!(
            "  {v:>4} km/h {:<44} {n:>3} runs {s:>7.1} s",
            report::short_name(&eval.record_name(*r))
        );
    }
    println!("table: {:?}", result.table);
    for c in report::paper_comparison(&result) {
        println!(
            "  {:.0} km/h: EAT {:.1} Gal vs Eq. 4.1 {:.1} Gal (envelope {:.1} Gal)",
            c.speed_kmh, c.eat_gal, c.paper_gal, c.envelope_gal
        );
    }
}
