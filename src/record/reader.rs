//! Reading episode files back: finished `.mcap` files and truncated `.mcap.part` files alike (a
//! linear scan that keeps every message up to the first record it cannot read), decoded into the
//! channel structs of [`super::schema`].

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::read::Options;
use mcap::records::{Metadata, Record};

use super::RecordError;
use super::schema::{
    AccelMsg, AlarmMsg, ChannelKind, EpisodeMsg, GapMsg, InputFaultMsg, PgaMsg, ResetMsg,
    ThresholdMsg, TrainMsg,
};

/// The raw content of a file: metadata records, messages, and why the scan stopped early.
#[derive(Debug)]
pub(crate) struct Scanned {
    pub metadata: Vec<Metadata>,
    pub messages: Vec<mcap::Message<'static>>,
    /// `Some` when the file ended before its footer (or a record was damaged).
    pub stopped_by: Option<String>,
}

/// Scans a file's bytes from the start; never fails, stops at the first unreadable record.
pub(crate) fn scan(buf: &[u8]) -> Scanned {
    let mut metadata = Vec::new();
    if let Ok(lr) = mcap::read::LinearReader::new_with_options(buf, Options::IgnoreEndMagic.into())
    {
        for r in lr {
            match r {
                Ok(Record::Metadata(m)) => metadata.push(m),
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    let mut messages = Vec::new();
    let mut stopped_by = None;
    match mcap::MessageStream::new_with_options(buf, Options::IgnoreEndMagic.into()) {
        Ok(stream) => {
            for m in stream {
                match m {
                    Ok(m) => messages.push(m),
                    Err(e) => {
                        stopped_by = Some(e.to_string());
                        break;
                    }
                }
            }
        }
        Err(e) => stopped_by = Some(e.to_string()),
    }
    if stopped_by.is_none() && !matches!(mcap::Summary::read(buf), Ok(Some(_))) {
        // The scan ended cleanly at a record boundary, but the writer never finished the file.
        stopped_by =
            Some("the file ends without a summary and footer (writer did not finish)".to_owned());
    }
    Scanned {
        metadata,
        messages,
        stopped_by,
    }
}

/// One recorded message.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// Its topic.
    pub topic: Arc<str>,
    /// MCAP log time (receive time), ns.
    pub log_time: u64,
    /// MCAP publish time (sample time), ns.
    pub publish_time: u64,
    /// The JSON bytes.
    pub data: Vec<u8>,
}

/// A decoded message.
#[derive(Debug, Clone)]
pub enum Decoded {
    /// `/accel/<sensor>`.
    Accel(AccelMsg),
    /// `/pga/<sensor>`.
    Pga(PgaMsg),
    /// `/train/<id>`.
    Train(TrainMsg),
    /// `/threshold/<train>`.
    Threshold(ThresholdMsg),
    /// `/alarm`.
    Alarm(AlarmMsg),
    /// `/gap`.
    Gap(GapMsg),
    /// `/episode`.
    Episode(EpisodeMsg),
    /// `/reset`.
    Reset(ResetMsg),
    /// `/input_fault`.
    InputFault(InputFaultMsg),
    /// `/health` (a tagged engine action).
    Health(serde_json::Value),
    /// `/status`.
    Status(serde_json::Value),
    /// A topic this version does not know.
    Other,
}

impl Recorded {
    /// Decodes the message according to its topic.
    pub fn decode(&self) -> Result<Decoded, serde_json::Error> {
        let d = &self.data;
        Ok(match ChannelKind::of_topic(&self.topic) {
            Some((ChannelKind::Accel, _)) => Decoded::Accel(serde_json::from_slice(d)?),
            Some((ChannelKind::Pga, _)) => Decoded::Pga(serde_json::from_slice(d)?),
            Some((ChannelKind::Train, _)) => Decoded::Train(serde_json::from_slice(d)?),
            Some((ChannelKind::Threshold, _)) => Decoded::Threshold(serde_json::from_slice(d)?),
            Some((ChannelKind::Alarm, _)) => Decoded::Alarm(serde_json::from_slice(d)?),
            Some((ChannelKind::Gap, _)) => Decoded::Gap(serde_json::from_slice(d)?),
            Some((ChannelKind::Episode, _)) => Decoded::Episode(serde_json::from_slice(d)?),
            Some((ChannelKind::Reset, _)) => Decoded::Reset(serde_json::from_slice(d)?),
            Some((ChannelKind::InputFault, _)) => Decoded::InputFault(serde_json::from_slice(d)?),
            Some((ChannelKind::Health, _)) => Decoded::Health(serde_json::from_slice(d)?),
            Some((ChannelKind::Status, _)) => Decoded::Status(serde_json::from_slice(d)?),
            None => Decoded::Other,
        })
    }
}

/// An episode file read into memory.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// The file.
    pub path: PathBuf,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Messages in file order (the order the recorder wrote them).
    pub messages: Vec<Recorded>,
    /// The file has a summary and footer (`finish()` ran).
    pub complete: bool,
    /// Why reading stopped before the end, for a truncated file.
    pub stopped_by: Option<String>,
}

impl EpisodeData {
    /// A metadata value.
    pub fn meta(&self, record: &str, key: &str) -> Option<&str> {
        self.metadata
            .get(record)
            .and_then(|m| m.get(key))
            .map(String::as_str)
    }

    /// Every message decoded, with its index; a message that does not decode is an error.
    pub fn decoded(&self) -> Result<Vec<(&Recorded, Decoded)>, RecordError> {
        self.messages
            .iter()
            .enumerate()
            .map(|(index, m)| {
                m.decode()
                    .map(|d| (m, d))
                    .map_err(|source| RecordError::Json {
                        path: self.path.clone(),
                        topic: m.topic.to_string(),
                        index,
                        source,
                    })
            })
            .collect()
    }
}

/// Reads an episode file (`.mcap` or a truncated `.mcap.part`).
pub fn read_episode(path: &Path) -> Result<EpisodeData, RecordError> {
    let buf = std::fs::read(path).map_err(|source| RecordError::Io {
        op: "read",
        path: path.to_owned(),
        source,
    })?;
    if !buf.starts_with(mcap::MAGIC) {
        return Err(RecordError::Mcap {
            op: "read",
            path: path.to_owned(),
            source: mcap::McapError::BadMagic,
        });
    }
    let complete = matches!(mcap::Summary::read(&buf), Ok(Some(_)));
    let s = scan(&buf);
    let mut metadata = BTreeMap::new();
    for m in s.metadata {
        metadata.insert(m.name, m.metadata);
    }
    let mut topics: HashMap<u16, Arc<str>> = HashMap::new();
    let messages = s
        .messages
        .into_iter()
        .map(|m| {
            let topic = topics
                .entry(m.channel.id)
                .or_insert_with(|| Arc::from(m.channel.topic.as_str()))
                .clone();
            Recorded {
                topic,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data.into_owned(),
            }
        })
        .collect();
    Ok(EpisodeData {
        path: path.to_owned(),
        metadata,
        messages,
        complete,
        stopped_by: s.stopped_by,
    })
}

/// The episode files a path names: the file itself, or every `*.mcap` and `*.mcap.part` in a
/// directory, sorted by name (that is, by start time).
pub fn episode_paths(path: &Path) -> Result<Vec<PathBuf>, RecordError> {
    let meta = std::fs::metadata(path).map_err(|source| RecordError::Io {
        op: "stat",
        path: path.to_owned(),
        source,
    })?;
    if !meta.is_dir() {
        return Ok(vec![path.to_owned()]);
    }
    let list = |source| RecordError::Io {
        op: "list",
        path: path.to_owned(),
        source,
    };
    let mut out = Vec::new();
    for e in std::fs::read_dir(path).map_err(list)? {
        let p = e.map_err(list)?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name.ends_with(".mcap") || name.ends_with(".mcap.part") {
            out.push(p);
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(RecordError::NoEpisodes {
            path: path.to_owned(),
        });
    }
    Ok(out)
}
