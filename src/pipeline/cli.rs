//! `railquake simulate eat`: resolves a config's simulated EAT(V) through [`super::resolve`] — from
//! sim-cache, or by running the sweep with a progress bar — prints the table (or JSON with stable
//! keys) and optionally writes the report of [`crate::eat::report`]. `--shard K/N --out DIR`
//! computes one share of the sweep; `--merge DIR...` assembles the shares into the cache entry.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use super::shard::{self, ShardError, ShardId};
use super::{CachePolicy, Resolution, ResolveError, cache_text};
use crate::config::{ConfigError, EatSpec, ParsedConfig};
use crate::eat::cache::{self, EatResult};
use crate::eat::report::{self, ReportError, ReportInput};
use crate::eat::simulate::{self, CacheStatus, Resolved, SimulateError, SimulateSpec};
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
    /// Compute only shard K of N (0 <= K < N: every N-th job from K) and write it into `--out`,
    /// for a batch engine's array job; then `--merge`.
    #[arg(long, value_name = "K/N", requires = "out", conflicts_with_all = ["merge", "report"])]
    pub shard: Option<ShardId>,
    /// Directory for the shard file (`shard-K-of-N.json`).
    #[arg(long, value_name = "DIR", requires = "shard")]
    pub out: Option<PathBuf>,
    /// Assemble the shard files in these directories into the sim-cache entry (bit-identical to a
    /// one-machine run), then print as usual.
    #[arg(long, value_name = "DIR", num_args = 1.., conflicts_with = "force")]
    pub merge: Vec<PathBuf>,
}

impl EatArgs {
    /// Arguments for the config at `config` (or the default), no options.
    pub fn for_config(config: Option<PathBuf>) -> EatArgs {
        EatArgs {
            config,
            json: false,
            report: None,
            force: false,
            shard: None,
            out: None,
            merge: Vec::new(),
        }
    }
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
    /// The table could not be resolved.
    #[error(transparent)]
    Resolve(#[from] ResolveError),
    /// The table could not be computed.
    #[error(transparent)]
    Simulate(#[from] SimulateError),
    /// A shard could not be computed or merged.
    #[error(transparent)]
    Shard(#[from] ShardError),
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
        match self {
            EatCliError::NotSimulate { .. } | EatCliError::Config(_) => true,
            EatCliError::Resolve(e) => e.exit_code() == 2,
            _ => false,
        }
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

/// The config, parsed, and its simulation spec (an error for other EAT sources).
fn parse(args: &EatArgs) -> Result<(ParsedConfig, SimulateSpec), EatCliError> {
    let parsed = ParsedConfig::load(args.config.as_deref())?;
    match parsed.eat_spec() {
        EatSpec::Simulate(spec) => Ok((parsed, *spec)),
        EatSpec::Other(source) => Err(EatCliError::NotSimulate {
            config: parsed.source_name().to_owned(),
            eat_source: source.as_str(),
        }),
    }
}

/// A progress bar on stderr when it is a terminal.
fn progress_bar() -> indicatif::ProgressBar {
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
    bar
}

/// Resolves the config's simulated EAT (progress bar on stderr when it is a terminal); with
/// `--merge`, from the shard files.
pub fn resolve(args: &EatArgs) -> Result<EatOutcome, EatCliError> {
    let t0 = Instant::now();
    let (parsed, spec) = parse(args)?;
    if !args.merge.is_empty() {
        return merge(args, spec, t0);
    }
    let bar = progress_bar();
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let policy = if args.force {
        CachePolicy::Force
    } else {
        CachePolicy::ReadWrite
    };
    let resolved = match super::resolve(parsed, &policy, &progress)? {
        Resolution::Ready {
            simulated: Some(r), ..
        } => *r,
        _ => {
            return Err(EatCliError::Simulate(SimulateError::Key(
                "the simulated table was not resolved".into(),
            )));
        }
    };
    bar.finish_and_clear();
    Ok(EatOutcome {
        spec,
        resolved,
        ready_s: t0.elapsed().as_secs_f64(),
    })
}

/// The model and the cache key; a model or ground-motion file that cannot be read is the config's
/// fault (exit status 2).
fn model_and_key(
    args: &EatArgs,
    spec: &SimulateSpec,
) -> Result<(crate::sim::Model, String), EatCliError> {
    let bad = |e: SimulateError| {
        EatCliError::Config(ConfigError::Simulate {
            file: args.config.as_ref().map_or_else(
                || crate::config::DEFAULT_CONFIG_NAME.to_owned(),
                |p| p.display().to_string(),
            ),
            message: e.to_string(),
        })
    };
    let model = simulate::load_model(spec).map_err(|e| bad(e.into()))?;
    let key = simulate::cache_key(spec, &model).map_err(bad)?;
    Ok((model, key))
}

/// `--merge`: the shards assembled, derived and stored like a one-machine run.
fn merge(args: &EatArgs, spec: SimulateSpec, t0: Instant) -> Result<EatOutcome, EatCliError> {
    let (_, key) = model_and_key(args, &spec)?;
    let sweep = shard::merge(&spec, &key, &args.merge)?;
    let result = simulate::derive_result(&spec, sweep, t0.elapsed().as_secs_f64())?;
    let table = simulate::table_for(&result, &key)?;
    let (path, status) = match cache::store(
        &spec.cache_dir,
        &key,
        crate::sim::SIM_MODEL_VERSION,
        &result,
    ) {
        Ok(p) => (p, CacheStatus::Miss(Some("merged from shards".into()))),
        Err(e) => {
            tracing::warn!(error = %e, "merged EAT(V) not cached");
            (
                cache::path_of(&spec.cache_dir, &key),
                CacheStatus::NotStored(e.to_string()),
            )
        }
    };
    Ok(EatOutcome {
        spec,
        resolved: Resolved {
            table,
            result,
            key,
            cache: status,
            path,
        },
        ready_s: t0.elapsed().as_secs_f64(),
    })
}

/// `--shard K/N --out DIR`: computes the shard and writes its file; returns the file.
pub fn run_shard(
    args: &EatArgs,
    id: ShardId,
    out: &std::path::Path,
) -> Result<PathBuf, EatCliError> {
    let (_, spec) = parse(args)?;
    let (model, key) = model_and_key(args, &spec)?;
    let eval = simulate::evaluator(&spec, &model)?;
    let bar = progress_bar();
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let path = shard::compute(&spec, &eval, &key, id, out, &progress)?;
    bar.finish_and_clear();
    Ok(path)
}

/// `hit` or `miss`.
fn cache_word(c: &CacheStatus) -> &'static str {
    match c {
        CacheStatus::Hit => "hit",
        CacheStatus::Miss(_) | CacheStatus::NotStored(_) => "miss",
    }
}

fn curve_json(c: &[crate::eat::derive::CurvePoint]) -> serde_json::Value {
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
        "simulations": r.sweep.simulations,
        "wall_s": r.wall_s,
        "ready_s": o.ready_s,
    })
}

fn run(args: &EatArgs, out: &mut dyn Write) -> Result<(), EatCliError> {
    if let (Some(id), Some(dir)) = (args.shard, &args.out) {
        let path = run_shard(args, id, dir)?;
        if args.json {
            writeln!(out, "{}", json!({"shard": path, "k": id.k, "n": id.n}))?;
        } else {
            writeln!(out, "wrote         {}", path.display())?;
        }
        return Ok(());
    }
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
        "sweep         {} simulations over {} speeds x {} ground motions, computed in {:.1} s",
        r.sweep.simulations,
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
