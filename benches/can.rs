//! CAN codec throughput on the host: decoding acceleration and train frames, rejecting bad ones, and
//! encoding the alarm. `cargo bench --bench can -- --warm-up-time 1 --measurement-time 3`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use railquake::io::can::{CanCodec, CanIdMap};
use railquake::types::{AccelSample, AlarmState, BrakeAlarm};

/// Frames per iteration, so the reported rate is frames per second.
const BATCH: usize = 1024;

fn frames(codec: &CanCodec) -> Vec<(u32, [u8; 8])> {
    (0..BATCH)
        .map(|i| {
            let s = AccelSample {
                t_ns: 0,
                sensor_id: (i % 3) as u32 + 1,
                seq: i as u32,
                accel_gal: [i as f32 * 0.1, -(i as f32) * 0.2, 980.0],
                status: 0,
            };
            let f = codec.encode_accel(&s).expect("encodable");
            (u32::from(f.id), f.data)
        })
        .collect()
}

fn bench_codec(c: &mut Criterion) {
    let codec = CanCodec::new(CanIdMap::default()).expect("default map");
    let accel = frames(&codec);
    let mut g = c.benchmark_group("can_codec");
    g.throughput(Throughput::Elements(BATCH as u64));
    g.bench_function("decode_accel", |b| {
        b.iter(|| {
            let mut n = 0u32;
            for (id, data) in &accel {
                if codec.decode(black_box(*id), black_box(data), 1).is_ok() {
                    n += 1;
                }
            }
            n
        })
    });
    let bad: Vec<(u32, [u8; 8])> = accel.iter().map(|(id, d)| (id + 0x500, *d)).collect();
    g.bench_function("decode_unknown_id", |b| {
        b.iter(|| {
            bad.iter()
                .filter(|(id, d)| codec.decode(black_box(*id), black_box(d), 1).is_err())
                .count()
        })
    });
    let alarm = BrakeAlarm {
        t_ns: 0,
        sample_t_ns: 0,
        episode_id: 1,
        train_id: 7,
        sensor_id: 1,
        level: 0,
        state: AlarmState::Raised,
        pga_gal: 40.0,
        threshold_gal: 36.0,
        speed_kmh: 350.0,
    };
    g.bench_function("encode_alarm", |b| {
        b.iter(|| {
            (0..BATCH)
                .map(|_| codec.encode_alarm(black_box(&alarm), 0).data[7])
                .fold(0u8, u8::wrapping_add)
        })
    });
    g.finish();
}

criterion_group!(benches, bench_codec);
criterion_main!(benches);
