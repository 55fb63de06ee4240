//! Build script: a hash of the code that turns simulations into an EAT(V) table (the sweep, the
//! evaluator's record windows and the derivation, without their tests), so that the sim-cache key
//! changes when that code does (`RAILQUAKE_EAT_CODE_HASH`, read by `src/eat/simulate.rs`).

/// Files whose non-test code decides the cached result besides the simulator (which
/// `SIM_MODEL_VERSION` covers).
const SOURCES: [&str; 3] = [
    "src/sim/sweep.rs",
    "src/eat/evaluate.rs",
    "src/eat/derive.rs",
];

fn main() {
    // FNV-1a, 64 bit: stable across Rust versions and platforms (std's hasher is not).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for path in SOURCES {
        println!("cargo:rerun-if-changed={path}");
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) => panic!("build.rs: cannot read {path}: {e}"),
        };
        // The unit tests are not part of what computes the table.
        let code = text.split("\n#[cfg(test)]").next().unwrap_or(&text);
        for b in path.bytes().chain([0u8]).chain(code.bytes()) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    println!("cargo:rustc-env=RAILQUAKE_EAT_CODE_HASH={h:016x}");
}
