//! The repository is self-contained (issue 12): no tracked file names the team's shared folder beside
//! the repository, and the records the tests and `config/paper.toml` read are in `data/records/` with
//! the checksums of its README. A clone in a directory with nothing beside it passes the suite.

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The tracked files (`git ls-files`); outside a git checkout (e.g. a source tarball) every file
/// under the root except build output and the virtualenv.
fn project_files() -> Vec<PathBuf> {
    let out = Command::new("git")
        .args(["ls-files", "-z"])
        .current_dir(root())
        .output();
    if let Ok(out) = out
        && out.status.success()
    {
        return out
            .stdout
            .split(|b| *b == 0)
            .filter(|s| !s.is_empty())
            .map(|s| root().join(String::from_utf8_lossy(s).as_ref()))
            .filter(|p| p.is_file())
            .collect();
    }
    let mut files = Vec::new();
    let mut stack = vec![root()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                if !["target", ".git", ".venv", "cache"].contains(&name.as_str()) {
                    stack.push(p);
                }
            } else {
                files.push(p);
            }
        }
    }
    files
}

/// No tracked file refers to the shared folder beside the repository (`..` + `/shared`): every
/// record, document and config the project needs is inside it.
#[test]
fn no_tracked_file_names_the_shared_folder() {
    // Built at run time so that this file does not match itself.
    let needle = format!("..{}shared", '/');
    let files = project_files();
    assert!(files.len() > 50, "only {} files found", files.len());
    let mut hits = Vec::new();
    for f in &files {
        let Ok(bytes) = std::fs::read(f) else {
            continue;
        };
        let text = String::from_utf8_lossy(&bytes);
        for (i, line) in text.lines().enumerate() {
            if line.contains(&needle) {
                let rel = f.strip_prefix(root()).unwrap_or(f);
                hits.push(format!("{}:{}: {}", rel.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(
        hits.is_empty(),
        "files name {needle} (use data/records/ or put the document in the repository):\n{}",
        hits.join("\n")
    );
}

/// Parses a `sha256sum`/`md5sum` file: (hex digest, relative path) per line.
fn sums(path: &Path) -> Vec<(String, String)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let (sum, file) = l.split_once("  ").unwrap();
            (sum.to_string(), file.to_string())
        })
        .collect()
}

/// Every record in `data/records/` is listed in `SHA256SUMS.txt` and `MD5SUMS.txt` and has the
/// listed SHA-256 and MD5.
#[test]
fn records_match_their_checksums() {
    let dir = root().join("data/records");
    let sha = sums(&dir.join("SHA256SUMS.txt"));
    let md5 = sums(&dir.join("MD5SUMS.txt"));
    let mut on_disk = Vec::new();
    for sub in std::fs::read_dir(&dir).unwrap() {
        let sub = sub.unwrap().path();
        if sub.is_dir() {
            for f in std::fs::read_dir(&sub).unwrap() {
                let f = f.unwrap().path();
                on_disk.push(f.strip_prefix(&dir).unwrap().display().to_string());
            }
        }
    }
    on_disk.sort();
    let mut listed: Vec<String> = sha.iter().map(|(_, f)| f.clone()).collect();
    listed.sort();
    assert_eq!(on_disk, listed, "SHA256SUMS.txt vs files in data/records");
    let mut listed_md5: Vec<String> = md5.iter().map(|(_, f)| f.clone()).collect();
    listed_md5.sort();
    assert_eq!(on_disk, listed_md5, "MD5SUMS.txt vs files in data/records");
    for (sum, file) in &sha {
        let got = format!(
            "{:x}",
            Sha256::digest(std::fs::read(dir.join(file)).unwrap())
        );
        assert_eq!(&got, sum, "data/records/{file}: SHA-256 differs");
    }
    // The MD5 lines are the source's: checked with coreutils' md5sum (on every Debian and CI image).
    let out = Command::new("md5sum")
        .args(["-c", "--quiet", "MD5SUMS.txt"])
        .current_dir(&dir)
        .output()
        .expect("md5sum (coreutils)");
    assert!(
        out.status.success(),
        "md5sum -c: {}",
        String::from_utf8_lossy(&out.stdout)
    );
}

/// Every ground-motion path of `config/paper.toml` resolves (relative to the config file) to a file
/// inside the repository's `data/records/`.
#[test]
fn paper_config_reads_records_from_the_repository() {
    let text = std::fs::read_to_string(root().join("config/paper.toml")).unwrap();
    let cfg_dir = root().join("config");
    let records = root().join("data/records").canonicalize().unwrap();
    let mut n = 0;
    for piece in text.split('"').skip(1).step_by(2) {
        if piece.ends_with(".AT2") || piece.ends_with(".csv") {
            let p = cfg_dir.join(piece).canonicalize().unwrap_or_else(|e| {
                panic!("config/paper.toml: {piece}: {e}");
            });
            assert!(p.starts_with(&records), "{piece} is outside data/records");
            n += 1;
        }
    }
    // Six motions, two with a vertical component.
    assert_eq!(n, 8, "record paths found in config/paper.toml");
}
