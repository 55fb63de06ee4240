//! The CAN decoder against random input: 10⁶ seeded random frames (any ID and flag bits, any length
//! 0..=16, any bytes, biased towards our own IDs) never panic, and every frame it accepts re-encodes to
//! the same bytes; plus proptest round trips of the encoders.

use proptest::prelude::*;
use railquake::io::can::codec::{CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG};
use railquake::io::can::{
    CanCodec, CanIdMap, DecodeError, Decoded, RawFrame, format_candump_line, parse_candump_line,
};
use railquake::types::{AccelSample, TrainReport, sample_status};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Frames the seeded loop decodes (the issue asks for at least 10⁶).
const FUZZ_FRAMES: u32 = 1_000_000;

fn codec() -> CanCodec {
    CanCodec::new(CanIdMap::default()).expect("the default ID map is valid")
}

#[test]
fn a_million_random_frames_never_panic_and_accepted_ones_round_trip() {
    let codec = codec();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED_CA11);
    let (mut accel, mut train, mut rejected) = (0u32, 0u32, 0u32);
    let mut data = [0u8; 16];
    for _ in 0..FUZZ_FRAMES {
        // Half of the IDs in our ranges, so that the payload paths get exercised, not only rejection.
        let mut id: u32 = match rng.random_range(0..4) {
            0 => rng.random_range(0x200..0x300),
            1 => 0x300,
            2 => rng.random_range(0..0x800),
            _ => rng.random(),
        };
        if rng.random_ratio(1, 16) {
            id |= [CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG][rng.random_range(0..3)];
        }
        let len = if rng.random_ratio(3, 4) {
            8
        } else {
            rng.random_range(0..=16)
        };
        rng.fill(&mut data[..len]);
        match codec.decode(id, &data[..len], 1) {
            Ok(Decoded::Accel(s)) => {
                accel += 1;
                let again = codec.encode_accel(&s).unwrap();
                // The decoder adds the saturated bit for values at the limits; the rest is the same.
                let mut want = [0u8; 8];
                want.copy_from_slice(&data[..8]);
                want[7] |= (s.status & sample_status::SATURATED) as u8;
                assert_eq!(again.data, want, "id 0x{id:X}");
                assert_eq!(u32::from(again.id), id);
            }
            Ok(Decoded::Train { report, seq }) => {
                train += 1;
                let again = codec.encode_train(&report, seq).unwrap();
                assert_eq!(again.data, data[..8], "id 0x{id:X}");
            }
            Err(e) => {
                rejected += 1;
                // Every error names the frame: the message carries the DLC.
                assert!(e.to_string().contains(&format!("DLC {len}")), "{e}");
            }
        }
    }
    assert_eq!(accel + train + rejected, FUZZ_FRAMES);
    assert!(
        accel > 100_000 && train > 50_000 && rejected > 100_000,
        "{accel} {train} {rejected}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn accel_round_trips_within_half_a_count(
        node in 0u32..256, seq in 0u32..256, status in 0u32..8,
        a in prop::array::uniform3(-3276.6f32..3276.6),
    ) {
        let c = codec();
        let s = AccelSample { t_ns: 7, sensor_id: node, seq, accel_gal: a, status };
        let f = c.encode_accel(&s).unwrap();
        let Decoded::Accel(back) = c.decode(u32::from(f.id), &f.data, 7).unwrap() else {
            panic!("not a sample");
        };
        prop_assert_eq!((back.sensor_id, back.seq, back.t_ns), (node, seq, 7));
        for (got, want) in back.accel_gal.iter().zip(a) {
            prop_assert!((got - want).abs() <= 0.05 + 1e-3, "{} vs {}", got, want);
        }
        // Only the exact limits are flagged; values inside them keep the sender's status.
        let at_limit = f.data[..6].chunks(2).any(|b| matches!(i16::from_le_bytes([b[0], b[1]]), i16::MIN | i16::MAX));
        let sat = if at_limit { sample_status::SATURATED } else { 0 };
        prop_assert_eq!(back.status, status | sat);
    }

    #[test]
    fn train_round_trips_within_half_a_count(id: u32, speed in 0f32..655.3, flags in 0u32..8, seq: u8) {
        let c = codec();
        let r = TrainReport { t_ns: 1, position_m: 0.0, train_id: id, speed_kmh: speed, flags };
        let f = c.encode_train(&r, seq).unwrap();
        let Decoded::Train { report, seq: s } = c.decode(u32::from(f.id), &f.data, 1).unwrap() else {
            panic!("not a train report");
        };
        prop_assert_eq!((report.train_id, report.flags, s), (id, flags, seq));
        prop_assert!((report.speed_kmh - speed).abs() <= 0.005 + 1e-3);
    }

    #[test]
    fn wrong_lengths_on_our_ids_are_refused(id in prop_oneof![0x200u32..0x300, Just(0x300)], len in 0usize..16) {
        prop_assume!(len != 8);
        let data = vec![0xA5; len];
        prop_assert_eq!(codec().decode(id, &data, 0), Err(DecodeError::WrongDlc { id, dlc: len, expected: 8 }));
    }

    #[test]
    fn candump_parser_never_panics(line in "\\PC{0,60}") {
        let _ = parse_candump_line(&line);
    }

    #[test]
    fn candump_parser_never_panics_on_near_misses(
        sec in 0u64..2_000_000_000, frac in "[0-9]{0,10}", iface in "[a-z0-9]{1,8}",
        id in "[0-9A-Fa-fRr#]{0,9}", data in "[0-9A-Fa-fRr#G]{0,20}",
    ) {
        let _ = parse_candump_line(&format!("({sec}.{frac}) {iface} {id}#{data}"));
    }

    #[test]
    fn candump_lines_round_trip(t_us in 0u64..4_000_000_000_000_000, id in 0u16..0x800, data: [u8; 8]) {
        let frame = RawFrame { id, data };
        let line = format_candump_line(t_us * 1000, "can0", &frame);
        let back = parse_candump_line(&line).unwrap();
        prop_assert_eq!((back.t_ns, back.iface, back.can_id, back.payload()), (t_us * 1000, "can0", u32::from(id), &data[..]));
    }
}
