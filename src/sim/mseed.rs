//! miniSEED ground motions (format versions 2 and 3) through libmseed, the reference library (the
//! `mseed` crate): channel selection, contiguity checks and the physical units a miniSEED file does
//! not carry.
//!
//! A miniSEED file holds samples (integer counts or floats) with a source identifier, start time
//! and sample rate, but no physical units: those live in the station metadata (StationXML). So a
//! ground motion from miniSEED is written `FILE#CHANNEL:UNITS`, for example
//! `quake.mseed#HNE:m/s2` (samples already in m/s², as after ObsPy's `remove_response(output="ACC")`),
//! `:gal` (cm/s²), `:g`, or `:counts=418675` (raw counts and the channel's overall sensitivity in
//! counts per m/s², the StationXML `InstrumentSensitivity` value). Without the units, or with
//! several segments (a gap or overlap) in the channel, reading fails with an error that says what
//! the file holds and what to write.

use std::collections::BTreeMap;
use std::path::Path;

use mseed::{MSControlFlags, MSReader, MSSampleType};

use super::ground::Record;
use super::{G_IN_GAL, SimError};

/// One channel of a miniSEED file, contiguous, samples as stored (counts or physical values).
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// FDSN source identifier, e.g. `FDSN:XX_RQ_00_H_N_Z`.
    pub sid: String,
    /// SEED channel code, e.g. `HNZ`.
    pub channel: String,
    /// Time of the first sample, ns since the Unix epoch (UTC).
    pub start_ns: i64,
    /// Sample rate, Hz.
    pub sample_rate_hz: f64,
    /// Whether the samples are integers (counts) in the file.
    pub integer: bool,
    /// miniSEED format version of the records (2 or 3).
    pub format_version: u8,
    /// The samples, converted to f64 exactly (i32, f32 and f64 all fit).
    pub samples: Vec<f64>,
}

/// The physical units of a channel's samples, stated by the user.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Units {
    /// m/s².
    MPerS2,
    /// Gal (cm/s²).
    Gal,
    /// Standard gravity (980.665 Gal).
    G,
    /// Raw counts with the overall sensitivity, counts per m/s².
    Counts {
        /// Counts per m/s².
        per_m_per_s2: f64,
    },
}

impl Units {
    /// Parses `m/s2`, `gal`, `g` or `counts=<counts per m/s²>`.
    pub fn parse(s: &str) -> Option<Units> {
        match s.trim().to_ascii_lowercase().as_str() {
            "m/s2" | "m/s^2" | "m/s**2" => Some(Units::MPerS2),
            "gal" | "cm/s2" | "cm/s^2" | "cm/s**2" => Some(Units::Gal),
            "g" => Some(Units::G),
            other => {
                let v: f64 = other.strip_prefix("counts=")?.parse().ok()?;
                (v.is_finite() && v > 0.0).then_some(Units::Counts { per_m_per_s2: v })
            }
        }
    }

    /// Factor from a sample to Gal.
    pub fn to_gal(self) -> f64 {
        match self {
            Units::MPerS2 => 100.0,
            Units::Gal => 1.0,
            Units::G => G_IN_GAL,
            Units::Counts { per_m_per_s2 } => 100.0 / per_m_per_s2,
        }
    }
}

const SYNTAX: &str = "write FILE#CHANNEL:UNITS with UNITS one of m/s2, gal, g or \
                      counts=<counts per m/s²> (the StationXML InstrumentSensitivity)";

fn err(path: &str, message: String) -> SimError {
    SimError::Record {
        path: path.to_owned(),
        line: 0,
        message,
    }
}

/// Whether `bytes` start with a miniSEED record (v2 or v3), as libmseed detects it.
pub fn is_mseed(bytes: &[u8]) -> bool {
    mseed::detect(bytes).is_ok_and(|d| d.format_version == 2 || d.format_version == 3)
}

/// Splits `FILE#SELECTOR` at the last `#` when `FILE` exists and the whole path does not.
pub fn split_selector(path: &Path) -> Option<(&Path, &str)> {
    if path.exists() {
        return None;
    }
    let s = path.to_str()?;
    let (file, sel) = s.rsplit_once('#')?;
    Path::new(file).is_file().then(|| (Path::new(file), sel))
}

/// Reads every channel of a miniSEED file (records of one source identifier are merged in time
/// order). A channel with a gap or overlap of more than half a sample, or a changing sample rate or
/// sample type, is an error naming it and the time.
pub fn read_traces(path: &Path) -> Result<Vec<Trace>, SimError> {
    let p = path.display().to_string();
    let name = path
        .to_str()
        .ok_or_else(|| err(&p, "the path is not UTF-8".into()))?;
    let reader = MSReader::new_with_flags(name, MSControlFlags::MSF_UNPACKDATA)
        .map_err(|e| err(&p, format!("libmseed: {e}")))?;
    // Per source id: (record start ns, rate, integer, version, samples, channel).
    type Piece = (i64, f64, bool, u8, Vec<f64>, String);
    let mut by_sid: BTreeMap<String, Vec<Piece>> = BTreeMap::new();
    for (i, rec) in reader.enumerate() {
        let rec = rec.map_err(|e| err(&p, format!("record {}: libmseed: {e}", i + 1)))?;
        let sid = rec.sid_lossy();
        let n = usize::try_from(rec.num_samples()).unwrap_or(0);
        let (integer, samples): (bool, Vec<f64>) = match rec.sample_type() {
            MSSampleType::Integer32 => (
                true,
                rec.data_samples::<i32>()
                    .unwrap_or(&[])
                    .iter()
                    .take(n)
                    .map(|v| f64::from(*v))
                    .collect(),
            ),
            MSSampleType::Float32 => (
                false,
                rec.data_samples::<f32>()
                    .unwrap_or(&[])
                    .iter()
                    .take(n)
                    .map(|v| f64::from(*v))
                    .collect(),
            ),
            MSSampleType::Float64 => (
                false,
                rec.data_samples::<f64>()
                    .unwrap_or(&[])
                    .iter()
                    .take(n)
                    .copied()
                    .collect(),
            ),
            // Log or text records (e.g. LOG channels) carry no samples.
            MSSampleType::Text | MSSampleType::Unknown => continue,
        };
        if samples.is_empty() {
            continue;
        }
        let start_ns = rec
            .start_time()
            .map_err(|e| err(&p, format!("record {} ({sid}): start time: {e}", i + 1)))?
            .unix_timestamp_nanos();
        let start_ns = i64::try_from(start_ns).map_err(|_| {
            err(
                &p,
                format!("record {} ({sid}): start time out of range", i + 1),
            )
        })?;
        let channel = rec.channel().unwrap_or_default();
        by_sid.entry(sid).or_default().push((
            start_ns,
            rec.sample_rate_hz(),
            integer,
            rec.format_version(),
            samples,
            channel,
        ));
    }
    let mut out = Vec::new();
    for (sid, mut pieces) in by_sid {
        pieces.sort_by_key(|x| x.0);
        let (start_ns, rate, integer, version, _, channel) = pieces[0].clone();
        if !(rate.is_finite() && rate > 0.0) {
            return Err(err(
                &p,
                format!("{sid}: sample rate {rate} Hz is not positive"),
            ));
        }
        let mut samples = Vec::new();
        for (s_ns, r, int, _, data, _) in pieces {
            if (r - rate).abs() > 1e-9 * rate || int != integer {
                return Err(err(
                    &p,
                    format!("{sid}: the sample rate or type changes within the channel"),
                ));
            }
            let expected_ns = start_ns as f64 + samples.len() as f64 * 1e9 / rate;
            let off_s = (s_ns as f64 - expected_ns) / 1e9;
            if off_s.abs() > 0.5 / rate {
                let what = if off_s > 0.0 { "gap" } else { "overlap" };
                return Err(err(
                    &p,
                    format!(
                        "{sid}: {what} of {:.6} s before the record at {} (a ground motion must be \
                         one contiguous segment; merge or cut it first, e.g. ObsPy's Stream.merge)",
                        off_s.abs(),
                        fmt_time(s_ns)
                    ),
                ));
            }
            samples.extend(data);
        }
        out.push(Trace {
            sid,
            channel,
            start_ns,
            sample_rate_hz: rate,
            integer,
            format_version: version,
            samples,
        });
    }
    if out.is_empty() {
        return Err(err(&p, "no data samples in the miniSEED file".into()));
    }
    Ok(out)
}

fn fmt_time(ns: i64) -> String {
    chrono::DateTime::from_timestamp_nanos(ns).to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true)
}

fn describe(traces: &[Trace]) -> String {
    traces
        .iter()
        .map(|t| {
            format!(
                "{} ({} {}, {} Hz, {} samples)",
                t.channel,
                t.sid,
                if t.integer { "integer" } else { "float" },
                t.sample_rate_hz,
                t.samples.len()
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Loads one channel of a miniSEED file as a record in Gal: `selector` is `CHANNEL:UNITS` (see the
/// module documentation); `None` (no `#` in the path) is an error listing the channels.
pub fn load_channel(path: &Path, selector: Option<&str>) -> Result<Record, SimError> {
    let p = path.display().to_string();
    let traces = read_traces(path)?;
    let Some(sel) = selector else {
        return Err(err(
            &p,
            format!(
                "miniSEED without a channel and units; the file holds {}; {SYNTAX}",
                describe(&traces)
            ),
        ));
    };
    let (chan, units) = match sel.split_once(':') {
        Some((c, u)) => (c.trim(), Some(u)),
        None => (sel.trim(), None),
    };
    if chan.contains(',') {
        return Err(err(
            &p,
            format!(
                "#{sel}: one channel per ground-motion component (the horizontal one, and the \
                 vertical one with --vertical or `vertical =`); {SYNTAX}"
            ),
        ));
    }
    let matching: Vec<&Trace> = traces
        .iter()
        .filter(|t| t.channel.eq_ignore_ascii_case(chan) || t.sid.eq_ignore_ascii_case(chan))
        .collect();
    let t = match matching.as_slice() {
        [t] => *t,
        [] => {
            return Err(err(
                &p,
                format!("no channel {chan:?}; the file holds {}", describe(&traces)),
            ));
        }
        many => {
            let sids: Vec<&str> = many.iter().map(|t| t.sid.as_str()).collect();
            return Err(err(
                &p,
                format!(
                    "channel {chan:?} is ambiguous ({}); select it by its source id, e.g. #{}:m/s2",
                    sids.join(", "),
                    sids[0]
                ),
            ));
        }
    };
    let units = match units {
        Some(u) => Units::parse(u)
            .ok_or_else(|| err(&p, format!("#{sel}: unknown units {u:?}; {SYNTAX}")))?,
        None => {
            let kind = if t.integer {
                "holds integer counts"
            } else {
                "holds floats"
            };
            return Err(err(
                &p,
                format!(
                    "#{chan}: miniSEED carries no physical units and {} {kind}; state them: \
                     {SYNTAX}",
                    t.sid
                ),
            ));
        }
    };
    let factor = units.to_gal();
    Ok(Record {
        name: format!(
            "{}#{}",
            path.file_name()
                .map_or_else(|| p.clone(), |n| n.to_string_lossy().into_owned()),
            sel
        ),
        dt_s: 1.0 / t.sample_rate_hz,
        accel_gal: t.samples.iter().map(|v| v * factor).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_parse_and_convert_to_gal() {
        assert_eq!(Units::parse("m/s2").map(Units::to_gal), Some(100.0));
        assert_eq!(Units::parse("GAL").map(Units::to_gal), Some(1.0));
        assert_eq!(Units::parse("g").map(Units::to_gal), Some(G_IN_GAL));
        let c = Units::parse("counts=400000").unwrap();
        assert!((c.to_gal() - 100.0 / 400_000.0).abs() < 1e-18);
        assert_eq!(Units::parse("counts=0"), None);
        assert_eq!(Units::parse("counts"), None);
        assert_eq!(Units::parse("m/s"), None);
    }

    #[test]
    fn text_is_not_mseed() {
        assert!(!is_mseed(b"PEER NGA STRONG MOTION DATABASE RECORD\n"));
    }
}
