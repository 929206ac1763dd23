//! The bus master against the emulated XL-320 bus over a real pty.

mod common;

use common::line::{fake_bus, READING};
use common::{eventually, relaxed_servo_config, SimBus};
use quadpipe_servo::{Budget, BusError, Timing};
use quadpipe_shared::proto::xl320::MODEL_NUMBER;
use quadpipe_sim::emulate::servo_bus::FIRMWARE_VERSION;

#[test]
fn scan_finds_the_four_servos_with_their_model() {
    let sim = SimBus::start();
    let mut bus = sim.open(&relaxed_servo_config());
    let mut found = Vec::new();
    let count =
        bus.scan(0..=10, |id, info| found.push((id, info.model_number, info.firmware))).expect("the line works");
    assert_eq!(count, 4);
    assert_eq!(found, (1..=4).map(|id| (id, MODEL_NUMBER, FIRMWARE_VERSION)).collect::<Vec<_>>());
}

#[test]
fn read_of_one_servo_matches_the_world() {
    let sim = SimBus::start();
    let mut bus = sim.open(&relaxed_servo_config());
    let snapshot = bus.read_state(3).expect("servo 3 answers");
    assert_eq!(snapshot.reading.position, sim.positions()[2]);
    assert!(!snapshot.flags.moving, "nothing commanded it to move");
    assert_eq!(snapshot.flags.hardware_error.0, 0);
    assert!(snapshot.reading.load.abs() <= 1023);
}

#[test]
fn a_written_goal_is_read_back_once_the_servo_moved() {
    let sim = SimBus::start();
    let mut bus = sim.open(&relaxed_servo_config());
    let start = bus.read_state(1).expect("servo 1 answers").reading.position;
    let goal = if start > 600 { start - 150 } else { start + 150 };
    bus.set_goal(1, goal).expect("the goal is accepted");
    let moving = bus.read_flags(1, bus.default_budget()).expect("flags");
    assert!(moving.moving, "servo 1 heads for its goal");
    let reached = eventually("servo 1 to reach its goal", || {
        let position = bus.read_state(1).ok()?.reading.position;
        (position == goal).then_some(position)
    });
    assert_eq!(reached, goal);
    assert_eq!(sim.positions()[0], goal);
    let after = bus.read_state(1).expect("servo 1 answers");
    assert!(!after.flags.moving, "at its goal it stops");
}

#[test]
fn an_unplugged_servo_times_out_with_a_clear_error() {
    let sim = SimBus::start();
    // The shipped timing: 3 ms, 1 retry.
    let mut bus = sim.open(&common::config().servo);
    sim.unplug(Some(2));
    let error = bus.ping(3).expect_err("servo 3 is unplugged");
    assert!(matches!(error, BusError::NoReply { id: 3, tries: 2, .. }), "{error:?}");
    assert_eq!(
        bus.describe(&error).to_string(),
        format!("servo 3 did not answer a PING within 3 ms (2 tries) on {}", sim.path)
    );
    let error = bus.read_state(3).expect_err("servo 3 is unplugged");
    assert!(error.to_string().starts_with("servo 3 did not answer a READ of 6 bytes at 37"), "{error}");
    // The others still answer.
    for id in [1, 2, 4] {
        bus.read_state(id).expect("the other servos answer");
    }
    sim.unplug(None);
    bus.read_state(3).expect("plugged back in, servo 3 answers again");
}

#[test]
fn a_sync_read_reports_who_answered() {
    let sim = SimBus::start();
    let mut bus = sim.open(&relaxed_servo_config());
    let mut got = Vec::new();
    let mask = bus
        .sync_read(37, 6, &[1, 2, 3, 4], u64::MAX, |slot, result, data| got.push((slot, result.is_ok(), data.len())))
        .expect("the line works");
    assert_eq!(mask, 0b1111);
    assert_eq!(got.len(), 4);
    sim.unplug(Some(1));
    let mask = bus.sync_read(37, 6, &[1, 2, 3, 4], u64::MAX, |_, _, _| {}).expect("the line works");
    // The emulator stops the chain at the silent servo, as the real bus does.
    assert_eq!(mask, 0b0001);
    let mask = bus.sync_read(37, 6, &[1, 3, 4, 2], u64::MAX, |_, _, _| {}).expect("the line works");
    assert_eq!(mask, 0b0111);
}

#[test]
fn garbage_on_the_line_does_not_stop_correct_reads() {
    let sim = SimBus::start();
    let mut bus = sim.open(&relaxed_servo_config());
    let truth = sim.positions();
    sim.set_noise(true);
    let mut ok = 0;
    let reads = 300;
    for k in 0..reads {
        let id = (k % 4) as u8 + 1;
        if let Ok((reading, _)) = bus.read_reading(id, bus.default_budget()) {
            // The servos are at rest: a read that succeeds must be exactly right.
            assert_eq!(reading.position, truth[usize::from(id - 1)], "servo {id}");
            ok += 1;
        }
    }
    sim.set_noise(false);
    let decoder = bus.decoder_stats();
    let emulator = sim.stats();
    assert!(emulator.noise_bytes > 0, "noise was on the line");
    assert!(
        decoder.garbage_bytes > 0 && bus.stats().retries > 0,
        "the decoder threw garbage away and the bus retried: {decoder:?} {:?}",
        bus.stats()
    );
    assert!(ok * 100 >= reads * 95, "only {ok} of {reads} reads succeeded");
    // After the noise, every read works.
    for id in 1..=4 {
        bus.read_state(id).expect("a quiet line reads cleanly");
    }
}

#[test]
fn a_refused_write_names_the_error() {
    let sim = SimBus::start();
    let mut bus = sim.open(&relaxed_servo_config());
    let budget = Budget::tries(2);
    let error = bus.write(2, 37, &[0, 0], budget).expect_err("present position is read-only");
    assert_eq!(error.to_string(), "servo 2 refused a WRITE at 37: access error (0x07)");
}

#[test]
fn a_reply_is_awaited_for_its_own_time_on_the_wire() {
    // At 57600 baud a 6-byte READ's 17-byte answer takes 2.95 ms on the wire, after the
    // servo's 0.5 ms return delay: more than the shipped 3 ms reply timeout alone.
    let mut servo = common::config().servo.clone();
    servo.baud = 57_600;
    assert_eq!(servo.reply_timeout_ms, 3.0, "the shipped timeout");
    let (mut bus, _) = fake_bus(servo.ids, Timing::from_config(&servo));
    let info = bus.ping(1).expect("servo 1 is found");
    assert_eq!(info.model_number, quadpipe_shared::proto::xl320::MODEL_NUMBER);
    let (reading, _) = bus.read_reading(1, Budget::tries(1)).expect("servo 1's reading arrives");
    assert_eq!(reading.position, u16::from_le_bytes([READING[0], READING[1]]));
    let mut got = 0;
    let mask = bus
        .sync_read(37, 6, &servo.ids, u64::MAX, |_, result, _| got += u32::from(result.is_ok()))
        .expect("the line works");
    assert_eq!((mask, got), (0b1111, 4), "every servo's answer, one after the other");
    assert_eq!(bus.stats().timeouts, 0);
}
