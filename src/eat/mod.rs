//! EAT(V): the speed-dependent earthquake alarm threshold, a monotone non-increasing piecewise-linear
//! table over train speed, with its provenance and a content hash.
//!
//! **Invariant:** a table never rises with speed, and a lookup never extrapolates upward: below the
//! first point the first value applies, above the last point the last value applies and the lookup
//! says so (the engine raises a health warning).

pub mod cache;
pub mod derive;
pub mod evaluate;
pub mod report;
pub mod simulate;

use std::fmt;

use serde::Serialize;

/// Where a table came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EatSource {
    /// Guo et al. (15WCEE 2012), Eq. 4.1: 60 Gal up to 200 km/h, 92 − 0.16·V above.
    Paper,
    /// Given point by point in the config.
    Table,
    /// Computed by the embedded simulator.
    Simulate,
}

impl EatSource {
    /// The config spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            EatSource::Paper => "paper",
            EatSource::Table => "table",
            EatSource::Simulate => "simulate",
        }
    }
}

/// Why a table is not acceptable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EatError {
    /// Fewer than one point.
    #[error("has no points; expected at least one {{ speed_kmh, eat_gal }}")]
    Empty,
    /// A point is bad.
    #[error("point {} ({speed_kmh} km/h, {eat_gal} Gal) {reason}", index + 1)]
    Point {
        /// 0-based index of the point.
        index: usize,
        /// Its speed, km/h.
        speed_kmh: f64,
        /// Its threshold, Gal.
        eat_gal: f64,
        /// What is wrong.
        reason: &'static str,
    },
}

/// One table point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EatPoint {
    /// Train speed, km/h.
    pub speed_kmh: f64,
    /// Alarm threshold, Gal.
    pub eat_gal: f64,
}

/// Where the table came from, for logs, status and MCAP metadata.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Provenance {
    /// The source kind.
    pub source: EatSource,
    /// A sentence saying what it is.
    pub description: String,
    /// The sim-cache key, for simulated tables.
    pub cache_key: Option<String>,
}

/// The result of a lookup.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lookup {
    /// The threshold, Gal.
    pub eat_gal: f64,
    /// The speed was above the table's last point: the last value was used.
    pub above_range: bool,
}

/// A validated EAT(V) table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EatTable {
    points: Vec<EatPoint>,
    provenance: Provenance,
    content_hash: u64,
}

impl EatTable {
    /// Builds a table from points, checking that speeds rise strictly from ≥ 0, thresholds are
    /// positive and finite, and thresholds never rise with speed.
    pub fn new(points: &[(f64, f64)], provenance: Provenance) -> Result<EatTable, EatError> {
        if points.is_empty() {
            return Err(EatError::Empty);
        }
        let mut out = Vec::with_capacity(points.len());
        for (index, &(speed_kmh, eat_gal)) in points.iter().enumerate() {
            let bad = |reason| EatError::Point {
                index,
                speed_kmh,
                eat_gal,
                reason,
            };
            if !speed_kmh.is_finite() || speed_kmh < 0.0 {
                return Err(bad(
                    "has a negative or non-finite speed; expected >= 0 km/h",
                ));
            }
            if !eat_gal.is_finite() || eat_gal <= 0.0 {
                return Err(bad(
                    "has a non-positive or non-finite threshold; expected > 0 Gal",
                ));
            }
            if let Some(prev) = out.last() {
                let prev: &EatPoint = prev;
                if speed_kmh <= prev.speed_kmh {
                    return Err(bad(
                        "does not follow the previous point in speed; speeds must rise",
                    ));
                }
                if eat_gal > prev.eat_gal {
                    return Err(bad(
                        "rises above the previous threshold; EAT(V) must never rise with speed",
                    ));
                }
            }
            out.push(EatPoint { speed_kmh, eat_gal });
        }
        let content_hash = Self::hash_points(&out, provenance.source);
        Ok(EatTable {
            points: out,
            provenance,
            content_hash,
        })
    }

    /// Eq. 4.1 of Guo et al. (15WCEE 2012): 60 Gal for V ≤ 200 km/h, 92 − 0.16·V for
    /// 200 < V ≤ 400 km/h. Linear between (200, 60) and (400, 28) is exactly that line.
    pub fn paper() -> EatTable {
        let points = [(0.0, 60.0), (200.0, 60.0), (400.0, 92.0 - 0.16 * 400.0)];
        let provenance = Provenance {
            source: EatSource::Paper,
            description: "Guo et al., 15WCEE 2012, Eq. 4.1: 60 Gal for V <= 200 km/h, \
                          92 - 0.16 V Gal for 200 < V <= 400 km/h"
                .to_owned(),
            cache_key: None,
        };
        // The points above are valid by construction; a failure would be a programming error
        // caught by the unit tests, so fall back to the most conservative flat table.
        EatTable::new(&points, provenance).unwrap_or_else(|_| EatTable::flat_fallback())
    }

    /// A table given in the config.
    pub fn from_config_points(points: &[(f64, f64)]) -> Result<EatTable, EatError> {
        EatTable::new(
            points,
            Provenance {
                source: EatSource::Table,
                description: "table given in the config (eat.table)".to_owned(),
                cache_key: None,
            },
        )
    }

    fn flat_fallback() -> EatTable {
        let points = vec![EatPoint {
            speed_kmh: 0.0,
            eat_gal: 28.0,
        }];
        let provenance = Provenance {
            source: EatSource::Paper,
            description: "fallback: 28 Gal flat".to_owned(),
            cache_key: None,
        };
        let content_hash = Self::hash_points(&points, provenance.source);
        EatTable {
            points,
            provenance,
            content_hash,
        }
    }

    fn hash_points(points: &[EatPoint], source: EatSource) -> u64 {
        let mut bytes = Vec::with_capacity(points.len() * 16 + 8);
        bytes.extend_from_slice(source.as_str().as_bytes());
        for p in points {
            bytes.extend_from_slice(&p.speed_kmh.to_le_bytes());
            bytes.extend_from_slice(&p.eat_gal.to_le_bytes());
        }
        hash64(&bytes)
    }

    /// The threshold at a speed. Never allocates. A negative or non-finite speed is the caller's
    /// business (the engine replaces it by the line maximum before calling).
    pub fn lookup(&self, speed_kmh: f64) -> Lookup {
        let pts = &self.points;
        let (first, last) = match (pts.first(), pts.last()) {
            (Some(f), Some(l)) => (f, l),
            _ => {
                return Lookup {
                    eat_gal: 0.0,
                    above_range: true,
                };
            }
        };
        if speed_kmh.is_nan() || speed_kmh > last.speed_kmh {
            return Lookup {
                eat_gal: last.eat_gal,
                above_range: true,
            };
        }
        if speed_kmh <= first.speed_kmh {
            return Lookup {
                eat_gal: first.eat_gal,
                above_range: false,
            };
        }
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            if speed_kmh <= b.speed_kmh {
                let f = (speed_kmh - a.speed_kmh) / (b.speed_kmh - a.speed_kmh);
                // Clamp guards against rounding above the segment's higher end.
                let v = a.eat_gal + f * (b.eat_gal - a.eat_gal);
                return Lookup {
                    eat_gal: v.clamp(b.eat_gal, a.eat_gal),
                    above_range: false,
                };
            }
        }
        Lookup {
            eat_gal: last.eat_gal,
            above_range: false,
        }
    }

    /// The table's points.
    pub fn points(&self) -> &[EatPoint] {
        &self.points
    }

    /// Highest speed covered, km/h.
    pub fn max_speed_kmh(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.speed_kmh)
    }

    /// Where it came from.
    pub fn provenance(&self) -> &Provenance {
        &self.provenance
    }

    /// Content hash of the points and the source kind.
    pub fn content_hash(&self) -> u64 {
        self.content_hash
    }

    /// Evaluates the table every `step_kmh` from 0 to its last speed, for display.
    pub fn sampled(&self, step_kmh: f64) -> Vec<EatPoint> {
        let mut out = Vec::new();
        let max = self.max_speed_kmh();
        let n = (max / step_kmh).round() as usize;
        for i in 0..=n {
            let v = (i as f64 * step_kmh).min(max);
            out.push(EatPoint {
                speed_kmh: v,
                eat_gal: self.lookup(v).eat_gal,
            });
        }
        out
    }

    /// JSON with stable keys: `source`, `description`, `hash`, `cache_key`, `points`, and `table`
    /// (sampled every 20 km/h).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "source": self.provenance.source.as_str(),
            "description": self.provenance.description,
            "hash": format!("{:016x}", self.content_hash),
            "cache_key": self.provenance.cache_key,
            "points": self.points,
            "table": self.sampled(20.0),
        })
    }
}

impl fmt::Display for EatTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "EAT(V)        source {} (hash {:016x}){}",
            self.provenance.source.as_str(),
            self.content_hash,
            self.provenance
                .cache_key
                .as_ref()
                .map(|k| format!(", cache key {k}"))
                .unwrap_or_default()
        )?;
        writeln!(f, "              {}", self.provenance.description)?;
        writeln!(f, "   speed km/h   EAT Gal")?;
        for p in self.sampled(20.0) {
            writeln!(f, "   {:>10.0}   {:>7.2}", p.speed_kmh, p.eat_gal)?;
        }
        Ok(())
    }
}

/// First 8 bytes of SHA-256, big-endian: the content hash used for configs and tables.
pub fn hash64(bytes: &[u8]) -> u64 {
    use sha2::{Digest, Sha256};
    let digest = Sha256::digest(bytes);
    let mut first = [0u8; 8];
    first.copy_from_slice(&digest[..8]);
    u64::from_be_bytes(first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn paper_matches_eq_4_1() {
        // Guo et al. 2012, Eq. 4.1, evaluated at every 10 km/h; exact to 1e-9 Gal.
        let t = EatTable::paper();
        for v in (0..=400).step_by(10) {
            let v = f64::from(v);
            let want = if v <= 200.0 { 60.0 } else { 92.0 - 0.16 * v };
            let got = t.lookup(v);
            assert!(
                (got.eat_gal - want).abs() < 1e-9,
                "{v}: {} vs {want}",
                got.eat_gal
            );
            assert!(!got.above_range);
        }
        assert!((t.lookup(350.0).eat_gal - 36.0).abs() < 1e-9);
    }

    #[test]
    fn above_range_uses_last_value_and_says_so() {
        let t = EatTable::paper();
        let l = t.lookup(450.0);
        assert_eq!(l.eat_gal, 28.0);
        assert!(l.above_range);
    }

    #[test]
    fn rejects_rising_and_unsorted_tables() {
        assert!(matches!(
            EatTable::from_config_points(&[(0.0, 40.0), (100.0, 50.0)]),
            Err(EatError::Point { index: 1, .. })
        ));
        assert!(matches!(
            EatTable::from_config_points(&[(100.0, 40.0), (50.0, 30.0)]),
            Err(EatError::Point { index: 1, .. })
        ));
        assert!(matches!(
            EatTable::from_config_points(&[]),
            Err(EatError::Empty)
        ));
        assert!(EatTable::from_config_points(&[(0.0, f64::NAN)]).is_err());
    }

    proptest! {
        /// Thresholds never rise with speed, for any valid table and any pair of speeds.
        #[test]
        fn lookup_is_non_increasing(
            steps in proptest::collection::vec((1.0f64..100.0, 0.0f64..10.0), 1..8),
            start in 20.0f64..200.0,
            a in -10.0f64..900.0,
            b in -10.0f64..900.0,
        ) {
            let mut pts = Vec::new();
            let (mut v, mut g) = (0.0, start);
            for (dv, dg) in steps {
                pts.push((v, g));
                v += dv;
                g = (g - dg).max(1.0);
            }
            let t = EatTable::from_config_points(&pts).unwrap();
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            prop_assert!(t.lookup(hi).eat_gal <= t.lookup(lo).eat_gal);
        }
    }
}
