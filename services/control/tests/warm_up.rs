//! The warm-up ahead of the deadline does its stages only while there is time for them: one
//! that would start too close to the deadline is cut, and the cycle does that work itself; the
//! second round (drain, prewrite, rehearse again) waits until `rehearse_us` before the deadline.

mod common;

use quadpipe_shared::ipc;
use quadpipe_shared::msg::PoseSample;
use quadpipe_shared::process::monotonic_ns;

#[test]
fn a_warm_up_without_time_left_is_cut_and_the_cycle_does_its_work() {
    let mut rig = common::Rig::new("ctlwarm");
    let cfg = quadpipe_shared::config::Config::load_default().unwrap();
    let control = &mut rig.control;
    let pose = rig.feed.publisher(&ipc::POSE).unwrap();
    let publish_pose = |seq| {
        let p = PoseSample { stamp_ns: monotonic_ns(), seq, ..PoseSample::default() };
        ipc::publish(&pose, &p).unwrap();
    };

    publish_pose(1);
    let deadline = monotonic_ns();
    control.warm_up(deadline);
    assert_eq!(control.warm_up_stages_cut, 4, "no stage may start at the deadline");
    assert_eq!(control.traffic.inputs[0].received, 0, "the cut warm-up drained the pose");
    control.run_cycle(deadline, monotonic_ns());
    assert_eq!(control.traffic.inputs[0].received, 1, "the cycle drains what the warm-up left");
    assert_eq!(control.traffic.published, [1, 1, 1], "the cycle loans and sends its outputs itself");

    // With 2 ms left every stage runs. This VM now and then stalls a thread for milliseconds,
    // which rightly cuts the stages after the stall; so up to five tries, and one must be whole.
    let rehearse_lead = quadpipe_shared::s_to_ns(cfg.control_loop.rehearse_us * 1e-6);
    let mut tries = 0;
    loop {
        tries += 1;
        let seq = 1 + tries;
        publish_pose(seq);
        let cut_before = control.warm_up_stages_cut;
        let deadline = monotonic_ns() + 2_000_000;
        control.warm_up(deadline);
        assert!(
            monotonic_ns() >= deadline - rehearse_lead,
            "the second round waits until rehearse_us before the deadline"
        );
        if control.warm_up_stages_cut == cut_before {
            assert_eq!(control.traffic.inputs[0].received, seq, "the warm-up drained the new pose");
            break;
        }
        assert!(tries < 5, "a warm-up with time left runs every stage (cut in {tries} of {tries} tries)");
    }
    assert_eq!(control.warm_ups, 1 + tries);

    drop(pose);
    rig.finish();
}
