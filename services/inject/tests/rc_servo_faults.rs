//! `rc-glitch` and `servo-error` beside fake RC and servo drivers.

mod common;

use common::*;
use quadpipe_inject::{Fault, Injection, OVERLOAD_ERROR_BIT};
use quadpipe_shared::failsafe::gate::servos_healthy;
use quadpipe_shared::ipc;
use quadpipe_shared::msg::{Event, RcMode, RcSample, ServoState, ServoStatus, SERVO_COUNT};
use quadpipe_shared::s_to_ns;

fn real_rc(seq: u64, now: u64) -> RcSample {
    RcSample {
        stamp_ns: now,
        seq,
        channels_us: [1500, 1510, 1490, 1500, 1900, 1100, 1500, 1500],
        mode: RcMode::Auto as u8,
        event: Event::PickPlace as u8,
        ..RcSample::default()
    }
}

fn real_servo(seq: u64, now: u64) -> ServoStatus {
    let state = |i: usize| ServoState { position: 500 + i as u16, load: 10, responding: 1, ..ServoState::default() };
    ServoStatus { stamp_ns: now, seq, servos: [state(0), state(1), state(2), state(3)] }
}

#[test]
fn rc_glitch_flickers_the_mode_switch_on_every_sample_at_50_hz() {
    let inst = instance("rcgl");
    let _residue = Residue(inst.clone());
    let real = FakePublisher::start(&inst, &ipc::RC, 50.0, real_rc);
    let recorder = Recorder::start(&inst, &ipc::RC);
    real.wait_for_more(3);
    let report = run(&inst, &Injection { for_s: 0.3, ..Injection::new(Fault::RcGlitch) });
    let got = recorder.finish();
    let real_id = real.id;
    real.stop();

    let injected = not_from(&got, real_id);
    assert_every_slot(&report, 15, injected.len()); // 50 Hz for 0.3 s
    let samples: Vec<RcSample> = injected.iter().map(|r| r.sample).collect();
    assert_injected_seqs(&samples);
    assert_fresh(&injected, FRESH_NS);
    let modes: Vec<u8> = samples.iter().map(|s| s.mode).collect();
    let expected: Vec<u8> =
        (0..15).map(|k| if k % 2 == 0 { RcMode::Manual as u8 } else { RcMode::Auto as u8 }).collect();
    assert_eq!(modes, expected, "flipped on every sample, starting opposite the real AUTO");
    for s in &samples {
        assert_eq!((s.channels_us, s.event), (real_rc(0, 0).channels_us, Event::PickPlace as u8), "else a copy");
    }
    let span = samples[14].stamp_ns - samples[0].stamp_ns;
    assert!(span.abs_diff(280 * MS) < 20 * MS, "14 periods of 20 ms took {} ms", span / MS);

    // What control sees (real and injected together) never holds a position for the debounce
    // time while the glitch lasts: no mode change can pass.
    let debounce = s_to_ns(failsafe_config().rc_mode_debounce_s);
    let window: Vec<&Received<RcSample>> = got
        .iter()
        .filter(|r| r.received_ns >= injected[0].received_ns && r.received_ns <= injected[14].received_ns)
        .collect();
    let mut held_since = window[0].received_ns;
    for w in window.windows(2) {
        if w[1].sample.mode != w[0].sample.mode {
            held_since = w[1].received_ns;
        }
        assert!(w[1].received_ns - held_since < debounce, "mode held {} ms", (w[1].received_ns - held_since) / MS);
    }
}

#[test]
fn servo_error_sets_the_overload_bit_of_the_chosen_servo_at_100_hz() {
    let inst = instance("serr");
    let _residue = Residue(inst.clone());
    let real = FakePublisher::start(&inst, &ipc::SERVO_STATUS, 100.0, real_servo);
    let recorder = Recorder::start(&inst, &ipc::SERVO_STATUS);
    real.wait_for_more(4);
    let report = run(&inst, &Injection { for_s: 0.2, param: 2, ..Injection::new(Fault::ServoError) });
    let got = recorder.finish();
    let real_id = real.id;
    real.stop();

    let injected = not_from(&got, real_id);
    assert_every_slot(&report, 20, injected.len()); // 100 Hz for 0.2 s
    let samples: Vec<ServoStatus> = injected.iter().map(|r| r.sample).collect();
    assert_injected_seqs(&samples);
    assert_fresh(&injected, FRESH_NS);
    let healthy = real_servo(0, 0);
    for s in &samples {
        assert_eq!(s.servos[2].hardware_error & OVERLOAD_ERROR_BIT, OVERLOAD_ERROR_BIT, "{s:?}");
        for i in (0..SERVO_COUNT).filter(|i| *i != 2) {
            assert_eq!(s.servos[i], healthy.servos[i], "servo {i} untouched");
        }
        assert!(!servos_healthy(s), "the flight core sees a hardware error");
    }
    assert!(got.iter().filter(|r| r.origin == real_id).all(|r| servos_healthy(&r.sample)));
}
