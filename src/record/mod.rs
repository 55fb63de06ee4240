//! Episode recording to MCAP (DESIGN.md §4, §5): the recorder thread behind a bounded queue, the
//! pre-trigger ring buffer, episode files, crash recovery and retention; and the reader side used by
//! `railquake inspect` and the offline replay.
//!
//! **Architecture invariant:** this is the only module that knows MCAP. The alarm path talks to it
//! through [`RecorderHandle::send`], which never blocks and never allocates: when the queue is full
//! the message is counted as dropped, and the recorder later writes a `/gap` record and an ERROR log
//! line. A slow or full disk can never delay an alarm.
//!
//! File life cycle: an episode is written as `<dir>/<UTC start, ISO 8601 basic>-<episode id>.mcap.part`,
//! flushed chunk by chunk (so a `kill -9` leaves a file readable up to the last chunk), then
//! `finish()`ed explicitly (the crate's `Drop` discards its error), fsynced and renamed to `.mcap`.
//! [`recover_dir`] turns `.part` files left by a crash into finished files on the next start.

pub mod cli;
pub mod csv;
pub mod inspect;
pub mod plot;
pub mod reader;
pub mod recover;
pub mod replay;
pub mod schema;
mod writer;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;

pub use recover::{RecoveredFile, RecoveryReport, Retention, apply_retention, recover_dir};
pub use writer::RecorderSummary;

use crate::alarm::{Action, SampleOutcome};
use crate::config::Config;
use crate::types::{AccelSample, Status, TimeNs, TrainReport};

/// An error of the recorder, the reader, inspect or replay. Messages carry the file and the numbers.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file or directory operation failed.
    #[error("{op} {path}")]
    Io {
        /// What was attempted (`create`, `read`, `rename`, ...).
        op: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused to read or write.
    #[error("MCAP {op} {path}")]
    Mcap {
        /// What was attempted.
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The library's error.
        #[source]
        source: mcap::McapError,
    },
    /// A message did not decode as the JSON its channel promises.
    #[error("{path}: message {index} on {topic} is not valid JSON for its channel")]
    Json {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// 0-based message index in the file.
        index: usize,
        /// The decoder's error.
        #[source]
        source: serde_json::Error,
    },
    /// A file lacks a metadata key that the operation needs.
    #[error("{path}: metadata record `{record}` has no key `{key}`; was it written by railquake?")]
    MissingMetadata {
        /// The file.
        path: PathBuf,
        /// Metadata record name.
        record: &'static str,
        /// Key.
        key: &'static str,
    },
    /// The recorded config no longer validates.
    #[error("{path}: the recorded config does not validate")]
    Config {
        /// The file.
        path: PathBuf,
        /// The config error.
        #[source]
        source: crate::config::ConfigError,
    },
    /// A metadata value does not parse or contradicts itself.
    #[error("{path}: metadata `{record}.{key}`: {message}")]
    BadMetadata {
        /// The file.
        path: PathBuf,
        /// Metadata record name.
        record: &'static str,
        /// Key.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A path holds no episode file.
    #[error("{path}: no episode files (*.mcap or *.mcap.part) found")]
    NoEpisodes {
        /// The file or directory.
        path: PathBuf,
    },
    /// Drawing the plot failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The PNG.
        path: PathBuf,
        /// The drawing backend's message.
        message: String,
    },
    /// Writing the output failed.
    #[error("writing output")]
    Output(#[source] std::io::Error),
    /// The recorder thread could not be started.
    #[error("cannot start the recorder thread")]
    Spawn(#[source] std::io::Error),
    /// The recorder thread panicked.
    #[error("the recorder thread panicked: {0}")]
    Panicked(String),
}

/// An error and all its sources on one line (`a: b: c`), for logs. The error types here keep
/// their causes out of their own message (`{:#}` in `main` prints the chain once).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cur = c.source();
    }
    s
}

/// One message to the recorder. `Copy` and fixed size, so sending it never allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RecordMsg {
    /// A sample and what the engine computed for it (`/accel/<sensor>`, `/pga/<sensor>`).
    Sample {
        /// Receive time, ns (MCAP log time).
        rx_ns: TimeNs,
        /// The sample as received (its `t_ns` is the MCAP publish time).
        sample: AccelSample,
        /// The engine's outcome for it.
        outcome: SampleOutcome,
    },
    /// A train report (`/train/<id>`).
    Train {
        /// Receive time, ns.
        rx_ns: TimeNs,
        /// The report.
        report: TrainReport,
    },
    /// An engine action. Alarms must carry their publish time in `alarm.t_ns`.
    Action {
        /// Time the daemon handled it, ns.
        rx_ns: TimeNs,
        /// The action.
        action: Action,
    },
    /// An input adapter's fault was fed to the engine (`/input_fault`; replay needs it).
    InputFault {
        /// Receive time, ns.
        rx_ns: TimeNs,
        /// The input's index in the config's `[[input]]` list.
        input: u32,
        /// The fault.
        fault: crate::alarm::InputFault,
    },
    /// An operator reset was fed to the engine at `rx_ns` (`/reset`; replay needs it).
    Reset {
        /// Receive time, ns.
        rx_ns: TimeNs,
    },
    /// A status heartbeat (`/status`).
    Status(Status),
    /// Finish every open file and stop the thread.
    Shutdown,
}

impl RecordMsg {
    /// The message's receive time (MCAP log time); `None` for [`RecordMsg::Shutdown`].
    pub fn rx_ns(&self) -> Option<TimeNs> {
        match self {
            RecordMsg::Sample { rx_ns, .. }
            | RecordMsg::Train { rx_ns, .. }
            | RecordMsg::Action { rx_ns, .. }
            | RecordMsg::InputFault { rx_ns, .. }
            | RecordMsg::Reset { rx_ns } => Some(*rx_ns),
            RecordMsg::Status(s) => Some(s.t_ns),
            RecordMsg::Shutdown => None,
        }
    }
}

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// zstd (default): the best ratio, 1.7 M msg/s on one core here.
    Zstd,
    /// lz4: faster to decompress, larger files.
    Lz4,
    /// No compression.
    None,
}

/// What every episode file records about the software and configuration that produced it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeMetadata {
    /// `railquake` version.
    pub software_version: String,
    /// Content hash of the config text.
    pub config_hash: u64,
    /// Where the config came from.
    pub config_source: String,
    /// The full config text (replay rebuilds the config from it).
    pub config_text: String,
    /// The EAT table as JSON (`EatTable::to_json`).
    pub eat_json: String,
    /// Content hash of the EAT table.
    pub eat_hash: u64,
    /// The sim-cache key of the table, if simulated.
    pub eat_cache_key: Option<String>,
    /// Site name.
    pub site_name: String,
    /// When the daemon created its engine, ns (replay starts there when the file covers it).
    pub engine_start_ns: TimeNs,
}

/// Recorder settings. [`RecorderSettings::from_config`] fills them from the validated config.
#[derive(Debug, Clone)]
pub struct RecorderSettings {
    /// Directory of episode files (created if missing).
    pub dir: PathBuf,
    /// Pre-trigger buffer, s.
    pub pre_s: f64,
    /// Queue capacity, messages. At 1000 sensors × 200 Hz, 65 536 is 0.3 s of input.
    pub queue_capacity: usize,
    /// Upper bound of the pre-trigger ring, messages (bounds its memory: about 140 B each).
    pub ring_max_msgs: usize,
    /// How long the thread sleeps when the queue is empty. The queue must hold this long of input
    /// (2 ms of 1000 sensors at 200 Hz is 400 messages). The thread never parks in a blocking
    /// receive, so `send` never has to wake it (no syscall on the alarm path).
    pub poll_interval: Duration,
    /// Flush (end the chunk and write it out) at least this often while an episode is open.
    pub flush_interval: Duration,
    /// fsync the file at every flush (a power cut then loses at most one flush interval).
    pub fsync_on_flush: bool,
    /// After a write or open error, try again after this long.
    pub retry_interval: Duration,
    /// Chunk size before compression, bytes.
    pub chunk_size_bytes: u64,
    /// Chunk compression.
    pub compression: Compression,
    /// Compression level (zstd 1–19, lz4 0–16); 0 = the library default (zstd 3).
    pub compression_level: u32,
    /// Deleting old closed episodes.
    pub retention: Retention,
    /// Metadata written into every file.
    pub metadata: EpisodeMetadata,
}

impl RecorderSettings {
    /// Settings from the validated config: `record.dir`, `record.pre_s`, the retention limits, and
    /// the metadata (config text and hash, EAT table and its cache key). `engine_start_ns` is the
    /// `start_ns` the daemon passed to `Engine::new`.
    pub fn from_config(cfg: &Config, software_version: &str, engine_start_ns: TimeNs) -> Self {
        RecorderSettings {
            dir: cfg.record.dir.clone(),
            pre_s: cfg.record.pre_s,
            queue_capacity: 65_536,
            // Twice what pre_s of samples and train reports takes, plus room for actions.
            ring_max_msgs: {
                let rate_hz: f64 = cfg.sensors.iter().map(|s| s.rate_hz).sum::<f64>() + 100.0;
                ((rate_hz * cfg.record.pre_s * 2.0) as usize).clamp(1 << 12, 1 << 24) + 4096
            },
            poll_interval: Duration::from_millis(2),
            flush_interval: Duration::from_secs(1),
            fsync_on_flush: true,
            retry_interval: Duration::from_secs(1),
            // Measured at 1000 sensors × 200 Hz (benches/record.rs): 8 MiB chunks amortise the
            // per-channel message indexes (+24 % throughput, −29 % size against 1 MiB), and zstd
            // level 1 is a third faster than the default level 3 for 20 % more bytes. Chunks
            // still end at every flush (each second), so a crash loses at most that.
            chunk_size_bytes: 8 << 20,
            compression: Compression::Zstd,
            compression_level: 1,
            retention: Retention {
                max_bytes: cfg.record.retention_bytes,
                max_age_days: cfg.record.retention_days,
            },
            metadata: EpisodeMetadata {
                software_version: software_version.to_owned(),
                config_hash: cfg.config_hash,
                config_source: cfg.source_name.clone(),
                config_text: cfg.text.clone(),
                eat_json: cfg.eat_json().to_string(),
                eat_hash: cfg.eat.content_hash(),
                eat_cache_key: cfg.eat.provenance().cache_key.clone(),
                site_name: cfg.site_name.clone(),
                engine_start_ns,
            },
        }
    }
}

/// Counters shared between the handle and the thread.
#[derive(Debug, Default)]
struct Shared {
    dropped_total: AtomicU64,
    dropped_pending: AtomicU64,
    written_msgs: AtomicU64,
    flushed_msgs: AtomicU64,
    unwritten_msgs: AtomicU64,
    write_errors: AtomicU64,
    episodes_closed: AtomicU64,
    files_deleted: AtomicU64,
    /// Episode id + 1 of the open episode, 0 if none.
    open_episode: AtomicU64,
}

/// A snapshot of the recorder's counters, for the status and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecorderStats {
    /// Messages dropped because the queue was full (each hole has a `/gap` record).
    pub dropped_msgs: u64,
    /// MCAP messages written (a sample is two: `/accel` and `/pga`).
    pub written_msgs: u64,
    /// Of those, the messages on disk as of the last successful flush (readable after a crash).
    pub flushed_msgs: u64,
    /// Messages of an open episode that could not be written (disk full, I/O error).
    pub unwritten_msgs: u64,
    /// Failed opens, writes, flushes or closes.
    pub write_errors: u64,
    /// Episode files closed and renamed to `.mcap`.
    pub episodes_closed: u64,
    /// Files deleted by retention.
    pub files_deleted: u64,
    /// The episode being recorded.
    pub open_episode: Option<u64>,
}

/// The sending side, held by the alarm path. Cheap to clone.
#[derive(Debug, Clone)]
pub struct RecorderHandle {
    tx: SyncSender<RecordMsg>,
    shared: Arc<Shared>,
}

impl RecorderHandle {
    /// Queues a message. Never blocks and never allocates: on a full queue (or a stopped recorder)
    /// the message is counted as dropped and the recorder writes a `/gap` record for it.
    pub fn send(&self, msg: RecordMsg) {
        match self.tx.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.shared.dropped_pending.fetch_add(1, Ordering::Relaxed);
                self.shared.dropped_total.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Asks the recorder to finish its files and stop, waiting for room in the queue. For the
    /// shutdown path only (it may block); then call [`RecorderThread::join`].
    pub fn shutdown(&self) {
        // A send error means the thread is already gone; join reports why.
        let _ = self.tx.send(RecordMsg::Shutdown);
    }

    /// The counters now.
    pub fn stats(&self) -> RecorderStats {
        stats_of(&self.shared)
    }
}

fn stats_of(s: &Shared) -> RecorderStats {
    let open = s.open_episode.load(Ordering::Relaxed);
    RecorderStats {
        dropped_msgs: s.dropped_total.load(Ordering::Relaxed),
        written_msgs: s.written_msgs.load(Ordering::Relaxed),
        flushed_msgs: s.flushed_msgs.load(Ordering::Relaxed),
        unwritten_msgs: s.unwritten_msgs.load(Ordering::Relaxed),
        write_errors: s.write_errors.load(Ordering::Relaxed),
        episodes_closed: s.episodes_closed.load(Ordering::Relaxed),
        files_deleted: s.files_deleted.load(Ordering::Relaxed),
        open_episode: open.checked_sub(1),
    }
}

/// The recorder thread; join it after [`RecorderHandle::shutdown`] (or after dropping every handle).
#[derive(Debug)]
pub struct RecorderThread {
    join: JoinHandle<RecorderSummary>,
}

impl RecorderThread {
    /// Waits for the thread to finish its files and returns what it did.
    pub fn join(self) -> Result<RecorderSummary, RecordError> {
        self.join.join().map_err(|p| {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_owned());
            RecordError::Panicked(msg)
        })
    }
}

/// Starts recorders.
#[derive(Debug)]
pub struct Recorder;

impl Recorder {
    /// Starts the recorder on its own thread (`railquake-rec`) behind a queue of
    /// `settings.queue_capacity` messages. Applies retention once at start. A missing or unwritable
    /// directory is not fatal here: it is reported (ERROR) and retried when an episode opens.
    pub fn spawn(
        settings: RecorderSettings,
    ) -> Result<(RecorderHandle, RecorderThread), RecordError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(settings.queue_capacity.max(1));
        let shared = Arc::new(Shared::default());
        let thread_shared = Arc::clone(&shared);
        let join = std::thread::Builder::new()
            .name("railquake-rec".to_owned())
            .spawn(move || writer::run(settings, rx, thread_shared))
            .map_err(RecordError::Spawn)?;
        Ok((RecorderHandle { tx, shared }, RecorderThread { join }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alarm::Action;
    use crate::config::Config;

    fn settings(dir: &std::path::Path) -> RecorderSettings {
        let cfg = Config::embedded_default().unwrap();
        let mut s = RecorderSettings::from_config(&cfg, "unit", 1);
        s.dir = dir.to_owned();
        s.flush_interval = Duration::from_millis(5);
        s
    }

    fn sample(i: u64) -> RecordMsg {
        let t = 1_000_000_000 + i * 10_000_000;
        RecordMsg::Sample {
            rx_ns: t,
            sample: AccelSample {
                t_ns: t,
                sensor_id: 1,
                seq: i as u32,
                ..AccelSample::default()
            },
            outcome: SampleOutcome::default(),
        }
    }

    /// A full queue drops without blocking, counts, and the recorder writes one `/gap` record with
    /// the exact number dropped into the open episode.
    #[test]
    fn full_queue_drops_are_counted_and_marked_with_a_gap_record() {
        let dir = tempfile::tempdir().unwrap();
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        let shared = Arc::new(Shared::default());
        let handle = RecorderHandle {
            tx,
            shared: Arc::clone(&shared),
        };
        let open = Action::EpisodeOpened {
            episode_id: 4,
            t_ns: 1_000_000_000,
            pre_from_ns: 0,
            sensor_id: 1,
            metric_gal: 9.0,
        };
        handle.send(RecordMsg::Action {
            rx_ns: 1_000_000_000,
            action: open,
        });
        for i in 0..20 {
            handle.send(sample(i)); // The thread is not running yet: 7 fit, 13 are dropped.
        }
        assert_eq!(handle.stats().dropped_msgs, 13);
        let s = settings(dir.path());
        let t = std::thread::spawn(move || writer::run(s, rx, shared));
        handle.shutdown();
        let summary = t.join().unwrap();
        assert_eq!(summary.stats.dropped_msgs, 13);
        assert_eq!(summary.files.len(), 1);
        let ep = reader::read_episode(&summary.files[0]).unwrap();
        let gaps: Vec<schema::GapMsg> = ep
            .decoded()
            .unwrap()
            .into_iter()
            .filter_map(|(_, d)| {
                if let reader::Decoded::Gap(g) = d {
                    Some(g)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(gaps.len(), 1);
        assert_eq!((gaps[0].dropped, gaps[0].dropped_total), (13, 13));
        assert_eq!(
            ep.messages
                .iter()
                .filter(|m| &*m.topic == "/accel/1")
                .count(),
            7
        );
    }

    /// Retention runs after each closed episode and keeps the newest one even over the limit.
    #[test]
    fn retention_after_each_episode_keeps_the_newest() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = settings(dir.path());
        s.retention = Retention {
            max_bytes: Some(1),
            max_age_days: None,
        };
        let (handle, thread) = Recorder::spawn(s).unwrap();
        for id in 1..=3u64 {
            let t = id * 100_000_000_000;
            let open = Action::EpisodeOpened {
                episode_id: id,
                t_ns: t,
                pre_from_ns: t,
                sensor_id: 1,
                metric_gal: 9.0,
            };
            handle.send(RecordMsg::Action {
                rx_ns: t,
                action: open,
            });
            handle.send(RecordMsg::Action {
                rx_ns: t + 1,
                action: Action::EpisodeClosed {
                    episode_id: id,
                    t_ns: t + 1,
                },
            });
        }
        handle.shutdown();
        let summary = thread.join().unwrap();
        assert_eq!(summary.files.len(), 3);
        assert_eq!(summary.stats.files_deleted, 2);
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(left, vec![summary.files[2].clone()]);
    }

    /// Dropping every handle stops the thread and finishes the open file, like `Shutdown`.
    #[test]
    fn dropping_the_handles_finishes_the_open_episode() {
        let dir = tempfile::tempdir().unwrap();
        let (handle, thread) = Recorder::spawn(settings(dir.path())).unwrap();
        let open = Action::EpisodeOpened {
            episode_id: 9,
            t_ns: 1_000_000_000,
            pre_from_ns: 0,
            sensor_id: 1,
            metric_gal: 9.0,
        };
        handle.send(sample(0));
        handle.send(RecordMsg::Action {
            rx_ns: 1_000_000_000,
            action: open,
        });
        handle.send(sample(1));
        drop(handle);
        let summary = thread.join().unwrap();
        assert_eq!(summary.files.len(), 1);
        let name = summary.files[0]
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .to_owned();
        assert_eq!(name, "19700101T000001Z-9.mcap");
        let ep = reader::read_episode(&summary.files[0]).unwrap();
        assert!(ep.complete);
        // The sample before the open came from the ring.
        assert_eq!(
            ep.messages
                .iter()
                .filter(|m| &*m.topic == "/accel/1")
                .count(),
            2
        );
    }
}
