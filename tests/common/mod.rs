//! Helpers shared by the integration tests: unique iceoryx2 prefixes and test configs.
#![allow(dead_code)]
#![allow(clippy::unwrap_used)] // Test code: a panic is a failed test with its line.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use railquake::config::{Config, DEFAULT_CONFIG_TOML};

/// A service prefix no other test (or a real daemon) uses.
pub fn unique_prefix(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "rqtest-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// The default config text with edits applied and the given prefix.
pub fn config_text(prefix: &str, edits: &[(&str, &str)]) -> String {
    // The paper's Eq. 4.1 thresholds (36 Gal at 350 km/h), so that these tests do not depend on the
    // simulator's numbers; the simulated default is tested on its own.
    let mut text = DEFAULT_CONFIG_TOML
        .replacen(
            "service_prefix = \"railquake\"",
            &format!("service_prefix = \"{prefix}\""),
            1,
        )
        .replacen("source = \"simulate\"", "source = \"paper\"", 1);
    for (from, to) in edits {
        assert!(text.contains(from), "{from:?}");
        text = text.replacen(from, to, 1);
    }
    text
}

/// One sensor (id 1), 1oo1.
pub const ONE_SENSOR: &[(&str, &str)] = &[
    ("k = 2", "k = 1"),
    (
        "[[sensor]]\nid = 2\nname = \"pier P5, centre\"\nrate_hz = 100.0\n\n[[sensor]]\nid = 3\nname = \"pier P6, right\"\nrate_hz = 100.0\n",
        "",
    ),
];

/// A validated config.
pub fn config(prefix: &str, edits: &[(&str, &str)]) -> Config {
    Config::from_toml(&config_text(prefix, edits), "test").unwrap()
}

/// Writes a config file into `dir`.
pub fn write_config(dir: &Path, prefix: &str, edits: &[(&str, &str)]) -> PathBuf {
    let p = dir.join("railquake.toml");
    std::fs::write(&p, config_text(prefix, edits)).unwrap();
    p
}

/// The Python interpreter of the test virtualenv (`RAILQUAKE_VENV`, default `.venv`).
pub fn venv_python() -> PathBuf {
    let venv = std::env::var_os("RAILQUAKE_VENV").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv"),
        PathBuf::from,
    );
    let py = venv.join("bin").join("python");
    assert!(
        py.exists(),
        "no Python virtualenv at {}: run tests/run-all (it creates it), or `python3 -m venv .venv && .venv/bin/pip install -r tests/python/requirements.txt -c tests/python/constraints.txt`, or set RAILQUAKE_VENV",
        venv.display()
    );
    py
}
