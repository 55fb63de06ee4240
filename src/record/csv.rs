//! `inspect --csv DIR`: one CSV file per channel (`accel_1.csv`, `alarm.csv`, ...), with the MCAP
//! log and publish times first and the JSON fields flattened (`accel_gal_0`, ...).

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::RecordError;
use super::reader::EpisodeData;

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}_{k}")
                };
                flatten(&key, x, out);
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}_{i}"), x, out);
            }
        }
        serde_json::Value::String(s) => out.push((prefix.to_owned(), s.clone())),
        serde_json::Value::Null => out.push((prefix.to_owned(), String::new())),
        other => out.push((prefix.to_owned(), other.to_string())),
    }
}

fn quote(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// Writes the channels of an episode as CSV files into `dir` (created); returns the files.
pub fn export(ep: &EpisodeData, dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    let io = |op, path: &Path, source| RecordError::Io {
        op,
        path: path.to_owned(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(|e| io("create", dir, e))?;
    struct Out {
        path: PathBuf,
        w: BufWriter<std::fs::File>,
        header: Vec<String>,
    }
    let mut files: BTreeMap<String, Out> = BTreeMap::new();
    for (index, m) in ep.messages.iter().enumerate() {
        let v: serde_json::Value =
            serde_json::from_slice(&m.data).map_err(|source| RecordError::Json {
                path: ep.path.clone(),
                topic: m.topic.to_string(),
                index,
                source,
            })?;
        let mut fields = Vec::new();
        flatten("", &v, &mut fields);
        let out = match files.get_mut(m.topic.as_ref()) {
            Some(o) => o,
            None => {
                let name = m.topic.trim_start_matches('/').replace('/', "_");
                let path = dir.join(format!("{name}.csv"));
                let f = std::fs::File::create(&path).map_err(|e| io("create", &path, e))?;
                let mut w = BufWriter::new(f);
                let header: Vec<String> = fields.iter().map(|(k, _)| k.clone()).collect();
                let line = format!("log_time_ns,publish_time_ns,{}\n", header.join(","));
                w.write_all(line.as_bytes())
                    .map_err(|e| io("write", &path, e))?;
                files
                    .entry(m.topic.to_string())
                    .or_insert(Out { path, w, header })
            }
        };
        // Columns follow the first message's header; a health record of another kind fills the
        // columns it shares and appends the rest as key=value.
        let map: BTreeMap<&str, &str> = fields
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        let mut cols: Vec<String> = out
            .header
            .iter()
            .map(|h| quote(map.get(h.as_str()).copied().unwrap_or("")))
            .collect();
        for (k, v) in &fields {
            if !out.header.iter().any(|h| h == k) {
                cols.push(quote(&format!("{k}={v}")));
            }
        }
        let line = format!("{},{},{}\n", m.log_time, m.publish_time, cols.join(","));
        let path = out.path.clone();
        out.w
            .write_all(line.as_bytes())
            .map_err(|e| io("write", &path, e))?;
    }
    let mut paths = Vec::new();
    for (_, mut o) in files {
        o.w.flush().map_err(|e| io("write", &o.path, e))?;
        paths.push(o.path);
    }
    Ok(paths)
}
