//! The can-utils log line format (`candump -l` files, `candump -L` output): `(1712345678.123456) can0
//! 201#7B00FBFF4E260704`. Parsed into the kernel's `can_id` (with its flag bits) and payload, so a
//! log taken on a real bus goes through the same [`CanCodec::decode`](super::CanCodec::decode) as a
//! live frame; and written, so that what railquake sends can be logged in the same format.

use std::fmt::Write as _;

use thiserror::Error;

use super::codec::{CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG, FRAME_LEN, RawFrame};
use crate::types::TimeNs;

/// One classic CAN frame from a candump log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CandumpFrame<'a> {
    /// Receive time in the log, ns since the UNIX epoch.
    pub t_ns: TimeNs,
    /// Interface name as logged.
    pub iface: &'a str,
    /// The kernel's `can_id`: 11- or 29-bit ID with `CAN_EFF_FLAG`, `CAN_RTR_FLAG`, `CAN_ERR_FLAG`.
    pub can_id: u32,
    /// Payload length (the DLC).
    pub len: usize,
    /// Payload; bytes from `len` on are 0.
    pub data: [u8; FRAME_LEN],
}

impl CandumpFrame<'_> {
    /// The payload as a slice of its length.
    pub fn payload(&self) -> &[u8] {
        &self.data[..self.len]
    }
}

/// Why a candump line could not be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CandumpError {
    /// The line does not have the `(time) iface frame` shape, or a part of it is malformed.
    #[error("not a candump log line ({what}): {line:?}")]
    Malformed {
        /// Which part is wrong.
        what: &'static str,
        /// The line, as read.
        line: String,
    },
    /// A CAN FD frame (`id##flags data`): railquake's frames are classic CAN.
    #[error("CAN FD frame in candump log, railquake uses classic CAN: {line:?}")]
    FdFrame {
        /// The line, as read.
        line: String,
    },
}

fn hex_nibble(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

fn parse_time_ns(s: &str) -> Option<TimeNs> {
    let (sec, frac) = s.split_once('.')?;
    if sec.is_empty() || frac.is_empty() || frac.len() > 9 {
        return None;
    }
    let sec: u64 = sec.parse().ok()?;
    let frac_digits: u64 = frac.parse().ok()?;
    let frac_ns = frac_digits * 10u64.pow(9 - frac.len() as u32);
    sec.checked_mul(1_000_000_000)?.checked_add(frac_ns)
}

/// Reads one line of a candump log (`candump -l` file or `candump -L` output). Trailing text after
/// the frame (newer can-utils append ` T`/` R` direction markers) is ignored.
pub fn parse_candump_line(line: &str) -> Result<CandumpFrame<'_>, CandumpError> {
    let bad = |what| CandumpError::Malformed {
        what,
        line: line.to_owned(),
    };
    let mut parts = line.split_ascii_whitespace();
    let time = parts.next().ok_or_else(|| bad("empty"))?;
    let time = time
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| bad("time"))?;
    let t_ns = parse_time_ns(time).ok_or_else(|| bad("time"))?;
    let iface = parts.next().ok_or_else(|| bad("interface"))?;
    let frame = parts.next().ok_or_else(|| bad("frame"))?;
    let (id_hex, rest) = frame.split_once('#').ok_or_else(|| bad("frame"))?;
    if rest.starts_with('#') {
        return Err(CandumpError::FdFrame {
            line: line.to_owned(),
        });
    }
    let id = u32::from_str_radix(id_hex, 16).map_err(|_| bad("ID"))?;
    let mut can_id = match id_hex.len() {
        3 if id <= 0x7FF => id,
        // can-utils writes error frames as 8 digits with CAN_ERR_FLAG; other 8-digit IDs are EFF.
        8 if id & CAN_ERR_FLAG != 0 => id,
        8 if id <= 0x1FFF_FFFF => id | CAN_EFF_FLAG,
        _ => return Err(bad("ID")),
    };
    let mut data = [0u8; FRAME_LEN];
    let len = if let Some(r) = rest.strip_prefix(['R', 'r']) {
        can_id |= CAN_RTR_FLAG;
        match r {
            "" => 0,
            d => d
                .parse::<usize>()
                .ok()
                .filter(|&n| n <= FRAME_LEN)
                .ok_or_else(|| bad("RTR length"))?,
        }
    } else {
        let hex = rest.as_bytes();
        if hex.len() % 2 != 0 || hex.len() > 2 * FRAME_LEN {
            return Err(bad("data"));
        }
        for (byte, pair) in data.iter_mut().zip(hex.chunks_exact(2)) {
            let (hi, lo) = (hex_nibble(pair[0]), hex_nibble(pair[1]));
            *byte = (hi.ok_or_else(|| bad("data"))? << 4) | lo.ok_or_else(|| bad("data"))?;
        }
        hex.len() / 2
    };
    Ok(CandumpFrame {
        t_ns,
        iface,
        can_id,
        len,
        data,
    })
}

/// Writes one frame as a candump log line (no newline), as `candump -l` would have logged it.
pub fn format_candump_line(t_ns: TimeNs, iface: &str, frame: &RawFrame) -> String {
    let mut line = format!(
        "({}.{:06}) {iface} {:03X}#",
        t_ns / 1_000_000_000,
        (t_ns % 1_000_000_000) / 1000,
        frame.id
    );
    for b in frame.data {
        let _ = write!(line, "{b:02X}");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_what_candump_writes() {
        let f = parse_candump_line("(1712345678.123456) vcan0 201#7B00FBFF4E260704").unwrap();
        assert_eq!(f.t_ns, 1_712_345_678_123_456_000);
        assert_eq!(
            (f.iface, f.can_id, f.payload()),
            ("vcan0", 0x201, &[0x7B, 0, 0xFB, 0xFF, 0x4E, 0x26, 7, 4][..])
        );
        let f = parse_candump_line("(0.5) can1 12345678#01 T").unwrap();
        assert_eq!(
            (f.t_ns, f.can_id, f.len),
            (500_000_000, 0x1234_5678 | CAN_EFF_FLAG, 1)
        );
        let f = parse_candump_line("(1.000001) can0 20000040#0000000000000000").unwrap();
        assert_eq!(f.can_id, CAN_ERR_FLAG | 0x40);
        let f = parse_candump_line("(1.0) can0 123#R").unwrap();
        assert_eq!((f.can_id, f.len), (0x123 | CAN_RTR_FLAG, 0));
        let f = parse_candump_line("(1.0) can0 123#").unwrap();
        assert_eq!(f.len, 0);
    }

    #[test]
    fn refuses_malformed_lines_with_the_reason() {
        let err = |l: &str| parse_candump_line(l).unwrap_err().to_string();
        assert_eq!(err(""), "not a candump log line (empty): \"\"");
        assert_eq!(
            err("1.0 can0 123#00"),
            "not a candump log line (time): \"1.0 can0 123#00\""
        );
        assert_eq!(
            err("(1.0) can0"),
            "not a candump log line (frame): \"(1.0) can0\""
        );
        assert_eq!(
            err("(1.0) can0 800#00"),
            "not a candump log line (ID): \"(1.0) can0 800#00\""
        );
        assert_eq!(
            err("(1.0) can0 123#0"),
            "not a candump log line (data): \"(1.0) can0 123#0\""
        );
        assert_eq!(
            err("(1.0) can0 123#GG"),
            "not a candump log line (data): \"(1.0) can0 123#GG\""
        );
        assert_eq!(
            err("(1.0) can0 123#000000000000000000"),
            "not a candump log line (data): \"(1.0) can0 123#000000000000000000\""
        );
        assert!(err("(1.0) can0 123##1AABB").starts_with("CAN FD frame"));
    }

    #[test]
    fn writes_lines_that_read_back() {
        let frame = RawFrame {
            id: 0x080,
            data: [17, 0, 0, 0, 0, 1, 0x6C, 0x01],
        };
        let line = format_candump_line(1_712_345_678_123_456_789, "vcan0", &frame);
        assert_eq!(line, "(1712345678.123456) vcan0 080#1100000000016C01");
        let back = parse_candump_line(&line).unwrap();
        assert_eq!((back.can_id, back.payload()), (0x080, &frame.data[..]));
    }
}
