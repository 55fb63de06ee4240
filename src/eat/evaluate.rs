//! The simulator as the sweep's [`Evaluator`]: which part of each record a run simulates, and what a
//! run that leaves the contact model reports. This file decides the cached result together with the
//! sweep and the derivation, so build.rs hashes it into the cache key.

use crate::sim::sweep::{self, Evaluator, Indices, Trace};
use crate::sim::{GroundMotion, Model, Scenario, SimError};

use super::simulate::{MotionSpec, SimulateError, SimulateSpec};

/// Record time a run starts before the 5 % Arias time (then settles for `SETTLE_S` into static
/// equilibrium), s: what comes earlier carries less than 5 % of the record's energy and ends this
/// long, several periods of the car body's lateral modes (≈ 1 Hz), before the strong motion.
pub const WINDOW_BEFORE_S: f64 = 5.0;

/// Record time a run goes on after the 95 % Arias time, s: several periods of the car body's lateral
/// modes (≈ 1 Hz), so that the response to the last strong cycles is seen.
pub const WINDOW_AFTER_S: f64 = 5.0;
/// The Q/P value a run with wheel lift reports to the sweep (P = 0: Q/P unbounded; a finite value
/// keeps the cache JSON valid and the interpolated critical PGA at the last grid point without lift).
pub const LIFT_QP: f64 = 10.0;

/// The lateral force recorded for a diverged quake run, kN: beyond any `eat.limit_lateral_force_kn`
/// (at most 500).
pub const DIVERGED_LATERAL_FORCE_KN: f64 = 1.0e4;

/// The car-body acceleration recorded for a diverged quake run, g: beyond any
/// `eat.limit_body_lat_acc_g` (at most 1).
pub const DIVERGED_BODY_ACC_G: f64 = 10.0;

/// Runs the simulator for the sweep: one [`crate::sim::engine::Simulator`] (bridge modes computed
/// once) shared by all runs. A run under a quake simulates the record from [`WINDOW_BEFORE_S`]
/// before its 5 % Arias time to [`WINDOW_AFTER_S`] after its 95 % time (a fast train's passage may be
/// shorter): what lies outside cannot raise the indices.
struct SimEvaluator {
    sim: crate::sim::engine::Simulator,
    motions: Vec<GroundMotion>,
    /// Per motion: the record window, s (`None`: the whole record).
    record_window_s: Vec<Option<(f64, f64)>>,
}

impl SimEvaluator {
    /// One run; with `trace`, quake runs keep their car-body trace.
    fn run(
        &self,
        speed_kmh: f64,
        record: usize,
        pga_gal: f64,
        trace: bool,
    ) -> Result<(Indices, Option<Trace>), String> {
        let (ground, record_window_s) = if pga_gal > 0.0 {
            (
                self.motions.get(record).cloned(),
                self.record_window_s.get(record).copied().flatten(),
            )
        } else {
            (None, None)
        };
        let sc = Scenario {
            speed_kmh,
            pga_gal,
            ground,
            record_window_s,
            record_body_trace: trace && pga_gal > 0.0,
            ..Scenario::quiet(speed_kmh)
        };
        let r = match self.sim.run(&sc) {
            Ok(r) => r,
            // A quake run that leaves the contact model (a wheel driven far into or off its rail
            // after lifting: the run's end as a derailment) fails every criterion. Only under a
            // quake: a quiet run that diverges is a model error and stops the sweep.
            Err(e @ SimError::Diverged { .. }) if pga_gal > 0.0 => {
                tracing::warn!(speed_kmh, record, pga_gal, "{e}; counted as a failed run");
                return Ok((
                    Indices {
                        qp: LIFT_QP,
                        lateral_force_kn: DIVERGED_LATERAL_FORCE_KN,
                        body_lat_acc_g: DIVERGED_BODY_ACC_G,
                        unloading_ratio: 1.0,
                    },
                    None,
                ));
            }
            Err(e) => return Err(e.to_string()),
        };
        let indices = Indices {
            // A lifted wheel (normal force zero for `indices.wheel_lift_min_s`) fails the run: it
            // counts as Q/P = LIFT_QP, beyond any Q/P limit.
            qp: if r.wheel_lift { LIFT_QP } else { r.max_qp },
            lateral_force_kn: r.max_lateral_force_kn,
            body_lat_acc_g: r.max_body_lat_acc_g,
            unloading_ratio: r.max_unloading_ratio,
        };
        let trace = r.body_trace.map(|t| Trace {
            signals: t.points,
            samples_g: t.samples_g,
        });
        Ok((indices, trace))
    }
}

impl Evaluator for SimEvaluator {
    fn evaluate(&self, speed_kmh: f64, record: usize, pga_gal: f64) -> Result<Indices, String> {
        self.run(speed_kmh, record, pga_gal, false).map(|(i, _)| i)
    }

    fn evaluate_traced(
        &self,
        speed_kmh: f64,
        record: usize,
        pga_gal: f64,
    ) -> Result<(Indices, Option<Trace>), String> {
        self.run(speed_kmh, record, pga_gal, true)
    }

    fn records(&self) -> usize {
        self.motions.len()
    }

    fn record_name(&self, record: usize) -> String {
        self.motions
            .get(record)
            .map_or_else(String::new, |m| m.label.clone())
    }
}

/// The record window of a motion: from [`WINDOW_BEFORE_S`] before the earliest 5 % Arias time of
/// its components (not before the record's start) to [`WINDOW_AFTER_S`] after the latest 95 % time.
pub fn record_window_s(g: &GroundMotion) -> Option<(f64, f64)> {
    let g = g.baseline_corrected();
    let (t5, t95) = std::iter::once(&g.horizontal)
        .chain(g.vertical.as_ref())
        .filter_map(|r| sweep::strong_motion_window(&r.accel_gal, r.dt_s))
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))?;
    Some(((t5 - WINDOW_BEFORE_S).max(0.0), t95 + WINDOW_AFTER_S))
}

/// The simulator as the sweep's [`Evaluator`], with the spec's ground motions loaded; runs stop
/// [`WINDOW_AFTER_S`] after the strong motion.
pub fn evaluator(spec: &SimulateSpec, model: &Model) -> Result<impl Evaluator, SimulateError> {
    evaluator_windowed(spec, model, true)
}

/// Like [`evaluator`]; with `window = false` every run simulates the whole record (the brute-force
/// reference of the equivalence test).
pub fn evaluator_windowed(
    spec: &SimulateSpec,
    model: &Model,
    window: bool,
) -> Result<impl Evaluator, SimulateError> {
    let motions = spec
        .motions
        .iter()
        .map(|m| {
            let g = match m {
                MotionSpec::Synthetic(site) => {
                    crate::sim::cli::resolve_ground(model, &format!("synthetic:{site}"), None)?
                }
                MotionSpec::File {
                    horizontal,
                    vertical,
                } => crate::sim::cli::resolve_ground(
                    model,
                    &horizontal.display().to_string(),
                    vertical.as_deref(),
                )?,
            };
            g.ok_or_else(|| SimError::Usage("a ground motion resolved to none".into()))
        })
        .collect::<Result<Vec<_>, SimError>>()?;
    Ok(SimEvaluator {
        sim: crate::sim::engine::Simulator::new(model)?,
        record_window_s: motions
            .iter()
            .map(|m| if window { record_window_s(m) } else { None })
            .collect(),
        motions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Record;

    fn record(accel_gal: Vec<f64>) -> Record {
        Record {
            name: "test".into(),
            dt_s: 0.01,
            accel_gal,
        }
    }

    /// 40 s of silence, then 10 s of a constant-amplitude alternating signal, then 10 s of silence:
    /// the Arias 5 % and 95 % times are 40.5 and 49.5 s (to one sample), so the window runs from
    /// 35.5 to 54.5 s. Without a vertical component only the horizontal one counts; a vertical one
    /// with earlier energy widens the window; a record that starts strong starts at 0.
    #[test]
    fn record_window_is_the_strong_motion_with_its_margins() {
        let burst = |before: usize, after: usize| {
            let mut a = vec![0.0; before];
            a.extend((0..1000).map(|k| if k % 2 == 0 { 80.0 } else { -80.0 }));
            a.extend(vec![0.0; after]);
            record(a)
        };
        let near = |a: f64, b: f64| (a - b).abs() <= 0.021;
        let g = GroundMotion {
            label: "burst".into(),
            horizontal: burst(4000, 1000),
            vertical: None,
        };
        let (from, to) = record_window_s(&g).unwrap();
        assert!(near(from, 40.5 - WINDOW_BEFORE_S), "{from}");
        assert!(near(to, 49.5 + WINDOW_AFTER_S), "{to}");
        let g = GroundMotion {
            vertical: Some(burst(2000, 3000)),
            ..g
        };
        let (from, to) = record_window_s(&g).unwrap();
        assert!(near(from, 20.5 - WINDOW_BEFORE_S), "{from}");
        assert!(near(to, 49.5 + WINDOW_AFTER_S), "{to}");
        let g = GroundMotion {
            label: "early".into(),
            horizontal: burst(100, 0),
            vertical: None,
        };
        assert_eq!(record_window_s(&g).unwrap().0, 0.0);
    }
}
