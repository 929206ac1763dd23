//! Spektrum remote-receiver frames: hand-made words in both resolutions, the µs mapping,
//! round trips through the encoder, and the gap-driven stream synchroniser.

use proptest::prelude::*;
use quadpipe_shared::proto::spektrum::{
    decode_frame, encode_frames, encode_positions, is_plausible, position_to_us, us_to_position, ChannelUpdate,
    RcChannels, Resolution, SpektrumError, SpektrumFrame, SpektrumSync, System, FRAME_LEN, MAX_CHANNELS,
    MIN_INTER_FRAME_GAP_NS,
};

fn update(channel: u8, position: u16, us: u16) -> ChannelUpdate {
    ChannelUpdate { channel, position, us }
}

#[test]
fn decodes_hand_made_2048_words() {
    let bytes = [
        0x03, 0xB2, // 3 fades, DSMX 11 ms
        0x14, 0x00, // channel 2 (elevator), position 1024: 903 + 597 = 1500 µs
        0x00, 0x00, // channel 0 (throttle), position 0: 903 µs
        0x2F, 0xFF, // channel 5 (aux1), position 2047: 903 + 1193.4 = 2096 µs
        0x08, 0x01, // channel 1, position 1: 903 + 0.583 = 904 µs
        0x5B, 0xE8, // channel 11, position 1000: 903 + 583 = 1486 µs
        0xFF, 0xFF, // empty
        0xFF, 0xFF, // empty
    ];
    let frame = decode_frame(&bytes, Resolution::Bits11).expect("valid frame");
    assert_eq!(frame.fades(), 3);
    assert_eq!(frame.system(), Some(System::Dsmx11ms2048));
    assert!(!frame.phase);
    assert_eq!(
        frame.updates(),
        &[update(2, 1024, 1500), update(0, 0, 903), update(5, 2047, 2096), update(1, 1, 904), update(11, 1000, 1486),]
    );
}

#[test]
fn decodes_hand_made_1024_words() {
    let bytes = [
        0x00, 0x01, // DSM2 22 ms 1024
        0x06, 0x00, // channel 1, position 512: 903 + 597 = 1500 µs
        0x13, 0xFF, // channel 4, position 1023: 903 + 1192.8 = 2096 µs
        0x00, 0x00, // channel 0, position 0: 903 µs
        0x0C, 0x64, // channel 3, position 100: 903 + 116.6 = 1020 µs
        0x08, 0x01, // channel 2, position 1: 903 + 1.166 = 904 µs
        0xFF, 0xFF, 0xFF, 0xFF,
    ];
    let frame = decode_frame(&bytes, Resolution::Bits10).expect("valid frame");
    assert_eq!(frame.system(), Some(System::Dsm2_22ms1024));
    assert_eq!(
        frame.updates(),
        &[update(1, 512, 1500), update(4, 1023, 2096), update(0, 0, 903), update(3, 100, 1020), update(2, 1, 904),]
    );
}

#[test]
fn phase_bit_marks_the_second_frame_in_2048_mode() {
    let mut bytes = [0xFFu8; FRAME_LEN];
    bytes[..4].copy_from_slice(&[0x00, 0x12, 0xBC, 0x00]); // phase, channel 7, position 1024
    let frame = decode_frame(&bytes, Resolution::Bits11).expect("valid frame");
    assert!(frame.phase);
    assert_eq!(frame.updates(), &[update(7, 1024, 1500)]);
}

#[test]
fn rejects_bad_lengths_ids_and_duplicates() {
    assert_eq!(decode_frame(&[0u8; 15], Resolution::Bits11), Err(SpektrumError::WrongLength { len: 15 }));
    let mut bad_id = [0xFFu8; FRAME_LEN];
    bad_id[2..4].copy_from_slice(&[0x68, 0x00]); // 2048 mode id 13
    assert_eq!(decode_frame(&bad_id, Resolution::Bits11), Err(SpektrumError::ChannelOutOfRange { word: 0x6800 }));
    bad_id[2..4].copy_from_slice(&[0x30, 0x00]); // 1024 mode id 12
    assert_eq!(decode_frame(&bad_id, Resolution::Bits10), Err(SpektrumError::ChannelOutOfRange { word: 0x3000 }));
    let mut twice = [0xFFu8; FRAME_LEN];
    twice[2..6].copy_from_slice(&[0x14, 0x00, 0x10, 0x10]); // channel 2 twice
    assert_eq!(decode_frame(&twice, Resolution::Bits11), Err(SpektrumError::DuplicateChannel { channel: 2 }));
}

#[test]
fn xplus_words_are_skipped() {
    let mut bytes = [0xFFu8; FRAME_LEN];
    bytes[2..6].copy_from_slice(&[0x60, 0x10, 0x00, 0x20]); // id 12 (X-Plus), then channel 0
    let frame = decode_frame(&bytes, Resolution::Bits11).expect("valid frame");
    assert_eq!(frame.updates(), &[update(0, 32, 922)]);
}

#[test]
fn us_mapping_is_the_spec_line_and_inverts_exactly() {
    for resolution in [Resolution::Bits10, Resolution::Bits11] {
        let max = resolution.max_position();
        assert_eq!(position_to_us(0, resolution), 903);
        assert_eq!(position_to_us(max.div_ceil(2), resolution), 1500);
        assert_eq!(position_to_us(max, resolution), 2096);
        for p in 0..=max {
            let us = position_to_us(p, resolution);
            let back = us_to_position(us, resolution);
            assert_eq!(position_to_us(back, resolution), us, "{resolution:?} {p}");
            if resolution == Resolution::Bits10 {
                assert_eq!(back, p, "1024 mode is one-to-one");
            }
        }
        assert_eq!(us_to_position(0, resolution), 0);
        assert_eq!(us_to_position(u16::MAX, resolution), max);
    }
    assert_eq!(us_to_position(1500, Resolution::Bits11), 1024);
}

#[test]
fn eight_channels_take_two_frames() {
    let us = [1500, 1000, 2000, 1500, 1100, 1900, 1200, 1800];
    let mut out = [[0u8; FRAME_LEN]; 2];
    let n = encode_frames(System::Dsmx11ms2048, 0, &us, &mut out).expect("encode");
    assert_eq!(n, 2);
    assert_eq!(&out[0][..4], &[0x00, 0xB2, 0x04, 0x00]); // channel 0, position 1024
                                                         // Second frame: channel 7 with the phase bit, then six empty words.
    let p7 = us_to_position(1800, Resolution::Bits11);
    let word = 0x8000 | (7 << 11) | p7;
    assert_eq!(&out[1][2..4], &word.to_be_bytes());
    assert!(out[1][4..].iter().all(|&b| b == 0xFF));
    let mut channels = RcChannels::new();
    for frame in &out[..n] {
        channels.apply(&decode_frame(frame, Resolution::Bits11).expect("decode"));
    }
    for (i, &v) in us.iter().enumerate() {
        assert_eq!(channels.get(i), Some(v));
    }
    assert_eq!(channels.get(8), None);
    assert_eq!(channels.seen_mask(), 0xFF);
}

#[test]
fn too_many_channels_is_an_error() {
    let mut out = [[0u8; FRAME_LEN]; 2];
    assert_eq!(
        encode_frames(System::Dsmx22ms2048, 0, &[1500; 13], &mut out),
        Err(SpektrumError::TooManyChannels { count: 13 })
    );
}

fn any_system() -> impl Strategy<Value = System> {
    prop_oneof![
        Just(System::Dsm2_22ms1024),
        Just(System::Dsm2_11ms2048),
        Just(System::Dsmx22ms2048),
        Just(System::Dsmx11ms2048),
    ]
}

/// Decodes and accumulates the first `n` of `frames`.
fn decode_all(frames: &[[u8; FRAME_LEN]], system: System) -> RcChannels {
    let mut channels = RcChannels::new();
    for frame in frames {
        let decoded = decode_frame(frame, system.resolution()).expect("decode");
        assert_eq!(decoded.system(), Some(system));
        channels.apply(&decoded);
    }
    channels
}

proptest! {
    #[test]
    fn positions_round_trip(
        system in any_system(),
        fades in any::<u8>(),
        raw in proptest::collection::vec(0u16..2048, 0..=MAX_CHANNELS),
    ) {
        let max = system.resolution().max_position();
        let positions: Vec<u16> = raw.iter().map(|&p| p.min(max)).collect();
        let mut out = [[0u8; FRAME_LEN]; 2];
        let n = encode_positions(system, fades, &positions, &mut out).unwrap();
        prop_assert_eq!(n, if positions.len() > 7 { 2 } else { 1 });
        let mut seen = vec![None; MAX_CHANNELS];
        for frame in &out[..n] {
            let decoded = decode_frame(frame, system.resolution()).unwrap();
            prop_assert_eq!(decoded.fades(), fades);
            for u in decoded.updates() {
                seen[u.channel as usize] = Some(u.position);
            }
        }
        let expected: Vec<Option<u16>> = (0..MAX_CHANNELS).map(|i| positions.get(i).copied()).collect();
        prop_assert_eq!(seen, expected);
    }

    #[test]
    fn us_round_trip_quantised_to_the_wire(
        system in any_system(),
        raw in proptest::collection::vec(0u16..2048, 1..=MAX_CHANNELS),
    ) {
        let resolution = system.resolution();
        let us: Vec<u16> = raw
            .iter()
            .map(|&p| position_to_us(p.min(resolution.max_position()), resolution))
            .collect();
        let mut out = [[0u8; FRAME_LEN]; 2];
        let n = encode_frames(system, 0, &us, &mut out).unwrap();
        let channels = decode_all(&out[..n], system);
        for (i, &v) in us.iter().enumerate() {
            prop_assert_eq!(channels.get(i), Some(v));
        }
    }

    #[test]
    fn random_frames_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..40)) {
        for resolution in [Resolution::Bits10, Resolution::Bits11] {
            if let Ok(frame) = decode_frame(&bytes, resolution) {
                prop_assert!(frame.updates().len() <= 7);
                prop_assert!(frame.updates().iter().all(|u| (u.channel as usize) < MAX_CHANNELS));
            }
        }
    }

    #[test]
    fn sync_never_panics_on_random_bytes_and_gaps(
        stream in proptest::collection::vec((any::<u8>(), any::<bool>(), any::<u32>()), 0..20_000),
    ) {
        let mut sync = SpektrumSync::new(Resolution::Bits11, None);
        let mut timed = SpektrumSync::new(Resolution::Bits10, Some(System::Dsm2_22ms1024));
        let mut now = 0u64;
        for (byte, gap, dt) in stream {
            if gap {
                sync.gap();
            }
            let _ = sync.push(byte);
            now = now.saturating_add(u64::from(dt % 8_000_000));
            if let Some(frame) = timed.push_at(now, byte) {
                prop_assert!(is_plausible(&frame, Some(System::Dsm2_22ms1024)));
            }
        }
    }

    #[test]
    fn sync_recovers_frames_after_garbage(
        garbage in proptest::collection::vec(any::<u8>(), 0..64),
        raw in proptest::collection::vec(0u16..2048, 1..=MAX_CHANNELS),
    ) {
        let positions: Vec<u16> = raw;
        let mut out = [[0u8; FRAME_LEN]; 2];
        let n = encode_positions(System::Dsmx11ms2048, 0, &positions, &mut out).unwrap();
        let mut sync = SpektrumSync::new(Resolution::Bits11, Some(System::Dsmx11ms2048));
        for &b in &garbage {
            let _ = sync.push(b); // no gap seen yet: discarded or rejected
        }
        let mut got: Vec<SpektrumFrame> = Vec::new();
        for frame in &out[..n] {
            sync.gap();
            for &b in frame {
                got.extend(sync.push(b));
            }
        }
        prop_assert_eq!(got.len(), n);
        for (frame, bytes) in got.iter().zip(&out[..n]) {
            prop_assert_eq!(*frame, decode_frame(bytes, Resolution::Bits11).unwrap());
        }
    }
}

fn centred_frame() -> [u8; FRAME_LEN] {
    let mut out = [[0u8; FRAME_LEN]; 2];
    encode_frames(System::Dsmx22ms2048, 0, &[1500; 6], &mut out).expect("encode");
    out[0]
}

#[test]
fn sync_waits_for_a_gap_before_taking_bytes() {
    let frame = centred_frame();
    let mut sync = SpektrumSync::new(Resolution::Bits11, None);
    assert!(frame.iter().all(|&b| sync.push(b).is_none()));
    assert!(!sync.is_synced());
    sync.gap();
    let got: Vec<_> = frame.iter().filter_map(|&b| sync.push(b)).collect();
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].updates().len(), 6);
}

#[test]
fn sync_takes_back_to_back_frames_after_one_gap() {
    let frame = centred_frame();
    let mut sync = SpektrumSync::new(Resolution::Bits11, Some(System::Dsmx22ms2048));
    sync.gap();
    let count = frame.iter().chain(frame.iter()).chain(frame.iter()).filter_map(|&b| sync.push(b)).count();
    assert_eq!(count, 3);
    assert_eq!(sync.frames(), 3);
}

#[test]
fn implausible_frames_drop_sync_until_the_next_gap() {
    let frame = centred_frame();
    let mut sync = SpektrumSync::new(Resolution::Bits11, Some(System::Dsmx11ms2048));
    sync.gap();
    // Wrong system byte for this receiver: rejected, and the next bytes are not trusted.
    assert_eq!(frame.iter().filter_map(|&b| sync.push(b)).count(), 0);
    assert_eq!(sync.rejected(), 1);
    assert!(!sync.is_synced());
    let mut good = frame;
    good[1] = System::Dsmx11ms2048.byte();
    assert_eq!(good.iter().filter_map(|&b| sync.push(b)).count(), 0);
    sync.gap();
    assert_eq!(good.iter().filter_map(|&b| sync.push(b)).count(), 1);
}

#[test]
fn a_gap_inside_a_frame_drops_the_partial_frame() {
    let frame = centred_frame();
    let mut sync = SpektrumSync::new(Resolution::Bits11, None);
    sync.gap();
    for &b in &frame[..9] {
        assert!(sync.push(b).is_none());
    }
    sync.gap();
    assert_eq!(frame.iter().filter_map(|&b| sync.push(b)).count(), 1);
    assert_eq!(sync.rejected(), 1);
}

#[test]
fn push_at_finds_frames_from_byte_times() {
    // 115200 baud: ~87 µs per byte; a frame every 11 ms.
    let frame = centred_frame();
    let mut sync = SpektrumSync::new(Resolution::Bits11, None);
    let mut frames = 0;
    // Start mid-frame: the first partial frame must not be taken.
    let mut t = 0u64;
    for &b in &frame[5..] {
        assert!(sync.push_at(t, b).is_none());
        t += 86_800;
    }
    for k in 0..5u64 {
        let start = 10_000_000 + k * 11_000_000;
        assert!(start - t >= MIN_INTER_FRAME_GAP_NS);
        for (i, &b) in frame.iter().enumerate() {
            t = start + i as u64 * 86_800;
            frames += usize::from(sync.push_at(t, b).is_some());
        }
    }
    assert_eq!(frames, 5);
}

#[test]
fn plausibility_needs_a_channel_and_the_right_system() {
    let empty = decode_frame(
        &[0x00, 0xB2, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF],
        Resolution::Bits11,
    )
    .expect("decode");
    assert!(!is_plausible(&empty, None));
    let frame = decode_frame(&centred_frame(), Resolution::Bits11).expect("decode");
    assert!(is_plausible(&frame, None));
    assert!(is_plausible(&frame, Some(System::Dsmx22ms2048)));
    assert!(!is_plausible(&frame, Some(System::Dsm2_11ms2048)));
}

// ---- allocation check: a counting global allocator for this test binary ----

// ---- allocation check: the shared counting allocator for this test binary ----

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;
use quadpipe_shared::alloc_count::allocations_during;

#[test]
fn decode_encode_and_sync_do_not_allocate() {
    let mut out = [[0u8; FRAME_LEN]; 2];
    let mut sync = SpektrumSync::new(Resolution::Bits11, Some(System::Dsmx11ms2048));
    let mut channels = RcChannels::new();
    let mut frames = 0;
    let n = allocations_during(|| {
        let count = encode_frames(System::Dsmx11ms2048, 0, &[1500; 10], &mut out).unwrap_or(0);
        for frame in &out[..count] {
            if let Ok(decoded) = decode_frame(frame, Resolution::Bits11) {
                channels.apply(&decoded);
            }
            sync.gap();
            for &b in frame {
                frames += usize::from(sync.push(b).is_some());
            }
        }
    });
    assert_eq!(n, 0, "allocations in the codec");
    assert_eq!(frames, 2);
    assert_eq!(channels.get(9), Some(1500));
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))) > 0);
}

#[test]
fn us_to_position_picks_the_nearest_position_for_any_pulse_width() {
    for resolution in [Resolution::Bits10, Resolution::Bits11] {
        let max = resolution.max_position();
        for us in 850u16..2200 {
            let best = (0..=max).map(|p| position_to_us(p, resolution).abs_diff(us)).min().unwrap_or(u16::MAX);
            let got = position_to_us(us_to_position(us, resolution), resolution).abs_diff(us);
            assert_eq!(got, best, "{resolution:?} {us} µs");
        }
    }
}
