//! Pose faults against a fake motion-capture publisher and a stand-in for control: each
//! publishes what it promises, and the flight core's pose gate rejects every injected sample
//! for the promised reason.

mod common;

use common::*;
use quadpipe_inject::{Fault, InjectError, Injection, STALE_AGE_NS};
use quadpipe_shared::failsafe::PoseGate;
use quadpipe_shared::fault_samples::pose_jump_m;
use quadpipe_shared::ipc;
use quadpipe_shared::msg::{Body, PoseSample, Rejection};
use quadpipe_shared::process::monotonic_ns;
use std::time::{Duration, Instant};

/// A fake mocap at 120 Hz, a recorder, then `injection`; returns the report, the real
/// publisher's id and everything received.
fn inject_beside_mocap(
    suffix: &str,
    injection: &Injection,
) -> (quadpipe_inject::InjectReport, u128, Vec<Received<PoseSample>>) {
    let inst = instance(suffix);
    let _residue = Residue(inst.clone());
    let real = FakePublisher::start(&inst, &ipc::POSE, 120.0, good_pose);
    let recorder = Recorder::start(&inst, &ipc::POSE);
    // Let the stand-in take a few real samples first, as control would have, and a few after.
    real.wait_for_more(6);
    let report = run(&inst, injection);
    real.wait_for_more(3);
    let got = recorder.finish();
    let id = real.id;
    real.stop();
    (report, id, got)
}

/// Runs the flight core's pose gate over what the stand-in received, in order, at the time
/// it received it; returns the verdicts on the injected samples and how many real ones passed.
fn gate_verdicts(got: &[Received<PoseSample>], real: u128) -> (Vec<Result<(), Rejection>>, usize) {
    let mut gate = PoseGate::new(&failsafe_config());
    let mut injected = Vec::new();
    let mut real_accepted = 0;
    for r in got {
        let verdict = gate.check(r.received_ns, &r.sample);
        if r.origin == real {
            real_accepted += usize::from(verdict.is_ok());
        } else {
            injected.push(verdict);
        }
    }
    (injected, real_accepted)
}

fn with(fault: Fault, for_s: f64) -> Injection {
    Injection { for_s, ..Injection::new(fault) }
}

#[test]
fn pose_nan_sends_nan_positions_with_fresh_stamps_at_120_hz_and_the_gate_rejects_them() {
    let (report, real, got) = inject_beside_mocap("nan", &with(Fault::PoseNan, 0.25));
    let injected = not_from(&got, real);
    assert_every_slot(&report, 30, injected.len());
    let samples: Vec<PoseSample> = injected.iter().map(|r| r.sample).collect();
    assert_injected_seqs(&samples);
    assert_fresh(&injected, FRESH_NS);
    for s in &samples {
        assert!(s.body(Body::Quad).position_m.iter().all(|v| v.is_nan()), "{s:?}");
        assert!(s.body(Body::Pickup).position_m.iter().all(|v| v.is_finite()), "only the quad is NaN");
    }
    let span_s = (samples[samples.len() - 1].stamp_ns - samples[0].stamp_ns) as f64 * 1e-9;
    let shortest_s = (29 - report.skipped) as f64 / 120.0;
    assert!(span_s > shortest_s - 0.03 && span_s < 29.0 / 120.0 + 0.03, "30 slots at 120 Hz span {span_s} s");
    let (verdicts, real_accepted) = gate_verdicts(&got, real);
    assert!(verdicts.iter().all(|v| *v == Err(Rejection::PoseNotFinite)), "{verdicts:?}");
    assert!(real_accepted > 10, "the real samples still pass ({real_accepted})");
}

#[test]
fn pose_jump_sends_one_sample_moved_twice_the_jump_limit_and_the_gate_rejects_it_as_a_jump() {
    let (report, real, got) = inject_beside_mocap("jump", &Injection::new(Fault::PoseJump));
    let injected = not_from(&got, real);
    assert_eq!((report.published, injected.len()), (1, 1), "one sample by default: {report:?}");
    let jump = injected[0];
    assert_injected_seqs(&[jump.sample]);
    assert_fresh(&injected, FRESH_NS);
    // The real sample it was copied from: the newest real one received before it.
    let before = got
        .iter()
        .filter(|r| r.origin == real && r.received_ns <= jump.received_ns)
        .max_by_key(|r| r.sample.stamp_ns)
        .expect("a real sample before the jump");
    let (q, b) = (jump.sample.body(Body::Quad).position_m, before.sample.body(Body::Quad).position_m);
    let jump_m = pose_jump_m(&failsafe_config());
    assert!((q[0] - b[0] - jump_m).abs() < 0.01, "moved {} m on x, not {jump_m}", q[0] - b[0]);
    assert_eq!((q[1], q[2]), (b[1], b[2]), "only x moves");
    let (verdicts, _) = gate_verdicts(&got, real);
    assert_eq!(verdicts, [Err(Rejection::PoseJump)]);
}

#[test]
fn pose_jump_at_a_rate_sends_every_sample_moved() {
    let injection = Injection { rate_hz: Some(200.0), ..with(Fault::PoseJump, 0.1) };
    let (report, real, got) = inject_beside_mocap("jumpr", &injection);
    let injected = not_from(&got, real);
    assert_every_slot(&report, 20, injected.len());
    // Faster than the real publisher, some jumps are overtaken by a newer real sample: the
    // gate then rejects them as out of date (frozen) before it looks at the position.
    let (verdicts, _) = gate_verdicts(&got, real);
    let jumps = verdicts.iter().filter(|v| **v == Err(Rejection::PoseJump)).count();
    assert!(verdicts.iter().all(|v| matches!(v, Err(Rejection::PoseJump | Rejection::PoseFrozen))), "{verdicts:?}");
    assert!(jumps * 5 >= verdicts.len() * 4, "most of those sent were judged as jumps: {verdicts:?}");
}

#[test]
fn pose_stale_sends_the_real_pose_stamped_one_second_ago_and_the_gate_rejects_it_as_stale() {
    let (report, real, got) = inject_beside_mocap("stale", &with(Fault::PoseStale, 0.1));
    let injected = not_from(&got, real);
    assert_every_slot(&report, 12, injected.len());
    let samples: Vec<PoseSample> = injected.iter().map(|r| r.sample).collect();
    assert_injected_seqs(&samples);
    for r in &injected {
        let age = r.received_ns - r.sample.stamp_ns;
        assert!((STALE_AGE_NS..STALE_AGE_NS + FRESH_NS).contains(&age), "stamp {age} ns old");
        assert!(r.sample.body(Body::Quad).is_finite(), "a stale sample is otherwise good");
    }
    let (verdicts, _) = gate_verdicts(&got, real);
    assert!(verdicts.iter().all(|v| *v == Err(Rejection::PoseStale)), "{verdicts:?}");
}

#[test]
fn pose_frozen_repeats_real_samples_unchanged_and_the_gate_rejects_them_as_frozen() {
    let (report, real, got) = inject_beside_mocap("frozen", &with(Fault::PoseFrozen, 0.2));
    let injected = not_from(&got, real);
    assert_every_slot(&report, 24, injected.len());
    for r in &injected {
        let original = got
            .iter()
            .find(|o| o.origin == real && o.sample.seq == r.sample.seq)
            .expect("a frozen sample repeats a real one");
        assert_eq!(r.sample, original.sample, "same seq, stamp and values");
        assert!(original.received_ns < r.received_ns, "the original came first");
    }
    let (verdicts, real_accepted) = gate_verdicts(&got, real);
    assert!(verdicts.iter().all(|v| *v == Err(Rejection::PoseFrozen)), "{verdicts:?}");
    assert!(real_accepted > 10);
}

#[test]
fn a_copying_fault_without_a_real_publisher_fails_clearly_within_its_bound() {
    let inst = instance("nopub");
    let _residue = Residue(inst.clone());
    let started = Instant::now();
    let stop = std::sync::atomic::AtomicBool::new(false);
    let err = quadpipe_inject::inject(&inst, &Injection::new(Fault::PoseNan), &stop).expect_err("nothing to copy");
    let waited = started.elapsed();
    assert!(matches!(err, InjectError::NoSample { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("mocap/pose") && msg.contains(&inst), "{msg}");
    assert!(waited >= Duration::from_millis(1900) && waited < Duration::from_secs(4), "waited {waited:?}");
    assert_eq!(err.exit_code(), 1);
}

#[test]
fn the_stop_flag_ends_a_long_injection_early() {
    let inst = instance("stop");
    let _residue = Residue(inst.clone());
    let real = FakePublisher::start(&inst, &ipc::POSE, 120.0, good_pose);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    // Stopped once the first injected sample has arrived.
    let real_id = real.id;
    let setter = StopOnFirst::start(&inst, &ipc::POSE, &stop, move |r: &Received<PoseSample>| r.origin != real_id);
    let t0 = monotonic_ns();
    let report = quadpipe_inject::inject(&inst, &with(Fault::PoseNan, 60.0), &stop).expect("runs");
    let took = monotonic_ns() - t0;
    assert!(setter.saw_it(), "no injected sample reached the stop setter within {PATIENCE:?}");
    real.stop();
    assert!(report.stopped, "{report:?}");
    assert!(took < 1_000_000_000, "stopped after {} ms", took / MS);
    assert!(report.published > 0 && report.published < 120, "{}", report.published);
}
