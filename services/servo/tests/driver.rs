//! The driver against the emulated bus: its cycle on its own, and the whole loop over IPC.

mod common;

use common::line::{fake_bus, Reply};
use common::{eventually, relaxed_servo_config, SimBus, PATIENCE};
use quadpipe_servo::driver::{Driver, DriverEvent, ALERT_DETAIL_UNKNOWN};
use quadpipe_servo::serve::{serve, ServeError, ServeSummary};
use quadpipe_servo::{ServoBus, Timing};
use quadpipe_shared::config::ServoConfig;
use quadpipe_shared::ipc;
use quadpipe_shared::msg::{ServoGoal, ServoState, ServoStatus, SERVO_COUNT};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::proto::dynamixel::{ErrorNumber, StatusError};
use quadpipe_shared::test_support::ReplugPath;
use serialport::TTYPort;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

/// What the events said, as plain data.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Seen {
    Found(usize),
    Lost(usize, String),
    Back(usize),
    HardwareError(usize, u8),
    Other(String),
}

fn record<'a>(log: &'a mut Vec<Seen>, bus_port: &str) -> impl FnMut(DriverEvent<'_>) + 'a {
    let port = bus_port.to_string();
    move |e| {
        log.push(match e {
            DriverEvent::Found { servo, .. } => Seen::Found(servo),
            DriverEvent::Lost { servo, error, .. } => Seen::Lost(servo, format!("{error} on {port}")),
            DriverEvent::Back { servo, .. } => Seen::Back(servo),
            DriverEvent::HardwareError { servo, bits, .. } => Seen::HardwareError(servo, bits),
            other => Seen::Other(format!("{other:?}")),
        })
    }
}

fn goal_moving_away(from: &[ServoState; SERVO_COUNT], by: i32) -> ServoGoal {
    ServoGoal {
        stamp_ns: monotonic_ns(),
        seq: 1,
        goal: std::array::from_fn(|i| {
            let p = i32::from(from[i].position);
            let g = if p > 600 { p - by } else { p + by };
            g.clamp(0, 1023) as u16
        }),
        torque_enable: [1; SERVO_COUNT],
        _pad: [0; 4],
    }
}

struct Cycling {
    driver: Driver,
    bus: ServoBus<TTYPort>,
    period: Duration,
}

impl Cycling {
    fn new(sim: &SimBus, cfg: &ServoConfig, log: &mut Vec<Seen>) -> Self {
        let mut bus = sim.open(cfg);
        let mut driver = Driver::new(cfg);
        let port = sim.path.clone();
        driver.start(&mut bus, &mut record(log, &port)).expect("the line works");
        Self { driver, bus, period: Duration::from_secs_f64(1.0 / cfg.rate_hz) }
    }

    fn cycle(&mut self, goal: Option<&ServoGoal>, log: &mut Vec<Seen>) -> [ServoState; SERVO_COUNT] {
        let deadline = monotonic_ns() + self.period.as_nanos() as u64;
        self.cycle_until(goal, deadline, log)
    }

    fn cycle_until(
        &mut self,
        goal: Option<&ServoGoal>,
        deadline: u64,
        log: &mut Vec<Seen>,
    ) -> [ServoState; SERVO_COUNT] {
        let port = self.bus.port_name().to_string();
        self.driver.cycle(&mut self.bus, goal, deadline, &mut record(log, &port))
    }
}

fn responding(states: &[ServoState; SERVO_COUNT]) -> [u8; SERVO_COUNT] {
    states.map(|s| s.responding)
}

#[test]
fn an_unplugged_servo_does_not_stop_the_others_being_served() {
    let sim = SimBus::start();
    let cfg = relaxed_servo_config();
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    assert_eq!(log, (0..4).map(Seen::Found).collect::<Vec<_>>());
    let first = driver.cycle(None, &mut log);
    assert_eq!(responding(&first), [1, 1, 1, 1]);

    sim.unplug(Some(1));
    let goal = goal_moving_away(&first, 120);
    let mut cycles = 0;
    let last = eventually("the three plugged servos to reach their goals", || {
        cycles += 1;
        let states = driver.cycle(Some(&goal), &mut log);
        assert_eq!(responding(&states), [1, 0, 1, 1], "cycle {cycles}: {log:?}");
        let there = [0, 2, 3].iter().all(|&i| states[i].position == goal.goal[i]);
        there.then_some(states)
    });
    assert_eq!(last[1].position, first[1].position, "servo 1 keeps its last value");
    let lost: Vec<_> = log.iter().filter(|e| matches!(e, Seen::Lost(..))).collect();
    assert_eq!(lost.len(), 1, "one line for one state change: {log:?}");
    let Seen::Lost(1, message) = lost[0] else {
        panic!("servo 1 is the lost one: {log:?}");
    };
    assert_eq!(
        message,
        &format!("servo 2 did not answer a READ of 6 bytes at 37 within 20 ms (3 tries) on {}", sim.path)
    );

    sim.unplug(None);
    eventually("servo 1 to answer again", || {
        let states = driver.cycle(Some(&goal), &mut log);
        (responding(&states) == [1, 1, 1, 1]).then_some(())
    });
    assert!(log.contains(&Seen::Back(1)), "{log:?}");
    // Back on the bus, it gets the goal it missed.
    eventually("servo 1 to reach its goal", || {
        let states = driver.cycle(Some(&goal), &mut log);
        (states[1].position == goal.goal[1]).then_some(())
    });
}

#[test]
fn the_first_servo_unplugged_does_not_silence_the_rest() {
    // On the real bus the servos after a silent one in a sync read stay silent too.
    let sim = SimBus::start();
    let cfg = relaxed_servo_config();
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    sim.unplug(Some(0));
    for cycle in 0..10 {
        let states = driver.cycle(None, &mut log);
        assert_eq!(responding(&states), [0, 1, 1, 1], "cycle {cycle}: {log:?}");
    }
    assert_eq!(log.iter().filter(|e| matches!(e, Seen::Lost(0, _))).count(), 1, "{log:?}");
}

#[test]
fn a_servo_missing_at_start_is_reported_and_the_rest_served() {
    let sim = SimBus::start();
    sim.unplug(Some(3));
    let cfg = relaxed_servo_config();
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    assert!(matches!(log[3], Seen::Lost(3, _)), "{log:?}");
    let states = driver.cycle(None, &mut log);
    assert_eq!(responding(&states), [1, 1, 1, 0]);
}

#[test]
fn a_cycle_out_of_time_still_reads_but_does_not_blame_a_servo() {
    let sim = SimBus::start();
    let cfg = relaxed_servo_config();
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    sim.unplug(Some(0));
    // No time left: the sync read still runs (so servos 1..3, silenced on the real bus by
    // servo 0, go unread this once), but no single read may start.
    let states = driver.cycle_until(None, monotonic_ns(), &mut log);
    assert_eq!(responding(&states), [0, 0, 0, 0]);
    assert!(driver.driver.counters().skipped_reads >= 4);
    assert!(!log.iter().any(|e| matches!(e, Seen::Lost(..))), "nobody is blamed: {log:?}");
    // With time, the others are served again at once.
    let states = driver.cycle(None, &mut log);
    assert_eq!(responding(&states), [0, 1, 1, 1]);
}

#[test]
fn a_hardware_error_is_reported_in_the_same_cycle() {
    let sim = SimBus::start();
    let cfg = relaxed_servo_config();
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    driver.cycle(None, &mut log);
    driver.cycle(None, &mut log);
    sim.set_hardware_error(Some((2, 0x01)));
    eventually("the hardware error to reach the emulator", || {
        let states = driver.cycle(None, &mut log);
        (states[2].hardware_error == 0x01).then_some(())
    });
    assert!(log.contains(&Seen::HardwareError(2, 0x01)), "{log:?}");
}

#[test]
fn a_hardware_error_is_reported_when_its_status_read_does_not_fit_in_the_cycle() {
    let sim = SimBus::start();
    let mut cfg = relaxed_servo_config();
    // At 10 Hz a flags read that may wait 100 ms for its answer never fits in a cycle.
    cfg.reply_timeout_ms = 100.0;
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    driver.cycle(None, &mut log);
    driver.cycle(None, &mut log);
    sim.set_hardware_error(Some((2, 0x01)));
    let states = eventually("the hardware error to reach the emulator", || {
        let states = driver.cycle(None, &mut log);
        (states[2].hardware_error != 0).then_some(states)
    });
    assert_eq!(states.map(|s| s.hardware_error), [0, 0, ALERT_DETAIL_UNKNOWN, 0], "{log:?}");
    assert!(log.contains(&Seen::HardwareError(2, ALERT_DETAIL_UNKNOWN)), "{log:?}");
    // Given the time, the status is read out.
    let states = driver.cycle_until(None, monotonic_ns() + 2_000_000_000, &mut log);
    assert_eq!(states[2].hardware_error, 0x01, "{log:?}");
    assert!(log.contains(&Seen::HardwareError(2, 0x01)), "{log:?}");
}

#[test]
fn a_silent_servo_is_lost_even_when_no_single_read_of_it_fits_in_the_cycle() {
    let sim = SimBus::start();
    let mut cfg = relaxed_servo_config();
    // At 10 Hz, once the sync read has waited 60 ms for the silent servo, no read fits.
    cfg.reply_timeout_ms = 60.0;
    let mut log = Vec::new();
    let mut driver = Cycling::new(&sim, &cfg, &mut log);
    sim.unplug(Some(1));
    for _ in 0..=cfg.retries {
        driver.cycle(None, &mut log);
    }
    let lost: Vec<_> = log.iter().filter(|e| matches!(e, Seen::Lost(..))).collect();
    assert_eq!(
        lost,
        [&Seen::Lost(
            1,
            format!("servo 2 did not answer a SYNC_READ of 6 bytes at 37 within 60 ms (3 tries) on {}", sim.path)
        )],
        "{log:?}"
    );
    // Out of the sync read, it no longer silences the servos after it.
    let states = driver.cycle(None, &mut log);
    assert_eq!(responding(&states), [1, 0, 1, 1], "{log:?}");
}

#[test]
fn misses_are_counted_in_a_row() {
    let mut cfg = relaxed_servo_config();
    cfg.retries = 1;
    let (mut bus, replies) = fake_bus(cfg.ids, Timing::from_config(&cfg));
    let set_reply = |reply: Reply| replies.lock().unwrap_or_else(|e| e.into_inner())[1] = reply;
    let mut log = Vec::new();
    let mut driver = Driver::new(&cfg);
    driver.start(&mut bus, &mut record(&mut log, "fake")).expect("the line works");
    let period_ns = (1e9 / cfg.rate_hz) as u64;
    let mut cycle =
        |log: &mut Vec<Seen>| driver.cycle(&mut bus, None, monotonic_ns() + period_ns, &mut record(log, "fake"));

    let refused = Reply::Refuse(StatusError::new(false, Some(ErrorNumber::ResultFail)));
    set_reply(refused);
    assert_eq!(responding(&cycle(&mut log)), [1, 0, 1, 1]);
    set_reply(Reply::Answer);
    for _ in 0..20 {
        assert_eq!(responding(&cycle(&mut log)), [1, 1, 1, 1]);
    }
    set_reply(refused);
    assert_eq!(responding(&cycle(&mut log)), [1, 0, 1, 1]);
    assert!(!log.iter().any(|e| matches!(e, Seen::Lost(..))), "two refusals far apart are not two in a row: {log:?}");
    // Two in a row are.
    cycle(&mut log);
    assert!(matches!(log.last(), Some(Seen::Lost(1, _))), "{log:?}");
}

#[test]
fn servos_on_a_57600_baud_line_are_read_every_cycle() {
    // The shipped 3 ms reply timeout at 57600 baud: each answer to a read of the reading spends
    // 2.95 ms on the wire after the servo's 0.5 ms return delay.
    let mut cfg = common::config().servo.clone();
    cfg.baud = 57_600;
    cfg.rate_hz = 20.0;
    let (mut bus, _) = fake_bus(cfg.ids, Timing::from_config(&cfg));
    let mut log = Vec::new();
    let mut driver = Driver::new(&cfg);
    driver.start(&mut bus, &mut record(&mut log, "fake")).expect("the line works");
    assert_eq!(log, (0..4).map(Seen::Found).collect::<Vec<_>>());
    let period_ns = (1e9 / cfg.rate_hz) as u64;
    for cycle in 0..10 {
        let states = driver.cycle(&mut bus, None, monotonic_ns() + period_ns, &mut record(&mut log, "fake"));
        assert_eq!(responding(&states), [1, 1, 1, 1], "cycle {cycle}: {log:?}");
    }
    assert_eq!(bus.stats().timeouts, 0, "{:?}", bus.stats());
}

/// The driver loop (`serve`) in a thread of its own.
struct Serving {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<ServeSummary, ServeError>>,
}

impl Serving {
    fn start(mut bus: ServoBus<TTYPort>, cfg: &ServoConfig, instance: &str) -> Serving {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = {
            let (cfg, instance, stop) = (cfg.clone(), instance.to_string(), Arc::clone(&stop));
            std::thread::spawn(move || {
                serve(&mut bus, &cfg, &instance, &stop, move || {
                    let _ = ready_tx.send(());
                })
            })
        };
        ready_rx.recv_timeout(PATIENCE).expect("the driver gets ready");
        Serving { stop, thread }
    }

    fn stop(self) -> ServeSummary {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().expect("the driver thread ends").expect("the driver loop ends cleanly")
    }
}

#[test]
fn the_driver_loop_serves_goals_and_publishes_status() {
    let sim = SimBus::start();
    let cfg = relaxed_servo_config();
    let instance = format!("t{}servo_e2e", std::process::id());
    let driver = Serving::start(sim.open(&cfg), &cfg, &instance);

    let node = ipc::Bus::open(&instance, "servo_test").expect("the test node");
    let goals = node.publisher(&ipc::SERVO_GOAL).expect("goal publisher");
    let status = node.subscriber(&ipc::SERVO_STATUS).expect("status subscriber");
    let mut samples: Vec<ServoStatus> = Vec::new();
    let receive = |samples: &mut Vec<ServoStatus>| {
        while let Ok(Some(s)) = status.receive() {
            samples.push(*s.payload());
        }
    };
    let first = eventually("a first servo/status sample", || {
        receive(&mut samples);
        samples.last().copied()
    });
    let mut goal = goal_moving_away(&first.servos, 100);
    let reached = eventually("the servos to reach the published goal", || {
        goal.stamp_ns = monotonic_ns();
        goal.seq += 1;
        ipc::publish(&goals, &goal).expect("publish a goal");
        std::thread::sleep(Duration::from_millis(20));
        receive(&mut samples);
        let last = samples.last()?;
        (0..SERVO_COUNT).all(|i| last.servos[i].position == goal.goal[i]).then_some(*last)
    });
    let summary = driver.stop();

    assert!(reached.servos.iter().all(|s| s.responding == 1));
    for pair in samples.windows(2) {
        assert_eq!(pair[1].seq, pair[0].seq + 1, "no sample lost, seq +1");
        assert!(pair[1].stamp_ns > pair[0].stamp_ns);
    }
    // Servo 0 moved towards its goal, never away from it.
    let distance = |s: &ServoStatus| (i32::from(s.servos[0].position) - i32::from(goal.goal[0])).abs();
    for pair in samples.windows(2) {
        assert!(distance(&pair[1]) <= distance(&pair[0]) + 1, "{:?}", samples);
    }
    assert!(distance(&first) > 50);
    assert!(summary.published >= samples.len() as u64);
    assert!(summary.driver.goals_taken >= 1);
    assert_eq!(summary.publish_errors, 0);
    drop((goals, status, node));
    ipc::remove_instance_residue(&instance);
    assert!(ipc::residual_files(&instance).is_empty(), "{:?}", ipc::residual_files(&instance));
}

#[test]
fn a_bus_unplugged_and_plugged_back_in_is_reopened_and_served_again() {
    let cfg = relaxed_servo_config();
    let instance = format!("t{}servo_replug", std::process::id());
    let first = SimBus::start();
    let device = ReplugPath::new("servo-bus", &first.path);
    let port = quadpipe_servo::port::open(device.path(), cfg.baud).expect("the pty opens");
    let driver = Serving::start(ServoBus::new(port, device.path(), Timing::from_config(&cfg)), &cfg, &instance);
    let node = ipc::Bus::open(&instance, "servo_test").expect("the test node");
    let status = node.subscriber(&ipc::SERVO_STATUS).expect("status subscriber");
    let newest_where = |what: &str, want: fn(&ServoState) -> bool| {
        eventually(what, || {
            let mut hit = None;
            while let Ok(Some(s)) = status.receive() {
                if s.payload().servos.iter().all(want) {
                    hit = Some(*s.payload());
                }
            }
            hit
        })
    };
    newest_where("every servo answering on the first bus", |s| s.responding == 1);

    // Unplugged: the bus's pty closes and the driver's line fails; every servo is published
    // as not responding until another bus appears under the same path.
    drop(first);
    newest_where("every servo published as not responding", |s| s.responding == 0);
    let second = SimBus::start();
    device.plug(&second.path);
    newest_where("every servo answering on the bus plugged back in", |s| s.responding == 1);

    let summary = driver.stop();
    assert_eq!((summary.line.line_failures, summary.line.reopened), (1, 1), "{:?}", summary.line);
    drop((status, node));
    ipc::remove_instance_residue(&instance);
    assert!(ipc::residual_files(&instance).is_empty(), "{:?}", ipc::residual_files(&instance));
}
