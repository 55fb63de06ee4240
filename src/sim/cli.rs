//! The `railquake simulate` subcommands for users who study one case: bridge modes, one run, a
//! sample of the track irregularity, and the vehicle's linear stability. `main` only parses and
//! dispatches to [`run`] (and `simulate eat` to `railquake::pipeline::cli`, which sits above the
//! simulator).

use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::json;

use super::engine::{Scenario, Simulator};
use super::ground::{GroundMotion, load_record, synthetic};
use super::irregularity::Profile;
use super::{Model, SimError};

/// Arguments of `railquake simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimulateArgs {
    /// Directory of the model files (vehicle.toml, bridge.toml, track.toml, simulation.toml,
    /// ground_motion.toml); default: the model built into the binary (config/model of its source).
    /// Not accepted by `simulate eat`, which takes the model from the config's `[eat] model_dir`.
    #[arg(long, global = true)]
    pub model: Option<PathBuf>,
    /// What to do.
    #[command(subcommand)]
    pub command: SimulateCommand,
}

/// The `simulate` subcommands.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum SimulateCommand {
    /// Print the bridge's natural frequencies and mode types.
    Modes {
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Simulate one train passage and print the safety indices.
    Run(RunArgs),
    /// Write a sample of the four track irregularities to a CSV file.
    Irregularity {
        /// Length of the sample, m.
        #[arg(long)]
        length_m: f64,
        /// Seed of the random phases.
        #[arg(long)]
        seed: u64,
        /// Output CSV file.
        #[arg(long)]
        out: PathBuf,
        /// Output step, m.
        #[arg(long, default_value_t = 0.25)]
        step_m: f64,
    },
    /// Linear stability of one vehicle on rigid straight track: critical (hunting) speed, hunting
    /// frequency and the standing car's car-body modes.
    Stability {
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// Arguments of `simulate run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Train speed, km/h (0: a train standing on the bridge).
    #[arg(long)]
    pub speed_kmh: f64,
    /// Target horizontal PGA, Gal (0: no quake).
    #[arg(long)]
    pub pga_gal: f64,
    /// Ground motion: a record file (horizontal component; PEER .AT2, K-NET ASCII or two-column
    /// CSV), `synthetic:<site>` (site classes of ground_motion.toml), or `none`.
    #[arg(long, default_value = "none")]
    pub record: String,
    /// Vertical component file for a record given as a file (otherwise no vertical motion).
    #[arg(long)]
    pub vertical: Option<PathBuf>,
    /// Record time at which the front axle reaches the bridge, s (default: the passage is centred
    /// on the horizontal peak).
    #[arg(long)]
    pub entry_time_s: Option<f64>,
    /// Seed of the track irregularity.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run this many irregularity samples (seeds `seed`, `seed + 1`, …) and report each and their
    /// spread (min, max, mean, standard deviation), to show how much one sample decides.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Cap on the simulated time, s.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Override the integration step of simulation.toml, s.
    #[arg(long)]
    pub dt_s: Option<f64>,
    /// Override the bridge sub-steps of simulation.toml.
    #[arg(long)]
    pub bridge_substeps: Option<usize>,
    /// Machine-readable output.
    #[arg(long)]
    pub json: bool,
    /// Write time histories to this CSV file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn io_err(path: &str) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_string(),
        source,
    }
}

/// Resolves a `--record` value into a ground motion (`None` for `none`).
pub fn resolve_ground(
    model: &Model,
    record: &str,
    vertical: Option<&Path>,
) -> Result<Option<GroundMotion>, SimError> {
    if record == "none" {
        return Ok(None);
    }
    if let Some(site) = record.strip_prefix("synthetic:") {
        let p = model.ground.site.get(site).ok_or_else(|| {
            let known: Vec<&str> = model.ground.site.keys().map(String::as_str).collect();
            SimError::Usage(format!(
                "unknown site class {site:?}; ground_motion.toml defines {known:?}"
            ))
        })?;
        return Ok(Some(synthetic(site, p)));
    }
    let horizontal = load_record(Path::new(record))?;
    let vertical = vertical.map(load_record).transpose()?;
    Ok(Some(GroundMotion {
        label: record.to_string(),
        horizontal,
        vertical,
    }))
}

impl SimulateArgs {
    /// The model of `--model`, or the embedded one: an installed binary simulates from any
    /// working directory.
    pub fn load_model(&self) -> Result<Model, SimError> {
        match &self.model {
            Some(dir) => Model::load(dir),
            None => super::embedded_model(),
        }
    }
}

/// The criterion closest to (or furthest beyond) its limit, with the default limits of the sweep
/// (Q/P 0.8, lateral force 80 kN, car-body 0.10 g; a wheel lift always governs), and where/when.
pub fn governing(res: &super::RunResult) -> serde_json::Value {
    let lim = super::sweep::Limits::default();
    let wheel = |name: &str, u: f64, e: &Option<super::WheelEvent>| {
        json!({"criterion": name, "utilisation": u,
               "vehicle": e.map(|e| e.vehicle), "wheelset": e.map(|e| e.wheelset),
               "side": e.map(|e| e.side), "t_s": e.map(|e| e.t_s)})
    };
    if res.wheel_lift {
        return wheel("wheel_lift", f64::MAX, &res.wheel_lift_at);
    }
    let cands = [
        wheel("qp", res.max_qp / lim.qp, &res.max_qp_at),
        wheel(
            "lateral_force",
            res.max_lateral_force_kn / lim.lateral_force_kn,
            &res.max_lateral_force_at,
        ),
        {
            let e = res.max_body_lat_acc_at;
            json!({"criterion": "body_lat_acc", "utilisation": res.max_body_lat_acc_g / lim.body_lat_acc_g,
                   "vehicle": e.map(|e| e.vehicle), "wheelset": serde_json::Value::Null,
                   "side": e.map(|e| e.point), "t_s": e.map(|e| e.t_s)})
        },
    ];
    let u = |v: &serde_json::Value| v["utilisation"].as_f64().unwrap_or(0.0);
    let mut best = cands[0].clone();
    for c in &cands[1..] {
        if u(c) > u(&best) {
            best = c.clone();
        }
    }
    best
}

/// Runs a `simulate` subcommand, writing its output to `out`.
pub fn run(args: &SimulateArgs, out: &mut dyn Write) -> Result<(), SimError> {
    let mut model = args.load_model()?;
    let o = "<output>";
    match &args.command {
        SimulateCommand::Modes { json } => {
            let sim = Simulator::new(&model)?;
            let b = sim.bridge();
            if *json {
                let modes: Vec<_> = b
                    .modes()
                    .iter()
                    .map(|m| json!({"freq_hz": m.freq_hz, "kind": m.kind.as_str(), "span": m.span}))
                    .collect();
                let v = json!({
                    "modes": modes,
                    "girder_mass_per_m_kg": b.girder_mass_per_m_kg(),
                    "cutoff_hz": model.bridge.modes.cutoff_hz,
                    "damping_ratio": b.damping_ratio(),
                });
                writeln!(out, "{v}").map_err(io_err(o))?;
            } else {
                writeln!(
                    out,
                    "{} modes below {} Hz; girder mass {:.0} kg/m",
                    b.mode_count(),
                    model.bridge.modes.cutoff_hz,
                    b.girder_mass_per_m_kg()
                )
                .map_err(io_err(o))?;
                writeln!(
                    out,
                    "{:>4} {:>9}  {:<12} {:>4}",
                    "#", "freq_hz", "kind", "span"
                )
                .map_err(io_err(o))?;
                for (i, m) in b.modes().iter().enumerate() {
                    writeln!(
                        out,
                        "{:>4} {:>9.3}  {:<12} {:>4}",
                        i + 1,
                        m.freq_hz,
                        m.kind.as_str(),
                        m.span
                    )
                    .map_err(io_err(o))?;
                }
            }
        }
        SimulateCommand::Run(r) => {
            if let Some(dt) = r.dt_s {
                model.solver.integrator.dt_s = dt;
            }
            if let Some(s) = r.bridge_substeps {
                model.solver.integrator.bridge_substeps = s;
            }
            if r.vertical.is_some() && (r.record == "none" || r.record.starts_with("synthetic:")) {
                return Err(SimError::Usage(
                    "--vertical goes with a --record file".into(),
                ));
            }
            if r.seeds == 0 || r.seeds > 1000 {
                return Err(SimError::Usage(format!(
                    "--seeds must lie in 1..=1000, got {}",
                    r.seeds
                )));
            }
            if r.seeds > 1 && r.out.is_some() {
                return Err(SimError::Usage(
                    "--out writes one run's time histories; it does not go with --seeds > 1".into(),
                ));
            }
            let ground = resolve_ground(&model, &r.record, r.vertical.as_deref())?;
            let sim = Simulator::new(&model)?;
            let sc = Scenario {
                speed_kmh: r.speed_kmh,
                pga_gal: r.pga_gal,
                ground,
                entry_time_s: r.entry_time_s,
                irregularity_seed: r.seed,
                duration_s: r.duration_s,
                record_window_s: None,
                record_history: r.out.is_some(),
                record_body_trace: false,
            };
            if r.seeds > 1 {
                return run_seeds(&sim, &sc, r, &model, out);
            }
            let res = sim.run(&sc)?;
            if let (Some(path), Some(h)) = (&r.out, &res.history) {
                let p = path.display().to_string();
                let mut f =
                    std::io::BufWriter::new(std::fs::File::create(path).map_err(io_err(&p))?);
                writeln!(
                    f,
                    "t_s,ground_lat_gal,ground_vert_gal,max_qp,max_lateral_force_kn,min_wheel_load_kn,max_body_lat_acc_g,max_midspan_deflection_mm"
                )
                .map_err(io_err(&p))?;
                for i in 0..h.t_s.len() {
                    writeln!(
                        f,
                        "{:.5},{:.4},{:.4},{:.5},{:.4},{:.4},{:.6},{:.5}",
                        h.t_s[i],
                        h.ground_lat_gal[i],
                        h.ground_vert_gal[i],
                        h.max_qp[i],
                        h.max_lateral_force_kn[i],
                        h.min_wheel_load_kn[i],
                        h.max_body_lat_acc_g[i],
                        h.max_midspan_deflection_mm[i]
                    )
                    .map_err(io_err(&p))?;
                }
                f.flush().map_err(io_err(&p))?;
            }
            let vertical = match &sc.ground {
                Some(g) => g.vertical.as_ref().map(|v| v.name.clone()),
                None => None,
            };
            let governing = governing(&res);
            if r.json {
                let v = run_json(&res, r, &model, vertical.as_deref(), governing);
                writeln!(out, "{v}").map_err(io_err(o))?;
            } else {
                write_run_text(&res, r, &model, vertical.as_deref(), out)?;
            }
        }
        SimulateCommand::Irregularity {
            length_m,
            seed,
            out: path,
            step_m,
        } => {
            if !(length_m.is_finite() && *length_m > 0.0) {
                return Err(SimError::Usage(format!(
                    "--length-m must be > 0, got {length_m}"
                )));
            }
            if !(step_m.is_finite() && *step_m > 0.0) {
                return Err(SimError::Usage(format!(
                    "--step-m must be > 0, got {step_m}"
                )));
            }
            let ip = &model.track.irregularity;
            let prof = Profile::generate(ip, *seed, 0.0, *length_m, ip.grid_step_m);
            let p = path.display().to_string();
            let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io_err(&p))?);
            writeln!(f, "s_m,vertical_m,alignment_m,cross_level_rad,gauge_m")
                .map_err(io_err(&p))?;
            let n = (length_m / step_m).floor() as usize;
            for i in 0..=n {
                let s = *step_m * i as f64;
                let v = prof.at(s);
                writeln!(
                    f,
                    "{s:.3},{:.6e},{:.6e},{:.6e},{:.6e}",
                    v[0], v[1], v[2], v[3]
                )
                .map_err(io_err(&p))?;
            }
            f.flush().map_err(io_err(&p))?;
            writeln!(out, "wrote {} rows to {p}", n + 1).map_err(io_err(o))?;
        }
        SimulateCommand::Stability { json } => {
            let inputs = super::stability::StabilityInputs::from_model(&model);
            let report = super::stability::analyse(&inputs)?;
            super::stability::write_report(&report, *json, out).map_err(io_err(o))?;
        }
    }
    Ok(())
}

/// The JSON object of one `simulate run` (stable keys; README, "simulate run").
fn run_json(
    res: &super::RunResult,
    r: &RunArgs,
    model: &Model,
    vertical: Option<&str>,
    governing: serde_json::Value,
) -> serde_json::Value {
    let mut v = json!({
        "body_lat_acc_rms_ms2": res.body_lat_acc_rms_ms2,
        "sperling_lateral": res.sperling_lateral,
        "governing": governing,
        "wheel_lift_at": res.wheel_lift_at,
        "settle_s": res.settle_s,
        "speed_kmh": r.speed_kmh,
        "pga_gal": r.pga_gal,
        "record": r.record,
        "vertical_record": vertical,
        "max_qp": res.max_qp,
        "max_lateral_force_kn": res.max_lateral_force_kn,
        "max_body_lat_acc_g": res.max_body_lat_acc_g,
        "max_unloading_ratio": res.max_unloading_ratio,
        "max_midspan_deflection_mm": res.max_midspan_deflection_mm,
        "static_wheel_load_kn": res.static_wheel_load_kn,
        "steps": res.steps,
        "wall_s": res.wall_s,
        "max_qp_at": res.max_qp_at,
        "max_lateral_force_at": res.max_lateral_force_at,
        "max_body_lat_acc_at": res.max_body_lat_acc_at,
        "max_unloading_at": res.max_unloading_at,
        "max_body_vert_acc_g": res.max_body_vert_acc_g,
        "wheel_lift": res.wheel_lift,
        "max_wheel_rail_lateral_mm": res.max_wheel_rail_lateral_mm,
        "max_midspan_deflection_span": res.max_midspan_deflection_span,
        "max_deck_vert_acc_m_s2": res.max_deck_vert_acc_m_s2,
        "max_deck_lat_acc_m_s2": res.max_deck_lat_acc_m_s2,
        "dt_s": res.dt_s,
        "t_start_s": res.t_start_s,
        "t_end_s": res.t_end_s,
        "entry_time_s": if res.entry_time_s.is_finite() { Some(res.entry_time_s) } else { None },
        "bridge_modes": res.bridge_modes,
        "vehicle_parameter_set": model.vehicle.parameter_set,
        "sim_model_version": super::SIM_MODEL_VERSION,
    });
    v["seed"] = json!(r.seed);
    v
}

/// The text report of one `simulate run`.
fn write_run_text(
    res: &super::RunResult,
    r: &RunArgs,
    model: &Model,
    vertical: Option<&str>,
    out: &mut dyn Write,
) -> Result<(), SimError> {
    let o = "<output>";
    let w = |e: &Option<super::WheelEvent>| match e {
        Some(e) => format!(
            "vehicle {} wheelset {} {} at t = {:.3} s, x = {:.1} m",
            e.vehicle, e.wheelset, e.side, e.t_s, e.x_m
        ),
        None => "-".into(),
    };
    let lines = [
        format!(
            "record {} (vertical: {}), {} km/h, PGA {} Gal",
            r.record,
            vertical.unwrap_or("none"),
            r.speed_kmh,
            r.pga_gal
        ),
        format!("vehicle: {}", model.vehicle.parameter_set),
        format!(
            "max Q/P                 {:.4}  ({})",
            res.max_qp,
            w(&res.max_qp_at)
        ),
        format!(
            "max lateral force       {:.3} kN  ({})",
            res.max_lateral_force_kn,
            w(&res.max_lateral_force_at)
        ),
        format!(
            "max car-body lat. acc.  {:.4} g  ({})",
            res.max_body_lat_acc_g,
            res.max_body_lat_acc_at
                .map(|b| format!("vehicle {} {} at t = {:.3} s", b.vehicle, b.point, b.t_s))
                .unwrap_or_else(|| "-".into())
        ),
        format!("max car-body vert. acc. {:.4} g", res.max_body_vert_acc_g),
        format!(
            "max unloading ratio     {:.4}  ({}){}",
            res.max_unloading_ratio,
            w(&res.max_unloading_at),
            if res.wheel_lift { "  WHEEL LIFT" } else { "" }
        ),
        format!(
            "max midspan deflection  {:.3} mm (span {})",
            res.max_midspan_deflection_mm, res.max_midspan_deflection_span
        ),
        format!(
            "max deck acc. vert/lat  {:.3} / {:.3} m/s²",
            res.max_deck_vert_acc_m_s2, res.max_deck_lat_acc_m_s2
        ),
        format!("static wheel load       {:.2} kN", res.static_wheel_load_kn),
        format!(
            "steps {} of {:.1e} s, t = {:.3} … {:.3} s, {} bridge modes, wall {:.3} s ({:.0} steps/s)",
            res.steps,
            res.dt_s,
            res.t_start_s,
            res.t_end_s,
            res.bridge_modes,
            res.wall_s,
            res.steps as f64 / res.wall_s.max(1e-9)
        ),
    ];
    for l in lines {
        writeln!(out, "{l}").map_err(io_err(o))?;
    }
    Ok(())
}

/// The keys whose spread over the seeds `simulate run --seeds N` reports.
const SPREAD_KEYS: [&str; 7] = [
    "max_qp",
    "max_lateral_force_kn",
    "max_body_lat_acc_g",
    "body_lat_acc_rms_ms2",
    "sperling_lateral",
    "max_unloading_ratio",
    "max_wheel_rail_lateral_mm",
];

/// `simulate run --seeds N`: the same passage over N irregularity samples, in parallel (each run
/// is deterministic, so the output does not depend on the thread count), one object per seed and
/// the spread of [`SPREAD_KEYS`].
fn run_seeds(
    sim: &Simulator,
    sc: &Scenario,
    r: &RunArgs,
    model: &Model,
    out: &mut dyn Write,
) -> Result<(), SimError> {
    use rayon::prelude::*;
    let o = "<output>";
    let seeds: Vec<u64> = (0..r.seeds).map(|i| r.seed.wrapping_add(i)).collect();
    let results: Vec<super::RunResult> = seeds
        .par_iter()
        .map(|&seed| {
            let mut s = sc.clone();
            s.irregularity_seed = seed;
            sim.run(&s)
        })
        .collect::<Result<_, _>>()?;
    let vertical = sc
        .ground
        .as_ref()
        .and_then(|g| g.vertical.as_ref().map(|v| v.name.clone()));
    let runs: Vec<serde_json::Value> = results
        .iter()
        .zip(&seeds)
        .map(|(res, &seed)| {
            let args = RunArgs { seed, ..r.clone() };
            run_json(res, &args, model, vertical.as_deref(), governing(res))
        })
        .collect();
    let mut spread = serde_json::Map::new();
    for key in SPREAD_KEYS {
        let xs: Vec<f64> = runs.iter().filter_map(|v| v[key].as_f64()).collect();
        let n = xs.len().max(1) as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0).max(1.0);
        spread.insert(
            key.to_owned(),
            json!({
                "min": xs.iter().copied().fold(f64::INFINITY, f64::min),
                "max": xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                "mean": mean,
                "std": var.sqrt(),
            }),
        );
    }
    let lifts = results.iter().filter(|x| x.wheel_lift).count();
    if r.json {
        let v = json!({
            "speed_kmh": r.speed_kmh,
            "pga_gal": r.pga_gal,
            "record": r.record,
            "seeds": seeds,
            "runs": runs,
            "spread": spread,
            "wheel_lift_runs": lifts,
            "sim_model_version": super::SIM_MODEL_VERSION,
        });
        writeln!(out, "{v}").map_err(io_err(o))?;
        return Ok(());
    }
    writeln!(
        out,
        "record {}, {} km/h, PGA {} Gal, {} irregularity samples (seeds {}..={}); vehicle: {}",
        r.record,
        r.speed_kmh,
        r.pga_gal,
        seeds.len(),
        seeds[0],
        seeds[seeds.len() - 1],
        model.vehicle.parameter_set
    )
    .map_err(io_err(o))?;
    writeln!(
        out,
        "{:>6} {:>8} {:>9} {:>9} {:>9} {:>8} {:>8} {:>8}  governing",
        "seed", "Q/P", "Q kN", "body g", "rms m/s2", "Sperling", "dP/P", "y mm"
    )
    .map_err(io_err(o))?;
    for ((v, res), seed) in runs.iter().zip(&results).zip(&seeds) {
        writeln!(
            out,
            "{:>6} {:>8.4} {:>9.3} {:>9.4} {:>9.3} {:>8.2} {:>8.3} {:>8.2}  {}{}",
            seed,
            res.max_qp,
            res.max_lateral_force_kn,
            res.max_body_lat_acc_g,
            res.body_lat_acc_rms_ms2,
            res.sperling_lateral,
            res.max_unloading_ratio,
            res.max_wheel_rail_lateral_mm,
            v["governing"]["criterion"].as_str().unwrap_or("-"),
            if res.wheel_lift { "  WHEEL LIFT" } else { "" }
        )
        .map_err(io_err(o))?;
    }
    for key in SPREAD_KEYS {
        let s = &spread[key];
        writeln!(
            out,
            "{key:<26} min {:.4}  max {:.4}  mean {:.4}  std {:.4}",
            s["min"].as_f64().unwrap_or(f64::NAN),
            s["max"].as_f64().unwrap_or(f64::NAN),
            s["mean"].as_f64().unwrap_or(f64::NAN),
            s["std"].as_f64().unwrap_or(f64::NAN)
        )
        .map_err(io_err(o))?;
    }
    writeln!(out, "runs with a lifted wheel: {lifts} of {}", seeds.len()).map_err(io_err(o))?;
    Ok(())
}
