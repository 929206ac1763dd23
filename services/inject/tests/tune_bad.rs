//! `tune-bad` against a stand-in control that runs the real flight core (`Pipeline`) on what
//! arrives on `control/tune` and publishes its answers on `control/tune_result`: every command
//! is rejected, and the report names each acknowledgement. A control that accepted them would
//! be reported.

mod common;

use common::*;
use quadpipe_inject::{Fault, Injection};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{TuneCommand, TuneResult};
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns};
use quadpipe_shared::{Inputs, Pipeline};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;

/// Control cycling every `period_ns`: tune commands in, an answer to each out. `accept_all`
/// fakes a broken control that reports every command applied.
struct StandInControl {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Vec<TuneCommand>>>,
}

impl StandInControl {
    fn start(instance: &str, accept_all: bool) -> Self {
        Self::cycling(instance, accept_all, MS)
    }

    fn cycling(instance: &str, accept_all: bool, period_ns: u64) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = mpsc::channel();
        let thread = {
            let (stop, instance) = (Arc::clone(&stop), instance.to_string());
            std::thread::spawn(move || {
                let cfg = config();
                let mut pipeline = Pipeline::new(&cfg);
                let bus = Bus::open(&instance, "fake-control").expect("bus");
                let tune = bus.subscriber(&ipc::TUNE).expect("tune subscriber");
                let answers = bus.publisher(&ipc::TUNE_RESULT).expect("tune answer publisher");
                tx.send(()).expect("ready");
                let mut received = Vec::new();
                let mut buf = [TuneCommand::default(); 8];
                let end = monotonic_ns() + PATIENCE.as_nanos() as u64;
                let mut next = monotonic_ns();
                while !stop.load(Ordering::Relaxed) && next < end {
                    sleep_until_ns(next);
                    next += period_ns;
                    let (n, _) = ipc::drain(&tune, &mut buf, 64);
                    received.extend_from_slice(&buf[..n]);
                    pipeline.step(next, &Inputs { tune: &buf[..n], ..Inputs::default() });
                    for answer in pipeline.tune_answers().as_slice() {
                        let mut answer = *answer;
                        if accept_all {
                            answer.result = TuneResult::Applied as u8;
                        }
                        ipc::publish(&answers, &answer).expect("publish tune answer");
                    }
                }
                received
            })
        };
        rx.recv_timeout(PATIENCE).expect("stand-in control ready");
        Self { stop, thread: Some(thread) }
    }

    fn stop(mut self) -> Vec<TuneCommand> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or_else(Vec::new, |t| t.join().expect("stand-in control"))
    }
}

impl Drop for StandInControl {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn tune_bad_sends_nan_huge_and_inverted_limits_on_every_axis_and_all_are_rejected() {
    let inst = instance("tune");
    let _residue = Residue(inst.clone());
    let control = StandInControl::start(&inst, false);
    // 24 slots: each bad kind on each axis twice, so that slots skipped while the host stalls
    // the injector (its schedule skips a slot it is late for, and counts it) leave every
    // combination sent at least once.
    let injection = Injection { rate_hz: Some(40.0), for_s: 0.6, ..Injection::new(Fault::TuneBad) };
    let report = run(&inst, &injection);
    let received = control.stop();

    assert_eq!(report.published + report.skipped, 24, "{report:?}");
    assert!(report.published >= 12, "most slots sent: {report:?}");
    assert_eq!(received.len() as u64, report.published, "control got every command");
    let mut axes_by_kind = [[false; 4]; 3];
    for c in &received {
        assert_eq!(c.request_id, c.seq);
        let kind = if c.fields == TuneCommand::KP && c.kp.is_nan() {
            0
        } else if c.fields == TuneCommand::KP && c.kp >= 1e9 {
            1
        } else if c.fields == TuneCommand::MIN | TuneCommand::MAX && c.min_us > c.max_us {
            2
        } else {
            panic!("not a bad tune command: {c:?}")
        };
        axes_by_kind[kind][c.axis as usize] = true;
    }
    assert_eq!(axes_by_kind, [[true; 4]; 3], "each bad kind on each axis");

    assert_eq!(report.tune_unacknowledged, 0, "{report:?}");
    assert_eq!(report.tune_acks.len() as u64, report.published);
    let ids: Vec<u64> = received.iter().map(|c| c.request_id).collect();
    for ack in &report.tune_acks {
        assert!(ids.contains(&ack.request_id), "ack for a request that was sent");
        assert!(ack.rejected, "{ack:?}");
        let expected = match ack.sent.as_str() {
            "kp_nan" => "rejected_not_finite",
            "kp_huge" => "rejected_out_of_bounds",
            _ => "rejected_min_above_max",
        };
        assert_eq!(ack.result, expected, "{ack:?}");
    }
    assert!(report.ok(), "{:?}", report.problems);
}

#[test]
fn a_control_that_applies_a_bad_tune_is_reported_as_a_problem() {
    let inst = instance("tuneacc");
    let _residue = Residue(inst.clone());
    let control = StandInControl::start(&inst, true);
    let injection = Injection { rate_hz: Some(40.0), for_s: 0.1, ..Injection::new(Fault::TuneBad) };
    let report = run(&inst, &injection);
    control.stop();
    assert_eq!(report.published, 4);
    assert!(!report.ok());
    assert_eq!(report.problems.len(), 4, "{:?}", report.problems);
    assert!(report.problems[0].contains("was not rejected: applied"), "{}", report.problems[0]);
}

#[test]
fn tune_bad_without_control_reports_every_command_unacknowledged() {
    let inst = instance("tunenoc");
    let _residue = Residue(inst.clone());
    let t0 = monotonic_ns();
    let report = run(&inst, &Injection { rate_hz: Some(100.0), for_s: 0.05, ..Injection::new(Fault::TuneBad) });
    assert_eq!((report.published, report.tune_unacknowledged), (5, 5), "{report:?}");
    assert!(report.tune_acks.is_empty());
    assert!(!report.ok(), "nothing answered is a problem");
    assert!(report.problems[0].contains("5 of 5 tune commands got no answer from control"), "{:?}", report.problems);
    assert!(monotonic_ns() - t0 < 1_500_000_000, "the wait for acknowledgements is bounded");
}

#[test]
fn several_commands_in_one_control_cycle_are_each_answered() {
    let inst = instance("tuneburst");
    let _residue = Residue(inst.clone());
    // Control's 100 Hz: at 400 Hz, four commands a cycle (of the eight a cycle takes).
    let control = StandInControl::cycling(&inst, false, 10 * MS);
    let injection = Injection { rate_hz: Some(400.0), for_s: 0.05, ..Injection::new(Fault::TuneBad) };
    let report = run(&inst, &injection);
    let received = control.stop();
    assert_eq!(received.len() as u64, report.published, "control got every command");
    assert!(report.published >= 10, "{report:?}");
    assert_eq!(report.tune_unacknowledged, 0, "{report:?}");
    assert_eq!(report.tune_acks.len() as u64, report.published, "{report:?}");
    assert!(report.ok(), "{:?}", report.problems);
}
