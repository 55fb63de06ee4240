//! Benchmark of one coupled run: six vehicles, nine spans, 20 s of simulated time (issue 3,
//! "Performance"). Criterion reports the wall time per run and, through the throughput, integration
//! steps per second.

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use railquake::sim::engine::Simulator;
use railquake::sim::{Model, Scenario};

fn one_run(c: &mut Criterion) {
    let model = Model::load(Path::new("config/model")).unwrap();
    let sim = Simulator::new(&model).unwrap();
    let ground = railquake::sim::cli::resolve_ground(&model, "synthetic:medium", None).unwrap();
    // 80 km/h keeps all six cars on or near the bridge for the whole 20 s.
    let sc = Scenario {
        speed_kmh: 80.0,
        pga_gal: 100.0,
        ground,
        entry_time_s: Some(0.0),
        irregularity_seed: 1,
        duration_s: Some(20.0),
        record_window_s: None,
        record_history: false,
        record_body_trace: false,
    };
    let steps = sim.run(&sc).unwrap().steps;
    let mut group = c.benchmark_group("sim");
    group.sample_size(10);
    group.throughput(Throughput::Elements(steps));
    group.bench_function("run_6_vehicles_9_spans_20s", |b| {
        b.iter(|| black_box(sim.run(black_box(&sc)).unwrap()))
    });
    group.finish();
}

criterion_group!(benches, one_run);
criterion_main!(benches);
