//! Engine tests in virtual time: scenario tables (a speed profile and an acceleration trace in, the
//! expected alarm trace out) through one `check` helper, plus property tests.

use proptest::prelude::*;

use super::*;
use crate::config::{Config, DEFAULT_CONFIG_TOML};
use crate::types::{AccelSample, TrainReport, sample_status, train_flags};

const T0: u64 = 1_700_000_000_000_000_000;
const RATE_HZ: f64 = 100.0;

fn ns(t_s: f64) -> u64 {
    T0 + (t_s * 1e9).round() as u64
}

/// The default config with text edits applied (each `(from, to)` must occur).
fn config(edits: &[(&str, &str)]) -> Config {
    // The paper's Eq. 4.1 thresholds (36 Gal at 350 km/h), so that these tests do not depend on the
    // simulator's numbers; the simulated default is tested on its own.
    let mut text = DEFAULT_CONFIG_TOML.replacen("source = \"simulate\"", "source = \"paper\"", 1);
    for (from, to) in edits {
        assert!(text.contains(from), "edit target {from:?} not in config");
        text = text.replacen(from, to, 1);
    }
    Config::from_toml(&text, "test").unwrap()
}

/// One sensor, 1oo1, and optional further edits.
fn one_sensor(extra: &[(&str, &str)]) -> Config {
    let mut edits = vec![
        ("k = 2", "k = 1"),
        (
            "[[sensor]]\nid = 2\nname = \"pier P5, centre\"\nrate_hz = 100.0\n\n[[sensor]]\nid = 3\nname = \"pier P6, right\"\nrate_hz = 100.0\n",
            "",
        ),
    ];
    edits.extend_from_slice(extra);
    config(&edits)
}

/// Acceleration trace shapes (lateral axis y, plus a small deterministic x component).
#[derive(Debug, Clone, Copy)]
enum Shape {
    /// Deterministic noise of this amplitude, Gal.
    Noise(f64),
    /// A sine of amplitude (Gal) and frequency (Hz) on y, plus noise of 0.5 Gal.
    Sine(f64, f64),
    /// Not a number on every axis.
    NaN,
}

/// One step of a scenario.
#[derive(Debug, Clone, Copy)]
enum Step {
    /// A train report at t (s): id, speed (km/h), flags.
    Train(f64, u32, f32, u32),
    /// Samples for a sensor from t0 to t1 (s) at 100 Hz, with a shape.
    Accel(f64, f64, u32, Shape),
    /// Sensor samples with a status bit set, t0..t1.
    Status(f64, f64, u32, u32),
    /// An operator reset at t (s).
    Reset(f64),
}

/// An expected alarm change: (earliest s, latest s, train, level, raised?).
type Expect = (f64, f64, u32, u32, bool);

/// Deterministic pseudo-noise in [-1, 1] (an LCG: tests need no RNG crate state).
fn noise(i: u64, sensor: u32) -> f64 {
    let mut x = i
        .wrapping_mul(6364136223846793005)
        .wrapping_add(u64::from(sensor) * 1442695040888963407);
    x ^= x >> 33;
    (x % 20001) as f64 / 10000.0 - 1.0
}

/// Runs a scenario in virtual time (ticks every 10 ms) and returns the alarm trace.
fn run(cfg: &Config, steps: &[Step], end_s: f64) -> Vec<(f64, BrakeAlarm, AlarmCause)> {
    #[derive(Debug)]
    enum Ev {
        Sample(AccelSample),
        Train(TrainReport),
        Reset,
    }
    let mut events: Vec<(u64, u32, Ev)> = Vec::new();
    for (order, step) in steps.iter().enumerate() {
        let order = order as u32;
        match *step {
            Step::Train(t, id, v, flags) => events.push((
                ns(t),
                order,
                Ev::Train(TrainReport {
                    t_ns: ns(t),
                    position_m: 0.0,
                    train_id: id,
                    speed_kmh: v,
                    flags,
                }),
            )),
            Step::Reset(t) => events.push((ns(t), order, Ev::Reset)),
            Step::Accel(t0, t1, sensor, _) | Step::Status(t0, t1, sensor, _) => {
                let n0 = (t0 * RATE_HZ).round() as u64;
                let n1 = (t1 * RATE_HZ).round() as u64;
                for i in n0..n1 {
                    let t = i as f64 / RATE_HZ;
                    let (accel_gal, status) = match *step {
                        Step::Accel(.., Shape::Noise(a)) => (
                            [
                                (a * noise(i, sensor)) as f32,
                                (a * noise(i + 7, sensor)) as f32,
                                980.0,
                            ],
                            0,
                        ),
                        Step::Accel(.., Shape::Sine(a, f)) => (
                            [
                                (0.5 * noise(i, sensor)) as f32,
                                (a * (2.0 * std::f64::consts::PI * f * (t - t0)).sin()
                                    + 0.5 * noise(i + 7, sensor))
                                    as f32,
                                980.0,
                            ],
                            0,
                        ),
                        Step::Accel(.., Shape::NaN) => ([f32::NAN; 3], 0),
                        Step::Status(.., bits) => (
                            [
                                (0.5 * noise(i, sensor)) as f32,
                                (0.5 * noise(i + 7, sensor)) as f32,
                                980.0,
                            ],
                            bits,
                        ),
                        _ => unreachable!(),
                    };
                    events.push((
                        ns(t),
                        order,
                        Ev::Sample(AccelSample {
                            t_ns: ns(t),
                            sensor_id: sensor,
                            seq: i as u32,
                            accel_gal,
                            status,
                        }),
                    ));
                }
            }
        }
    }
    events.sort_by_key(|(t, order, _)| (*t, *order));
    let mut e = Engine::new(cfg, T0, 1);
    let mut trace = Vec::new();
    let mut next_tick = T0;
    let mut events = events.into_iter().peekable();
    let end = ns(end_s);
    loop {
        let next_ev = events.peek().map(|(t, _, _)| *t);
        let t = match next_ev {
            Some(te) if te <= next_tick => te,
            _ if next_tick <= end => next_tick,
            _ => break,
        };
        if Some(t) == next_ev && t <= next_tick {
            let (t, _, ev) = events.next().unwrap();
            match ev {
                Ev::Sample(s) => {
                    e.handle_sample(t, &s);
                }
                Ev::Train(r) => e.handle_train(t, &r),
                Ev::Reset => e.handle_reset(t),
            }
        } else {
            e.handle_tick(t);
            next_tick += 10_000_000;
        }
        while let Some(a) = e.poll_action() {
            if let Action::Alarm { alarm, cause } = a {
                trace.push(((t - T0) as f64 / 1e9, alarm, cause));
            }
        }
    }
    trace
}

/// Runs a scenario and checks the alarm trace against the expectations, in order.
fn check(cfg: &Config, steps: &[Step], end_s: f64, expect: &[Expect]) {
    let trace = run(cfg, steps, end_s);
    let got: Vec<String> = trace
        .iter()
        .map(|(t, a, c)| {
            format!(
                "{t:.3}s train {} level {} {:?} {c:?} pga {:.1} thr {:.1}",
                a.train_id, a.level, a.state, a.pga_gal, a.threshold_gal
            )
        })
        .collect();
    assert_eq!(
        trace.len(),
        expect.len(),
        "alarm trace:\n{}",
        got.join("\n")
    );
    for ((t, a, _), &(lo, hi, train, level, raised)) in trace.iter().zip(expect) {
        let ok = *t >= lo
            && *t <= hi
            && a.train_id == train
            && a.level == level
            && (a.state == AlarmState::Raised) == raised;
        assert!(ok, "expected {expect:?}\nalarm trace:\n{}", got.join("\n"));
    }
}

const IN: u32 = train_flags::IN_ZONE;
const LEFT: u32 = train_flags::LEFT_ZONE;

/// Train reports every 0.5 s from t0 to t1.
fn reports(t0: f64, t1: f64, id: u32, v: f32) -> Vec<Step> {
    let n = ((t1 - t0) / 0.5).round() as usize;
    (0..=n)
        .map(|i| Step::Train(t0 + 0.5 * i as f64, id, v, IN))
        .collect()
}

/// Sensor 1: 2 Gal noise until 10 s, a 50 Gal, 2 Hz lateral sine from 10 to 13 s, noise again until
/// `end_s` — the quake most scenarios use (above EAT(350) = 36 Gal, below EAT(150) = 60 Gal).
fn quake_on_sensor_1(end_s: f64) -> Vec<Step> {
    vec![
        Step::Accel(0.0, 10.0, 1, Shape::Noise(2.0)),
        Step::Accel(10.0, 13.0, 1, Shape::Sine(50.0, 2.0)),
        Step::Accel(13.0, end_s, 1, Shape::Noise(2.0)),
    ]
}

#[test]
fn quake_at_350_kmh_raises_brake_and_warning_levels() {
    // EAT(350) = 36 Gal (Eq. 4.1); the warning level is 0.7 × 36 = 25.2 Gal. A 50 Gal, 2 Hz
    // lateral sine from 10 s crosses 25.2 Gal at ≈ 10.04 s and 36 Gal at ≈ 10.07 s.
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 20.0, 7, 350.0);
    steps.extend(quake_on_sensor_1(20.0));
    check(
        &cfg,
        &steps,
        20.0,
        &[(10.0, 10.1, 7, 1, true), (10.0, 10.1, 7, 0, true)],
    );
}

#[test]
fn same_quake_at_150_kmh_raises_only_the_warning() {
    // EAT(150) = 60 Gal: a 50 Gal motion stays below it; 0.7 × 60 = 42 Gal is crossed.
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 20.0, 7, 150.0);
    steps.extend(quake_on_sensor_1(20.0));
    check(&cfg, &steps, 20.0, &[(10.0, 10.2, 7, 1, true)]);
}

#[test]
fn stale_speed_falls_back_to_line_maximum() {
    // The train reports 150 km/h until 2 s and then goes silent: after 3 s (train_stale_after_s) it
    // is treated as 350 km/h, so a 50 Gal motion at 10 s raises the brake alarm.
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 2.0, 7, 150.0);
    steps.push(Step::Accel(0.0, 10.0, 1, Shape::Noise(2.0)));
    steps.push(Step::Accel(10.0, 13.0, 1, Shape::Sine(50.0, 2.0)));
    check(
        &cfg,
        &steps,
        13.0,
        &[(10.0, 10.1, 7, 1, true), (10.0, 10.1, 7, 0, true)],
    );
}

#[test]
fn section_alarm_when_no_train_is_known() {
    let cfg = one_sensor(&[]);
    let steps = [
        Step::Accel(0.0, 10.0, 1, Shape::Noise(2.0)),
        Step::Accel(10.0, 13.0, 1, Shape::Sine(50.0, 2.0)),
    ];
    check(
        &cfg,
        &steps,
        14.0,
        &[(10.0, 10.1, 0, 1, true), (10.0, 10.1, 0, 0, true)],
    );
}

#[test]
fn absurd_speed_uses_line_maximum() {
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 20.0, 7, -80.0);
    steps.push(Step::Accel(0.0, 10.0, 1, Shape::Noise(2.0)));
    steps.push(Step::Accel(10.0, 13.0, 1, Shape::Sine(50.0, 2.0)));
    check(
        &cfg,
        &steps,
        13.0,
        &[(10.0, 10.1, 7, 1, true), (10.0, 10.1, 7, 0, true)],
    );
}

#[test]
fn latch_holds_until_quiet_and_operator_reset() {
    // Quiet from ≈ 13 s; release_after_s = 30 → a reset at 20 s is refused, one at 45 s releases.
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 50.0, 7, 350.0);
    steps.extend(quake_on_sensor_1(50.0));
    steps.push(Step::Reset(20.0));
    steps.push(Step::Reset(45.0));
    check(
        &cfg,
        &steps,
        50.0,
        &[
            (10.0, 10.1, 7, 1, true),
            (10.0, 10.1, 7, 0, true),
            (45.0, 45.0, 7, 0, false),
            (45.0, 45.0, 7, 1, false),
        ],
    );
}

#[test]
fn automatic_reset_after_quiet() {
    let cfg = one_sensor(&[("auto_reset = false", "auto_reset = true")]);
    let mut steps = reports(0.0, 50.0, 7, 350.0);
    steps.extend(quake_on_sensor_1(50.0));
    // Last activity at the hysteresis level (0.8 × 36 = 28.8 Gal) is the last peak ≈ 12.9 s.
    check(
        &cfg,
        &steps,
        50.0,
        &[
            (10.0, 10.1, 7, 1, true),
            (10.0, 10.1, 7, 0, true),
            (42.5, 43.1, 7, 0, false),
            (42.5, 43.1, 7, 1, false),
        ],
    );
}

#[test]
fn no_chatter_near_the_threshold() {
    // A motion hovering around EAT (34–38 Gal) raises once and never clears while it lasts.
    let cfg = one_sensor(&[("auto_reset = false", "auto_reset = true")]);
    let mut steps = reports(0.0, 30.0, 7, 350.0);
    steps.push(Step::Accel(0.0, 5.0, 1, Shape::Noise(1.0)));
    steps.push(Step::Accel(5.0, 30.0, 1, Shape::Sine(36.5, 1.5)));
    let trace = run(&cfg, &steps, 30.0);
    let level0: Vec<_> = trace.iter().filter(|(_, a, _)| a.level == 0).collect();
    assert_eq!(level0.len(), 1, "{trace:?}");
    assert_eq!(level0[0].1.state, AlarmState::Raised);
}

#[test]
fn train_leaving_clears_its_alarm_and_new_train_inherits_section_latch() {
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 12.0, 7, 350.0);
    steps.push(Step::Train(12.5, 7, 350.0, LEFT));
    steps.push(Step::Accel(0.0, 10.0, 1, Shape::Noise(2.0)));
    steps.push(Step::Accel(10.0, 11.0, 1, Shape::Sine(50.0, 2.0)));
    steps.push(Step::Accel(11.0, 20.0, 1, Shape::Noise(2.0)));
    // With train 7 gone, the section alarm is evaluated, but the quake is over: nothing raises.
    // Then a second quake with no train raises the section alarm, and train 9 entering inherits it.
    steps.push(Step::Accel(20.0, 22.0, 1, Shape::Sine(50.0, 2.0)));
    steps.push(Step::Accel(22.0, 30.0, 1, Shape::Noise(2.0)));
    steps.extend(reports(25.0, 30.0, 9, 120.0));
    check(
        &cfg,
        &steps,
        30.0,
        &[
            (10.0, 10.1, 7, 1, true),
            (10.0, 10.1, 7, 0, true),
            (12.5, 12.5, 7, 0, false),
            (12.5, 12.5, 7, 1, false),
            (20.0, 20.1, 0, 1, true),
            (20.0, 20.1, 0, 0, true),
            (25.0, 25.0, 9, 0, true),
            (25.0, 25.0, 9, 1, true),
        ],
    );
}

#[test]
fn two_out_of_three_needs_two_sensors() {
    // Default config: 3 sensors, 2oo3. One sensor alone shaking does not raise; two do.
    let cfg = config(&[]);
    let mut steps = reports(0.0, 30.0, 7, 350.0);
    for s in 1..=3 {
        steps.push(Step::Accel(0.0, 30.0, s, Shape::Noise(1.0)));
    }
    let mut one = steps.clone();
    one.retain(|st| !matches!(st, Step::Accel(_, _, 1, _)));
    one.push(Step::Accel(0.0, 10.0, 1, Shape::Noise(1.0)));
    one.push(Step::Accel(10.0, 13.0, 1, Shape::Sine(50.0, 2.0)));
    one.push(Step::Accel(13.0, 30.0, 1, Shape::Noise(1.0)));
    check(&cfg, &one, 30.0, &[]);

    let mut two = one.clone();
    two.retain(|st| !matches!(st, Step::Accel(_, _, 2, _)));
    two.push(Step::Accel(0.0, 10.2, 2, Shape::Noise(1.0)));
    two.push(Step::Accel(10.2, 13.0, 2, Shape::Sine(50.0, 2.0)));
    two.push(Step::Accel(13.0, 30.0, 2, Shape::Noise(1.0)));
    // Sensor 2 starts 0.2 s later, inside the 0.5 s coincidence window.
    check(
        &cfg,
        &two,
        30.0,
        &[(10.2, 10.3, 7, 1, true), (10.2, 10.3, 7, 0, true)],
    );
}

#[test]
fn losing_sensors_degrades_the_vote_explicitly() {
    // 2oo3; sensors 2 and 3 go silent at 5 s → stale after 0.2 s → 1oo2 then 1oo1, and a quake seen
    // by sensor 1 alone now raises.
    let cfg = config(&[]);
    let mut steps = reports(0.0, 30.0, 7, 350.0);
    steps.push(Step::Accel(0.0, 10.0, 1, Shape::Noise(1.0)));
    steps.push(Step::Accel(10.0, 13.0, 1, Shape::Sine(50.0, 2.0)));
    steps.push(Step::Accel(0.0, 5.0, 2, Shape::Noise(1.0)));
    steps.push(Step::Accel(0.0, 5.0, 3, Shape::Noise(1.0)));
    check(
        &cfg,
        &steps,
        13.0,
        &[(10.0, 10.1, 7, 1, true), (10.0, 10.1, 7, 0, true)],
    );

    // The mode changes are published.
    let mut e = Engine::new(&cfg, T0, 1);
    for i in 0..100u32 {
        e.handle_sample(
            ns(f64::from(i) / 100.0),
            &AccelSample {
                t_ns: ns(f64::from(i) / 100.0),
                sensor_id: 1,
                seq: i,
                accel_gal: [0.1 * i as f32, 0.0, 0.0],
                status: 0,
            },
        );
    }
    e.handle_tick(ns(1.0));
    let modes: Vec<_> = std::iter::from_fn(|| e.poll_action())
        .filter_map(|a| match a {
            Action::Mode {
                mode,
                vote_k,
                vote_n,
                ..
            } => Some((mode, vote_k, vote_n)),
            _ => None,
        })
        .collect();
    assert_eq!(
        modes,
        vec![(Mode::Degraded, 1, 1)],
        "both silent sensors go stale in one tick"
    );
    assert_eq!(e.status(ns(1.0)).mode, Mode::Degraded);
}

#[test]
fn all_sensors_lost_latches_a_fail_safe_alarm() {
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 5.0, 7, 350.0);
    steps.push(Step::Accel(0.0, 2.0, 1, Shape::Noise(1.0)));
    let trace = run(&cfg, &steps, 5.0);
    assert_eq!(trace.len(), 2, "{trace:?}"); // section (no: train known) — train 7 and section
    assert!(
        trace
            .iter()
            .all(|(t, a, c)| *c == AlarmCause::AllSensorsFailed
                && a.level == 0
                && a.state == AlarmState::Raised
                && (2.2..2.3).contains(t))
    );
}

#[test]
fn nan_samples_are_rejected_and_sensor_marked_faulty() {
    // faulty_after_rejects = 5: five NaN samples make the single sensor faulty → fail-safe alarm.
    let cfg = one_sensor(&[]);
    let mut steps = reports(0.0, 5.0, 7, 350.0);
    steps.push(Step::Accel(0.0, 2.0, 1, Shape::Noise(1.0)));
    steps.push(Step::Accel(2.0, 2.05, 1, Shape::NaN));
    steps.push(Step::Accel(2.05, 5.0, 1, Shape::Noise(1.0)));
    let trace = run(&cfg, &steps, 5.0);
    assert!(
        trace
            .iter()
            .any(|(t, a, c)| *c == AlarmCause::AllSensorsFailed
                && a.train_id == 7
                && (2.04..2.05).contains(t)),
        "{trace:?}"
    );
}

#[test]
fn flat_line_sensor_stops_voting() {
    let cfg = config(&[]);
    let mut e = Engine::new(&cfg, T0, 1);
    let mut faults = Vec::new();
    for i in 0..400u32 {
        let t = ns(f64::from(i) / 100.0);
        for s in 1..=3u32 {
            let a = if s == 2 {
                [3.0, 3.0, 3.0]
            } else {
                [noise(u64::from(i), s) as f32, 0.0, 0.0]
            };
            e.handle_sample(
                t,
                &AccelSample {
                    t_ns: t,
                    sensor_id: s,
                    seq: i,
                    accel_gal: a,
                    status: 0,
                },
            );
        }
        e.handle_tick(t);
        while let Some(a) = e.poll_action() {
            if let Action::SensorHealth {
                sensor_id,
                fault,
                t_ns,
            } = a
            {
                faults.push((sensor_id, fault, (t_ns - T0) as f64 / 1e9));
            }
        }
    }
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert_eq!(faults[0].0, 2);
    assert_eq!(faults[0].1, Some(FaultKind::FlatLine));
    assert!(
        (faults[0].2 - 2.0).abs() < 0.02,
        "flat for flatline_s = 2 s: {faults:?}"
    );
}

#[test]
fn duplicates_and_out_of_order_are_counted_not_double_voted() {
    // 2oo3 with sensor 1 shaking and its samples delivered twice: a duplicate must not count as a
    // second vote.
    let cfg = config(&[]);
    let mut e = Engine::new(&cfg, T0, 1);
    let mut raised = false;
    for i in 0..300u32 {
        let t = ns(f64::from(i) / 100.0);
        let y = 60.0 * (2.0 * std::f64::consts::PI * 2.0 * f64::from(i) / 100.0).sin();
        let s1 = AccelSample {
            t_ns: t,
            sensor_id: 1,
            seq: i,
            accel_gal: [0.0, y as f32, 0.0],
            status: 0,
        };
        e.handle_sample(t, &s1);
        e.handle_sample(t, &s1);
        if i > 2 {
            // And an old one, out of order.
            let old = AccelSample {
                seq: i - 2,
                t_ns: t - 20_000_000,
                ..s1
            };
            e.handle_sample(t, &old);
        }
        for s in 2..=3u32 {
            let a = [noise(u64::from(i), s) as f32, 0.0, 0.0];
            e.handle_sample(
                t,
                &AccelSample {
                    t_ns: t,
                    sensor_id: s,
                    seq: i,
                    accel_gal: a,
                    status: 0,
                },
            );
        }
        while let Some(a) = e.poll_action() {
            raised |= matches!(a, Action::Alarm { alarm, .. } if alarm.state == AlarmState::Raised);
        }
    }
    assert!(!raised);
    let c = e.counters();
    // Two stale samples per step never reach faulty_after_rejects = 5 in a row: no resync.
    assert_eq!(
        c.rejected,
        300 + 297,
        "duplicates and out-of-order samples are counted"
    );
    assert_eq!(c.samples, 900);
}

#[test]
fn sequence_gaps_are_counted() {
    let cfg = one_sensor(&[]);
    let mut e = Engine::new(&cfg, T0, 1);
    for (i, seq) in [0u32, 1, 2, 5, 6, u32::MAX, 0].iter().enumerate() {
        let t = ns(i as f64 / 100.0);
        e.handle_sample(
            t,
            &AccelSample {
                t_ns: t,
                sensor_id: 1,
                seq: *seq,
                accel_gal: [0.1 * i as f32, 0.0, 0.0],
                status: 0,
            },
        );
    }
    let c = e.counters();
    // 2→5 misses 2; 6→u32::MAX is "older" (wrapping difference ≥ 2^31): dropped; then 0 follows 6
    // with a jump of 2^32 − 6 … which is also "older". Both dropped and counted.
    assert_eq!(c.gaps, 1);
    assert_eq!(c.missing, 2);
    assert_eq!(c.rejected, 2);
}

#[test]
fn restarted_sensor_is_resynchronised() {
    // A sensor reboots: sequence and clock restart below the last values. After
    // faulty_after_rejects (5) dropped samples in a row its new sequence is accepted.
    let cfg = one_sensor(&[]);
    let mut e = Engine::new(&cfg, T0, 1);
    let mut accepted = 0;
    for i in 0..100u32 {
        let seq = if i < 50 { 1000 + i } else { i - 50 };
        let t = ns(f64::from(i) / 100.0);
        let t_sample = if i < 50 { t } else { t - 10_000_000_000 };
        let o = e.handle_sample(
            t,
            &AccelSample {
                t_ns: t_sample,
                sensor_id: 1,
                seq,
                accel_gal: [0.1 * (i % 5) as f32, 0.0, 0.0],
                status: 0,
            },
        );
        accepted += u32::from(o.accepted);
    }
    assert_eq!(accepted, 100 - 5);
    let resyncs = std::iter::from_fn(|| e.poll_action())
        .filter(|a| {
            matches!(
                a,
                Action::Health {
                    kind: HealthKind::Resync,
                    ..
                }
            )
        })
        .count();
    assert_eq!(resyncs, 1);
}

#[test]
fn saturated_sensor_still_votes_and_self_test_failure_does_not() {
    let cfg = config(&[]);
    let mut steps = reports(0.0, 10.0, 7, 350.0);
    steps.push(Step::Status(0.0, 10.0, 1, sample_status::SATURATED));
    steps.push(Step::Status(0.0, 10.0, 2, sample_status::SELF_TEST_FAILED));
    steps.push(Step::Accel(0.0, 10.0, 3, Shape::Noise(1.0)));
    let trace = run(&cfg, &steps, 10.0);
    assert!(trace.is_empty(), "{trace:?}");
    let mut e = Engine::new(&cfg, T0, 1);
    for i in 0..10u32 {
        let t = ns(f64::from(i) / 100.0);
        e.handle_sample(
            t,
            &AccelSample {
                t_ns: t,
                sensor_id: 2,
                seq: i,
                accel_gal: [0.1 * i as f32, 0.0, 0.0],
                status: sample_status::SELF_TEST_FAILED,
            },
        );
    }
    assert_eq!(e.status(ns(0.1)).healthy_sensors, 2);
}

#[test]
fn episodes_open_on_trigger_with_pre_buffer_and_close_after_post() {
    let cfg = one_sensor(&[]);
    let mut e = Engine::new(&cfg, T0, 42);
    let mut opened = None;
    let mut closed = None;
    for i in 0..6000u32 {
        let t_s = f64::from(i) / 100.0;
        let t = ns(t_s);
        let y = if (10.0..11.0).contains(&t_s) {
            8.0 * (2.0 * std::f64::consts::PI * 2.0 * t_s).sin()
        } else {
            0.3 * noise(u64::from(i), 1)
        };
        e.handle_sample(
            t,
            &AccelSample {
                t_ns: t,
                sensor_id: 1,
                seq: i,
                accel_gal: [0.0, y as f32, 0.0],
                status: 0,
            },
        );
        e.handle_tick(t);
        while let Some(a) = e.poll_action() {
            match a {
                Action::EpisodeOpened {
                    episode_id,
                    t_ns,
                    pre_from_ns,
                    ..
                } => opened = Some((episode_id, t_ns, pre_from_ns)),
                Action::EpisodeClosed { episode_id, t_ns } => closed = Some((episode_id, t_ns)),
                _ => {}
            }
        }
    }
    let (id, t_open, pre) = opened.unwrap();
    assert_eq!(id, 42);
    let t_open_s = (t_open - T0) as f64 / 1e9;
    assert!((10.0..10.1).contains(&t_open_s), "{t_open_s}");
    assert_eq!(t_open - pre, 10_000_000_000, "pre_s = 10");
    let (cid, t_close) = closed.unwrap();
    assert_eq!(cid, 42);
    let t_close_s = (t_close - T0) as f64 / 1e9;
    // Last trigger ≈ 10.9 s; post_s = 20.
    assert!((30.8..31.0).contains(&t_close_s), "{t_close_s}");
}

#[test]
fn same_inputs_give_identical_decisions() {
    let cfg = config(&[]);
    let mut steps = reports(0.0, 30.0, 7, 300.0);
    for s in 1..=3 {
        steps.push(Step::Accel(0.0, 10.0, s, Shape::Noise(3.0)));
        steps.push(Step::Accel(
            10.0,
            14.0,
            s,
            Shape::Sine(45.0 + f64::from(s), 1.7),
        ));
        steps.push(Step::Accel(14.0, 30.0, s, Shape::Noise(3.0)));
    }
    let a = run(&cfg, &steps, 30.0);
    let b = run(&cfg, &steps, 30.0);
    assert!(!a.is_empty());
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
}

/// One sample of a property run: the outcome, the threshold, whether the alarm was latched before,
/// and the actions the sample produced.
type PropStep = (SampleOutcome, f64, bool, Vec<Action>);

/// A 1oo1 engine with a train at `speed_kmh` and an arbitrary trace on sensor 1.
fn property_run(speed_kmh: f32, trace: &[(f32, f32)]) -> (Vec<PropStep>, f64) {
    let cfg = one_sensor(&[("lowpass_hz = 25.0\n", "")]);
    let mut e = Engine::new(&cfg, T0, 1);
    e.handle_train(
        T0,
        &TrainReport {
            t_ns: T0,
            position_m: 0.0,
            train_id: 5,
            speed_kmh,
            flags: IN,
        },
    );
    while e.poll_action().is_some() {}
    let threshold = e.threshold_gal(5).unwrap();
    let mut out = Vec::new();
    for (i, &(x, y)) in trace.iter().enumerate() {
        let t = T0 + (i as u64 + 1) * 10_000_000;
        let latched_before = e.is_latched(5, 0);
        let o = e.handle_sample(
            t,
            &AccelSample {
                t_ns: t,
                sensor_id: 1,
                seq: i as u32,
                accel_gal: [x, y, 0.0],
                status: 0,
            },
        );
        // Keep the train fresh.
        e.handle_train(
            t,
            &TrainReport {
                t_ns: t,
                position_m: 0.0,
                train_id: 5,
                speed_kmh,
                flags: IN,
            },
        );
        let actions: Vec<Action> = std::iter::from_fn(|| e.poll_action()).collect();
        out.push((o, threshold, latched_before, actions));
    }
    (out, threshold)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// An exceedance by a healthy voted sensor always raises the brake alarm in the same sample.
    #[test]
    fn exceedance_raises_in_the_same_sample(
        speed in 0.0f32..400.0,
        trace in proptest::collection::vec((-120.0f32..120.0, -120.0f32..120.0), 2..300),
    ) {
        let (steps, threshold) = property_run(speed, &trace);
        for (o, _, latched_before, actions) in &steps {
            if o.voting && o.metric_gal >= threshold && !latched_before {
                let raised = actions.iter().any(|a| matches!(a,
                    Action::Alarm { alarm, .. } if alarm.level == 0 && alarm.train_id == 5 && alarm.state == AlarmState::Raised));
                prop_assert!(raised, "metric {} ≥ {threshold} without an alarm", o.metric_gal);
            }
        }
    }

    /// No alarm is raised while every metric stays below the threshold.
    #[test]
    fn no_alarm_below_threshold(
        speed in 0.0f32..400.0,
        trace in proptest::collection::vec((-20.0f32..20.0, -20.0f32..20.0), 2..300),
    ) {
        let (steps, threshold) = property_run(speed, &trace);
        for (o, _, _, actions) in &steps {
            for a in actions {
                if let Action::Alarm { alarm, cause } = a
                    && alarm.level == 0
                    && alarm.state == AlarmState::Raised
                {
                    prop_assert_eq!(*cause, AlarmCause::Exceedance);
                    prop_assert!(f64::from(alarm.pga_gal) >= f64::from(alarm.threshold_gal) - 1e-3,
                        "raised at {} below {}", alarm.pga_gal, alarm.threshold_gal);
                    prop_assert!(o.metric_gal >= threshold);
                }
            }
        }
    }

    /// Thresholds never rise with speed, in the engine as in the table.
    #[test]
    fn engine_thresholds_never_rise_with_speed(a in 0.0f32..500.0, b in 0.0f32..500.0) {
        let cfg = one_sensor(&[]);
        let mut e = Engine::new(&cfg, T0, 1);
        e.handle_train(T0, &TrainReport { t_ns: T0, position_m: 0.0, train_id: 1, speed_kmh: a.min(b), flags: IN });
        e.handle_train(T0, &TrainReport { t_ns: T0, position_m: 0.0, train_id: 2, speed_kmh: a.max(b), flags: IN });
        prop_assert!(e.threshold_gal(2).unwrap() <= e.threshold_gal(1).unwrap());
    }
}

/// One arbitrary input for the robustness property.
#[derive(Debug, Clone)]
enum AnyInput {
    Sample {
        dt_ns: u64,
        sensor_id: u32,
        seq: u32,
        t_offset_ns: i64,
        a: [f32; 3],
        status: u32,
    },
    Train {
        dt_ns: u64,
        train_id: u32,
        speed_kmh: f32,
        flags: u32,
    },
    Tick {
        dt_ns: u64,
    },
    Reset,
}

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        -200.0f32..200.0,
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MAX),
        Just(-1.0e6f32),
    ]
}

fn any_input() -> impl Strategy<Value = AnyInput> {
    prop_oneof![
        6 => (0u64..50_000_000, 0u32..6, 0u32..40, -2_000_000_000i64..2_000_000_000, [any_f32(), any_f32(), any_f32()], 0u32..16)
            .prop_map(|(dt_ns, sensor_id, seq, t_offset_ns, a, status)| AnyInput::Sample { dt_ns, sensor_id, seq, t_offset_ns, a, status }),
        2 => (0u64..500_000_000, 0u32..20, any_f32(), 0u32..8)
            .prop_map(|(dt_ns, train_id, speed_kmh, flags)| AnyInput::Train { dt_ns, train_id, speed_kmh, flags }),
        1 => (0u64..3_000_000_000).prop_map(|dt_ns| AnyInput::Tick { dt_ns }),
        1 => Just(AnyInput::Reset),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// Any input sequence — NaN, infinities, absurd values, unknown sensors, random sequence numbers
    /// and timestamps, random train reports — never panics, and the status stays consistent.
    #[test]
    fn arbitrary_inputs_never_panic(inputs in proptest::collection::vec(any_input(), 1..400)) {
        let cfg = config(&[("max_trains = 16", "max_trains = 4")]);
        let mut e = Engine::new(&cfg, T0, 1);
        let mut now = T0;
        for inp in inputs {
            match inp {
                AnyInput::Sample { dt_ns, sensor_id, seq, t_offset_ns, a, status } => {
                    now += dt_ns;
                    let t_ns = now.saturating_add_signed(t_offset_ns);
                    e.handle_sample(now, &AccelSample { t_ns, sensor_id, seq, accel_gal: a, status });
                }
                AnyInput::Train { dt_ns, train_id, speed_kmh, flags } => {
                    now += dt_ns;
                    e.handle_train(now, &TrainReport { t_ns: now, position_m: 0.0, train_id, speed_kmh, flags });
                }
                AnyInput::Tick { dt_ns } => {
                    now += dt_ns;
                    e.handle_tick(now);
                }
                AnyInput::Reset => e.handle_reset(now),
            }
            while let Some(a) = e.poll_action() {
                if let Action::Alarm { alarm, .. } = a {
                    prop_assert!(alarm.threshold_gal.is_finite() && alarm.threshold_gal > 0.0);
                    prop_assert!(alarm.pga_gal.is_finite());
                }
            }
            let st = e.status(now);
            prop_assert!(st.healthy_sensors <= st.configured_sensors);
            prop_assert!(st.trains_in_zone <= 4);
            prop_assert_eq!(st.mode == Mode::Failed, st.healthy_sensors == 0);
        }
    }
}
