//! Ground motion: readers for PEER NGA `.AT2`, K-NET/KiK-net ASCII, two-column text/CSV and (in
//! [`super::mseed`]) miniSEED records,
//! baseline correction, scaling to a target PGA, resampling to the integrator step, and a seeded
//! synthetic generator (Kanai–Tajimi filtered noise with a Jennings envelope, one parameter set per
//! site class).
//!
//! Everything is in Gal (cm/s²) until [`GroundMotion::resampled_m_per_s2`] converts to SI for the
//! integrator. The replay tool and the EAT sweep reuse [`load_record`] and [`GroundMotion`].

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::{in_range, positive};
use super::{G_IN_GAL, GAL_IN_M_PER_S2, SimError};

/// One component of a strong-motion record: equally spaced samples in Gal.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// A label: the file name, or `synthetic:<site>/<component>`.
    pub name: String,
    /// Sampling interval, s.
    pub dt_s: f64,
    /// Acceleration samples, Gal.
    pub accel_gal: Vec<f64>,
}

impl Record {
    /// Peak absolute acceleration, Gal.
    pub fn pga_gal(&self) -> f64 {
        self.accel_gal.iter().fold(0.0, |m, a| m.max(a.abs()))
    }

    /// Time of the peak absolute acceleration, s.
    pub fn peak_time_s(&self) -> f64 {
        let mut best = (0usize, 0.0f64);
        for (i, a) in self.accel_gal.iter().enumerate() {
            if a.abs() > best.1 {
                best = (i, a.abs());
            }
        }
        best.0 as f64 * self.dt_s
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.accel_gal.len().saturating_sub(1) as f64 * self.dt_s
    }

    /// Baseline correction: removes the least-squares straight line from the acceleration, so that
    /// the record has no offset and no linear drift (the first-order correction of strong-motion
    /// processing; processed PEER records change by well under 1 % of PGA).
    pub fn baseline_corrected(&self) -> Record {
        let n = self.accel_gal.len();
        if n < 2 {
            return self.clone();
        }
        let nf = n as f64;
        let mean_t = (nf - 1.0) / 2.0;
        let mean_a = self.accel_gal.iter().sum::<f64>() / nf;
        let mut sxy = 0.0;
        let mut sxx = 0.0;
        for (i, a) in self.accel_gal.iter().enumerate() {
            let dx = i as f64 - mean_t;
            sxy += dx * (a - mean_a);
            sxx += dx * dx;
        }
        let slope = sxy / sxx;
        let accel_gal = self
            .accel_gal
            .iter()
            .enumerate()
            .map(|(i, a)| a - mean_a - slope * (i as f64 - mean_t))
            .collect();
        Record {
            name: self.name.clone(),
            dt_s: self.dt_s,
            accel_gal,
        }
    }

    /// Linear interpolation at time `t_s` (zero outside the record).
    pub fn at(&self, t_s: f64) -> f64 {
        if t_s < 0.0 {
            return 0.0;
        }
        let u = t_s / self.dt_s;
        // Saturating: a subnormal time step puts `u` at infinity (found by tests/fuzz_parsers.rs).
        let i = u.floor() as usize;
        if i.saturating_add(1) >= self.accel_gal.len() {
            return if i.saturating_add(1) == self.accel_gal.len() && u == i as f64 {
                self.accel_gal[i]
            } else {
                0.0
            };
        }
        let f = u - i as f64;
        self.accel_gal[i] * (1.0 - f) + self.accel_gal[i + 1] * f
    }

    fn check(self, path: &str) -> Result<Record, SimError> {
        if self.accel_gal.is_empty() {
            return Err(SimError::Record {
                path: path.to_string(),
                line: 0,
                message: "the record has no samples".into(),
            });
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(SimError::Record {
                path: path.to_string(),
                line: 0,
                message: format!("time step {} s is not positive", self.dt_s),
            });
        }
        Ok(self)
    }
}

/// Loads one record component, choosing the reader by content: miniSEED v2/v3 (`FILE#CHANNEL:UNITS`,
/// see [`super::mseed`]), PEER `.AT2` (a `NPTS=` / `DT=` line
/// on line 4), K-NET/KiK-net ASCII (`Scale Factor` and `Memo.` header lines), or two columns `t a`
/// (whitespace or comma separated, optional `#` comments and one header line; units from the header,
/// g by default, as all files in `data/records`).
pub fn load_record(path: &Path) -> Result<Record, SimError> {
    let p = path.display().to_string();
    if let Some((file, selector)) = super::mseed::split_selector(path) {
        return super::mseed::load_channel(file, Some(selector))?.check(&p);
    }
    let bytes = std::fs::read(path).map_err(|source| SimError::Input {
        path: p.clone(),
        source,
    })?;
    if super::mseed::is_mseed(&bytes) {
        // Fails, listing the channels: miniSEED needs a channel and its units.
        return super::mseed::load_channel(path, None)?.check(&p);
    }
    let text = String::from_utf8(bytes).map_err(|e| SimError::Input {
        path: p.clone(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, e),
    })?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.clone());
    parse_record(&text, &p, &name)
}

/// Parses record text (see [`load_record`]); `path` is used in error messages.
pub fn parse_record(text: &str, path: &str, name: &str) -> Result<Record, SimError> {
    let rec = if text
        .lines()
        .nth(3)
        .is_some_and(|l| l.to_ascii_uppercase().contains("NPTS"))
    {
        parse_peer_at2(text, path, name)?
    } else if text.contains("Scale Factor") && text.contains("Memo.") {
        parse_knet(text, path, name)?
    } else {
        parse_columns(text, path, name)?
    };
    rec.check(path)
}

fn rec_err(path: &str, line: usize, message: String) -> SimError {
    SimError::Record {
        path: path.to_string(),
        line,
        message,
    }
}

/// Finds the number after `key` (for example `NPTS` or `DT`) in a header line.
fn header_number(line: &str, key: &str) -> Option<f64> {
    let upper = line.to_ascii_uppercase();
    let pos = upper.find(key)?;
    let rest = &line[pos + key.len()..];
    let rest = rest.trim_start_matches([' ', '=', ':']);
    let end = rest
        .find(|c: char| {
            !(c.is_ascii_digit() || c == '.' || c == '-' || c == '+' || c == 'E' || c == 'e')
        })
        .unwrap_or(rest.len());
    rest[..end].parse().ok()
}

/// PEER NGA `.AT2`: title, event line, units line, `NPTS=..., DT=... SEC`, then values.
pub fn parse_peer_at2(text: &str, path: &str, name: &str) -> Result<Record, SimError> {
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() < 4 {
        return Err(rec_err(
            path,
            lines.len(),
            "expected 4 header lines of a PEER .AT2 file".into(),
        ));
    }
    let units = lines[2].to_ascii_uppercase();
    let factor = if units.contains("UNITS OF G") || units.contains(" G") {
        G_IN_GAL
    } else if units.contains("CM/S") || units.contains("GAL") {
        1.0
    } else if units.contains("M/S") {
        100.0
    } else {
        return Err(rec_err(
            path,
            3,
            format!(
                "unknown units line {:?}; expected 'UNITS OF G', 'CM/S/S' or 'M/S/S'",
                lines[2].trim()
            ),
        ));
    };
    let npts = header_number(lines[3], "NPTS").ok_or_else(|| {
        rec_err(
            path,
            4,
            format!("expected 'NPTS= <n>' in {:?}", lines[3].trim()),
        )
    })?;
    let dt = header_number(lines[3], "DT").ok_or_else(|| {
        rec_err(
            path,
            4,
            format!("expected 'DT= <seconds>' in {:?}", lines[3].trim()),
        )
    })?;
    let npts = npts as usize;
    // The header is not trusted with the allocation: a value takes at least two bytes of text.
    let mut accel_gal = Vec::with_capacity(npts.min(text.len() / 2));
    for (i, line) in lines.iter().enumerate().skip(4) {
        for tok in line.split_whitespace() {
            let v: f64 = tok
                .parse()
                .map_err(|_| rec_err(path, i + 1, format!("expected a number, found {tok:?}")))?;
            accel_gal.push(v * factor);
        }
    }
    if accel_gal.len() != npts {
        return Err(rec_err(
            path,
            lines.len(),
            format!(
                "header says NPTS = {npts} but the file holds {} values",
                accel_gal.len()
            ),
        ));
    }
    Ok(Record {
        name: name.to_string(),
        dt_s: dt,
        accel_gal,
    })
}

/// K-NET / KiK-net ASCII: header lines up to `Memo.`, with `Sampling Freq(Hz) 100Hz` and
/// `Scale Factor 3920(gal)/6182761`; the values are counts times the factor, offset removed.
pub fn parse_knet(text: &str, path: &str, name: &str) -> Result<Record, SimError> {
    let mut freq = None;
    let mut factor = None;
    let mut data_start = None;
    for (i, line) in text.lines().enumerate() {
        if line.starts_with("Sampling Freq") {
            let rest = line.trim_start_matches("Sampling Freq(Hz)").trim();
            let digits: String = rest
                .chars()
                .take_while(|c| c.is_ascii_digit() || *c == '.')
                .collect();
            freq = Some(digits.parse::<f64>().map_err(|_| {
                rec_err(
                    path,
                    i + 1,
                    format!("expected a sampling frequency like '100Hz', found {rest:?}"),
                )
            })?);
        } else if line.starts_with("Scale Factor") {
            let rest = line.trim_start_matches("Scale Factor").trim();
            let (num, den) = rest.split_once('/').ok_or_else(|| {
                rec_err(
                    path,
                    i + 1,
                    format!("expected '<gal>(gal)/<counts>', found {rest:?}"),
                )
            })?;
            let num: f64 = num.trim_end_matches("(gal)").trim().parse().map_err(|_| {
                rec_err(
                    path,
                    i + 1,
                    format!("expected a number before '(gal)', found {num:?}"),
                )
            })?;
            let den: f64 = den.trim().parse().map_err(|_| {
                rec_err(
                    path,
                    i + 1,
                    format!("expected a count after '/', found {den:?}"),
                )
            })?;
            factor = Some(num / den);
        } else if line.starts_with("Memo.") {
            data_start = Some(i + 1);
            break;
        }
    }
    let freq =
        freq.ok_or_else(|| rec_err(path, 0, "missing 'Sampling Freq(Hz)' header line".into()))?;
    let factor =
        factor.ok_or_else(|| rec_err(path, 0, "missing 'Scale Factor' header line".into()))?;
    let start = data_start.ok_or_else(|| rec_err(path, 0, "missing 'Memo.' header line".into()))?;
    let mut counts = Vec::new();
    for (i, line) in text.lines().enumerate().skip(start) {
        for tok in line.split_whitespace() {
            let v: f64 = tok.parse().map_err(|_| {
                rec_err(
                    path,
                    i + 1,
                    format!("expected an integer count, found {tok:?}"),
                )
            })?;
            counts.push(v * factor);
        }
    }
    let mean = if counts.is_empty() {
        0.0
    } else {
        counts.iter().sum::<f64>() / counts.len() as f64
    };
    Ok(Record {
        name: name.to_string(),
        dt_s: 1.0 / freq,
        accel_gal: counts.into_iter().map(|v| v - mean).collect(),
    })
}

/// Two columns `time acceleration`, separated by whitespace or commas; `#` lines are comments; one
/// header line is allowed and sets the units when it names them (`g`, `gal`, `cm/s2`, `m/s2`).
pub fn parse_columns(text: &str, path: &str, name: &str) -> Result<Record, SimError> {
    let mut factor = G_IN_GAL;
    let mut t = Vec::new();
    let mut a = Vec::new();
    let mut header_seen = false;
    let mut first_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let cols: Vec<&str> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .collect();
        let parsed: Option<Vec<f64>> = cols.iter().map(|s| s.parse::<f64>().ok()).collect();
        match parsed {
            Some(v) if v.len() >= 2 => {
                if t.is_empty() {
                    first_line = i + 1;
                }
                t.push(v[0]);
                a.push(v[1]);
            }
            Some(v) => {
                return Err(rec_err(
                    path,
                    i + 1,
                    format!(
                        "expected two columns 'time acceleration', found {} value(s)",
                        v.len()
                    ),
                ));
            }
            None if !header_seen && t.is_empty() => {
                header_seen = true;
                let h = line.to_ascii_lowercase();
                factor = if h.contains("m/s2") || h.contains("m/s^2") || h.contains("mps2") {
                    if h.contains("cm/s") { 1.0 } else { 100.0 }
                } else if h.contains("gal") || h.contains("cm/s") {
                    1.0
                } else {
                    G_IN_GAL
                };
            }
            None => {
                return Err(rec_err(
                    path,
                    i + 1,
                    format!("expected two numbers 'time acceleration', found {line:?}"),
                ));
            }
        }
    }
    if t.len() < 2 {
        return Err(rec_err(
            path,
            0,
            format!("expected at least 2 samples, found {}", t.len()),
        ));
    }
    let dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    if dt.is_nan() || dt <= 0.0 {
        return Err(rec_err(
            path,
            first_line,
            "time column is not increasing".into(),
        ));
    }
    for k in 1..t.len() {
        if ((t[k] - t[k - 1]) - dt).abs() > 0.01 * dt {
            return Err(rec_err(
                path,
                first_line + k,
                format!(
                    "expected a uniform time step of {dt:.6} s, found {:.6} s",
                    t[k] - t[k - 1]
                ),
            ));
        }
    }
    Ok(Record {
        name: name.to_string(),
        dt_s: dt,
        accel_gal: a.into_iter().map(|v| v * factor).collect(),
    })
}

/// The two components applied to the structure: horizontal (lateral, track y) and vertical (z).
#[derive(Debug, Clone, PartialEq)]
pub struct GroundMotion {
    /// A label for reports.
    pub label: String,
    /// Lateral component.
    pub horizontal: Record,
    /// Vertical component, if any.
    pub vertical: Option<Record>,
}

impl GroundMotion {
    /// Baseline-corrects both components.
    pub fn baseline_corrected(&self) -> GroundMotion {
        GroundMotion {
            label: self.label.clone(),
            horizontal: self.horizontal.baseline_corrected(),
            vertical: self.vertical.as_ref().map(Record::baseline_corrected),
        }
    }

    /// Scales both components by one factor so that the horizontal PGA equals `pga_gal`.
    pub fn scaled_to(&self, pga_gal: f64) -> GroundMotion {
        let peak = self.horizontal.pga_gal();
        let f = if peak > 0.0 { pga_gal / peak } else { 0.0 };
        let scale = |r: &Record| Record {
            name: r.name.clone(),
            dt_s: r.dt_s,
            accel_gal: r.accel_gal.iter().map(|a| a * f).collect(),
        };
        GroundMotion {
            label: self.label.clone(),
            horizontal: scale(&self.horizontal),
            vertical: self.vertical.as_ref().map(scale),
        }
    }

    /// Duration of the longer component, s.
    pub fn duration_s(&self) -> f64 {
        let v = self.vertical.as_ref().map_or(0.0, Record::duration_s);
        self.horizontal.duration_s().max(v)
    }

    /// Both components resampled (linear interpolation) at `t0_s + k·dt_s`, k = 0..n, in m/s².
    pub fn resampled_m_per_s2(&self, t0_s: f64, dt_s: f64, n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut y = Vec::with_capacity(n);
        let mut z = Vec::with_capacity(n);
        for k in 0..n {
            let t = t0_s + dt_s * k as f64;
            y.push(self.horizontal.at(t) * GAL_IN_M_PER_S2);
            z.push(self.vertical.as_ref().map_or(0.0, |r| r.at(t)) * GAL_IN_M_PER_S2);
        }
        (y, z)
    }
}

/// Parameters of one synthetic site class (`ground_motion.toml`, `[site.<name>]`): Kanai–Tajimi
/// filtered white noise (Kanai 1957, Tajimi 1960) times a Jennings et al. (1968) envelope.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteParams {
    /// Ground filter frequency, Hz.
    pub ground_freq_hz: f64,
    /// Ground filter damping ratio.
    pub ground_damping: f64,
    /// Filter frequency of the vertical component relative to the horizontal one.
    pub vertical_freq_ratio: f64,
    /// Vertical PGA relative to the horizontal PGA.
    pub vertical_pga_ratio: f64,
    /// Envelope rise time t1 (quadratic rise), s.
    pub rise_s: f64,
    /// End of the strong phase t2, s.
    pub strong_end_s: f64,
    /// Exponential decay rate after t2, 1/s.
    pub decay_per_s: f64,
    /// Total duration, s.
    pub duration_s: f64,
    /// Sampling interval, s.
    pub dt_s: f64,
    /// Seed of the noise.
    pub seed: u64,
    /// Reference horizontal PGA, Gal (the runs rescale to their target).
    pub pga_gal: f64,
}

impl SiteParams {
    /// Checks the parameters of site `name`.
    pub fn validate(&self, file: &str, name: &str) -> Result<(), SimError> {
        let k = |s: &str| format!("site.{name}.{s}");
        positive(file, &k("ground_freq_hz"), self.ground_freq_hz)?;
        in_range(file, &k("ground_damping"), self.ground_damping, 0.01, 2.0)?;
        positive(file, &k("vertical_freq_ratio"), self.vertical_freq_ratio)?;
        in_range(
            file,
            &k("vertical_pga_ratio"),
            self.vertical_pga_ratio,
            0.0,
            2.0,
        )?;
        positive(file, &k("rise_s"), self.rise_s)?;
        positive(file, &k("decay_per_s"), self.decay_per_s)?;
        positive(file, &k("dt_s"), self.dt_s)?;
        positive(file, &k("pga_gal"), self.pga_gal)?;
        if self.strong_end_s <= self.rise_s || self.duration_s <= self.strong_end_s {
            return Err(SimError::config(
                file,
                &k("strong_end_s"),
                self.strong_end_s,
                "must satisfy rise_s < strong_end_s < duration_s",
            ));
        }
        if self.dt_s * self.ground_freq_hz * self.vertical_freq_ratio.max(1.0) > 0.05 {
            return Err(SimError::config(
                file,
                &k("dt_s"),
                self.dt_s,
                "must resolve the filter: dt_s · ground_freq_hz must be ≤ 0.05",
            ));
        }
        Ok(())
    }
}

/// Standard normal deviates by the Box–Muller transform.
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// One Kanai–Tajimi component: white noise drives the ground filter (integrated exactly enough by
/// sub-stepping a semi-implicit Euler scheme), output is the absolute filter acceleration times the
/// envelope, scaled to `pga_gal`.
fn kanai_tajimi(
    p: &SiteParams,
    freq_hz: f64,
    pga_gal: f64,
    rng: &mut ChaCha8Rng,
    name: String,
) -> Record {
    let n = (p.duration_s / p.dt_s).round() as usize + 1;
    let w = 2.0 * std::f64::consts::PI * freq_hz;
    let z = p.ground_damping;
    let sub = 8;
    let h = p.dt_s / sub as f64;
    let (mut x, mut v) = (0.0f64, 0.0f64);
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * p.dt_s;
        let noise = normal(rng) / p.dt_s.sqrt();
        for _ in 0..sub {
            let acc = -noise - 2.0 * z * w * v - w * w * x;
            v += h * acc;
            x += h * v;
        }
        let abs_acc = -(2.0 * z * w * v + w * w * x);
        let env = if t < p.rise_s {
            (t / p.rise_s).powi(2)
        } else if t <= p.strong_end_s {
            1.0
        } else {
            (-p.decay_per_s * (t - p.strong_end_s)).exp()
        };
        out.push(abs_acc * env);
    }
    let rec = Record {
        name,
        dt_s: p.dt_s,
        accel_gal: out,
    }
    .baseline_corrected();
    let peak = rec.pga_gal();
    let f = if peak > 0.0 { pga_gal / peak } else { 0.0 };
    Record {
        accel_gal: rec.accel_gal.iter().map(|a| a * f).collect(),
        ..rec
    }
}

/// The deterministic synthetic ground motion of site class `site` (horizontal and vertical
/// components from one seeded stream).
pub fn synthetic(site: &str, p: &SiteParams) -> GroundMotion {
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let horizontal = kanai_tajimi(
        p,
        p.ground_freq_hz,
        p.pga_gal,
        &mut rng,
        format!("synthetic:{site}/h"),
    );
    let vertical = kanai_tajimi(
        p,
        p.ground_freq_hz * p.vertical_freq_ratio,
        p.pga_gal * p.vertical_pga_ratio,
        &mut rng,
        format!("synthetic:{site}/v"),
    );
    GroundMotion {
        label: format!("synthetic:{site}"),
        horizontal,
        vertical: Some(vertical),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peer_header_and_values() {
        let text = "PEER\nEV\nACCELERATION TIME SERIES IN UNITS OF G\nNPTS=   3, DT=   .0100 SEC,\n .1 -.2\n .05\n";
        let r = parse_record(text, "x.AT2", "x").unwrap();
        assert_eq!(r.accel_gal.len(), 3);
        assert!((r.dt_s - 0.01).abs() < 1e-15);
        assert!((r.accel_gal[1] + 0.2 * G_IN_GAL).abs() < 1e-9);
    }

    #[test]
    fn peer_bad_value_names_line() {
        let text = "PEER\nEV\nUNITS OF G\nNPTS= 2, DT= .01 SEC\n .1 abc\n";
        let e = parse_record(text, "x.AT2", "x").unwrap_err().to_string();
        assert!(e.contains("x.AT2:5") && e.contains("abc"), "{e}");
    }

    #[test]
    fn peer_count_mismatch() {
        let text = "PEER\nEV\nUNITS OF G\nNPTS= 5, DT= .01 SEC\n .1 .2\n";
        let e = parse_record(text, "x.AT2", "x").unwrap_err().to_string();
        assert!(e.contains("NPTS = 5") && e.contains("2 values"), "{e}");
    }

    #[test]
    fn knet_counts_scaled_and_demeaned() {
        let text = "Origin Time       2011/03/11 14:46:00\nSampling Freq(Hz) 100Hz\nScale Factor      3920(gal)/6182761\nMemo.\n  100  -100  300\n";
        let r = parse_record(text, "a.NS", "a").unwrap();
        assert!((r.dt_s - 0.01).abs() < 1e-15);
        let f = 3920.0 / 6_182_761.0;
        assert!((r.accel_gal[2] - (300.0 - 100.0) * f).abs() < 1e-12);
    }

    #[test]
    fn columns_with_header_and_comment() {
        let text = "# comment\ntime_s,acc_g\n0,0\n0.02,0.5\n0.04,-0.25\n";
        let r = parse_record(text, "a.csv", "a").unwrap();
        assert!((r.dt_s - 0.02).abs() < 1e-12);
        assert!((r.accel_gal[1] - 0.5 * G_IN_GAL).abs() < 1e-9);
        let text = "time,acc (gal)\n0 1\n0.01 2\n";
        assert!((parse_record(text, "b", "b").unwrap().accel_gal[1] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn columns_errors() {
        let e = parse_record("t,a\n0,0\n0.01\n", "c.csv", "c")
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.csv:3"), "{e}");
        let e = parse_record("t,a\n", "d.csv", "d").unwrap_err().to_string();
        assert!(e.contains("at least 2 samples"), "{e}");
        let e = parse_record("0 0\n0.01 0\n0.05 0\n0.06 0\n", "e", "e")
            .unwrap_err()
            .to_string();
        assert!(e.contains("uniform time step"), "{e}");
    }

    #[test]
    fn baseline_removes_line() {
        let r = Record {
            name: "r".into(),
            dt_s: 0.01,
            accel_gal: (0..100).map(|i| 3.0 + 0.5 * i as f64).collect(),
        };
        let c = r.baseline_corrected();
        assert!(c.accel_gal.iter().all(|a| a.abs() < 1e-9));
    }

    #[test]
    fn scaling_uses_one_factor() {
        let gm = GroundMotion {
            label: "g".into(),
            horizontal: Record {
                name: "h".into(),
                dt_s: 0.01,
                accel_gal: vec![0.0, -200.0, 100.0],
            },
            vertical: Some(Record {
                name: "v".into(),
                dt_s: 0.01,
                accel_gal: vec![50.0, 0.0],
            }),
        };
        let s = gm.scaled_to(98.1);
        assert!((s.horizontal.pga_gal() - 98.1).abs() < 1e-12);
        assert!((s.vertical.unwrap().accel_gal[0] - 50.0 * 98.1 / 200.0).abs() < 1e-12);
    }
}
