//! SocketCAN: the frame codec of DESIGN.md §4 ([`codec`], pure), the can-utils log format
//! ([`candump`]), and the blocking socket adapters that read samples and train reports and write
//! brake alarms and the heartbeat ([`socket`]).
pub mod candump;
pub mod codec;
pub mod pending;
pub mod socket;

pub use candump::{CandumpError, CandumpFrame, format_candump_line, parse_candump_line};
pub use codec::{
    AlarmFrame, BusError, CanCodec, CanIdMap, CanIdMapError, DecodeError, Decoded, EncodeError,
    HeartbeatFrame, RawFrame, SensorNode,
};
pub use pending::AlarmQueue;
pub use socket::{CanInput, CanInputConfig, CanIoError, CanOutput, CanOutputStats};

/// Widens the 8-bit sequence numbers of CAN acceleration frames into the engine's 32-bit sequence
/// space, per sensor, so that 255 → 0 is the next sample and not an out-of-order one. A jump of
/// d (mod 256) advances the wide counter by d: gaps shorter than 256 frames are still seen as gaps.
#[derive(Debug, Clone)]
pub struct SeqWidener {
    /// Per sensor id (≤ 0x5FF): last wire value and wide counter; `None` before the first frame.
    last: Vec<Option<(u8, u32)>>,
}

impl SeqWidener {
    /// Room for every valid sensor id (allocated once, at start-up).
    pub fn new() -> SeqWidener {
        SeqWidener {
            last: vec![None; 0x600],
        }
    }

    /// The wide sequence number for a frame of `sensor_id` carrying `wire_seq` (0..=255).
    pub fn widen(&mut self, sensor_id: u32, wire_seq: u32) -> u32 {
        let raw = (wire_seq & 0xFF) as u8;
        let Some(slot) = self.last.get_mut(sensor_id as usize) else {
            return wire_seq;
        };
        let wide = match *slot {
            None => u32::from(raw),
            Some((last_raw, last_wide)) => {
                last_wide.wrapping_add(u32::from(raw.wrapping_sub(last_raw)))
            }
        };
        *slot = Some((raw, wide));
        wide
    }
}

impl Default for SeqWidener {
    fn default() -> Self {
        SeqWidener::new()
    }
}

#[cfg(test)]
mod seq_tests {
    use super::SeqWidener;

    #[test]
    fn wraps_without_gaps_and_keeps_short_gaps() {
        let mut w = SeqWidener::new();
        let wide: Vec<u32> = [250u32, 251, 252, 253, 254, 255, 0, 1, 5]
            .iter()
            .map(|&s| w.widen(7, s))
            .collect();
        assert_eq!(wide, vec![250, 251, 252, 253, 254, 255, 256, 257, 261]);
        // A duplicate stays a duplicate.
        assert_eq!(w.widen(7, 5), 261);
        // Sensors are independent.
        assert_eq!(w.widen(8, 3), 3);
    }
}
