//! S.BUS frames: hand-derived vectors, the µs mapping, round trips and the stream
//! synchroniser.

use proptest::prelude::*;
use quadpipe_shared::proto::sbus::{
    decode, encode, raw_to_us, us_to_raw, SbusError, SbusFlags, SbusFrame, SbusSync, CHANNELS, END_BYTE, FRAME_LEN,
    RAW_CENTER, RAW_HIGH, RAW_LOW, RAW_MAX, START_BYTE,
};

/// 992 = 0b011_1110_0000; sent LSB first its bits are 0000011111 0. Eleven-bit groups laid
/// end to end, eight channels fill eleven bytes:
///   byte 0 = ch0 b0..b7            = 0000_0111 (LSB first) = 0xE0
///   byte 1 = ch0 b8..b10, ch1 b0..b4 = 110_00000            = 0x03
///   byte 2 = ch1 b5..b10, ch2 b0..b1 = 111110_00            = 0x1F
///   byte 3 = ch2 b2..b9            = 00011111               = 0xF8
///   byte 4 = ch2 b10, ch3 b0..b6   = 0_0000011              = 0xC0
///   byte 5 = ch3 b7..b10, ch4 b0..b3 = 1110_0000            = 0x07
///   byte 6 = ch4 b4..b10, ch5 b0   = 0111110_0              = 0x3E
///   byte 7 = ch5 b1..b8            = 00001111               = 0xF0
///   byte 8 = ch5 b9..b10, ch6 b0..b5 = 10_000001            = 0x81
///   byte 9 = ch6 b6..b10, ch7 b0..b2 = 11110_000            = 0x0F
///   byte 10 = ch7 b3..b10          = 00111110               = 0x7C
/// and channels 8..15 repeat it.
const CENTRE_DATA: [u8; 11] = [0xE0, 0x03, 0x1F, 0xF8, 0xC0, 0x07, 0x3E, 0xF0, 0x81, 0x0F, 0x7C];

fn centre_bytes() -> [u8; FRAME_LEN] {
    let mut b = [0u8; FRAME_LEN];
    b[0] = 0x0F;
    b[1..12].copy_from_slice(&CENTRE_DATA);
    b[12..23].copy_from_slice(&CENTRE_DATA);
    b[23] = 0x00;
    b[24] = 0x00;
    b
}

#[test]
fn all_channels_centred_encode_to_the_hand_derived_bytes() {
    let frame = SbusFrame::default();
    assert_eq!(frame.channels, [992; CHANNELS]);
    assert_eq!(encode(&frame), Ok(centre_bytes()));
    assert_eq!(decode(&centre_bytes()), Ok(frame));
}

#[test]
fn first_channel_high_changes_only_the_first_two_bytes() {
    // 1811 = 0b111_0001_0011: LSB first 11001000 111.
    // byte 0 = 11001000 (LSB first) = 0x13; byte 1 = 111, then ch1 b0..b4 = 00000 → 0x07.
    let mut expected = centre_bytes();
    expected[1] = 0x13;
    expected[2] = 0x07;
    let mut frame = SbusFrame::default();
    frame.channels[0] = 1811;
    assert_eq!(encode(&frame), Ok(expected));
    assert_eq!(decode(&expected), Ok(frame));
}

#[test]
fn last_channel_and_flags() {
    // Channel 16 (index 15) is the top 11 bits of the 22 data bytes: 2047 sets bits 5..7 of
    // byte 21 and all of byte 22.
    let mut frame = SbusFrame::default();
    frame.channels[15] = 2047;
    frame.flags = SbusFlags { ch17: true, ch18: false, frame_lost: true, failsafe: true };
    let bytes = encode(&frame).expect("encode");
    assert_eq!(bytes[22], 0xFF);
    assert_eq!(bytes[21], 0x0F | 0xE0);
    assert_eq!(bytes[23], 0x0D);
    assert_eq!(decode(&bytes), Ok(frame));
}

#[test]
fn flags_byte_bits() {
    for byte in 0..=0x0Fu8 {
        assert_eq!(SbusFlags::from_byte(byte).to_byte(), byte);
    }
    let f = SbusFlags::from_byte(0xF8); // unused high bits are ignored
    assert!(f.failsafe && !f.frame_lost && !f.ch17 && !f.ch18);
}

#[test]
fn decode_checks_length_start_and_end() {
    let good = centre_bytes();
    assert_eq!(decode(&good[..24]), Err(SbusError::WrongLength { len: 24 }));
    let mut bad = good;
    bad[0] = 0x0E;
    assert_eq!(decode(&bad), Err(SbusError::BadStartByte { byte: 0x0E }));
    let mut bad = good;
    bad[24] = 0x04; // an S.BUS2 end byte
    assert_eq!(decode(&bad), Err(SbusError::BadEndByte { byte: 0x04 }));
}

#[test]
fn encode_rejects_values_over_eleven_bits() {
    let mut frame = SbusFrame::default();
    frame.channels[3] = 2048;
    assert_eq!(encode(&frame), Err(SbusError::ValueOutOfRange { channel: 3, value: 2048 }));
}

#[test]
fn us_mapping_is_the_frsky_line_and_inverts_exactly() {
    assert_eq!(raw_to_us(RAW_LOW), 988);
    assert_eq!(raw_to_us(RAW_CENTER), 1500);
    assert_eq!(raw_to_us(RAW_HIGH), 2012);
    assert_eq!(raw_to_us(0), 880);
    assert_eq!(us_to_raw(1500), 992);
    assert_eq!(us_to_raw(0), 0);
    assert_eq!(us_to_raw(u16::MAX), RAW_MAX);
    for raw in 0..=RAW_MAX {
        let us = raw_to_us(raw);
        assert_eq!(raw_to_us(us_to_raw(us)), us, "raw {raw}");
        // Within half a step of the line µs = 1500 + (raw − 992) · 5/8.
        let line = 1500.0 + (raw as f64 - 992.0) * 0.625;
        assert!((us as f64 - line).abs() <= 0.5, "raw {raw}");
    }
    let frame = SbusFrame::from_us(&[1500; CHANNELS], SbusFlags::default());
    assert_eq!(frame, SbusFrame::default());
    assert_eq!(frame.channel_us(0), Some(1500));
    assert_eq!(frame.channel_us(16), None);
}

fn any_frame() -> impl Strategy<Value = SbusFrame> {
    (any::<[u16; CHANNELS]>(), 0u8..16)
        .prop_map(|(raw, flags)| SbusFrame { channels: raw.map(|v| v & RAW_MAX), flags: SbusFlags::from_byte(flags) })
}

fn stream_of(frames: &[SbusFrame]) -> Vec<u8> {
    frames.iter().flat_map(|f| encode(f).expect("encode")).collect()
}

fn sync_all(bytes: &[u8]) -> Vec<SbusFrame> {
    let mut sync = SbusSync::new();
    bytes.iter().filter_map(|&b| sync.push(b)).collect()
}

proptest! {
    #[test]
    fn raw_frames_round_trip(frame in any_frame()) {
        let bytes = encode(&frame).unwrap();
        prop_assert_eq!(bytes[0], START_BYTE);
        prop_assert_eq!(bytes[24], END_BYTE);
        prop_assert_eq!(decode(&bytes).unwrap(), frame);
    }

    #[test]
    fn us_frames_round_trip_quantised_to_the_wire(
        raw in any::<[u16; CHANNELS]>(),
        flags in 0u8..16,
    ) {
        let us = raw.map(|v| raw_to_us(v & RAW_MAX));
        let frame = SbusFrame::from_us(&us, SbusFlags::from_byte(flags));
        let decoded = decode(&encode(&frame).unwrap()).unwrap();
        for (i, &v) in us.iter().enumerate() {
            prop_assert_eq!(decoded.channel_us(i), Some(v));
        }
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..30_000)) {
        let _ = decode(&bytes);
        let mut sync = SbusSync::new();
        for (i, &b) in bytes.iter().enumerate() {
            if i % 997 == 0 {
                sync.gap();
            }
            if let Some(frame) = sync.push(b) {
                prop_assert!(frame.channels.iter().all(|&c| c <= RAW_MAX));
            }
        }
    }

    #[test]
    fn sync_finds_every_frame_after_garbage(
        garbage in proptest::collection::vec(any::<u8>().prop_map(|b| if b == START_BYTE { 0x0E } else { b }), 0..200),
        frames in proptest::collection::vec(any_frame(), 1..10),
    ) {
        let mut bytes = garbage;
        bytes.extend(stream_of(&frames));
        prop_assert_eq!(sync_all(&bytes), frames);
    }
}

#[test]
fn sync_resyncs_past_false_start_bytes() {
    // Garbage with start bytes that are not followed by an end byte 24 bytes later, then a
    // stream of centred frames (whose data itself contains 0x0F bytes).
    let mut bytes = vec![0x0F, 0x01, 0x0F, 0xFF, 0x00, 0x0F, 0x0F, 0x33];
    let frames = vec![SbusFrame::default(); 5];
    bytes.extend(stream_of(&frames));
    assert_eq!(sync_all(&bytes), frames);
}

#[test]
fn sync_recovers_after_a_dropped_byte() {
    let mut frames = vec![SbusFrame::default(); 6];
    frames[4].channels[1] = 1811;
    let mut bytes = stream_of(&frames);
    bytes.remove(FRAME_LEN + 10); // corrupt the second frame
    let got = sync_all(&bytes);
    assert_eq!(got.len(), 5);
    assert_eq!(got[0], frames[0]);
    assert_eq!(&got[1..], &frames[2..]);
}

#[test]
fn gap_drops_a_partial_frame() {
    let bytes = centre_bytes();
    let mut sync = SbusSync::new();
    for &b in &bytes[..12] {
        assert!(sync.push(b).is_none());
    }
    sync.gap();
    assert_eq!(sync.discarded(), 12);
    let got: Vec<_> = bytes.iter().filter_map(|&b| sync.push(b)).collect();
    assert_eq!(got, vec![SbusFrame::default()]);
    assert_eq!(sync.frames(), 1);
}

// ---- allocation check: a counting global allocator for this test binary ----

// ---- allocation check: the shared counting allocator for this test binary ----

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;
use quadpipe_shared::alloc_count::allocations_during;

#[test]
fn decode_encode_and_sync_do_not_allocate() {
    let frame = SbusFrame::from_us(&[1234; CHANNELS], SbusFlags::default());
    let mut sync = SbusSync::new();
    let mut found = 0;
    let n = allocations_during(|| {
        if let Ok(bytes) = encode(&frame) {
            for _ in 0..3 {
                for &b in bytes.iter().chain(&[0x0F, 0x55]) {
                    found += usize::from(sync.push(b).is_some_and(|f| f == frame));
                }
            }
            found += usize::from(decode(&bytes) == Ok(frame));
        }
    });
    assert_eq!(n, 0, "allocations in the codec");
    assert_eq!(found, 4);
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))) > 0);
}

#[test]
fn us_to_raw_picks_the_nearest_raw_value_for_any_pulse_width() {
    for us in 800u16..2300 {
        let best = (0..=RAW_MAX).map(|raw| raw_to_us(raw).abs_diff(us)).min().unwrap_or(u16::MAX);
        assert_eq!(raw_to_us(us_to_raw(us)).abs_diff(us), best, "{us} µs");
    }
}
