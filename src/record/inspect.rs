//! `railquake inspect`: the summary of an episode file (time range, sensors, trains, PGA per sensor,
//! alarms with their latency, gaps, config hash) as text or JSON.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::RecordError;
use super::reader::{Decoded, EpisodeData};
use super::schema;

/// One sensor in an episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorSummary {
    /// Sensor id.
    pub id: u32,
    /// Peak of the compared metric (filtered horizontal acceleration by default) over accepted
    /// samples, Gal.
    pub pga_gal: f64,
    /// Samples recorded.
    pub samples: u64,
    /// Samples the engine did not accept.
    pub rejected: u64,
    /// First and last sample time, ns.
    pub first_t_ns: u64,
    /// Last sample time, ns.
    pub last_t_ns: u64,
}

/// One train in an episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainSummary {
    /// Train id.
    pub id: u32,
    /// Reports recorded.
    pub reports: u64,
    /// Lowest reported speed, km/h.
    pub min_speed_kmh: f64,
    /// Highest reported speed, km/h.
    pub max_speed_kmh: f64,
    /// Lowest level-0 threshold in force for it, Gal (from `/threshold/<id>`).
    pub min_threshold_gal: Option<f64>,
}

/// One alarm change.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlarmSummary {
    /// Train (0 = section).
    pub train_id: u32,
    /// Level (0 = brake alarm).
    pub level: u32,
    /// `raised` or `cleared`.
    pub state: &'static str,
    /// Why.
    pub cause: String,
    /// Deciding sensor.
    pub sensor_id: u32,
    /// Voted PGA, Gal.
    pub pga_gal: f64,
    /// Threshold, Gal.
    pub threshold_gal: f64,
    /// Speed used, km/h.
    pub speed_kmh: f64,
    /// Time of the deciding sample, ns.
    pub sample_t_ns: u64,
    /// Publish time, ns.
    pub t_ns: u64,
    /// `t_ns − sample_t_ns`, ms.
    pub latency_ms: f64,
}

/// The summary of one episode file (`inspect --json` prints `{"episodes": [..]}` of these).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    /// The file.
    pub file: String,
    /// Episode id (metadata).
    pub episode_id: Option<u64>,
    /// The file was finished (has a summary); `false` for a truncated `.part`.
    pub complete: bool,
    /// Why reading stopped early, for a truncated file.
    pub truncated_by: Option<String>,
    /// Earliest log time, ns.
    pub start_t_ns: u64,
    /// Latest log time, ns.
    pub end_t_ns: u64,
    /// Episode trigger time, ns (metadata).
    pub trigger_t_ns: Option<u64>,
    /// Start of the pre-trigger buffer, ns (metadata); earlier messages are the state snapshot
    /// (last report and threshold of each train in the zone).
    pub pre_from_ns: Option<u64>,
    /// Sensors.
    pub sensors: Vec<SensorSummary>,
    /// Trains.
    pub trains: Vec<TrainSummary>,
    /// Alarm changes in order.
    pub alarms: Vec<AlarmSummary>,
    /// `/gap` records (holes where the recorder's queue overflowed).
    pub gaps: u64,
    /// Messages dropped in those holes.
    pub dropped_messages: u64,
    /// `/health` records.
    pub health_events: u64,
    /// Config hash (metadata), 16 hex digits.
    pub config_hash: Option<String>,
    /// Software version (metadata).
    pub software_version: Option<String>,
    /// EAT sim-cache key (metadata; empty for non-simulated tables).
    pub eat_cache_key: Option<String>,
    /// Messages in the file.
    pub messages: u64,
    /// Messages per topic.
    pub channels: BTreeMap<String, u64>,
}

/// Summarises one episode.
pub fn summarize(ep: &EpisodeData) -> Result<EpisodeSummary, RecordError> {
    let mut sensors: BTreeMap<u32, SensorSummary> = BTreeMap::new();
    let mut trains: BTreeMap<u32, TrainSummary> = BTreeMap::new();
    let mut alarms = Vec::new();
    let (mut gaps, mut dropped, mut health) = (0u64, 0u64, 0u64);
    let mut channels: BTreeMap<String, u64> = BTreeMap::new();
    let mut min_threshold: BTreeMap<u32, f64> = BTreeMap::new();
    let (mut start, mut end) = (u64::MAX, 0u64);
    for (m, d) in ep.decoded()? {
        *channels.entry(m.topic.to_string()).or_default() += 1;
        start = start.min(m.log_time);
        end = end.max(m.log_time);
        match d {
            Decoded::Accel(a) => {
                let s = sensors.entry(a.sensor_id).or_insert_with(|| SensorSummary {
                    id: a.sensor_id,
                    pga_gal: 0.0,
                    samples: 0,
                    rejected: 0,
                    first_t_ns: a.t_ns,
                    last_t_ns: a.t_ns,
                });
                s.samples += 1;
                s.first_t_ns = s.first_t_ns.min(a.t_ns);
                s.last_t_ns = s.last_t_ns.max(a.t_ns);
            }
            Decoded::Pga(p) => {
                if let Some(s) = sensors.get_mut(&p.sensor_id) {
                    if p.accepted {
                        if p.metric_gal > s.pga_gal {
                            s.pga_gal = p.metric_gal;
                        }
                    } else {
                        s.rejected += 1;
                    }
                }
            }
            Decoded::Train(t) => {
                let v = f64::from(t.speed_kmh);
                let s = trains.entry(t.train_id).or_insert_with(|| TrainSummary {
                    id: t.train_id,
                    reports: 0,
                    min_speed_kmh: f64::INFINITY,
                    max_speed_kmh: f64::NEG_INFINITY,
                    min_threshold_gal: None,
                });
                s.reports += 1;
                if v.is_finite() {
                    s.min_speed_kmh = s.min_speed_kmh.min(v);
                    s.max_speed_kmh = s.max_speed_kmh.max(v);
                }
            }
            Decoded::Threshold(th) => {
                let g = f64::from(th.threshold_gal);
                if g.is_finite() {
                    let m = min_threshold.entry(th.train_id).or_insert(g);
                    *m = m.min(g);
                }
            }
            Decoded::Alarm(a) => alarms.push(AlarmSummary {
                train_id: a.train_id,
                level: a.level,
                state: if a.raised() { "raised" } else { "cleared" },
                cause: a.cause.clone(),
                sensor_id: a.sensor_id,
                pga_gal: f64::from(a.pga_gal),
                threshold_gal: f64::from(a.threshold_gal),
                speed_kmh: f64::from(a.speed_kmh),
                sample_t_ns: a.sample_t_ns,
                t_ns: a.t_ns,
                latency_ms: a.t_ns.saturating_sub(a.sample_t_ns) as f64 / 1e6,
            }),
            Decoded::Gap(g) => {
                gaps += 1;
                dropped += g.dropped;
            }
            Decoded::Health(_) => health += 1,
            _ => {}
        }
    }
    for t in trains.values_mut() {
        t.min_threshold_gal = min_threshold.get(&t.id).copied();
        if !t.min_speed_kmh.is_finite() {
            t.min_speed_kmh = f64::NAN;
            t.max_speed_kmh = f64::NAN;
        }
    }
    if start == u64::MAX {
        start = 0;
    }
    let meta = |k| ep.meta(schema::META_RAILQUAKE, k).map(str::to_owned);
    Ok(EpisodeSummary {
        file: ep.path.display().to_string(),
        episode_id: meta("episode_id").and_then(|s| s.parse().ok()),
        complete: ep.complete,
        truncated_by: ep.stopped_by.clone(),
        start_t_ns: start,
        end_t_ns: end,
        trigger_t_ns: meta("trigger_t_ns").and_then(|s| s.parse().ok()),
        pre_from_ns: meta("pre_from_ns").and_then(|s| s.parse().ok()),
        sensors: sensors.into_values().collect(),
        trains: trains.into_values().collect(),
        alarms,
        gaps,
        dropped_messages: dropped,
        health_events: health,
        config_hash: meta("config_hash"),
        software_version: meta("software_version"),
        eat_cache_key: meta("eat_cache_key"),
        messages: ep.messages.len() as u64,
        channels,
    })
}

/// UTC time with milliseconds, for humans.
pub fn utc(t_ns: u64) -> String {
    let secs = i64::try_from(t_ns / 1_000_000_000).unwrap_or(i64::MAX);
    let nanos = u32::try_from(t_ns % 1_000_000_000).unwrap_or(0);
    match chrono::DateTime::from_timestamp(secs, nanos) {
        Some(t) => t.format("%Y-%m-%dT%H:%M:%S%.3fZ").to_string(),
        None => t_ns.to_string(),
    }
}

/// The summary as text.
pub fn render_text(s: &EpisodeSummary) -> String {
    let mut o = String::new();
    let state = if s.complete {
        "complete".to_owned()
    } else {
        format!(
            "TRUNCATED ({})",
            s.truncated_by.as_deref().unwrap_or("no summary")
        )
    };
    let id = s.episode_id.map_or("?".to_owned(), |i| i.to_string());
    let _ = writeln!(o, "episode {id}  {}  [{state}]", s.file);
    let dur_s = s.end_t_ns.saturating_sub(s.start_t_ns) as f64 / 1e9;
    let _ = writeln!(
        o,
        "  time      {} .. {} ({dur_s:.3} s)",
        utc(s.start_t_ns),
        utc(s.end_t_ns)
    );
    if let Some(t) = s.trigger_t_ns {
        let _ = writeln!(o, "  trigger   {}", utc(t));
    }
    if let Some(t) = s.pre_from_ns {
        let _ = writeln!(
            o,
            "  buffer    from {} (earlier: state of the trains in the zone)",
            utc(t)
        );
    }
    let _ = writeln!(
        o,
        "  config    hash {}  software {}  EAT cache key {}",
        s.config_hash.as_deref().unwrap_or("?"),
        s.software_version.as_deref().unwrap_or("?"),
        s.eat_cache_key
            .as_deref()
            .filter(|k| !k.is_empty())
            .unwrap_or("-")
    );
    let _ = writeln!(
        o,
        "  messages  {} on {} channels",
        s.messages,
        s.channels.len()
    );
    let _ = writeln!(
        o,
        "  sensors   {:>6} {:>9} {:>9} {:>10}",
        "id", "samples", "rejected", "PGA Gal"
    );
    for x in &s.sensors {
        let _ = writeln!(
            o,
            "            {:>6} {:>9} {:>9} {:>10.2}",
            x.id, x.samples, x.rejected, x.pga_gal
        );
    }
    if s.trains.is_empty() {
        let _ = writeln!(o, "  trains    none");
    } else {
        let _ = writeln!(
            o,
            "  trains    {:>6} {:>9} {:>16} {:>14}",
            "id", "reports", "speed km/h", "min EAT Gal"
        );
        for t in &s.trains {
            let th = t
                .min_threshold_gal
                .map_or("-".to_owned(), |g| format!("{g:.2}"));
            let _ = writeln!(
                o,
                "            {:>6} {:>9} {:>7.1} .. {:>5.1} {:>14}",
                t.id, t.reports, t.min_speed_kmh, t.max_speed_kmh, th
            );
        }
    }
    if s.alarms.is_empty() {
        let _ = writeln!(o, "  alarms    none");
    }
    for a in &s.alarms {
        let who = if a.train_id == 0 {
            "section".to_owned()
        } else {
            format!("train {}", a.train_id)
        };
        let _ = writeln!(
            o,
            "  alarm     {} {who} level {} ({}) PGA {:.2} Gal vs {:.2} Gal at {:.1} km/h, sensor {}, sample {}, latency {:.3} ms",
            a.state,
            a.level,
            a.cause,
            a.pga_gal,
            a.threshold_gal,
            a.speed_kmh,
            a.sensor_id,
            utc(a.sample_t_ns),
            a.latency_ms
        );
    }
    let _ = writeln!(
        o,
        "  gaps      {} ({} messages dropped)",
        s.gaps, s.dropped_messages
    );
    let _ = writeln!(o, "  health    {} events", s.health_events);
    o
}
