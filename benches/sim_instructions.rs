//! Instructions per integration step of the coupled simulator, counted by Valgrind's callgrind:
//! a figure that does not depend on the machine's load or clock, so that a change to the step loop
//! can be compared with main to the instruction where `cargo bench --bench sim`'s wall time moves by
//! 5–30 % between runs on a shared machine (issue 11). It runs `railquake simulate run` on the
//! scenario of benches/sim.rs (80 km/h, 100 Gal, synthetic:medium, the front axle at the bridge at
//! record time 0, seed 1) twice, to `--from` and to `--to` seconds of simulated time (default 2 and
//! 6: the whole train is on the bridge in between), and reports the difference divided by the
//! difference in steps, so that the one-time setup (bridge modes, contact tables) drops out; then
//! the same difference per function (callgrind_annotate, self cost), largest first.
//!
//! `cargo bench --bench sim_instructions [-- --from S --to S --top N]`. Needs `valgrind` (Debian:
//! `apt-get install valgrind`); without it the bench fails and says so. About a minute.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// One counted run.
struct Counted {
    steps: u64,
    instructions: u64,
    per_function: BTreeMap<String, u64>,
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim_instructions: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut from_s = 2.0f64;
    let mut to_s = 6.0f64;
    let mut top = 12usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().ok_or_else(|| format!("{name} needs a value"));
        match a.as_str() {
            "--from" => from_s = parse(&value("--from")?, "--from")?,
            "--to" => to_s = parse(&value("--to")?, "--to")?,
            "--top" => top = parse(&value("--top")?, "--top")?,
            // Cargo passes `--bench` to every bench target.
            "--bench" => {}
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if !(from_s > 0.0 && to_s > from_s) {
        return Err(format!("need 0 < --from < --to, got {from_s} and {to_s}"));
    }
    if Command::new("valgrind").arg("--version").output().is_err() {
        return Err("valgrind is not installed (Debian: apt-get install valgrind)".into());
    }
    let bin = Path::new(env!("CARGO_BIN_EXE_railquake"));
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("sim_instructions");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let a = counted(bin, &dir, from_s)?;
    let b = counted(bin, &dir, to_s)?;
    let steps = b
        .steps
        .checked_sub(a.steps)
        .filter(|&s| s > 0)
        .ok_or_else(|| {
            format!(
                "the longer run has no more steps ({} against {})",
                b.steps, a.steps
            )
        })?;
    let per_step = |hi: u64, lo: u64| (hi as f64 - lo as f64) / steps as f64;
    println!(
        "sim_instructions: 6 vehicles, 9 spans, 80 km/h, steps {}..{} ({from_s} s to {to_s} s)",
        a.steps, b.steps
    );
    println!(
        "  {:.0} instructions per step (callgrind, program total)",
        per_step(b.instructions, a.instructions)
    );
    let mut rows: Vec<(f64, &String)> = b
        .per_function
        .iter()
        .map(|(name, &n)| {
            (
                per_step(n, a.per_function.get(name).copied().unwrap_or(0)),
                name,
            )
        })
        .filter(|(d, _)| *d >= 1.0)
        .collect();
    rows.sort_by(|x, y| y.0.total_cmp(&x.0));
    for (d, name) in rows.iter().take(top) {
        println!("  {d:9.0}  {name}");
    }
    Ok(())
}

fn parse<T: std::str::FromStr>(s: &str, name: &str) -> Result<T, String> {
    s.parse()
        .map_err(|_| format!("{name}: {s:?} is not a valid value"))
}

/// Runs the scenario for `duration_s` under callgrind.
fn counted(bin: &Path, dir: &Path, duration_s: f64) -> Result<Counted, String> {
    let out_file: PathBuf = dir.join(format!("callgrind.{duration_s}.out"));
    let out = Command::new("valgrind")
        .arg("--tool=callgrind")
        .arg(format!("--callgrind-out-file={}", out_file.display()))
        .arg(bin)
        .args(["simulate", "run", "--speed-kmh", "80", "--pga-gal", "100"])
        .args([
            "--record",
            "synthetic:medium",
            "--entry-time-s",
            "0",
            "--seed",
            "1",
        ])
        .args(["--duration-s", &duration_s.to_string(), "--json"])
        .output()
        .map_err(|e| format!("valgrind: {e}"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        return Err(format!("valgrind {}: {stderr}", out.status));
    }
    let instructions = stderr
        .lines()
        .find_map(|l| l.split("Collected :").nth(1))
        .and_then(|n| n.trim().parse::<u64>().ok())
        .ok_or_else(|| format!("no \"Collected :\" line in callgrind's output: {stderr}"))?;
    let json: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("simulate run --json: {e}"))?;
    let steps = json["steps"]
        .as_u64()
        .ok_or("simulate run --json has no \"steps\"")?;
    let ann = Command::new("callgrind_annotate")
        .arg("--auto=no")
        .arg(&out_file)
        .output()
        .map_err(|e| format!("callgrind_annotate: {e}"))?;
    Ok(Counted {
        steps,
        instructions,
        per_function: per_function(&String::from_utf8_lossy(&ann.stdout)),
    })
}

/// The per-function self costs of a callgrind_annotate listing: lines `1,234 (5.6%)  file:function`
/// (the percentage is missing in older versions); the program total is left out.
fn per_function(listing: &str) -> BTreeMap<String, u64> {
    let mut map = BTreeMap::new();
    for line in listing.lines() {
        let line = line.trim_start();
        let Some((count, rest)) = line.split_once(' ') else {
            continue;
        };
        let Ok(n) = count.replace(',', "").parse::<u64>() else {
            continue;
        };
        let rest = rest.trim_start();
        let rest = match rest.strip_prefix('(') {
            Some(r) => r.split_once(')').map_or(r, |(_, name)| name),
            None => rest,
        };
        let name = rest.trim();
        if name.is_empty() || name.starts_with("PROGRAM TOTALS") || !name.contains(':') {
            continue;
        }
        // The binary's path in brackets is the same for every line of this crate, and the
        // standard library's sources are named without the toolchain's hash.
        let name = name.split(" [").next().unwrap_or(name);
        let name = match name.strip_prefix("/rustc/") {
            Some(r) => r.split_once('/').map_or(r, |(_, path)| path),
            None => name,
        };
        let name = name.to_string();
        *map.entry(name).or_insert(0) += n;
    }
    map
}
