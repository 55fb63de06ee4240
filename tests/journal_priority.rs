//! journald priorities at the protocol level (issue 12): with `$JOURNAL_STREAM` naming its stderr
//! (as systemd sets it for `StandardError=journal`), the real binary prefixes every log line with
//! the syslog priority `<N>` that journald's stream protocol reads (sd-daemon(3)), and the brake
//! alarm is at `<4>` (warning) or more severe, so `journalctl -p warning` shows it. Without
//! `$JOURNAL_STREAM`, or when it names another file, lines are plain.

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::os::unix::fs::MetadataExt;
use std::process::{Command, Stdio};

/// Runs `railquake demo` with stderr into a file; `journal` = whether JOURNAL_STREAM names it.
fn demo_stderr(journal: Option<bool>, tag: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let err_path = dir.path().join("stderr");
    let err = std::fs::File::create(&err_path).unwrap();
    let m = err.metadata().unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_railquake"));
    cmd.args(["demo", "--json", "--speedup", "20", "--prefix"])
        .arg(format!("rqtest-journal-{tag}-{}", std::process::id()))
        .current_dir(dir.path())
        .env_remove("RUST_LOG")
        .env_remove("JOURNAL_STREAM")
        .stdout(Stdio::null())
        .stderr(err);
    match journal {
        Some(true) => {
            cmd.env("JOURNAL_STREAM", format!("{}:{}", m.dev(), m.ino()));
        }
        // A stream that is not our stderr (e.g. inherited by a child whose stderr was redirected).
        Some(false) => {
            cmd.env("JOURNAL_STREAM", format!("{}:{}", m.dev(), m.ino() + 1));
        }
        None => {}
    }
    let status = cmd.status().unwrap();
    let text = std::fs::read_to_string(&err_path).unwrap();
    assert!(status.success(), "demo failed:\n{text}");
    text
}

/// The priority of a `<N>`-prefixed line.
fn priority(line: &str) -> Option<u8> {
    let rest = line.strip_prefix('<')?;
    let (n, _) = rest.split_once('>')?;
    n.parse().ok()
}

#[test]
fn under_journald_the_brake_alarm_is_a_warning() {
    let text = demo_stderr(Some(true), "on");
    let lines: Vec<&str> = text.lines().collect();
    assert!(!lines.is_empty());
    for l in &lines {
        let p = priority(l).unwrap_or_else(|| panic!("line without priority prefix: {l:?}"));
        assert!(p <= 7, "{l}");
    }
    let alarm = lines
        .iter()
        .find(|l| l.contains("brake alarm raised"))
        .unwrap_or_else(|| panic!("no brake alarm line in:\n{text}"));
    // journalctl -p warning shows priorities 0..=4.
    assert!(priority(alarm).unwrap() <= 4, "{alarm}");
    // Informational lines are not promoted.
    assert!(lines.iter().any(|l| priority(l) == Some(6)), "{text}");
}

#[test]
fn elsewhere_lines_are_plain() {
    for (journal, tag) in [(None, "off"), (Some(false), "other")] {
        let text = demo_stderr(journal, tag);
        assert!(text.contains("brake alarm raised"), "{text}");
        for l in text.lines() {
            assert!(priority(l).is_none(), "{tag}: prefixed line {l:?}");
        }
    }
}
