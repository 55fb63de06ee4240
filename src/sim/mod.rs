//! The embedded train–track–bridge coupled dynamics simulator: one run of a train of 31-DOF vehicles
//! crossing a multi-span bridge while the ground shakes, returning the safety indices.
//!
//! The library is pure: a validated [`Model`] and a [`Scenario`] go in, a [`RunResult`] comes out,
//! bit-identical for the same inputs. There is no global state and no I/O outside the explicit loaders
//! ([`Model::load`], [`ground::load_record`]).
//!
//! Codemap:
//! - [`config`]: the five TOML files of `config/model/` into a validated [`Model`].
//! - [`vehicle`]: 31-DOF vehicle geometry, suspension links, static equilibrium.
//! - [`bridge`]: finite-element girders, bearings and piers; modal reduction; the deck "field" the
//!   wheels read and load.
//! - [`irregularity`]: German spectra and the seeded trigonometric-series sample.
//! - [`profile`]: S1002/60E1 1:40 contact geometry tables, Hertz ellipse, Kalker coefficients,
//!   equivalent conicity.
//! - [`contact`]: Hertz normal force, creep with relaxation and Shen–Hedrick–Elkins saturation.
//! - [`ground`]: record readers, baseline correction, scaling, resampling, synthetic motions.
//! - [`integrator`]: Zhai's explicit method (the run) and Newmark (reference solutions).
//! - [`engine`]: the coupled time loop and the run result; [`indices`]: filters and peak trackers.
//! - [`stability`]: the vehicle linearised on rigid straight track: eigenvalues, critical speed,
//!   car-body modes (an independent check of [`vehicle`] and [`contact`]).
//! - [`cli`]: `railquake simulate modes | run | irregularity | stability`.
//!
//! **Architecture invariants:** the time-stepping loop in [`engine`] does not allocate; every buffer
//! is sized before the first step. No function here reads a clock except to report `wall_s`, which
//! never enters a result digest. Vehicles interact only through the bridge modes.

pub mod bridge;
pub mod cli;
pub mod config;
pub mod contact;
pub mod engine;
pub mod ground;
pub mod indices;
pub mod integrator;
pub mod irregularity;
pub mod mseed;
pub mod profile;
pub mod stability;
pub mod sweep;
pub mod vehicle;

pub use config::Model;
pub use engine::{BodyEvent, History, RunResult, Scenario, WheelEvent, run};
pub use ground::{GroundMotion, Record, load_record};

/// Version of the physics. Bump it whenever a change alters results, so that cached sweeps keyed on it
/// are recomputed.
///
/// 3: the same physics as 2; the Hertz N^{1/3} is taken as the square root the force is made of,
/// and (ab)^{3/2} as ab·√(ab), instead of `cbrt` and `powf` (1.7× faster runs; indices move by
/// less than 1e-6 relative, far inside the 1 % time-step convergence tolerance).
pub const SIM_MODEL_VERSION: u32 = 3;

/// The embedded default model (`config/model/*.toml`), so that a fresh checkout or an installed
/// binary runs without the files.
pub fn embedded_model() -> Result<Model, SimError> {
    Model::from_strs(
        include_str!("../../config/model/vehicle.toml"),
        include_str!("../../config/model/bridge.toml"),
        include_str!("../../config/model/track.toml"),
        include_str!("../../config/model/simulation.toml"),
        include_str!("../../config/model/ground_motion.toml"),
    )
}

/// Standard gravity used by the vehicle model, m/s² (model.md §1.7 uses 9.81 for the static load).
pub const GRAVITY_M_PER_S2: f64 = 9.81;

/// One Gal in m/s².
pub const GAL_IN_M_PER_S2: f64 = 0.01;

/// One g in Gal, as used for record units (records/README.md: g = 980.665 cm/s²).
pub const G_IN_GAL: f64 = 980.665;

/// Errors of the simulator, each carrying the values needed to fix the cause.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A model parameter is not physical or not usable; nothing was computed.
    #[error("{file}: `{key}` = {value}: {reason}")]
    Config {
        /// The configuration file (or "scenario" for run parameters).
        file: String,
        /// The offending key.
        key: String,
        /// The offending value as written.
        value: String,
        /// Why it is rejected and what is expected.
        reason: String,
    },
    /// A configuration file could not be parsed.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message (line, column and the allowed keys where known).
        message: String,
    },
    /// An input file (model or record) could not be read.
    #[error("{path}: {source}")]
    Input {
        /// The path involved.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An output could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The path involved.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A ground-motion record is malformed.
    #[error("{path}:{line}: {message}")]
    Record {
        /// The record file.
        path: String,
        /// 1-based line number of the problem (0 for the whole file).
        line: usize,
        /// What was found and what was expected.
        message: String,
    },
    /// Bad command-line usage.
    #[error("{0}")]
    Usage(String),
    /// The bridge eigenvalue problem failed (for example a mass matrix that is not positive definite).
    #[error("bridge model: {0}")]
    Bridge(String),
    /// The run diverged; no indices are returned.
    #[error("run diverged at t = {t_s:.5} s, {location}: {what}")]
    Diverged {
        /// Simulation time of detection, s.
        t_s: f64,
        /// Where: vehicle, wheel or bridge mode.
        location: String,
        /// What was detected.
        what: String,
    },
}

impl SimError {
    /// The process exit code for this error: 2 for bad usage, config or input files, 1 for runtime
    /// failures.
    pub fn exit_code(&self) -> i32 {
        match self {
            SimError::Config { .. }
            | SimError::Parse { .. }
            | SimError::Record { .. }
            | SimError::Input { .. }
            | SimError::Usage(_) => 2,
            SimError::Io { .. } | SimError::Bridge(_) | SimError::Diverged { .. } => 1,
        }
    }

    /// Builds a [`SimError::Config`] from its parts.
    pub(crate) fn config(
        file: &str,
        key: &str,
        value: impl std::fmt::Display,
        reason: &str,
    ) -> Self {
        SimError::Config {
            file: file.to_string(),
            key: key.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }
}
