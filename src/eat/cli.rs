//! `railquake simulate eat`: resolves a config's simulated EAT(V) — from sim-cache, or by running the
//! sweep with a progress bar — prints the table (or JSON with stable keys) and optionally writes the
//! report of [`super::report`].

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use super::cache::EatResult;
use super::report::{self, ReportError, ReportInput};
use super::simulate::{self, CacheStatus, Resolved, SimulateError, SimulateSpec};
use crate::config::{Config, ConfigError, EatSpec};
use crate::sim::SimError;

/// Arguments of `railquake simulate eat`.
#[derive(clap::Args, Debug, Clone)]
pub struct EatArgs {
    /// Config file whose `[eat]` has `source = "simulate"` (default: the embedded
    /// config/railquake.toml). The model, ground motions, grid and cache directory come from it;
    /// `--model` is rejected (set `[eat] model_dir` instead).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Machine-readable output (one JSON object).
    #[arg(long)]
    pub json: bool,
    /// Write plots (PNG and SVG), runs.csv and summary.md into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Recompute even if sim-cache has a valid entry (the entry is replaced).
    #[arg(long)]
    pub force: bool,
}

/// Why `simulate eat` failed.
#[derive(Debug, thiserror::Error)]
pub enum EatCliError {
    /// The config does not ask for a simulated table.
    #[error(
        "{config}: eat.source is {eat_source:?}; `railquake simulate eat` computes a table only for \
         eat.source = \"simulate\" (set it in [eat], or use config/paper.toml)"
    )]
    NotSimulate {
        /// The config's name.
        config: String,
        /// Its EAT source.
        eat_source: &'static str,
    },
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The table could not be computed.
    #[error(transparent)]
    Simulate(#[from] SimulateError),
    /// The report could not be written.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// The output could not be written.
    #[error("cannot write the output: {0}")]
    Output(#[from] std::io::Error),
}

impl EatCliError {
    /// Whether the user's input is at fault (exit code 2) rather than the run (1).
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            EatCliError::NotSimulate { .. } | EatCliError::Config(_)
        )
    }
}

impl From<EatCliError> for SimError {
    fn from(e: EatCliError) -> Self {
        if e.is_usage() {
            SimError::Usage(e.to_string())
        } else {
            SimError::Io {
                path: "simulate eat".to_owned(),
                source: std::io::Error::other(e),
            }
        }
    }
}

/// Runs `simulate eat`, writing the table or JSON to `out` (progress and logs go to stderr).
pub fn run_eat(args: &EatArgs, out: &mut dyn Write) -> Result<(), SimError> {
    run(args, out).map_err(SimError::from)
}

/// What `simulate eat` resolved.
#[derive(Debug, Clone)]
pub struct EatOutcome {
    /// The spec from the config.
    pub spec: SimulateSpec,
    /// The table, result, key and cache status.
    pub resolved: Resolved,
    /// Time from start to the table being ready, s.
    pub ready_s: f64,
}

/// Resolves the config's simulated EAT (progress bar on stderr when it is a terminal).
pub fn resolve(args: &EatArgs) -> Result<EatOutcome, EatCliError> {
    let t0 = Instant::now();
    let spec = match Config::eat_spec(args.config.as_deref())? {
        EatSpec::Simulate(spec) => *spec,
        EatSpec::Other(source) => {
            return Err(EatCliError::NotSimulate {
                config: args.config.as_ref().map_or_else(
                    || crate::config::DEFAULT_CONFIG_NAME.to_owned(),
                    |p| p.display().to_string(),
                ),
                eat_source: source.as_str(),
            });
        }
    };
    let bar = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::with_draw_target(None, indicatif::ProgressDrawTarget::stderr())
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "EAT sweep {bar:40} {pos}/{len} (speed, ground motion) jobs, {elapsed} elapsed, ~{eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let resolved = simulate::resolve_with(&spec, &progress, args.force)?;
    bar.finish_and_clear();
    Ok(EatOutcome {
        spec,
        resolved,
        ready_s: t0.elapsed().as_secs_f64(),
    })
}

/// `hit` or `miss`.
fn cache_word(c: &CacheStatus) -> &'static str {
    match c {
        CacheStatus::Hit => "hit",
        CacheStatus::Miss(_) => "miss",
    }
}

/// `hit`, `miss`, or `miss (recomputed: why)`.
fn cache_text(c: &CacheStatus) -> String {
    match c {
        CacheStatus::Hit => "hit".to_owned(),
        CacheStatus::Miss(None) => "miss".to_owned(),
        CacheStatus::Miss(Some(why)) => format!("miss (recomputed: {why})"),
    }
}

fn curve_json(c: &[super::derive::CurvePoint]) -> serde_json::Value {
    json!(
        c.iter()
            .map(|p| json!({"speed_kmh": p.speed_kmh, "pga_gal": p.pga_gal, "reached": p.reached}))
            .collect::<Vec<_>>()
    )
}

/// The JSON of `simulate eat --json` (stable keys: `source`, `cache_key`, `cache`, `table`,
/// `limit_curves`, `runs`, `wall_s`; more are added).
pub fn to_json(o: &EatOutcome) -> serde_json::Value {
    let r: &EatResult = &o.resolved.result;
    let t = &o.resolved.table;
    json!({
        "source": "simulate",
        "cache_key": o.resolved.key,
        "cache": cache_word(&o.resolved.cache),
        "cache_detail": cache_text(&o.resolved.cache),
        "cache_file": o.resolved.path,
        "sim_model_version": crate::sim::SIM_MODEL_VERSION,
        "table": t.sampled(20.0),
        "points": t.points(),
        "limit_curves": {
            "qp": curve_json(&r.curves.qp),
            "lateral_force": curve_json(&r.curves.lateral_force),
            "body_acc": curve_json(&r.curves.body_acc),
            "envelope": curve_json(&r.curves.envelope),
        },
        "speeds": report::rows(r),
        "paper_eq_4_1": report::paper_comparison(r),
        "non_monotone": report::non_monotone(r),
        "records": r.sweep.records,
        "simplify": r.simplify,
        "settings": r.sweep.settings,
        "runs": r.sweep.runs.len(),
        "wall_s": r.wall_s,
        "ready_s": o.ready_s,
    })
}

fn run(args: &EatArgs, out: &mut dyn Write) -> Result<(), EatCliError> {
    let o = resolve(args)?;
    let files = match &args.report {
        Some(dir) => report::write(
            dir,
            &ReportInput {
                result: &o.resolved.result,
                spec: &o.spec,
                cache_key: &o.resolved.key,
                cache: &cache_text(&o.resolved.cache),
            },
        )?,
        None => Vec::new(),
    };
    if args.json {
        let mut v = to_json(&o);
        if let Some(obj) = v.as_object_mut() {
            obj.insert("report_files".into(), json!(files));
        }
        writeln!(out, "{v}")?;
        return Ok(());
    }
    let r = &o.resolved.result;
    write!(out, "{}", o.resolved.table)?;
    writeln!(
        out,
        "sim-cache     {} ({}), {:.3} s to ready",
        cache_text(&o.resolved.cache),
        o.resolved.path.display(),
        o.ready_s
    )?;
    writeln!(
        out,
        "sweep         {} runs over {} speeds x {} ground motions, computed in {:.1} s",
        r.sweep.runs.len(),
        r.sweep.settings.speeds_kmh.len(),
        r.sweep.records.len(),
        r.wall_s
    )?;
    for c in report::paper_comparison(r) {
        writeln!(
            out,
            "vs Eq. 4.1    {:.0} km/h: EAT {:.1} Gal, paper {:.1} Gal (ratio {:.2}); limit envelope {:.1} Gal",
            c.speed_kmh, c.eat_gal, c.paper_gal, c.ratio, c.envelope_gal
        )?;
    }
    let nm = report::non_monotone(r);
    if !nm.is_empty() {
        writeln!(
            out,
            "non-monotone  {} (speed, ground motion) pairs had an index fall with rising PGA; first crossing taken",
            nm.len()
        )?;
    }
    for f in &files {
        writeln!(out, "wrote         {}", f.display())?;
    }
    Ok(())
}
