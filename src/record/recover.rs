//! Crash recovery of `.mcap.part` files and the retention policy of the episode directory.
//!
//! A `.part` file whose writer finished (crash between `finish()` and the rename) is complete and is
//! renamed. One that was cut short (`kill -9`, power cut, disk full) has no summary; every message
//! up to the last flushed chunk is still readable, so it is rewritten into a finished
//! `<name>-recovered.mcap` with a `recovered` metadata record, and the `.part` is removed.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use mcap::records::Metadata;

use super::RecordError;
use super::reader::scan;
use super::schema;
use super::writer::sync_dir;

/// How long closed episodes are kept.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Retention {
    /// Delete the oldest closed episodes while the directory holds more than this, bytes.
    pub max_bytes: Option<u64>,
    /// Delete closed episodes older than this (by modification time), days.
    pub max_age_days: Option<f64>,
}

/// What recovery did with one `.part` file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecoveredFile {
    /// The `.part` file.
    pub from: PathBuf,
    /// The finished file, or `None` if the `.part` held nothing readable and was removed.
    pub to: Option<PathBuf>,
    /// Messages in the finished file.
    pub messages: u64,
    /// The `.part` was already complete (finished but not renamed) and was only renamed.
    pub was_complete: bool,
    /// Why reading stopped (the truncation), if it did.
    pub stopped_by: Option<String>,
}

/// What [`recover_dir`] did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RecoveryReport {
    /// One entry per `.part` file handled.
    pub files: Vec<RecoveredFile>,
    /// `.part` files that could not be recovered, with the error (left in place).
    pub failed: Vec<(PathBuf, String)>,
}

/// Recovers every `.mcap.part` in `dir` (call before starting the recorder). A missing directory is
/// not an error (nothing to recover). Files that fail are reported in `failed` and left in place.
pub fn recover_dir(dir: &Path) -> Result<RecoveryReport, RecordError> {
    let mut report = RecoveryReport::default();
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(report),
        Err(source) => {
            return Err(RecordError::Io {
                op: "list",
                path: dir.to_owned(),
                source,
            });
        }
    };
    let mut parts = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|source| RecordError::Io {
            op: "list",
            path: dir.to_owned(),
            source,
        })?;
        let p = entry.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name.ends_with(".mcap.part") {
            parts.push(p);
        } else if name.ends_with(".mcap.recover-tmp") {
            // A recovery interrupted by a crash: its source .part is still there, start again.
            if let Err(e) = std::fs::remove_file(&p) {
                tracing::warn!(file = %p.display(), error = %e, "cannot remove stale recovery file");
            }
        }
    }
    parts.sort();
    for p in parts {
        match recover_file(&p) {
            Ok(r) => report.files.push(r),
            Err(e) => {
                let e = super::error_chain(&e);
                tracing::error!(file = %p.display(), error = %e, "episode file cannot be recovered; left in place");
                report.failed.push((p, e));
            }
        }
    }
    Ok(report)
}

/// Recovers one `.mcap.part` file (see the module documentation).
pub fn recover_file(part: &Path) -> Result<RecoveredFile, RecordError> {
    let io = |op, source| RecordError::Io {
        op,
        path: part.to_owned(),
        source,
    };
    let buf = std::fs::read(part).map_err(|e| io("read", e))?;
    let name = part
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("episode.mcap.part");
    let stem = name.strip_suffix(".mcap.part").unwrap_or(name);
    let dir = part.parent().unwrap_or(Path::new("."));
    if buf.len() < mcap::MAGIC.len() || !buf.starts_with(mcap::MAGIC) {
        // Nothing an MCAP reader could use (created, then killed before the header was written).
        std::fs::remove_file(part).map_err(|e| io("remove", e))?;
        tracing::warn!(file = %part.display(), bytes = buf.len(), "episode file held no MCAP data; removed");
        return Ok(RecoveredFile {
            from: part.to_owned(),
            to: None,
            messages: 0,
            was_complete: false,
            stopped_by: Some("no MCAP header".to_owned()),
        });
    }
    let scanned = scan(&buf);
    if scanned.complete {
        let to = dir.join(format!("{stem}.mcap"));
        std::fs::rename(part, &to).map_err(|e| io("rename", e))?;
        sync_dir(&to);
        let messages = scanned.messages.len() as u64;
        tracing::info!(from = %part.display(), to = %to.display(), messages, "complete episode file renamed");
        return Ok(RecoveredFile {
            from: part.to_owned(),
            to: Some(to),
            messages,
            was_complete: true,
            stopped_by: None,
        });
    }
    let to = dir.join(format!("{stem}-recovered.mcap"));
    let tmp = dir.join(format!("{stem}-recovered.mcap.recover-tmp"));
    let tmp_io = |op, source| RecordError::Io {
        op,
        path: tmp.clone(),
        source,
    };
    let tmp_mcap = |op, source| RecordError::Mcap {
        op,
        path: tmp.clone(),
        source,
    };
    let file = std::os::unix::fs::OpenOptionsExt::mode(
        std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true),
        super::writer::EPISODE_FILE_MODE,
    )
    .open(&tmp)
    .map_err(|e| tmp_io("create", e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .profile("")
        .create(BufWriter::new(file))
        .map_err(|e| tmp_mcap("create", e))?;
    for m in &scanned.metadata {
        w.write_metadata(m).map_err(|e| tmp_mcap("write", e))?;
    }
    let stopped_by = scanned.stopped_by.clone();
    let rec: BTreeMap<String, String> = [
        ("source_file", name.to_owned()),
        ("messages", scanned.messages.len().to_string()),
        ("stopped_by", stopped_by.clone().unwrap_or_default()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    w.write_metadata(&Metadata {
        name: schema::META_RECOVERED.to_owned(),
        metadata: rec,
    })
    .map_err(|e| tmp_mcap("write", e))?;
    for m in &scanned.messages {
        w.write(m).map_err(|e| tmp_mcap("write", e))?;
    }
    let finished = w.finish();
    let mut inner = w.into_inner();
    finished.map_err(|e| tmp_mcap("finish", e))?;
    inner.flush().map_err(|e| tmp_io("flush", e))?;
    let file = inner
        .into_inner()
        .map_err(|e| tmp_io("flush", e.into_error()))?;
    file.sync_all().map_err(|e| tmp_io("fsync", e))?;
    drop(file);
    std::fs::rename(&tmp, &to).map_err(|e| tmp_io("rename", e))?;
    sync_dir(&to);
    std::fs::remove_file(part).map_err(|e| io("remove", e))?;
    let messages = scanned.messages.len() as u64;
    tracing::warn!(from = %part.display(), to = %to.display(), messages, stopped_by = ?stopped_by,
        "truncated episode file recovered (messages after the last flushed chunk are lost)");
    Ok(RecoveredFile {
        from: part.to_owned(),
        to: Some(to),
        messages,
        was_complete: false,
        stopped_by,
    })
}

/// Whether a file name looks like one of our episodes (`YYYYMMDDTHHMMSSZ-...`).
fn is_episode_name(name: &str) -> bool {
    let b = name.as_bytes();
    b.len() > 17 && b[..8].iter().all(u8::is_ascii_digit) && b[8] == b'T' && b[15] == b'Z'
}

/// Deletes closed episodes (`*.mcap`) older than `max_age_days`, then the oldest while the
/// directory's episode files (closed and `.part`) exceed `max_bytes`. Never deletes a `.part` file,
/// `keep`, or the newest closed episode. Returns the deleted files.
pub fn apply_retention(
    dir: &Path,
    r: &Retention,
    now: SystemTime,
    keep: Option<&Path>,
) -> Result<Vec<PathBuf>, RecordError> {
    if r.max_bytes.is_none() && r.max_age_days.is_none() {
        return Ok(Vec::new());
    }
    let list = |source| RecordError::Io {
        op: "list",
        path: dir.to_owned(),
        source,
    };
    let mut closed: Vec<(String, PathBuf, u64, SystemTime)> = Vec::new();
    let mut total: u64 = 0;
    for entry in std::fs::read_dir(dir).map_err(list)? {
        let entry = entry.map_err(list)?;
        let path = entry.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()).map(str::to_owned) else {
            continue;
        };
        if !is_episode_name(&name) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        if name.ends_with(".mcap.part") {
            total += meta.len();
        } else if name.ends_with(".mcap") {
            total += meta.len();
            if keep != Some(path.as_path()) {
                let mtime = meta.modified().unwrap_or(now);
                closed.push((name, path, meta.len(), mtime));
            }
        }
    }
    // Names start with the UTC start time, so name order is age order.
    closed.sort();
    // The newest closed episode is never deleted: after a quake, its record is what matters most,
    // whatever the limits say (a warning says the directory is over them).
    closed.pop();
    let mut deleted = Vec::new();
    let remove = |path: &Path, len: u64, total: &mut u64, deleted: &mut Vec<PathBuf>| {
        match std::fs::remove_file(path) {
            Ok(()) => {
                *total = total.saturating_sub(len);
                deleted.push(path.to_owned());
            }
            Err(e) => {
                tracing::error!(file = %path.display(), error = %e, "retention cannot delete")
            }
        }
    };
    let mut rest = Vec::new();
    for (name, path, len, mtime) in closed {
        let age_days = now
            .duration_since(mtime)
            .map_or(0.0, |d| d.as_secs_f64() / 86_400.0);
        if r.max_age_days.is_some_and(|max| age_days > max) {
            remove(&path, len, &mut total, &mut deleted);
        } else {
            rest.push((name, path, len));
        }
    }
    if let Some(max) = r.max_bytes {
        for (_, path, len) in rest {
            if total <= max {
                break;
            }
            remove(&path, len, &mut total, &mut deleted);
        }
        if total > max {
            tracing::warn!(dir = %dir.display(), total_bytes = total, max_bytes = max,
                "episode directory is over its retention size, but only the newest, open or unrecovered episodes are left");
        }
    }
    Ok(deleted)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn touch(dir: &Path, name: &str, bytes: usize, age_days: f64, now: SystemTime) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, vec![0u8; bytes]).unwrap();
        let f = std::fs::File::options().write(true).open(&p).unwrap();
        f.set_modified(now - Duration::from_secs_f64(age_days * 86_400.0))
            .unwrap();
        p
    }

    #[test]
    fn retention_deletes_oldest_closed_first_never_part_files() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let now = SystemTime::now();
        let a = touch(d, "20261201T000000Z-1.mcap", 1000, 11.0, now);
        let b = touch(d, "20261202T000000Z-2.mcap", 1000, 10.0, now);
        let c = touch(d, "20261203T000000Z-3-recovered.mcap", 1000, 9.0, now);
        let open = touch(d, "20261204T000000Z-4.mcap.part", 5000, 0.0, now);
        let other = touch(d, "notes.mcap", 100_000, 100.0, now);
        // 8000 bytes of episodes (the other file is not ours); keep at most 6500: the two oldest
        // closed ones go, the open .part (5000) stays.
        let r = Retention {
            max_bytes: Some(6500),
            max_age_days: None,
        };
        let deleted = apply_retention(d, &r, now, None).unwrap();
        assert_eq!(deleted, vec![a.clone(), b.clone()]);
        assert!(c.exists() && open.exists() && other.exists());
        // Age: older than 5 days goes, whatever the size, except the newest closed episode.
        let e = touch(d, "20261204T000000Z-5.mcap", 1000, 8.0, now);
        let r = Retention {
            max_bytes: None,
            max_age_days: Some(5.0),
        };
        assert_eq!(apply_retention(d, &r, now, None).unwrap(), vec![c]);
        assert!(e.exists() && open.exists() && other.exists());
        // Over the size limit with only the newest closed episode and the open one left.
        let r = Retention {
            max_bytes: Some(10),
            max_age_days: Some(5.0),
        };
        assert!(apply_retention(d, &r, now, None).unwrap().is_empty());
        assert!(e.exists() && open.exists());
    }

    #[test]
    fn a_finished_part_is_renamed_and_an_empty_one_removed() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let part = d.join("20261201T000000Z-1.mcap.part");
        let mut w = mcap::WriteOptions::new()
            .compression_threads(0)
            .create(BufWriter::new(std::fs::File::create(&part).unwrap()))
            .unwrap();
        let ch = w.add_channel(0, "/x", "json", &BTreeMap::new()).unwrap();
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 1,
            log_time: 5,
            publish_time: 5,
        };
        w.write_to_known_channel(&h, b"{}").unwrap();
        w.finish().unwrap();
        drop(w);
        let empty = d.join("20261202T000000Z-2.mcap.part");
        std::fs::write(&empty, b"").unwrap();
        let report = recover_dir(d).unwrap();
        assert_eq!(report.files.len(), 2);
        assert!(report.files[0].was_complete);
        assert_eq!(report.files[0].to, Some(d.join("20261201T000000Z-1.mcap")));
        assert_eq!(report.files[0].messages, 1);
        assert_eq!(report.files[1].to, None);
        assert!(!empty.exists() && !part.exists());
    }
}
