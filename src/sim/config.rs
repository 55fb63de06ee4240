//! The simulator's model configuration: the TOML files under `config/model/`, parsed with serde
//! (`deny_unknown_fields`) and validated into a [`Model`] before any computation.
//!
//! Each file maps onto the parameter struct of the module that uses it; validation errors name the
//! file, the key and the bad value.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::SimError;
use super::bridge::BridgeParams;
use super::contact::ContactParams;
use super::ground::SiteParams;
use super::integrator::SolverParams;
use super::irregularity::IrregularityParams;
use super::vehicle::VehicleParams;

/// File names inside the model directory.
pub const VEHICLE_FILE: &str = "vehicle.toml";
/// Bridge file name.
pub const BRIDGE_FILE: &str = "bridge.toml";
/// Track file name (irregularity and wheel–rail contact).
pub const TRACK_FILE: &str = "track.toml";
/// Solver and train-run settings file name.
pub const SIMULATION_FILE: &str = "simulation.toml";
/// Synthetic ground-motion site classes file name.
pub const GROUND_FILE: &str = "ground_motion.toml";

/// The content of `track.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackParams {
    /// Rail irregularity spectrum and sampling.
    pub irregularity: IrregularityParams,
    /// Wheel–rail contact.
    pub contact: ContactParams,
}

/// The content of `ground_motion.toml`: one synthetic parameter set per site class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundParams {
    /// Site classes by name (for example `hard`, `medium`, `soft`), used as `synthetic:<name>`.
    pub site: BTreeMap<String, SiteParams>,
}

/// The complete, validated model. Serialize it to JSON for a canonical hash (all maps are ordered).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Model {
    /// Vehicle parameters (`vehicle.toml`).
    pub vehicle: VehicleParams,
    /// Bridge parameters (`bridge.toml`).
    pub bridge: BridgeParams,
    /// Track irregularity and contact (`track.toml`).
    pub track: TrackParams,
    /// Integrator, train placement and index filtering (`simulation.toml`).
    pub solver: SolverParams,
    /// Synthetic ground motions (`ground_motion.toml`).
    pub ground: GroundParams,
}

fn read_toml<T: serde::de::DeserializeOwned>(dir: &Path, name: &str) -> Result<T, SimError> {
    let path = dir.join(name);
    let text = std::fs::read_to_string(&path).map_err(|source| SimError::Input {
        path: path.display().to_string(),
        source,
    })?;
    toml::from_str(&text).map_err(|e| SimError::Parse {
        file: path.display().to_string(),
        message: e.to_string(),
    })
}

impl Model {
    /// Loads the model from a directory holding the five TOML files and checks every parameter
    /// ([`Model::validate_parameters`]; the time-step check is [`Model::validate`]'s).
    pub fn load(dir: &Path) -> Result<Model, SimError> {
        let model = Model {
            vehicle: read_toml(dir, VEHICLE_FILE)?,
            bridge: read_toml(dir, BRIDGE_FILE)?,
            track: read_toml(dir, TRACK_FILE)?,
            solver: read_toml(dir, SIMULATION_FILE)?,
            ground: read_toml(dir, GROUND_FILE)?,
        };
        model.validate_parameters()?;
        Ok(model)
    }

    /// Parses a model from the five file contents (used by tests that vary one value).
    pub fn from_strs(
        vehicle: &str,
        bridge: &str,
        track: &str,
        simulation: &str,
        ground: &str,
    ) -> Result<Model, SimError> {
        fn parse<T: serde::de::DeserializeOwned>(name: &str, text: &str) -> Result<T, SimError> {
            toml::from_str(text).map_err(|e| SimError::Parse {
                file: name.to_string(),
                message: e.to_string(),
            })
        }
        let model = Model {
            vehicle: parse(VEHICLE_FILE, vehicle)?,
            bridge: parse(BRIDGE_FILE, bridge)?,
            track: parse(TRACK_FILE, track)?,
            solver: parse(SIMULATION_FILE, simulation)?,
            ground: parse(GROUND_FILE, ground)?,
        };
        model.validate_parameters()?;
        Ok(model)
    }

    /// Checks every parameter for physical sense, and the time step for stability, before any
    /// computation. The time-step check needs the contact table (a fraction of a second to
    /// build); [`super::engine::Simulator::new`] makes it, and so does the EAT resolution on a
    /// sim-cache miss before it computes or reports the miss. A cache hit needs neither: its
    /// entry was computed from this very model, which passed the check then.
    pub fn validate(&self) -> Result<(), SimError> {
        self.validate_parameters()?;
        super::engine::check_time_step(self)
    }

    /// Checks every parameter for physical sense (what loading a model checks; no tables built).
    pub fn validate_parameters(&self) -> Result<(), SimError> {
        self.vehicle.validate(VEHICLE_FILE)?;
        self.bridge.validate(BRIDGE_FILE)?;
        self.track.irregularity.validate(TRACK_FILE)?;
        self.track.contact.validate(TRACK_FILE)?;
        self.solver.validate(SIMULATION_FILE)?;
        for (name, site) in &self.ground.site {
            site.validate(GROUND_FILE, name)?;
        }
        Ok(())
    }

    /// The canonical JSON form of the model (field order fixed by the structs, maps ordered), for
    /// hashing by the sweep's cache.
    pub fn canonical_json(&self) -> Result<String, SimError> {
        serde_json::to_string(self)
            .map_err(|e| SimError::Usage(format!("model serialisation: {e}")))
    }
}

/// Validation helper: a finite value strictly greater than zero.
pub(crate) fn positive(file: &str, key: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::config(
            file,
            key,
            v,
            "must be a finite number greater than 0",
        ))
    }
}

/// Validation helper: a finite value greater than or equal to zero.
pub(crate) fn non_negative(file: &str, key: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(SimError::config(
            file,
            key,
            v,
            "must be a finite number >= 0",
        ))
    }
}

/// Validation helper: a finite value inside `[lo, hi]`.
pub(crate) fn in_range(file: &str, key: &str, v: f64, lo: f64, hi: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(SimError::config(
            file,
            key,
            v,
            &format!("must lie in [{lo}, {hi}]"),
        ))
    }
}
