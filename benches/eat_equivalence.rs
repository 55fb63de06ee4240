//! The fast sweep (record windows, shared PGA-0 run, bracketing and bisection) against the
//! brute-force full scan of whole records (every grid point of every job, each run over the whole
//! record) on config/paper.toml: its full grid and six ground motions, or the speeds in
//! `EAT_BENCH_SPEEDS`. Issue 11 asks that every limit PGA agree within the bisection tolerance
//! (grid step / 2^bisection_steps, 1.2 Gal on the paper grid); tests/eat_sweep.rs checks the same on
//! a reduced grid in every CI run, this harness on the paper's grid.
//!
//! `cargo bench --bench eat_equivalence [-- --full FILE]`. The full scan takes most of an hour on two
//! cores; it is done one speed at a time and its jobs are appended to FILE (JSON lines) as each
//! speed finishes, so that a second call reads them instead of recomputing (a changed grid or
//! model needs a new FILE). Prints every crossing that differs by more than the tolerance, the
//! largest difference per criterion, and the simulation counts.

#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use railquake::eat::simulate;
use railquake::sim::sweep::{self, CRITERIA, JobResult, Strategy};

#[path = "support/paper_spec.rs"]
mod paper_spec;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let spec = paper_spec::paper_spec();
    let args: Vec<String> = std::env::args().collect();
    let full_file = args
        .iter()
        .position(|a| a == "--full")
        .map(|i| PathBuf::from(&args[i + 1]))
        .unwrap_or_else(|| root.join("target/eat_equivalence_full.jsonl"));
    let model = simulate::load_model(&spec).unwrap();
    let fast_eval = simulate::evaluator(&spec, &model).unwrap();
    let full_eval = simulate::evaluator_windowed(&spec, &model, false).unwrap();
    let n_rec = spec.motions.len();
    let step = spec.sweep.pga_grid_gal[1] - spec.sweep.pga_grid_gal[0];
    let tol_gal = step / f64::from(1u32 << spec.sweep.bisection_steps);
    println!(
        "eat_equivalence: {} speeds x {} PGAs x {n_rec} ground motions, tolerance {tol_gal:.2} Gal, {} threads",
        spec.sweep.speeds_kmh.len(),
        spec.sweep.pga_grid_gal.len(),
        rayon::current_num_threads()
    );

    // The full scan, one speed at a time, kept in `full_file`.
    let mut full: BTreeMap<usize, JobResult> = BTreeMap::new();
    if let Ok(f) = std::fs::File::open(&full_file) {
        for line in std::io::BufReader::new(f).lines() {
            let j: JobResult = serde_json::from_str(&line.unwrap()).unwrap();
            full.insert(j.job, j);
        }
        println!(
            "{} full-scan jobs read from {}",
            full.len(),
            full_file.display()
        );
    }
    let t0 = Instant::now();
    for (si, v) in spec.sweep.speeds_kmh.iter().enumerate() {
        let jobs: Vec<usize> = (si * n_rec..(si + 1) * n_rec)
            .filter(|j| !full.contains_key(j))
            .collect();
        if jobs.is_empty() {
            continue;
        }
        let done = sweep::run_jobs(
            &full_eval,
            &spec.sweep,
            Strategy::FullScan,
            &jobs,
            &|_, _| {},
        )
        .unwrap();
        let mut out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&full_file)
            .unwrap();
        for j in done {
            writeln!(out, "{}", serde_json::to_string(&j).unwrap()).unwrap();
            full.insert(j.job, j);
        }
        eprintln!(
            "  full scan {v} km/h done, {:.0} s",
            t0.elapsed().as_secs_f64()
        );
    }
    let full_s = t0.elapsed().as_secs_f64();

    let t1 = Instant::now();
    let fast = sweep::run(&fast_eval, &spec.sweep, &|_, _| {}).unwrap();
    let fast_s = t1.elapsed().as_secs_f64();
    let full_sims: usize = full.values().map(|j| j.simulations).sum();
    println!(
        "fast sweep: {} simulations, {fast_s:.0} s; full scan: {full_sims} simulations ({full_s:.0} s computed now)",
        fast.simulations
    );

    let result = simulate::derive_result(&spec, fast.clone(), fast_s).unwrap();
    println!("fast sweep's table (km/h, Gal): {:?}", result.table);

    let mut worst = [0.0f64; CRITERIA.len()];
    let mut crossings = 0;
    let mut beyond = 0;
    for (j, a) in fast.critical.iter().enumerate() {
        let b = &full[&j].critical;
        for (c, (x, y)) in a
            .per_criterion_gal
            .iter()
            .zip(&b.per_criterion_gal)
            .enumerate()
        {
            let name = CRITERIA[c].key();
            match (x, y) {
                (Some(x), Some(y)) => {
                    crossings += 1;
                    let d = (x - y).abs();
                    worst[c] = worst[c].max(d);
                    if d > tol_gal {
                        beyond += 1;
                        println!(
                            "  {} km/h {} {name}: fast {x:.2} vs full {y:.2} Gal ({d:.2})",
                            a.speed_kmh, fast.records[a.record]
                        );
                    }
                }
                (None, None) => {}
                _ => {
                    beyond += 1;
                    println!(
                        "  {} km/h {} {name}: fast {x:?} vs full {y:?}",
                        a.speed_kmh, fast.records[a.record]
                    );
                }
            }
        }
    }
    println!(
        "{crossings} crossings compared, {beyond} beyond {tol_gal:.2} Gal; largest difference:"
    );
    for (c, w) in worst.iter().enumerate() {
        println!("  {:<14} {w:.3} Gal", CRITERIA[c].key());
    }
}
