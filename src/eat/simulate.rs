//! `eat.source = "simulate"`: EAT(V) from the embedded simulator. Builds the cache key from the model,
//! the ground-motion files, the sweep and simplification settings, `SIM_MODEL_VERSION` and a hash of
//! the sweep and derivation code ([`EAT_CODE_HASH`]); loads a matching sim-cache entry, or runs the
//! sweep (progress reported) and stores a new one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::cache::{self, EatResult, KeyBuilder, Lookup};
use super::derive::{self, DeriveError, Simplify};
use super::{EatSource, EatTable, Provenance};
use crate::sim::sweep::{self, Evaluator, SweepError, SweepSettings};
use crate::sim::{Model, SIM_MODEL_VERSION, SimError};

pub use super::evaluate::{
    DIVERGED_BODY_ACC_G, DIVERGED_LATERAL_FORCE_KN, LIFT_QP, WINDOW_AFTER_S, WINDOW_BEFORE_S,
    evaluator, evaluator_windowed,
};
pub use crate::sim::embedded_model;

/// The committed sim-cache entry of the embedded default config, built into the binary. When the
/// model or the default sweep changes, `committed_sim_cache_matches_the_default_config` fails and
/// says how to regenerate it (then update this path).
const EMBEDDED_DEFAULT_ENTRY: &str = include_str!("../../sim-cache/eat-0cb00a570c841a1d.json");

/// Hash of the non-test code of src/sim/sweep.rs, src/eat/evaluate.rs and src/eat/derive.rs, computed
/// by build.rs: part of the cache key, so that a changed sweep or derivation never serves an old table.
pub const EAT_CODE_HASH: &str = env!("RAILQUAKE_EAT_CODE_HASH");

/// One ground motion of the set.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionSpec {
    /// `synthetic:<site>`, from the model's site classes.
    Synthetic(String),
    /// A record file and an optional vertical component.
    File {
        /// Horizontal (lateral) component.
        horizontal: PathBuf,
        /// Vertical component.
        vertical: Option<PathBuf>,
    },
}

/// Everything `simulate` depends on (validated config).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimulateSpec {
    /// Model directory; `None` for the embedded model.
    pub model_dir: Option<PathBuf>,
    /// sim-cache directory.
    pub cache_dir: PathBuf,
    /// The ground motions.
    pub motions: Vec<MotionSpec>,
    /// The sweep grid and limits.
    pub sweep: SweepSettings,
    /// Reduction and simplification.
    pub simplify: Simplify,
}

/// Whether the cache was used.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CacheStatus {
    /// Loaded from sim-cache.
    Hit,
    /// Computed and stored (no entry, or the entry could not be trusted: the reason).
    Miss(Option<String>),
    /// Computed, but the entry could not be stored (the reason); the table is used all the same.
    NotStored(String),
}

/// A cache miss: what would be computed.
#[derive(Debug, Clone)]
pub struct Miss {
    /// The cache key.
    pub key: String,
    /// The cache file that would hold the entry.
    pub path: PathBuf,
    /// Why an existing entry was not trusted (`None`: there is none).
    pub reason: Option<String>,
}

/// The outcome of [`lookup`].
#[derive(Debug, Clone)]
pub enum Found {
    /// A valid entry (sim-cache or the built-in one).
    Hit(Box<Resolved>),
    /// None: the table must be computed.
    Miss(Miss),
}

/// The outcome of [`resolve`].
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The table for the engine.
    pub table: EatTable,
    /// Sweep, curves and table.
    pub result: EatResult,
    /// The cache key.
    pub key: String,
    /// Hit or miss.
    pub cache: CacheStatus,
    /// The cache file.
    pub path: PathBuf,
}

/// Why EAT could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The model or a ground motion could not be loaded.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The sweep failed.
    #[error(transparent)]
    Sweep(#[from] SweepError),
    /// The curves give no admissible table.
    #[error(transparent)]
    Derive(#[from] DeriveError),
    /// The derived table is not a valid EAT table.
    #[error("derived table: {0}")]
    Table(#[from] super::EatError),
    /// A file could not be read for the key.
    #[error("cannot read {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The cache could not be written.
    #[error(transparent)]
    Cache(#[from] cache::CacheError),
    /// A value could not be serialized for the key.
    #[error("cache key: {0}")]
    Key(String),
}

/// The cache key of a spec (reads the model and every ground-motion file).
pub fn cache_key(spec: &SimulateSpec, model: &Model) -> Result<String, SimulateError> {
    cache_key_for_code(spec, model, EAT_CODE_HASH)
}

/// [`cache_key`] for a given code hash (tests show that it enters the key).
pub fn cache_key_for_code(
    spec: &SimulateSpec,
    model: &Model,
    code_hash: &str,
) -> Result<String, SimulateError> {
    fn json<T: Serialize>(v: &T) -> Result<Vec<u8>, SimulateError> {
        serde_json::to_vec(v).map_err(|e| SimulateError::Key(e.to_string()))
    }
    let mut k = KeyBuilder::default()
        .part("sim_model_version", &SIM_MODEL_VERSION.to_le_bytes())
        .part("eat_code", code_hash.as_bytes())
        .part("model", model.canonical_json()?.as_bytes())
        .part("sweep", &json(&spec.sweep)?)
        .part("simplify", &json(&spec.simplify)?);
    for m in &spec.motions {
        match m {
            MotionSpec::Synthetic(site) => k = k.part("synthetic", site.as_bytes()),
            MotionSpec::File {
                horizontal,
                vertical,
            } => {
                for p in std::iter::once(horizontal).chain(vertical) {
                    // A miniSEED `FILE#CHANNEL:UNITS`: the file's bytes and the selection.
                    let selected = crate::sim::mseed::split_selector(p);
                    let file = selected.map_or(p.as_path(), |(f, _)| f);
                    let bytes = std::fs::read(file).map_err(|source| SimulateError::Io {
                        path: p.clone(),
                        source,
                    })?;
                    k = k.part("record", &bytes);
                    if let Some((_, sel)) = selected {
                        k = k.part("selector", sel.as_bytes());
                    }
                }
                k = k.part("vertical", &[u8::from(vertical.is_some())]);
            }
        }
    }
    Ok(k.finish())
}

/// Looks the table up in sim-cache and the built-in entry; computes nothing and writes nothing.
pub fn lookup(spec: &SimulateSpec) -> Result<Found, SimulateError> {
    let model = load_model(spec)?;
    let key = cache_key(spec, &model)?;
    lookup_key(spec, key)
}

/// [`lookup`] with the key already computed ([`cache_key`]).
pub fn lookup_key(spec: &SimulateSpec, key: String) -> Result<Found, SimulateError> {
    let path = cache::path_of(&spec.cache_dir, &key);
    let mut found = cache::load(&spec.cache_dir, &key, SIM_MODEL_VERSION);
    if matches!(found, Lookup::Miss) {
        // The entry of the embedded default is built into the binary, so the default config
        // starts instantly from any working directory.
        let built_in = cache::load_text(
            EMBEDDED_DEFAULT_ENTRY,
            &key,
            SIM_MODEL_VERSION,
            "<built-in>",
        );
        if let Lookup::Hit(r) = built_in {
            found = Lookup::Hit(r);
        }
    }
    Ok(match found {
        Lookup::Hit(result) => Found::Hit(Box::new(Resolved {
            table: table_of(&result.table, &key)?,
            result: *result,
            key,
            cache: CacheStatus::Hit,
            path,
        })),
        Lookup::Miss => Found::Miss(Miss {
            key,
            path,
            reason: None,
        }),
        Lookup::Invalid(why) => {
            tracing::warn!(reason = %why, "sim-cache entry not trusted");
            Found::Miss(Miss {
                key,
                path,
                reason: Some(why),
            })
        }
    })
}

/// Loads the table from sim-cache, or computes and stores it. `progress(done, total)` is called from
/// worker threads during a computation.
pub fn resolve(
    spec: &SimulateSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Resolved, SimulateError> {
    resolve_with(spec, progress, false)
}

/// Like [`resolve`]; with `force` the cache is not read (the result is recomputed and the entry
/// replaced), for `railquake simulate eat --force`.
pub fn resolve_with(
    spec: &SimulateSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
    force: bool,
) -> Result<Resolved, SimulateError> {
    let model = load_model(spec)?;
    let key = cache_key(spec, &model)?;
    let miss = if force {
        tracing::info!("recomputing EAT(V) without reading sim-cache (forced)");
        Miss {
            path: cache::path_of(&spec.cache_dir, &key),
            key,
            reason: Some("recomputation forced".to_owned()),
        }
    } else {
        match lookup_key(spec, key)? {
            Found::Hit(r) => return Ok(*r),
            Found::Miss(m) => m,
        }
    };
    compute_and_store(spec, &model, miss, progress)
}

/// The number of (speed, ground motion) jobs of the spec's sweep.
pub fn job_count(spec: &SimulateSpec) -> usize {
    spec.sweep.speeds_kmh.len() * spec.motions.len()
}

/// Computes the table of a miss and stores the entry. A failed store is a warning: the computed
/// table is returned all the same (status [`CacheStatus::NotStored`]), so that a read-only cache
/// directory costs a recomputation at the next start, not the table.
pub fn compute_and_store(
    spec: &SimulateSpec,
    model: &Model,
    miss: Miss,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Resolved, SimulateError> {
    let Miss { key, path, reason } = miss;
    tracing::info!(
        key = %&key[..16],
        jobs = job_count(spec),
        "computing EAT(V) with the simulator (sim-cache miss)"
    );
    let t0 = Instant::now();
    let eval = evaluator(spec, model)?;
    let result = compute(spec, &eval, progress, t0)?;
    let table = table_of(&result.table, &key)?;
    let (path, cache) = match cache::store(&spec.cache_dir, &key, SIM_MODEL_VERSION, &result) {
        Ok(p) => {
            tracing::info!(path = %p.display(), wall_s = result.wall_s, simulations = result.sweep.simulations, "EAT(V) computed and cached");
            (p, CacheStatus::Miss(reason))
        }
        Err(e) => {
            tracing::warn!(error = %e, "EAT(V) computed but not cached; using it (the next start recomputes)");
            (path, CacheStatus::NotStored(e.to_string()))
        }
    };
    Ok(Resolved {
        table,
        result,
        key,
        cache,
        path,
    })
}

/// The sweep, its limit curves and the simplified table (no cache involved); `wall_s` is measured
/// from `t0`. [`resolve`] calls it on a miss; the benchmark calls it with a timing evaluator.
pub fn compute(
    spec: &SimulateSpec,
    eval: &dyn Evaluator,
    progress: &(dyn Fn(usize, usize) + Sync),
    t0: Instant,
) -> Result<EatResult, SimulateError> {
    let sweep = sweep::run(eval, &spec.sweep, progress)?;
    derive_result(spec, sweep, t0.elapsed().as_secs_f64())
}

/// From a sweep (one run, or merged shards) to the limit curves and the simplified table.
pub fn derive_result(
    spec: &SimulateSpec,
    sweep: sweep::SweepResult,
    wall_s: f64,
) -> Result<EatResult, SimulateError> {
    let curves = derive::limit_curves(&sweep);
    let table = derive::simplify(&curves.envelope, &spec.simplify)?;
    Ok(EatResult {
        sweep,
        curves,
        simplify: spec.simplify,
        table,
        wall_s,
    })
}

/// The table of a result, with the provenance of a simulated table under `key`.
pub fn table_for(result: &EatResult, key: &str) -> Result<EatTable, SimulateError> {
    Ok(table_of(&result.table, key)?)
}

/// Loads the model of a spec (`model_dir`, or the embedded model).
pub fn load_model(spec: &SimulateSpec) -> Result<Model, SimError> {
    match &spec.model_dir {
        Some(d) => Model::load(d),
        None => embedded_model(),
    }
}

fn table_of(points: &[(f64, f64)], key: &str) -> Result<EatTable, super::EatError> {
    EatTable::new(
        points,
        Provenance {
            source: EatSource::Simulate,
            description:
                "computed by the embedded train-track-bridge simulator (sweep, limit curves, \
                          conservative Eq. 4.1-form simplification)"
                    .to_owned(),
            cache_key: Some(key.to_owned()),
        },
    )
}

/// The spec's paths, resolved against the config file's directory (relative paths in a config file
/// mean relative to that file; for the embedded config, to the working directory).
pub fn rebase(spec: &mut SimulateSpec, base: &Path) {
    let fix = |p: &mut PathBuf| {
        if p.is_relative() {
            *p = base.join(&*p);
        }
    };
    if let Some(d) = &mut spec.model_dir {
        fix(d);
    }
    fix(&mut spec.cache_dir);
    for m in &mut spec.motions {
        if let MotionSpec::File {
            horizontal,
            vertical,
        } = m
        {
            fix(horizontal);
            if let Some(v) = vertical {
                fix(v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sim-cache entry for the embedded default config is committed, so a fresh checkout starts
    /// instantly. If this fails, the model, the default sweep or SIM_MODEL_VERSION changed: run
    /// `cargo run --release -- simulate eat` and commit the new file under sim-cache/.
    #[test]
    fn committed_sim_cache_matches_the_default_config() {
        let text = crate::config::DEFAULT_CONFIG_TOML;
        assert!(text.contains("source = \"simulate\""));
        let cfg = crate::config::ParsedConfig::from_toml(text, "default").unwrap();
        let spec = cfg.simulate_spec().unwrap().clone();
        let model = load_model(&spec).unwrap();
        let key = cache_key(&spec, &model).unwrap();
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sim-cache");
        match cache::load(&dir, &key, SIM_MODEL_VERSION) {
            Lookup::Hit(r) => assert!(r.table.len() >= 2),
            other => panic!(
                "no valid sim-cache entry for the default config (key {key}): {other:?}; run \
                 `cargo run --release -- simulate eat` and commit sim-cache/"
            ),
        }
        // The same entry is built into the binary.
        let built_in = cache::load_text(
            EMBEDDED_DEFAULT_ENTRY,
            &key,
            SIM_MODEL_VERSION,
            "<built-in>",
        );
        assert!(
            matches!(built_in, Lookup::Hit(_)),
            "EMBEDDED_DEFAULT_ENTRY in src/eat/simulate.rs must name sim-cache/eat-{}.json",
            &key[..16]
        );
    }

    /// The key sees the sweep and derivation code: another code hash, another key.
    #[test]
    fn cache_key_changes_with_the_code_hash() {
        let cfg =
            crate::config::ParsedConfig::from_toml(crate::config::DEFAULT_CONFIG_TOML, "default")
                .unwrap();
        let spec = cfg.simulate_spec().unwrap();
        let model = load_model(spec).unwrap();
        let now = cache_key(spec, &model).unwrap();
        assert_eq!(
            now,
            cache_key_for_code(spec, &model, EAT_CODE_HASH).unwrap()
        );
        let other = cache_key_for_code(spec, &model, "0000000000000000").unwrap();
        assert_ne!(now, other);
        assert_eq!(EAT_CODE_HASH.len(), 16);
    }
}
