//! `pose-flood` on its own (timing): 10 kHz of NaN poses, paced on an absolute schedule, all
//! rejected by the pose gate.

mod common;

use common::*;
use quadpipe_inject::{Fault, Injection};
use quadpipe_shared::failsafe::PoseGate;
use quadpipe_shared::ipc;
use quadpipe_shared::msg::{Body, Rejection};

#[test]
fn pose_flood_publishes_nan_poses_at_10_khz_for_its_duration() {
    let inst = instance("flood");
    let _residue = Residue(inst.clone());
    let real = FakePublisher::start(&inst, &ipc::POSE, 120.0, good_pose);
    let recorder = Recorder::start(&inst, &ipc::POSE);
    real.wait_for_more(3);
    let injection = Injection { for_s: 0.2, ..Injection::new(Fault::PoseFlood) };
    assert_eq!(injection.rate(), Some(10_000.0), "10 kHz by default");
    let report = run(&inst, &injection);
    let got = recorder.finish();
    let real_id = real.id;
    real.stop();

    // 2000 slots in 0.2 s; the injector skips the slots it fell more than 5 ms behind on (a
    // loaded machine), and counts them.
    let slots = report.published + report.skipped;
    assert_eq!(slots, 2000, "{report:?}");
    assert!(report.published >= slots / 2, "{report:?}");
    let flood = not_from(&got, real_id);
    let n = flood.len() as u64;
    assert!(n <= report.published && n >= report.published * 9 / 10, "received {n} of {report:?}");
    let first = flood.first().map_or(0, |r| r.sample.stamp_ns);
    let last = flood.last().map_or(0, |r| r.sample.stamp_ns);
    let span_s = (last - first) as f64 * 1e-9;
    assert!((0.18..=0.22).contains(&span_s), "stamps span {span_s} s (expected 0.2 s ± 10 %)");
    // The samples received over their span: the published share of 10 kHz.
    let rate = (n - 1) as f64 / span_s;
    let expected = report.published as f64 / 0.2;
    assert!((rate - expected).abs() <= 0.1 * expected, "rate by stamps {rate} Hz for {report:?}");
    // Paced, not burst: a 10 ms window holds its 100 slots plus at most the 5 ms (50 slots)
    // the injector catches up after being descheduled; unpaced it would be thousands.
    let stamps: Vec<u64> = flood.iter().map(|r| r.sample.stamp_ns).collect();
    for (i, s) in stamps.iter().enumerate() {
        let in_window = stamps[i..].iter().take_while(|t| **t < s + 10 * MS).count();
        assert!(in_window <= 160, "{in_window} samples within 10 ms from stamp {i}");
    }
    let samples: Vec<_> = flood.iter().map(|r| r.sample).collect();
    assert_injected_seqs(&samples);
    assert_fresh(&flood, FRESH_NS);
    assert!(samples.iter().all(|s| s.body(Body::Quad).position_m.iter().all(|v| v.is_nan())));

    let mut gate = PoseGate::new(&failsafe_config());
    for r in &got {
        let verdict = gate.check(r.received_ns, &r.sample);
        if r.origin != real_id {
            assert_eq!(verdict, Err(Rejection::PoseNotFinite));
        }
    }
}
