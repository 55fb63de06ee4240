//! The EAT sweep: for every (speed, ground motion), the critical PGA at which each safety index reaches
//! its limit — evaluated on the paper's PGA grid in ascending order, interpolated between grid
//! points, and refined by bisection for the first index to cross (which decides EAT).
//!
//! The coupled simulation itself is behind [`Evaluator`], so that the sweep logic is tested against
//! closed-form indices and runs the real simulator unchanged. Jobs run in parallel with rayon; each job
//! is sequential and results are collected in job order, so the result does not depend on the thread
//! count.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Safety indices of one run (maxima over the run).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Indices {
    /// Derailment coefficient Q/P.
    pub qp: f64,
    /// Wheel–rail lateral force, kN.
    pub lateral_force_kn: f64,
    /// Car-body lateral absolute acceleration, g.
    pub body_lat_acc_g: f64,
    /// Wheel unloading ratio ΔP/P (logged, not a criterion here).
    pub unloading_ratio: f64,
}

/// The limits of the three criteria (Guo et al. 2012, §3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    /// Q/P limit on bridges (0.8).
    pub qp: f64,
    /// Lateral wheel–rail force limit, kN (80).
    pub lateral_force_kn: f64,
    /// Car-body lateral acceleration limit, g (0.10).
    pub body_lat_acc_g: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            qp: 0.8,
            lateral_force_kn: 80.0,
            body_lat_acc_g: 0.10,
        }
    }
}

/// The three criteria, in a fixed order.
pub const CRITERIA: [Criterion; 3] = [Criterion::Qp, Criterion::LateralForce, Criterion::BodyAcc];

/// One safety criterion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// Derailment coefficient.
    Qp,
    /// Lateral wheel–rail force.
    LateralForce,
    /// Car-body lateral acceleration.
    BodyAcc,
}

impl Criterion {
    /// Index value divided by its limit (≥ 1 means the limit is reached).
    pub fn utilisation(self, i: &Indices, l: &Limits) -> f64 {
        match self {
            Criterion::Qp => i.qp / l.qp,
            Criterion::LateralForce => i.lateral_force_kn / l.lateral_force_kn,
            Criterion::BodyAcc => i.body_lat_acc_g / l.body_lat_acc_g,
        }
    }

    /// The key used in JSON and CSV.
    pub fn key(self) -> &'static str {
        match self {
            Criterion::Qp => "qp",
            Criterion::LateralForce => "lateral_force",
            Criterion::BodyAcc => "body_acc",
        }
    }
}

/// Sweep settings (part of the cache key).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSettings {
    /// Speeds, km/h, ascending.
    pub speeds_kmh: Vec<f64>,
    /// PGA grid, Gal, ascending, starting at 0.
    pub pga_grid_gal: Vec<f64>,
    /// Bisection steps between the last safe and the first failing grid point.
    pub bisection_steps: u32,
    /// Criteria limits.
    pub limits: Limits,
}

impl SweepSettings {
    /// The paper's grid: 0–400 km/h every 20 km/h, 0–0.24 g every 0.02 g, 4 bisection steps
    /// (resolution 0.02 g / 16 ≈ 1.2 Gal).
    pub fn paper() -> SweepSettings {
        SweepSettings {
            speeds_kmh: (0..=20).map(|i| f64::from(i) * 20.0).collect(),
            pga_grid_gal: (0..=12)
                .map(|i| f64::from(i) * 0.02 * crate::config::GAL_PER_G)
                .collect(),
            bisection_steps: 4,
            limits: Limits::default(),
        }
    }
}

/// Runs one coupled simulation. Implementations must be deterministic.
pub trait Evaluator: Sync {
    /// The indices for a train at `speed_kmh` under ground motion `record` scaled to `pga_gal`.
    fn evaluate(&self, speed_kmh: f64, record: usize, pga_gal: f64) -> Result<Indices, String>;

    /// Number of ground motions.
    fn records(&self) -> usize;

    /// A name per ground motion, for reports.
    fn record_name(&self, record: usize) -> String;
}

/// One simulation of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// Ground-motion index.
    pub record: usize,
    /// PGA, Gal.
    pub pga_gal: f64,
    /// Whether this point is on the grid (false: a bisection point).
    pub grid: bool,
    /// The indices.
    pub indices: Indices,
}

/// The result for one (speed, ground motion).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Critical {
    /// Speed, km/h.
    pub speed_kmh: f64,
    /// Ground-motion index.
    pub record: usize,
    /// Critical PGA per criterion (in [`CRITERIA`] order), Gal, interpolated between grid points;
    /// `None` if the limit is not reached on the grid.
    pub per_criterion_gal: [Option<f64>; 3],
    /// Critical PGA of the first criterion to cross, refined by bisection; `None` if none crosses.
    pub envelope_gal: Option<f64>,
    /// Criteria that were seen to decrease with rising PGA on the grid (first crossing taken).
    pub non_monotone: Vec<Criterion>,
}

/// A sweep failure.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// Settings are unusable.
    #[error("sweep settings: {0}")]
    Settings(String),
    /// A run failed.
    #[error(
        "run at {speed_kmh} km/h, record {record} ({name}), {pga_gal:.1} Gal failed: {message}"
    )]
    Run {
        /// Speed.
        speed_kmh: f64,
        /// Record index.
        record: usize,
        /// Record name.
        name: String,
        /// PGA.
        pga_gal: f64,
        /// The evaluator's message.
        message: String,
    },
}

/// All results of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepResult {
    /// The settings used.
    pub settings: SweepSettings,
    /// Ground-motion names.
    pub records: Vec<String>,
    /// Per (speed, record), in speed-major order.
    pub critical: Vec<Critical>,
    /// Every run, in job order.
    pub runs: Vec<RunRecord>,
}

/// Runs the sweep. `progress(done_jobs, total_jobs)` is called from worker threads.
pub fn run(
    eval: &dyn Evaluator,
    settings: &SweepSettings,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SweepResult, SweepError> {
    let grid = &settings.pga_grid_gal;
    if grid.len() < 2 || grid[0] != 0.0 || grid.windows(2).any(|w| w[1] <= w[0]) {
        return Err(SweepError::Settings(
            "pga_grid_gal must start at 0 and rise, with at least two points".into(),
        ));
    }
    if settings.speeds_kmh.is_empty() || settings.speeds_kmh.windows(2).any(|w| w[1] <= w[0]) {
        return Err(SweepError::Settings(
            "speeds_kmh must be non-empty and rise".into(),
        ));
    }
    let n_rec = eval.records();
    if n_rec == 0 {
        return Err(SweepError::Settings("no ground motions".into()));
    }
    let jobs: Vec<(f64, usize)> = settings
        .speeds_kmh
        .iter()
        .flat_map(|&v| (0..n_rec).map(move |r| (v, r)))
        .collect();
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<(Critical, Vec<RunRecord>), SweepError>> = jobs
        .par_iter()
        .map(|&(v, r)| {
            let out = one_job(eval, settings, v, r);
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, total);
            out
        })
        .collect();
    let mut critical = Vec::with_capacity(total);
    let mut runs = Vec::new();
    for r in results {
        let (c, rr) = r?;
        critical.push(c);
        runs.extend(rr);
    }
    Ok(SweepResult {
        settings: settings.clone(),
        records: (0..n_rec).map(|r| eval.record_name(r)).collect(),
        critical,
        runs,
    })
}

fn one_job(
    eval: &dyn Evaluator,
    s: &SweepSettings,
    speed_kmh: f64,
    record: usize,
) -> Result<(Critical, Vec<RunRecord>), SweepError> {
    let limits = &s.limits;
    let mut runs = Vec::new();
    let call = |pga_gal: f64, grid: bool, runs: &mut Vec<RunRecord>| {
        eval.evaluate(speed_kmh, record, pga_gal)
            .inspect(|&indices| {
                runs.push(RunRecord {
                    speed_kmh,
                    record,
                    pga_gal,
                    grid,
                    indices,
                })
            })
            .map_err(|message| SweepError::Run {
                speed_kmh,
                record,
                name: eval.record_name(record),
                pga_gal,
                message,
            })
    };
    let mut per: [Option<f64>; 3] = [None; 3];
    let mut non_monotone = Vec::new();
    let mut prev: Option<(f64, Indices)> = None;
    // The bracket of the first crossing of any criterion: (last safe pga, its max utilisation,
    // first failing pga, its max utilisation).
    let mut bracket: Option<(f64, f64, f64, f64)> = None;
    for &pga in &s.pga_grid_gal {
        let idx = call(pga, true, &mut runs)?;
        for (c, crit) in CRITERIA.iter().enumerate() {
            let u = crit.utilisation(&idx, limits);
            if let Some((p0, i0)) = prev {
                let u0 = crit.utilisation(&i0, limits);
                // Allow 1 % of noise before calling a decrease non-monotone.
                if u < u0 * 0.99 && !non_monotone.contains(crit) {
                    non_monotone.push(*crit);
                }
                if per[c].is_none() && u >= 1.0 {
                    per[c] = Some(interpolate(p0, u0, pga, u));
                }
            } else if u >= 1.0 {
                per[c] = Some(pga);
            }
        }
        let umax = max_utilisation(&idx, limits);
        if bracket.is_none() && umax >= 1.0 {
            let (p0, u0) = prev.map_or((pga, umax), |(p, i)| (p, max_utilisation(&i, limits)));
            bracket = Some((p0, u0, pga, umax));
        }
        prev = Some((pga, idx));
        if per.iter().all(Option::is_some) {
            break;
        }
    }
    let envelope_gal = bracket.map(|(mut lo, mut u_lo, mut hi, mut u_hi)| {
        if lo < hi {
            for _ in 0..s.bisection_steps {
                let mid = 0.5 * (lo + hi);
                match call(mid, false, &mut runs) {
                    Ok(i) => {
                        let u = max_utilisation(&i, limits);
                        if u >= 1.0 {
                            hi = mid;
                            u_hi = u;
                        } else {
                            lo = mid;
                            u_lo = u;
                        }
                    }
                    Err(_) => break,
                }
            }
            interpolate(lo, u_lo, hi, u_hi)
        } else {
            hi
        }
    });
    Ok((
        Critical {
            speed_kmh,
            record,
            per_criterion_gal: per,
            envelope_gal,
            non_monotone,
        },
        runs,
    ))
}

fn max_utilisation(i: &Indices, l: &Limits) -> f64 {
    CRITERIA
        .iter()
        .map(|c| c.utilisation(i, l))
        .fold(0.0, f64::max)
}

/// The PGA where utilisation reaches 1 on the line between two points (clamped to the bracket).
fn interpolate(p0: f64, u0: f64, p1: f64, u1: f64) -> f64 {
    if u1 <= u0 || p1 <= p0 {
        return p1;
    }
    (p0 + (1.0 - u0) / (u1 - u0) * (p1 - p0)).clamp(p0, p1)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Indices linear in PGA with a speed-dependent slope: Q/P = 0.1 + pga·(0.5 + v/400)/100.
    /// Closed form: Q/P reaches 0.8 at pga = 70 / (0.5 + v/400) Gal.
    struct Linear;

    impl Evaluator for Linear {
        fn evaluate(&self, v: f64, record: usize, pga: f64) -> Result<Indices, String> {
            let k = 0.5 + v / 400.0 + 0.1 * record as f64;
            Ok(Indices {
                qp: 0.1 + pga * k / 100.0,
                lateral_force_kn: 10.0 + pga * 0.1,
                body_lat_acc_g: 0.01 + pga * 0.0005,
                unloading_ratio: 0.1,
            })
        }
        fn records(&self) -> usize {
            2
        }
        fn record_name(&self, r: usize) -> String {
            format!("linear-{r}")
        }
    }

    #[test]
    fn critical_pga_matches_the_closed_form() {
        let s = SweepSettings::paper();
        let r = run(&Linear, &s, &|_, _| {}).unwrap();
        for c in &r.critical {
            let k = 0.5 + c.speed_kmh / 400.0 + 0.1 * c.record as f64;
            let want = 70.0 / k;
            if want <= s.pga_grid_gal[12] {
                // Linear indices: interpolation is exact (to rounding).
                let got = c.envelope_gal.unwrap();
                assert!(
                    (got - want).abs() < 1e-6,
                    "{} km/h: {got} vs {want}",
                    c.speed_kmh
                );
                assert!((c.per_criterion_gal[0].unwrap() - want).abs() < 1e-6);
            }
            assert!(c.non_monotone.is_empty());
        }
    }

    /// A non-monotone index: body acceleration peaks at 100 Gal then falls.
    struct Bump;

    impl Evaluator for Bump {
        fn evaluate(&self, _v: f64, _r: usize, pga: f64) -> Result<Indices, String> {
            let b = 0.15 * (-((pga - 100.0) / 30.0).powi(2)).exp();
            Ok(Indices {
                qp: 0.0,
                lateral_force_kn: 0.0,
                body_lat_acc_g: b,
                unloading_ratio: 0.0,
            })
        }
        fn records(&self) -> usize {
            1
        }
        fn record_name(&self, _: usize) -> String {
            "bump".into()
        }
    }

    #[test]
    fn non_monotone_index_takes_first_crossing_and_is_reported() {
        let s = SweepSettings {
            speeds_kmh: vec![0.0],
            ..SweepSettings::paper()
        };
        let r = run(&Bump, &s, &|_, _| {}).unwrap();
        let c = &r.critical[0];
        // 0.15·exp(−((p−100)/30)²) = 0.10 at p = 100 − 30·sqrt(ln 1.5) ≈ 80.9 Gal; bisection (4 steps)
        // then linear interpolation: within 1 Gal.
        let want = 100.0 - 30.0 * 1.5f64.ln().sqrt();
        let got = c.envelope_gal.unwrap();
        assert!((got - want).abs() < 1.0, "{got} vs {want}");
        assert_eq!(c.non_monotone, vec![Criterion::BodyAcc]);
    }

    #[test]
    fn result_is_independent_of_thread_count() {
        let s = SweepSettings::paper();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let a = one.install(|| run(&Linear, &s, &|_, _| {}).unwrap());
        let b = run(&Linear, &s, &|_, _| {}).unwrap();
        assert_eq!(a, b);
    }
}
