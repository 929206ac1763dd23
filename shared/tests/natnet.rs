//! NatNet 4.1 frame-of-data codec: hand-built frames, round trips, hostile datagrams and the
//! Y-up to Z-up conversion.

use proptest::prelude::*;
use quadpipe_shared::proto::natnet::{
    encode_frame, encoded_len, motive_to_world, parse_frame, world_to_motive, FrameSuffix, NatNetError, RigidBody,
    Section, MAX_RIGID_BODIES, NAT_FRAMEOFDATA,
};
use std::f32::consts::FRAC_1_SQRT_2;

/// Little-endian byte builder, written against the documented layout and independent of the
/// encoder.
#[derive(Default)]
struct Bytes(Vec<u8>);

impl Bytes {
    fn u16(&mut self, v: u16) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn i16(&mut self, v: i16) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn i32(&mut self, v: i32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u64(&mut self, v: u64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn f32(&mut self, v: f32) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn raw(&mut self, v: &[u8]) -> &mut Self {
        self.0.extend_from_slice(v);
        self
    }
    /// A 4.1 section: element count, byte count, then the bytes.
    fn section(&mut self, count: i32, body: &Bytes) -> &mut Self {
        self.i32(count).i32(body.0.len() as i32).raw(&body.0)
    }
    fn body(&mut self, id: i32, pos: [f32; 3], quat: [f32; 4], err: f32, params: i16) -> &mut Self {
        self.i32(id);
        for v in pos.iter().chain(quat.iter()) {
            self.f32(*v);
        }
        self.f32(err).i16(params)
    }
}

/// Wraps a payload in the NatNet header.
fn datagram(payload: &[u8]) -> Vec<u8> {
    let mut b = Bytes::default();
    b.u16(7).u16(payload.len() as u16).raw(payload);
    b.0
}

fn suffix_bytes(b: &mut Bytes) {
    b.u32(0x0102_0304) // timecode
        .u32(5) // subframe
        .f64(12.5) // timestamp
        .u64(1000) // mid-exposure
        .u64(1100) // data received
        .u64(1200) // transmit
        .u32(7) // precision seconds
        .u32(8) // precision fraction
        .i16(0x02) // params: models changed
        .i32(0); // end of data
}

fn expected_suffix() -> FrameSuffix {
    FrameSuffix {
        timecode: 0x0102_0304,
        timecode_subframe: 5,
        timestamp_s: 12.5,
        camera_mid_exposure_ticks: 1000,
        camera_data_received_ticks: 1100,
        transmit_ticks: 1200,
        precision_timestamp_secs: 7,
        precision_timestamp_frac_secs: 8,
        params: 0x02,
    }
}

/// A frame as Motive 4.1 sends it, with every section populated, written out by hand.
/// Returns the datagram and the offsets (within the datagram) of each section's count field.
fn hand_built_frame() -> (Vec<u8>, Vec<(Section, usize)>) {
    let mut p = Bytes::default();
    let mut offsets = Vec::new();
    let mark = |p: &Bytes, s: Section, o: &mut Vec<(Section, usize)>| o.push((s, p.0.len() + 4));
    p.i32(4242); // frame number

    let mut sets = Bytes::default();
    sets.raw(b"all\0").i32(2);
    sets.f32(0.1).f32(0.2).f32(0.3).f32(0.4).f32(0.5).f32(0.6);
    mark(&p, Section::MarkerSets, &mut offsets);
    p.section(1, &sets);

    let mut other = Bytes::default();
    other.f32(1.0).f32(2.0).f32(3.0);
    mark(&p, Section::LegacyOtherMarkers, &mut offsets);
    p.section(1, &other);

    let mut bodies = Bytes::default();
    bodies.body(1, [0.5, 1.0, -0.25], [0.0, 0.0, 0.0, 1.0], 0.0005, 0x01);
    bodies.body(7, [-1.5, 0.75, 2.0], [0.0, FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2], 0.001, 0x00);
    mark(&p, Section::RigidBodies, &mut offsets);
    p.section(2, &bodies);

    let mut skeletons = Bytes::default();
    skeletons.i32(3).i32(1);
    skeletons.body(65537, [0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.0, 0x01);
    mark(&p, Section::Skeletons, &mut offsets);
    p.section(1, &skeletons);

    let mut assets = Bytes::default();
    assets.i32(5).i32(0).i32(1); // id, no bodies, one marker
    assets.i32(9).f32(0.0).f32(0.0).f32(0.0).f32(0.014).i16(0).f32(0.0002);
    mark(&p, Section::Assets, &mut offsets);
    p.section(1, &assets);

    let mut labeled = Bytes::default();
    labeled.i32(0x0001_0002).f32(1.0).f32(1.0).f32(1.0);
    labeled.f32(0.014).i16(0x08).f32(0.0001);
    mark(&p, Section::LabeledMarkers, &mut offsets);
    p.section(1, &labeled);

    let mut plates = Bytes::default();
    plates.i32(1).i32(1).i32(2).f32(10.0).f32(11.0); // id, one channel, two frames
    mark(&p, Section::ForcePlates, &mut offsets);
    p.section(1, &plates);

    mark(&p, Section::Devices, &mut offsets);
    p.section(0, &Bytes::default());

    suffix_bytes(&mut p);
    (datagram(&p.0), offsets)
}

fn expected_bodies() -> [RigidBody; 2] {
    [
        RigidBody {
            id: 1,
            position: [0.5, 1.0, -0.25],
            orientation: [0.0, 0.0, 0.0, 1.0],
            mean_error: 0.0005,
            tracking_valid: true,
        },
        RigidBody {
            id: 7,
            position: [-1.5, 0.75, 2.0],
            orientation: [0.0, FRAC_1_SQRT_2, 0.0, FRAC_1_SQRT_2],
            mean_error: 0.001,
            tracking_valid: false,
        },
    ]
}

#[test]
fn hand_built_frame_parses_to_its_rigid_bodies_and_suffix() {
    let (bytes, _) = hand_built_frame();
    let frame = parse_frame(&bytes).expect("valid frame");
    assert_eq!(frame.frame_number, 4242);
    assert_eq!(frame.rigid_bodies(), &expected_bodies());
    assert_eq!(frame.rigid_bodies_on_wire, 2);
    assert_eq!(frame.rigid_body(7).map(|b| b.id), Some(7));
    assert!(frame.rigid_body(3).is_none());
    let suffix = frame.suffix.expect("suffix");
    assert_eq!(suffix, expected_suffix());
    assert!(suffix.tracked_models_changed());
    assert!(!suffix.is_recording());
}

#[test]
fn encoder_writes_the_documented_layout_byte_for_byte() {
    let bodies = expected_bodies();
    let mut p = Bytes::default();
    p.i32(99);
    p.i32(0).i32(0); // marker sets
    p.i32(0).i32(0); // legacy other markers
    p.i32(2).i32(76);
    for b in &bodies {
        let params = if b.tracking_valid { 1 } else { 0 };
        p.body(b.id, b.position, b.orientation, b.mean_error, params);
    }
    for _ in 0..5 {
        p.i32(0).i32(0); // skeletons, assets, labeled markers, force plates, devices
    }
    suffix_bytes(&mut p);
    let expected = datagram(&p.0);

    let mut out = [0u8; 512];
    let n = encode_frame(99, &bodies, &expected_suffix(), &mut out).expect("encode");
    assert_eq!(n, expected.len());
    assert_eq!(n, encoded_len(2));
    assert_eq!(&out[..n], &expected[..]);
    assert_eq!(u16::from_le_bytes([out[0], out[1]]), NAT_FRAMEOFDATA);
}

#[test]
fn every_truncated_prefix_is_an_error() {
    let (bytes, _) = hand_built_frame();
    for n in 0..bytes.len() {
        assert!(parse_frame(&bytes[..n]).is_err(), "prefix of {n} bytes parsed");
    }
    assert!(parse_frame(&bytes).is_ok());
}

#[test]
fn every_truncated_prefix_with_a_matching_size_field_fails_cleanly() {
    // The payload size is patched to each prefix, so the cut is met inside the sections.
    let (bytes, offsets) = hand_built_frame();
    let rigid_end = offsets.iter().find(|(s, _)| *s == Section::Skeletons).map(|(_, o)| *o).expect("skeleton offset");
    for n in 4..bytes.len() {
        let mut cut = bytes[..n].to_vec();
        cut[2..4].copy_from_slice(&((n - 4) as u16).to_le_bytes());
        match parse_frame(&cut) {
            Err(_) => assert!(n < rigid_end, "cut at {n} after the rigid bodies"),
            Ok(frame) => {
                assert!(n >= rigid_end, "cut at {n} inside the rigid bodies parsed");
                assert!(frame.suffix.is_err(), "cut at {n} gave a suffix");
                assert_eq!(frame.rigid_bodies(), &expected_bodies());
            }
        }
    }
}

#[test]
fn datagram_longer_than_its_payload_ignores_the_tail() {
    let (mut bytes, _) = hand_built_frame();
    bytes.extend_from_slice(&[0xAB; 17]);
    let frame = parse_frame(&bytes).expect("valid frame");
    assert_eq!(frame.rigid_bodies(), &expected_bodies());
    assert!(frame.suffix.is_ok());
}

#[test]
fn payload_size_larger_than_the_datagram_is_an_error() {
    let (mut bytes, _) = hand_built_frame();
    let declared = (bytes.len() - 4 + 1) as u16;
    bytes[2..4].copy_from_slice(&declared.to_le_bytes());
    assert_eq!(
        parse_frame(&bytes),
        Err(NatNetError::PayloadTruncated { declared: declared as usize, available: bytes.len() - 4 })
    );
}

#[test]
fn other_message_ids_are_rejected() {
    let (mut bytes, _) = hand_built_frame();
    bytes[0] = 5; // NAT_MODELDEF
    assert_eq!(parse_frame(&bytes), Err(NatNetError::NotFrameOfData { id: 5 }));
}

#[test]
fn hostile_counts_and_sizes_error_out_cleanly() {
    let (bytes, offsets) = hand_built_frame();
    let hostile: [i32; 5] = [i32::MIN, i32::MAX, -1, 1 << 30, 0x0FFF_FFFF];
    for &(section, offset) in &offsets {
        for field in [offset, offset + 4] {
            for value in hostile {
                let mut b = bytes.clone();
                b[field..field + 4].copy_from_slice(&value.to_le_bytes());
                let before_tail =
                    matches!(section, Section::MarkerSets | Section::LegacyOtherMarkers | Section::RigidBodies);
                match parse_frame(&b) {
                    Err(_) => assert!(before_tail, "{section:?} {value} failed the whole frame"),
                    Ok(frame) => {
                        assert!(!before_tail, "{section:?} {value} at {field} parsed");
                        assert!(frame.suffix.is_err(), "{section:?} {value} gave a suffix");
                    }
                }
            }
        }
    }
}

#[test]
fn rigid_body_byte_count_must_match_its_count() {
    let (mut bytes, offsets) = hand_built_frame();
    let (_, offset) = offsets[2];
    bytes[offset + 4..offset + 8].copy_from_slice(&77i32.to_le_bytes());
    assert_eq!(
        parse_frame(&bytes),
        Err(NatNetError::BadSectionSize { section: Section::RigidBodies, count: 2, size: 77 })
    );
}

#[test]
fn more_bodies_than_the_frame_holds_keeps_the_first_and_counts_all() {
    let bodies: Vec<RigidBody> = (0..40)
        .map(|i| RigidBody {
            id: i,
            position: [i as f32, 0.0, 0.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
            mean_error: 0.0,
            tracking_valid: i % 2 == 0,
        })
        .collect();
    let mut out = vec![0u8; encoded_len(bodies.len())];
    let n = encode_frame(1, &bodies, &FrameSuffix::default(), &mut out).expect("encode");
    let frame = parse_frame(&out[..n]).expect("parse");
    assert_eq!(frame.rigid_bodies(), &bodies[..MAX_RIGID_BODIES]);
    assert_eq!(frame.rigid_bodies_on_wire, 40);
    assert_eq!(frame.suffix, Ok(FrameSuffix::default()));
}

#[test]
fn encoder_reports_small_buffers_and_oversized_payloads() {
    let bodies = expected_bodies();
    let mut small = [0u8; 100];
    assert_eq!(
        encode_frame(1, &bodies, &FrameSuffix::default(), &mut small),
        Err(NatNetError::BufferTooSmall { needed: encoded_len(2), available: 100 })
    );
    let many = vec![RigidBody::default(); 1800];
    let mut big = vec![0u8; encoded_len(many.len())];
    assert!(matches!(
        encode_frame(1, &many, &FrameSuffix::default(), &mut big),
        Err(NatNetError::PayloadTooLarge { .. })
    ));
}

fn finite() -> impl Strategy<Value = f32> {
    -1.0e4f32..1.0e4f32
}

prop_compose! {
    fn rigid_body()(
        id in any::<i32>(),
        position in [finite(), finite(), finite()],
        orientation in [finite(), finite(), finite(), finite()],
        mean_error in 0.0f32..1.0,
        tracking_valid in any::<bool>(),
    ) -> RigidBody {
        RigidBody { id, position, orientation, mean_error, tracking_valid }
    }
}

prop_compose! {
    fn frame_suffix()(
        timecode in any::<u32>(),
        timecode_subframe in any::<u32>(),
        timestamp_s in 0.0f64..1.0e7,
        ticks in any::<[u64; 3]>(),
        precision in any::<[u32; 2]>(),
        params in any::<u16>(),
    ) -> FrameSuffix {
        FrameSuffix {
            timecode,
            timecode_subframe,
            timestamp_s,
            camera_mid_exposure_ticks: ticks[0],
            camera_data_received_ticks: ticks[1],
            transmit_ticks: ticks[2],
            precision_timestamp_secs: precision[0],
            precision_timestamp_frac_secs: precision[1],
            params,
        }
    }
}

proptest! {
    #[test]
    fn decode_of_encode_is_identity(
        frame_number in any::<i32>(),
        bodies in proptest::collection::vec(rigid_body(), 0..=MAX_RIGID_BODIES),
        suffix in frame_suffix(),
    ) {
        let mut out = [0u8; 2048];
        let n = encode_frame(frame_number, &bodies, &suffix, &mut out).unwrap();
        let frame = parse_frame(&out[..n]).unwrap();
        prop_assert_eq!(frame.frame_number, frame_number);
        prop_assert_eq!(frame.rigid_bodies(), &bodies[..]);
        prop_assert_eq!(frame.suffix, Ok(suffix));
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let _ = parse_frame(&bytes);
    }

    #[test]
    fn random_payloads_behind_a_consistent_header_never_panic(
        payload in proptest::collection::vec(any::<u8>(), 0..2048),
    ) {
        let _ = parse_frame(&datagram(&payload));
    }

    #[test]
    fn mutated_valid_frames_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
    ) {
        let (mut bytes, _) = hand_built_frame();
        let len = bytes.len();
        for (at, value) in edits {
            bytes[at % len] = value;
        }
        if let Ok(frame) = parse_frame(&bytes) {
            prop_assert!(frame.rigid_bodies().len() <= MAX_RIGID_BODIES);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]
    #[test]
    fn large_random_datagrams_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 60_000..70_000),
    ) {
        let _ = parse_frame(&bytes);
        let mut framed = bytes.clone();
        framed[0..2].copy_from_slice(&7u16.to_le_bytes());
        let _ = parse_frame(&framed);
    }
}

// ---- Y-up (Motive) to Z-up (world) conversion ----

fn close(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
}

/// Rotates `v` by the unit quaternion `q` (x, y, z, w).
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let u = [x, y, z];
    let cross =
        |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [0, 1, 2].map(|i| v[i] + w * t[i] + ut[i])
}

#[test]
fn y_up_point_maps_to_z_up() {
    let (p, q) = motive_to_world([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0], true);
    assert_eq!(p, [1.0, -3.0, 2.0]);
    assert_eq!(q, [0.0, 0.0, 0.0, 1.0]);
    // Motive's up (+y) is the world's up (+z).
    let (up, _) = motive_to_world([0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], true);
    assert_eq!(up, [0.0, 0.0, 1.0]);
}

#[test]
fn z_up_streams_pass_through() {
    let (p, q) = motive_to_world([1.0, 2.0, 3.0], [0.1, 0.2, 0.3, 0.9], false);
    assert_eq!(p, [1.0, 2.0, 3.0]);
    assert_eq!(q, [0.1f32 as f64, 0.2f32 as f64, 0.3f32 as f64, 0.9f32 as f64]);
}

#[test]
fn yaw_about_motive_up_is_yaw_about_world_z() {
    let half = 0.25f64 * std::f64::consts::FRAC_PI_2; // 45° yaw
    let q_m = [0.0, half.sin() as f32, 0.0, half.cos() as f32];
    let (_, q_w) = motive_to_world([0.0; 3], q_m, true);
    assert!(close(&q_w, &[0.0, 0.0, half.sin(), half.cos()]), "{q_w:?}");
}

#[test]
fn pitched_body_keeps_its_attitude_across_frames() {
    // Body pitched nose-down 30° about Motive's z axis (horizontal, towards the viewer).
    let half = (30.0f64).to_radians() / 2.0;
    let q_m = [0.0, 0.0, -half.sin() as f32, half.cos() as f32];
    let (_, q_w) = motive_to_world([0.0; 3], q_m, true);
    // Motive z is world −y, so this is +30° about world y: nose (+x) pitched down.
    assert!(close(&q_w, &[0.0, half.sin(), 0.0, half.cos()]), "{q_w:?}");
    let nose = rotate(q_w, [1.0, 0.0, 0.0]);
    let s = (30.0f64).to_radians();
    assert!(close(&nose, &[s.cos(), 0.0, -s.sin()]), "{nose:?}");
}

proptest! {
    #[test]
    fn conversion_commutes_with_rotation(
        axis in [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0],
        angle in -3.1f64..3.1,
        v in [-5.0f64..5.0, -5.0f64..5.0, -5.0f64..5.0],
    ) {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        prop_assume!(n > 1e-3);
        let (s, c) = (angle / 2.0).sin_cos();
        let q_m = [axis[0] / n * s, axis[1] / n * s, axis[2] / n * s, c];
        let q_m32 = q_m.map(|x| x as f32);
        let v32 = v.map(|x| x as f32);
        let (v_w, q_w) = motive_to_world(v32, q_m32, true);
        // Rotating in Motive's frame and converting equals converting and rotating.
        let rotated_m = rotate(q_m32.map(f64::from), v32.map(f64::from)).map(|x| x as f32);
        let (rotated_then_converted, _) = motive_to_world(rotated_m, [0.0, 0.0, 0.0, 1.0], true);
        let converted_then_rotated = rotate(q_w, v_w);
        for i in 0..3 {
            prop_assert!((rotated_then_converted[i] - converted_then_rotated[i]).abs() < 1e-4);
        }
    }

    #[test]
    fn world_to_motive_inverts_motive_to_world(
        p in [finite(), finite(), finite()],
        q in [finite(), finite(), finite(), finite()],
        up_axis_is_y in any::<bool>(),
    ) {
        let (pw, qw) = motive_to_world(p, q, up_axis_is_y);
        prop_assert_eq!(world_to_motive(pw, qw, up_axis_is_y), (p, q));
    }
}

// ---- allocation check: a counting global allocator for this test binary ----

// ---- allocation check: the shared counting allocator for this test binary ----

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;
use quadpipe_shared::alloc_count::allocations_during;

#[test]
fn decode_encode_and_conversion_do_not_allocate() {
    let (bytes, _) = hand_built_frame();
    let bodies = expected_bodies();
    let suffix = expected_suffix();
    let mut out = [0u8; 512];
    let mut ok = true;
    let n = allocations_during(|| {
        ok &= parse_frame(&bytes).is_ok();
        ok &= parse_frame(&bytes[..40]).is_err();
        let len = encode_frame(3, &bodies, &suffix, &mut out).unwrap_or(0);
        ok &= parse_frame(&out[..len]).is_ok();
        let (p, q) = motive_to_world([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0], true);
        ok &= world_to_motive(p, q, true).0 == [1.0, 2.0, 3.0];
    });
    assert!(ok);
    assert_eq!(n, 0, "allocations in the codec");
    // The counter works: a Vec allocates.
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 64]))) > 0);
}
