//! The live control cycle allocates nothing of its own: after the first cycle (where iceoryx2
//! sets up its connections), the only heap allocations over many cycles with fresh inputs are
//! iceoryx2's, exactly one per loaned sample (three outputs per cycle; while recording, a
//! cycle record too, and a keyframe once a second).

mod common;

use quadpipe_shared::alloc_count::allocations_during;
use quadpipe_shared::ipc;
use quadpipe_shared::msg::{Event, PoseSample, RcMode, RcSample, ServoStatus};

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;

/// Flies `cycles` cycles of AUTO hover with fresh inputs each; answers the allocations after
/// the first cycle.
fn allocations_in_cycles(rig: &mut common::Rig, cycles: u64) -> u64 {
    let (control, feed) = (&mut rig.control, &rig.feed);
    let (pose, rc, servo) = (
        feed.publisher(&ipc::POSE).unwrap(),
        feed.publisher(&ipc::RC).unwrap(),
        feed.publisher(&ipc::SERVO_STATUS).unwrap(),
    );

    let mut allocations = 0;
    let mut now = quadpipe_shared::process::monotonic_ns();
    for k in 1..=cycles {
        now += 1_000_000;
        let mut p = PoseSample { stamp_ns: now - 100_000, seq: k, ..PoseSample::default() };
        p.bodies[0].tracking_valid = 1;
        p.bodies[0].orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
        p.bodies[0].position_m = [0.01 * (k as f64 * 0.01).sin(), 0.0, 1.0];
        ipc::publish(&pose, &p).unwrap();
        let r = RcSample {
            stamp_ns: now - 100_000,
            seq: k,
            channels_us: [1500; 8],
            mode: RcMode::Auto as u8,
            event: Event::Hover as u8,
            ..RcSample::default()
        };
        ipc::publish(&rc, &r).unwrap();
        let mut s = ServoStatus { stamp_ns: now - 100_000, seq: k, ..ServoStatus::default() };
        s.servos.iter_mut().for_each(|v| {
            v.position = 512;
            v.responding = 1;
        });
        ipc::publish(&servo, &s).unwrap();

        let n = allocations_during(|| {
            control.warm_up(now);
            control.run_cycle(now, now);
        });
        if k > 1 {
            allocations += n;
        }
    }
    assert_eq!(control.pipeline.quad_state(), quadpipe_shared::fsm::QuadState::Hover, "the cycles flew AUTO");
    allocations
}

const CYCLES: u64 = 2000;

#[test]
fn a_control_cycle_allocates_only_iceoryx2_s_one_per_loaned_sample() {
    let mut rig = common::Rig::new("ctlalloc");
    let allocations = allocations_in_cycles(&mut rig, CYCLES);
    let loans = 3 * (CYCLES - 1);
    assert_eq!(allocations, loans, "allocations in {} cycles, against {loans} loaned samples", CYCLES - 1);
    rig.finish();
}

#[test]
fn a_recording_control_cycle_allocates_only_iceoryx2_s_for_its_record_and_keyframes_too() {
    let mut rig = common::Rig::new("ctlallocrec");
    rig.record();
    let allocations = allocations_in_cycles(&mut rig, CYCLES);
    let recording = rig.control.recording.as_ref().unwrap();
    // A keyframe after cycles 999 and 1999 (one a second at 1 kHz), both sent.
    assert_eq!((recording.keyframes, recording.keyframe_errors), (2, 0));
    let loans = 4 * (CYCLES - 1) + 2;
    assert_eq!(allocations, loans, "allocations in {} cycles, against {loans} loaned samples", CYCLES - 1);
    rig.finish();
}
