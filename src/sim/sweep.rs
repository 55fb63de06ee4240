//! The EAT sweep: for every (speed, ground motion), the critical PGA at which each safety index reaches
//! its limit. Only the runs that decide the answer are made ([`Strategy::Bisect`]): the quake-free
//! PGA-0 run once per speed (it does not depend on the ground motion), the top of the PGA grid once
//! (a criterion not reached there needs no other run), then bisection over the grid to the first
//! grid point at which each criterion's limit is reached, and `bisection_steps` halvings inside that
//! grid interval, ending with linear interpolation. For the car-body criterion, where the evaluator
//! records [`Trace`]s, the halvings are preceded by a prediction from the two end runs' traces
//! confirmed by a run either side ([`Bracket::probe_predicted`]): the same bracket width in two
//! runs instead of four when the prediction is right. [`Strategy::FullScan`] evaluates every grid point first and refines by
//! halvings only; it is kept as the reference the fast strategy is tested against: for indices that
//! rise with PGA both find the same grid interval, and the refined crossings lie within the
//! bisection width of each other (the same bits where no trace is recorded).
//!
//! [`strong_motion_window`] gives the part of a record that can act on the train (Arias 5–95 %),
//! which the simulator's evaluator (src/eat/evaluate.rs) uses to bound its runs.
//!
//! The coupled simulation itself is behind [`Evaluator`], so that the sweep logic is tested against
//! closed-form indices and runs the real simulator unchanged. Jobs run in parallel with rayon; each job
//! is sequential and results are collected in job order, so the result does not depend on the thread
//! count, nor on how the jobs are split into shards ([`run_jobs`], [`assemble`]).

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
    /// Wheel unloading ratio ΔP/P (a criterion only when [`Limits::unloading_ratio`] is set).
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
    /// Wheel unloading ratio ΔP/P limit (GB/T 5599 / TB 10621 use 0.6 for safety, 0.8 for the
    /// dynamic limit); `None` (the default, as in the paper): reported, not a criterion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unloading_ratio: Option<f64>,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            qp: 0.8,
            lateral_force_kn: 80.0,
            body_lat_acc_g: 0.10,
            unloading_ratio: None,
        }
    }
}

/// The criteria, in a fixed order: the paper's three, then the optional unloading ratio. (A lifted
/// wheel fails the run through Q/P: src/eat/simulate.rs.)
pub const CRITERIA: [Criterion; 4] = [
    Criterion::Qp,
    Criterion::LateralForce,
    Criterion::BodyAcc,
    Criterion::Unloading,
];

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
    /// Wheel unloading ratio ΔP/P (only with a limit set).
    Unloading,
}

impl Criterion {
    /// Index value divided by its limit (≥ 1 means the limit is reached).
    pub fn utilisation(self, i: &Indices, l: &Limits) -> f64 {
        match self {
            Criterion::Qp => i.qp / l.qp,
            Criterion::LateralForce => i.lateral_force_kn / l.lateral_force_kn,
            Criterion::BodyAcc => i.body_lat_acc_g / l.body_lat_acc_g,
            // Without a limit the criterion never fails (and costs no run: see `job`).
            Criterion::Unloading => l.unloading_ratio.map_or(0.0, |lim| i.unloading_ratio / lim),
        }
    }

    /// The key used in JSON and CSV.
    pub fn key(self) -> &'static str {
        match self {
            Criterion::Qp => "qp",
            Criterion::LateralForce => "lateral_force",
            Criterion::BodyAcc => "body_acc",
            Criterion::Unloading => "unloading",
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
                .map(|i| f64::from(i) * 0.02 * crate::types::GAL_PER_G)
                .collect(),
            bisection_steps: 4,
            limits: Limits::default(),
        }
    }
}

/// The signals behind the car-body index of one run: signed samples whose largest magnitude is
/// `body_lat_acc_g`, sample-major with `signals` values per sample time. Two runs of one (speed,
/// ground motion) have the same sample times, so the response at a PGA between theirs is predicted
/// by interpolating the two traces sample by sample ([`predict_body_crossing`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    /// Signals per sample time.
    pub signals: usize,
    /// The samples, g.
    pub samples_g: Vec<f32>,
}

/// Runs one coupled simulation. Implementations must be deterministic, and at `pga_gal = 0` (no
/// quake) the result must not depend on `record`: the sweep makes that run once per speed.
pub trait Evaluator: Sync {
    /// The indices for a train at `speed_kmh` under ground motion `record` scaled to `pga_gal`.
    fn evaluate(&self, speed_kmh: f64, record: usize, pga_gal: f64) -> Result<Indices, String>;

    /// Like [`Evaluator::evaluate`], with the run's car-body [`Trace`] where the evaluator records
    /// one (the default records none, and the sweep then bisects).
    fn evaluate_traced(
        &self,
        speed_kmh: f64,
        record: usize,
        pga_gal: f64,
    ) -> Result<(Indices, Option<Trace>), String> {
        self.evaluate(speed_kmh, record, pga_gal).map(|i| (i, None))
    }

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
    /// Critical PGA per criterion (in [`CRITERIA`] order), Gal: the first grid interval in which the
    /// limit is reached, refined by `bisection_steps` halvings and linear interpolation; `None` if
    /// the limit is not reached at the top of the grid.
    pub per_criterion_gal: [Option<f64>; CRITERIA.len()],
    /// Critical PGA of the first criterion to cross (the least of `per_criterion_gal`); `None` if none
    /// crosses.
    pub envelope_gal: Option<f64>,
    /// Criteria that were seen to decrease with rising PGA between evaluated grid points.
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
    /// Shard results do not fit together.
    #[error("shards: {0}")]
    Shards(String),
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
    /// Every (speed, record, PGA) evaluated, in job order. The PGA-0 run of a speed is made once and
    /// listed in each of that speed's jobs.
    pub runs: Vec<RunRecord>,
    /// Simulations actually made.
    #[serde(default)]
    pub simulations: usize,
}

/// How each job finds its crossings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Strategy {
    /// Bracketing and bisection: only the runs that decide the answer.
    #[default]
    Bisect,
    /// Every grid point, then the same refinement: the brute-force reference.
    FullScan,
}

/// The outcome of one (speed, ground motion) job, as a shard stores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    /// Index of the job (speed-major: `speed_index × records + record`).
    pub job: usize,
    /// Its crossings.
    pub critical: Critical,
    /// Its evaluated points, in evaluation order.
    pub runs: Vec<RunRecord>,
    /// Simulations made for it (the shared PGA-0 run counted for record 0 only).
    pub simulations: usize,
}

/// Runs the sweep with [`Strategy::Bisect`]. `progress(done_jobs, total_jobs)` is called from
/// worker threads.
pub fn run(
    eval: &dyn Evaluator,
    settings: &SweepSettings,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SweepResult, SweepError> {
    run_with(eval, settings, Strategy::Bisect, progress)
}

/// Runs the whole sweep with a strategy.
pub fn run_with(
    eval: &dyn Evaluator,
    settings: &SweepSettings,
    strategy: Strategy,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SweepResult, SweepError> {
    let all: Vec<usize> = (0..job_count(eval, settings)?).collect();
    let jobs = run_jobs(eval, settings, strategy, &all, progress)?;
    assemble(eval, settings, jobs)
}

/// Number of (speed, ground motion) jobs, after checking the settings.
pub fn job_count(eval: &dyn Evaluator, settings: &SweepSettings) -> Result<usize, SweepError> {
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
    if eval.records() == 0 {
        return Err(SweepError::Settings("no ground motions".into()));
    }
    Ok(settings.speeds_kmh.len() * eval.records())
}

/// The jobs of shard `k` of `n` (0-based): every `n`-th job from `k`, so that each shard gets a mix
/// of slow and fast speeds.
pub fn shard_jobs(total: usize, k: usize, n: usize) -> Vec<usize> {
    (k..total).step_by(n.max(1)).collect()
}

/// Runs the given jobs (indices below [`job_count`]) in parallel; the result is in the order given.
pub fn run_jobs(
    eval: &dyn Evaluator,
    settings: &SweepSettings,
    strategy: Strategy,
    jobs: &[usize],
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<JobResult>, SweepError> {
    let total = job_count(eval, settings)?;
    let n_rec = eval.records();
    if let Some(&j) = jobs.iter().find(|&&j| j >= total) {
        return Err(SweepError::Settings(format!(
            "job {j} out of range (the sweep has {total})"
        )));
    }
    // The PGA-0 runs of the speeds these jobs need, once per speed.
    let mut speeds: Vec<usize> = jobs.iter().map(|&j| j / n_rec).collect();
    speeds.dedup();
    speeds.sort_unstable();
    speeds.dedup();
    let quiet: Vec<(usize, Indices)> = speeds
        .par_iter()
        .map(|&si| {
            let v = settings.speeds_kmh[si];
            eval.evaluate(v, 0, 0.0)
                .map(|i| (si, i))
                .map_err(|message| SweepError::Run {
                    speed_kmh: v,
                    record: 0,
                    name: eval.record_name(0),
                    pga_gal: 0.0,
                    message,
                })
        })
        .collect::<Result<_, _>>()?;
    let quiet_of = |si: usize| {
        quiet
            .iter()
            .find(|(s, _)| *s == si)
            .map(|(_, i)| *i)
            .unwrap_or_default()
    };
    let n_jobs = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    jobs.par_iter()
        .map(|&j| {
            let (si, record) = (j / n_rec, j % n_rec);
            let out = one_job(
                eval,
                settings,
                strategy,
                settings.speeds_kmh[si],
                record,
                quiet_of(si),
            )
            .map(|(critical, runs, sims)| JobResult {
                job: j,
                critical,
                runs,
                simulations: sims + usize::from(record == 0),
            });
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, n_jobs);
            out
        })
        .collect()
}

/// Puts job results (from one run or from shards, in any order) together into the sweep result;
/// every job must be present exactly once.
pub fn assemble(
    eval: &dyn Evaluator,
    settings: &SweepSettings,
    jobs: Vec<JobResult>,
) -> Result<SweepResult, SweepError> {
    let records = (0..eval.records()).map(|r| eval.record_name(r)).collect();
    assemble_named(settings, records, jobs)
}

/// [`assemble`] with the ground-motion names given (for a merge without the motions loaded).
pub fn assemble_named(
    settings: &SweepSettings,
    records: Vec<String>,
    mut jobs: Vec<JobResult>,
) -> Result<SweepResult, SweepError> {
    let total = settings.speeds_kmh.len() * records.len();
    jobs.sort_by_key(|j| j.job);
    if jobs.len() != total || jobs.iter().enumerate().any(|(i, j)| j.job != i) {
        let have: std::collections::BTreeSet<usize> = jobs.iter().map(|j| j.job).collect();
        let missing: Vec<usize> = (0..total).filter(|j| !have.contains(j)).collect();
        return Err(SweepError::Shards(format!(
            "{} job results for {total} jobs (missing {missing:?}, or duplicated)",
            jobs.len()
        )));
    }
    let mut critical = Vec::with_capacity(total);
    let mut runs = Vec::new();
    let mut simulations = 0;
    for j in jobs {
        critical.push(j.critical);
        runs.extend(j.runs);
        simulations += j.simulations;
    }
    Ok(SweepResult {
        settings: settings.clone(),
        records,
        critical,
        runs,
        simulations,
    })
}

/// The evaluated points of one job, by PGA.
struct Points<'a> {
    eval: &'a dyn Evaluator,
    speed_kmh: f64,
    record: usize,
    /// (PGA, on the grid, indices), in evaluation order.
    done: Vec<(f64, bool, Indices)>,
    /// Whether runs keep their car-body traces ([`Strategy::Bisect`]).
    traced: bool,
    /// The traces of the runs that have one, by PGA.
    traces: Vec<(f64, Trace)>,
    simulations: usize,
}

impl Points<'_> {
    fn trace(&self, pga_gal: f64) -> Option<&Trace> {
        self.traces
            .iter()
            .find(|(p, _)| *p == pga_gal)
            .map(|(_, t)| t)
    }

    fn at(&mut self, pga_gal: f64, grid: bool) -> Result<Indices, SweepError> {
        if let Some(&(_, _, i)) = self.done.iter().find(|(p, _, _)| *p == pga_gal) {
            return Ok(i);
        }
        let run = if self.traced {
            self.eval
                .evaluate_traced(self.speed_kmh, self.record, pga_gal)
        } else {
            self.eval
                .evaluate(self.speed_kmh, self.record, pga_gal)
                .map(|i| (i, None))
        };
        let (i, trace) = run.map_err(|message| SweepError::Run {
            speed_kmh: self.speed_kmh,
            record: self.record,
            name: self.eval.record_name(self.record),
            pga_gal,
            message,
        })?;
        self.simulations += 1;
        self.done.push((pga_gal, grid, i));
        if let Some(t) = trace {
            self.traces.push((pga_gal, t));
        }
        Ok(i)
    }
}

fn one_job(
    eval: &dyn Evaluator,
    s: &SweepSettings,
    strategy: Strategy,
    speed_kmh: f64,
    record: usize,
    quiet: Indices,
) -> Result<(Critical, Vec<RunRecord>, usize), SweepError> {
    let limits = &s.limits;
    let grid = &s.pga_grid_gal;
    let top = grid.len() - 1;
    let mut pts = Points {
        eval,
        speed_kmh,
        record,
        done: vec![(grid[0], true, quiet)],
        traced: strategy == Strategy::Bisect,
        traces: Vec::new(),
        simulations: 0,
    };
    // Utilisation of criterion `c` at grid point `g`, evaluating it if needed.
    let u_at = |pts: &mut Points<'_>, c: Criterion, g: usize| -> Result<f64, SweepError> {
        Ok(c.utilisation(&pts.at(grid[g], true)?, limits))
    };
    if strategy == Strategy::FullScan {
        for &pga in &grid[1..] {
            pts.at(pga, true)?;
        }
    } else {
        pts.at(grid[top], true)?;
    }
    let mut per: [Option<f64>; CRITERIA.len()] = [None; CRITERIA.len()];
    for (c, crit) in CRITERIA.iter().enumerate() {
        // The first grid point at which the limit is reached.
        let first = match strategy {
            Strategy::FullScan => {
                let mut f = None;
                for g in 0..=top {
                    if u_at(&mut pts, *crit, g)? >= 1.0 {
                        f = Some(g);
                        break;
                    }
                }
                f
            }
            Strategy::Bisect => {
                if u_at(&mut pts, *crit, 0)? >= 1.0 {
                    Some(0)
                } else if u_at(&mut pts, *crit, top)? < 1.0 {
                    None
                } else {
                    // Start from what other criteria already evaluated: the lowest failing grid
                    // point, and the highest safe one below it.
                    let grid_u: Vec<(usize, f64)> = (0..=top)
                        .filter_map(|g| {
                            pts.done
                                .iter()
                                .find(|(p, _, _)| *p == grid[g])
                                .map(|(_, _, i)| (g, crit.utilisation(i, limits)))
                        })
                        .collect();
                    let mut hi = grid_u
                        .iter()
                        .find(|(_, u)| *u >= 1.0)
                        .map_or(top, |(g, _)| *g);
                    let mut lo = grid_u
                        .iter()
                        .filter(|(g, u)| *g < hi && *u < 1.0)
                        .map(|(g, _)| *g)
                        .max()
                        .unwrap_or(0);
                    while hi - lo > 1 {
                        let mid = (lo + hi) / 2;
                        if u_at(&mut pts, *crit, mid)? >= 1.0 {
                            hi = mid;
                        } else {
                            lo = mid;
                        }
                    }
                    Some(hi)
                }
            }
        };
        per[c] = match first {
            None => None,
            Some(0) => Some(grid[0]),
            Some(g) => {
                let mut b = Bracket {
                    lo: grid[g - 1],
                    u_lo: u_at(&mut pts, *crit, g - 1)?,
                    hi: grid[g],
                    u_hi: u_at(&mut pts, *crit, g)?,
                };
                // The bisection's resolution: the grid step halved `bisection_steps` times.
                let width_gal = (b.hi - b.lo) / 2f64.powi(s.bisection_steps.min(60) as i32);
                // Only the car body is predicted: Q/P and the lateral force cross where flange
                // contact and wheel lift make the response far from linear over a grid step
                // (predicting them from the wheels' Q and P saved no run on the default sweep).
                if *crit == Criterion::BodyAcc {
                    b.probe_predicted(&mut pts, limits, width_gal)?;
                }
                for _ in 0..s.bisection_steps {
                    // Never true for a bracket the prediction did not narrow: it keeps the exact
                    // halvings (and bits) of the full scan's refinement.
                    if b.hi - b.lo <= width_gal * (1.0 + 1e-9) {
                        break;
                    }
                    let mid = 0.5 * (b.lo + b.hi);
                    let u = crit.utilisation(&pts.at(mid, false)?, limits);
                    b.narrow(mid, u);
                }
                // Later criteria's brackets start from grid points: the refinement's own traces
                // are not needed again (a job keeps at most the grid's).
                pts.traces.retain(|(p, _)| grid.contains(p));
                Some(interpolate(b.lo, b.u_lo, b.hi, b.u_hi))
            }
        };
    }
    let envelope_gal = per.iter().flatten().copied().reduce(f64::min);
    // Non-monotone: a fall of more than 1 % between evaluated grid points.
    let mut on_grid: Vec<(f64, Indices)> = pts
        .done
        .iter()
        .filter(|(_, g, _)| *g)
        .map(|&(p, _, i)| (p, i))
        .collect();
    on_grid.sort_by(|a, b| a.0.total_cmp(&b.0));
    let non_monotone = CRITERIA
        .iter()
        .copied()
        .filter(|c| {
            on_grid
                .windows(2)
                .any(|w| c.utilisation(&w[1].1, limits) < c.utilisation(&w[0].1, limits) * 0.99)
        })
        .collect();
    let runs = pts
        .done
        .iter()
        .map(|&(pga_gal, grid, indices)| RunRecord {
            speed_kmh,
            record,
            pga_gal,
            grid,
            indices,
        })
        .collect();
    Ok((
        Critical {
            speed_kmh,
            record,
            per_criterion_gal: per,
            envelope_gal,
            non_monotone,
        },
        runs,
        pts.simulations,
    ))
}

/// Rounds of predicted probes per crossing: two pairs of runs, as many as the four halvings they
/// replace; a crossing they do not pin down is bisected from the narrowed bracket.
const PREDICTION_ROUNDS: usize = 2;

/// A bracket of one criterion's crossing: utilisation `u_lo` < 1 at PGA `lo`, `u_hi` ≥ 1 at `hi`.
struct Bracket {
    lo: f64,
    u_lo: f64,
    hi: f64,
    u_hi: f64,
}

impl Bracket {
    /// Moves the end on `pga_gal`'s side to it.
    fn narrow(&mut self, pga_gal: f64, u: f64) {
        if u >= 1.0 {
            self.hi = pga_gal;
            self.u_hi = u;
        } else {
            self.lo = pga_gal;
            self.u_lo = u;
        }
    }

    /// The car-body criterion's crossing from the two end runs' traces: the response at a PGA in
    /// the bracket is their sample-by-sample interpolation (the car body's response to a grid step
    /// of ground motion is close to linear in the PGA), so the crossing is predicted, then
    /// confirmed by runs `width_gal / 2` either side. Both confirming is a bracket as narrow as
    /// bisection makes it, in two runs instead of four; otherwise the prediction is repeated in the
    /// narrowed bracket, for up to [`PREDICTION_ROUNDS`]. Every bracket end is a run, so the answer
    /// has bisection's guarantee whether or not a prediction was right.
    fn probe_predicted(
        &mut self,
        pts: &mut Points<'_>,
        limits: &Limits,
        width_gal: f64,
    ) -> Result<(), SweepError> {
        let crit = Criterion::BodyAcc;
        for _ in 0..PREDICTION_ROUNDS {
            if self.hi - self.lo <= width_gal * (1.0 + 1e-9) {
                break;
            }
            let (Some(t_lo), Some(t_hi)) = (pts.trace(self.lo), pts.trace(self.hi)) else {
                break;
            };
            let Some(lambda) = predict_body_crossing(t_lo, t_hi, limits.body_lat_acc_g) else {
                break;
            };
            let predicted = self.lo + lambda * (self.hi - self.lo);
            let below = (predicted - 0.5 * width_gal).max(self.lo);
            let above = (below + width_gal).min(self.hi);
            if below > self.lo {
                let u = crit.utilisation(&pts.at(below, false)?, limits);
                self.narrow(below, u);
                if u >= 1.0 {
                    continue;
                }
            }
            if above < self.hi {
                let u = crit.utilisation(&pts.at(above, false)?, limits);
                self.narrow(above, u);
            }
        }
        Ok(())
    }
}

/// The fraction λ ∈ [0, 1] of the way from trace `lo` to trace `hi` at which the interpolated
/// response `lo + λ·(hi − lo)` first reaches `limit_g` in magnitude at any sample; `None` if the
/// traces do not fit together (different runs' layouts) or it is not reached in the bracket.
pub fn predict_body_crossing(lo: &Trace, hi: &Trace, limit_g: f64) -> Option<f64> {
    if lo.signals != hi.signals || lo.samples_g.len() != hi.samples_g.len() || lo.signals == 0 {
        return None;
    }
    let mut best = f64::INFINITY;
    for (&a, &b) in lo.samples_g.iter().zip(&hi.samples_g) {
        let (a, d) = (f64::from(a), f64::from(b) - f64::from(a));
        // |a + λd| ≥ L first at λ = (L − |a|)/(d·sign a) when moving away from zero on a's side,
        // or at λ = (L + |a|)/|d| after crossing zero.
        let lambda = if a.abs() >= limit_g {
            0.0
        } else if d == 0.0 {
            f64::INFINITY
        } else if (d > 0.0) == (a >= 0.0) {
            (limit_g - a.abs()) / d.abs()
        } else {
            (limit_g + a.abs()) / d.abs()
        };
        best = best.min(lambda);
    }
    (best <= 1.0).then_some(best)
}

/// The PGA where utilisation reaches 1 on the line between two points (clamped to the bracket).
fn interpolate(p0: f64, u0: f64, p1: f64, u1: f64) -> f64 {
    if u1 <= u0 || p1 <= p0 {
        return p1;
    }
    (p0 + (1.0 - u0) / (u1 - u0) * (p1 - p0)).clamp(p0, p1)
}

/// The part of a ground motion that can act on the train: from the 5 % to the 95 % Arias time
/// (Trifunac & Brady 1975 significant duration), in record time, s. `None` for a record without
/// energy.
pub fn strong_motion_window(accel_gal: &[f64], dt_s: f64) -> Option<(f64, f64)> {
    let total: f64 = accel_gal.iter().map(|a| a * a).sum();
    if !(total > 0.0 && total.is_finite()) {
        return None;
    }
    let (mut sum, mut t5) = (0.0, None);
    for (k, a) in accel_gal.iter().enumerate() {
        sum += a * a;
        let t = k as f64 * dt_s;
        if t5.is_none() && sum >= 0.05 * total {
            t5 = Some(t);
        }
        if sum >= 0.95 * total {
            return t5.map(|t5| (t5, t));
        }
    }
    None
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

    /// The unloading ratio is a criterion only with a limit: without one it never governs (and
    /// costs no run); with 0.05 under the `Linear` evaluator's constant ΔP/P = 0.1 it fails at PGA 0
    /// and becomes the envelope.
    #[test]
    fn unloading_ratio_is_a_criterion_only_with_a_limit() {
        let off = run(&Linear, &SweepSettings::paper(), &|_, _| {}).unwrap();
        assert!(
            off.critical
                .iter()
                .all(|c| c.per_criterion_gal[3].is_none())
        );
        let mut s = SweepSettings::paper();
        s.limits.unloading_ratio = Some(0.05);
        let on = run(&Linear, &s, &|_, _| {}).unwrap();
        for c in &on.critical {
            assert_eq!(c.per_criterion_gal[3], Some(0.0));
            assert_eq!(c.envelope_gal, Some(0.0));
        }
        assert_eq!(off.runs.len(), on.runs.len());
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
        // The full scan sees every grid point; bracketing assumes rising indices and is checked
        // against the full scan on the simulator (tests/eat_sweep.rs).
        let r = run_with(&Bump, &s, Strategy::FullScan, &|_, _| {}).unwrap();
        let c = &r.critical[0];
        // 0.15·exp(−((p−100)/30)²) = 0.10 at p = 100 − 30·sqrt(ln 1.5) ≈ 80.9 Gal; bisection (4 steps)
        // then linear interpolation: within 1 Gal.
        let want = 100.0 - 30.0 * 1.5f64.ln().sqrt();
        let got = c.envelope_gal.unwrap();
        assert!((got - want).abs() < 1.0, "{got} vs {want}");
        assert_eq!(c.non_monotone, vec![Criterion::BodyAcc]);
    }

    /// Rising indices: bracketing gives the full scan's bits with fewer runs.
    #[test]
    fn bisection_gives_the_full_scan_result_with_fewer_runs() {
        let s = SweepSettings::paper();
        let fast = run(&Linear, &s, &|_, _| {}).unwrap();
        let full = run_with(&Linear, &s, Strategy::FullScan, &|_, _| {}).unwrap();
        assert_eq!(fast.critical, full.critical);
        assert!(
            fast.simulations < full.simulations,
            "{} vs {}",
            fast.simulations,
            full.simulations
        );
    }

    /// Nothing reaches its limit: the shared PGA-0 run and one run at the grid top per job.
    #[test]
    fn a_criterion_not_reached_at_the_top_needs_one_run() {
        let s = SweepSettings {
            limits: Limits {
                qp: 100.0,
                lateral_force_kn: 1e4,
                body_lat_acc_g: 100.0,
                unloading_ratio: None,
            },
            ..SweepSettings::paper()
        };
        let r = run(&Linear, &s, &|_, _| {}).unwrap();
        let speeds = s.speeds_kmh.len();
        assert_eq!(r.simulations, speeds + speeds * Linear.records());
        assert!(r.critical.iter().all(|c| c.envelope_gal.is_none()));
    }

    /// Shards in any split and order assemble to the one-run result.
    #[test]
    fn shards_assemble_to_the_single_run() {
        let s = SweepSettings::paper();
        let one = run(&Linear, &s, &|_, _| {}).unwrap();
        let total = job_count(&Linear, &s).unwrap();
        let mut parts = Vec::new();
        for k in (0..3).rev() {
            let jobs = shard_jobs(total, k, 3);
            parts.extend(run_jobs(&Linear, &s, Strategy::Bisect, &jobs, &|_, _| {}).unwrap());
        }
        assert_eq!(assemble(&Linear, &s, parts.clone()).unwrap(), one);
        parts.pop();
        assert!(matches!(
            assemble(&Linear, &s, parts),
            Err(SweepError::Shards(_))
        ));
    }

    /// Constant amplitude: Arias intensity grows linearly, so the 5 % and 95 % times are 5 % and
    /// 95 % of the duration (to one sample).
    #[test]
    fn strong_motion_window_of_constant_amplitude() {
        let a: Vec<f64> = (0..=1000)
            .map(|k| if k % 2 == 0 { 50.0 } else { -50.0 })
            .collect();
        let (t5, t95) = strong_motion_window(&a, 0.01).unwrap();
        assert!((t5 - 0.5).abs() <= 0.011, "{t5}");
        assert!((t95 - 9.5).abs() <= 0.011, "{t95}");
        assert_eq!(strong_motion_window(&[0.0; 10], 0.01), None);
    }

    /// The interpolated trace reaches the limit first where one sample does: moving away from zero
    /// on its side, (L − |a|)/|d|, or after crossing zero, (L + |a|)/|d|; a sample already at the
    /// limit gives 0; traces that do not fit together, or a limit not reached, give `None`.
    #[test]
    fn predicted_crossing_is_the_first_sample_to_reach_the_limit() {
        let tr = |v: &[f32]| Trace {
            signals: 2,
            samples_g: v.to_vec(),
        };
        // λ per sample: 4, 0.5, 0.4, 0.5 (across zero), never.
        let lo = tr(&[0.02, -0.05, 0.0, 0.05, 0.01, 0.01]);
        let hi = tr(&[0.04, -0.15, 0.25, -0.25, 0.01, 0.01]);
        let l = predict_body_crossing(&lo, &hi, 0.1).unwrap();
        assert!((l - 0.4).abs() < 1e-6, "{l}");
        let hi2 = tr(&[0.04, -0.15, 0.0, -0.25, 0.01, 0.01]);
        let l = predict_body_crossing(&lo, &hi2, 0.1).unwrap();
        assert!((l - 0.5).abs() < 1e-6, "{l}");
        assert_eq!(predict_body_crossing(&lo, &hi, 0.005), Some(0.0));
        assert_eq!(predict_body_crossing(&lo, &lo, 0.1), None);
        let other = Trace {
            signals: 3,
            samples_g: hi.samples_g.clone(),
        };
        assert_eq!(predict_body_crossing(&lo, &other, 0.1), None);
    }

    /// A car-body response built as the simulator's is, from signed signals at sample times, each
    /// `s + p·h + p²·q` at PGA p (Gal); the index is the largest magnitude. `quad = 0`: exactly
    /// linear in the PGA, as the trace interpolation assumes.
    struct Superposed {
        quad: f64,
        traced: bool,
    }

    impl Superposed {
        const S: [f64; 6] = [0.01, -0.02, 0.03, 0.0, -0.01, 0.02];
        const H: [f64; 6] = [0.0006, -0.0009, 0.0007, 0.0004, -0.0011, 0.0005];

        fn signals(&self, v: f64, pga: f64) -> Vec<f64> {
            // The response grows with speed: the crossing moves from one grid interval to another.
            let k = 1.0 + v / 500.0;
            (0..6)
                .map(|j| Self::S[j] + pga * k * Self::H[j] + pga * pga * self.quad * Self::H[j])
                .collect()
        }

        /// The exact crossing, the least PGA at which a signal reaches 0.1 g, found to machine
        /// precision by 200 halvings of the signals themselves (no grid, no trace).
        fn crossing(&self, v: f64) -> f64 {
            let (mut lo, mut hi) = (0.0f64, 300.0f64);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                let peak = self
                    .signals(v, mid)
                    .iter()
                    .fold(0.0f64, |m, x| m.max(x.abs()));
                if peak >= 0.1 { hi = mid } else { lo = mid }
            }
            hi
        }
    }

    impl Evaluator for Superposed {
        fn evaluate(&self, v: f64, r: usize, pga: f64) -> Result<Indices, String> {
            self.evaluate_traced(v, r, pga).map(|(i, _)| i)
        }
        fn evaluate_traced(
            &self,
            v: f64,
            _r: usize,
            pga: f64,
        ) -> Result<(Indices, Option<Trace>), String> {
            let x = self.signals(v, pga);
            let body = x.iter().fold(0.0f64, |m, a| m.max(a.abs()));
            let trace = Trace {
                signals: 2,
                samples_g: x.iter().map(|&a| a as f32).collect(),
            };
            Ok((
                Indices {
                    body_lat_acc_g: body,
                    ..Indices::default()
                },
                self.traced.then_some(trace),
            ))
        }
        fn records(&self) -> usize {
            1
        }
        fn record_name(&self, _: usize) -> String {
            "superposed".into()
        }
    }

    /// Issue 11: with traces the car-body crossing is predicted in its grid interval and confirmed
    /// by two runs, where bisection makes four; the answer keeps bisection's guarantee, within the
    /// bisection width (grid step / 2^bisection_steps) of the exact crossing, for a response linear
    /// in the PGA (each crossing pinned in exactly two runs) and for a convex one (whatever the
    /// prediction's error, the bracket ends are runs).
    #[test]
    fn traces_pin_the_body_crossing_in_two_runs_with_bisections_guarantee() {
        let s = SweepSettings::paper();
        let width = s.pga_grid_gal[1] / 16.0;
        for quad in [0.0, 4e-3] {
            let traced = run(&Superposed { quad, traced: true }, &s, &|_, _| {}).unwrap();
            let plain = run(
                &Superposed {
                    quad,
                    traced: false,
                },
                &s,
                &|_, _| {},
            )
            .unwrap();
            let mut crossings = 0;
            for (t, p) in traced.critical.iter().zip(&plain.critical) {
                let want = Superposed { quad, traced: true }.crossing(t.speed_kmh);
                let (Some(got), Some(bis)) = (t.per_criterion_gal[2], p.per_criterion_gal[2])
                else {
                    panic!("{} km/h: no crossing {t:?}", t.speed_kmh);
                };
                crossings += 1;
                assert!(
                    (got - want).abs() <= width,
                    "quad {quad}, {} km/h: {got} vs exact {want} (width {width})",
                    t.speed_kmh
                );
                assert!((bis - want).abs() <= width, "{bis} vs {want}");
            }
            assert_eq!(crossings, s.speeds_kmh.len());
            if quad == 0.0 {
                // At most two runs instead of four halvings, per crossing (one where the predicted
                // crossing lies within half a width of a grid point).
                assert!(
                    traced.simulations + 2 * crossings <= plain.simulations,
                    "{} vs {}",
                    traced.simulations,
                    plain.simulations
                );
            } else {
                assert!(traced.simulations < plain.simulations);
            }
        }
    }
}
