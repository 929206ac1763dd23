//! The output stage against the simulator's S.BUS flight controller over a real pty: fresh
//! PWM is forwarded, a silent control process hands over to the pilot's RC within the
//! watchdog, PWM takes back over when it resumes, and with neither the line goes neutral
//! with the failsafe flag. The emulator decodes every frame the driver writes. A flight
//! controller unplugged and plugged back in gets its frames again.

use quadpipe_fc::{output, FcDriver, Settings, Stats};
use quadpipe_shared::config::Config;
use quadpipe_shared::ipc::{self, Bus, Svc};
use quadpipe_shared::msg::{FcOutput, FcSource, PwmCommand, PwmMode, RcSample};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::s_to_ns;
use quadpipe_shared::test_support::{InstanceResidue, ReplugPath, ServingThread};
use quadpipe_sim::emulate::sbus::SbusReceiver;
use quadpipe_sim::world::Sticks;
use serialport::{SerialPort, TTYPort};
use std::io::{Read, Write};
use std::time::Duration;

const MS: u64 = 1_000_000;
const DEADLINE_NS: u64 = 5_000 * MS;
const RC_PERIOD_NS: u64 = 20 * MS;

type Running = ServingThread<Stats>;

fn start_driver(instance: &str, settings: &Settings, path: &str) -> Running {
    let (settings, path, instance) = (settings.clone(), path.to_string(), instance.to_string());
    ServingThread::start(
        Duration::from_secs(5),
        move || {
            let port = output::open(&path).expect("open the pty");
            let bus = Bus::open(&instance, "fc").expect("bus");
            let driver = FcDriver::new(&settings, port, &bus).expect("driver");
            (bus, driver)
        },
        FcDriver::run,
    )
}

/// Plays control (PWM every millisecond while on) and the RC driver (every 20 ms while on),
/// and watches the output stage's `fc/output` and the flight controller's S.BUS input.
struct Bench {
    pwm_pub: iceoryx2::port::publisher::Publisher<Svc, PwmCommand, ()>,
    rc_pub: iceoryx2::port::publisher::Publisher<Svc, RcSample, ()>,
    out_sub: iceoryx2::port::subscriber::Subscriber<Svc, FcOutput, ()>,
    fc: SbusReceiver,
    pwm: Option<[u16; 4]>,
    rc: Option<[u16; 4]>,
    rc_map: [usize; 4],
    pwm_seq: u64,
    rc_seq: u64,
    last_pwm_ns: u64,
    last_rc_ns: u64,
    /// The newest sticks the flight controller decoded.
    fc_sticks: Option<Sticks>,
    outputs: Vec<FcOutput>,
}

impl Bench {
    fn new(bus: &Bus, fc: SbusReceiver, cfg: &Config) -> Bench {
        Bench {
            pwm_pub: bus.publisher(&ipc::PWM).unwrap(),
            rc_pub: bus.publisher(&ipc::RC).unwrap(),
            out_sub: bus.subscriber(&ipc::FC_OUTPUT).unwrap(),
            fc,
            pwm: None,
            rc: None,
            rc_map: [cfg.rc.thrust_channel, cfg.rc.roll_channel, cfg.rc.pitch_channel, cfg.rc.yaw_channel],
            pwm_seq: 0,
            rc_seq: 0,
            last_pwm_ns: 0,
            last_rc_ns: 0,
            fc_sticks: None,
            outputs: Vec::new(),
        }
    }

    fn publish_due(&mut self, now: u64) {
        if let Some([thrust_us, roll_us, pitch_us, yaw_us]) = self.pwm {
            self.pwm_seq += 1;
            let stamp_ns = monotonic_ns();
            let cmd = PwmCommand {
                stamp_ns,
                seq: self.pwm_seq,
                thrust_us,
                roll_us,
                pitch_us,
                yaw_us,
                mode: PwmMode::Auto as u8,
                ..PwmCommand::default()
            };
            ipc::publish(&self.pwm_pub, &cmd).unwrap();
            self.last_pwm_ns = stamp_ns;
        }
        if let Some(sticks) = self.rc {
            if now >= self.last_rc_ns + RC_PERIOD_NS {
                self.rc_seq += 1;
                let mut channels_us = [1500; 8];
                for (&us, &ch) in sticks.iter().zip(&self.rc_map) {
                    channels_us[ch] = us;
                }
                let stamp_ns = monotonic_ns();
                let sample = RcSample { stamp_ns, seq: self.rc_seq, channels_us, ..RcSample::default() };
                ipc::publish(&self.rc_pub, &sample).unwrap();
                self.last_rc_ns = stamp_ns;
            }
        }
    }

    /// Runs the bench every millisecond until `done` says so (returns its value) or the
    /// deadline passes (None).
    fn until<T>(&mut self, mut done: impl FnMut(&Bench) -> Option<T>) -> Option<T> {
        let end = monotonic_ns() + DEADLINE_NS;
        while monotonic_ns() < end {
            self.publish_due(monotonic_ns());
            if let Some(sticks) = self.fc.poll() {
                self.fc_sticks = Some(sticks);
            }
            while let Ok(Some(out)) = self.out_sub.receive() {
                self.outputs.push(*out.payload());
            }
            if let Some(v) = done(self) {
                return Some(v);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        None
    }

    /// At most how long the host held the driver up between the output before index `from` and
    /// the newest: the sum of the gaps between two outputs of two periods or more (the driver
    /// runs SCHED_FIFO with nothing else to do, so only a stall of the machine makes one).
    fn held_up_ns(&self, from: usize, period_ns: u64) -> u64 {
        let outputs = &self.outputs[from.saturating_sub(1)..];
        outputs
            .windows(2)
            .map(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns))
            .filter(|gap| *gap >= 2 * period_ns)
            .sum()
    }

    /// The first output from index `from` on with this source.
    fn first_output(&self, from: usize, source: FcSource) -> Option<FcOutput> {
        self.outputs.get(from..)?.iter().find(|o| o.source == source as u8).copied()
    }
}

/// How late the driver may react to a change of its inputs: 2 ms when its loop thread runs
/// under SCHED_FIFO (as it asks to), 20 ms where the machine does not permit that and the loop
/// waits its turn among every other thread of a busy test run (the driver warns so). Either
/// way, never before the watchdog or timeout.
fn reaction_slack_ns() -> u64 {
    let fifo_permitted = std::thread::spawn(|| quadpipe_shared::process::sched_fifo(1).is_ok()).join().unwrap_or(false);
    if fifo_permitted {
        2 * MS
    } else {
        20 * MS
    }
}

fn sticks(s: [u16; 4]) -> Sticks {
    Sticks { thrust_us: s[0], roll_us: s[1], pitch_us: s[2], yaw_us: s[3] }
}

fn out_sticks(o: &FcOutput) -> [u16; 4] {
    [o.thrust_us, o.roll_us, o.pitch_us, o.yaw_us]
}

#[test]
fn forwards_pwm_falls_back_to_rc_within_the_watchdog_then_neutral() {
    let inst = format!("t{}fcwd", std::process::id());
    let _residue = InstanceResidue(inst.clone());
    let cfg = Config::load_default().unwrap();
    let settings = Settings::from_config(&cfg);
    let watchdog_ns = s_to_ns(cfg.failsafe.pwm_watchdog_s);
    let rc_timeout_ns = s_to_ns(cfg.failsafe.rc_timeout_s);
    let slack_ns = reaction_slack_ns();
    let (master, slave) = TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let fc = SbusReceiver::new(master, cfg.fc.channels).unwrap();
    let driver = start_driver(&inst, &settings, &path);

    let bus = Bus::open(&inst, "test").unwrap();
    let mut bench = Bench::new(&bus, fc, &cfg);

    // Nothing yet: neutral, failsafe flag on the wire.
    let got = bench.until(|b| b.first_output(0, FcSource::Neutral));
    assert!(got.is_some(), "a neutral frame before any input");
    let got = bench.until(|b| b.fc.last_frame().filter(|f| f.flags.failsafe).copied());
    assert!(got.is_some(), "the flight controller saw the failsafe flag");

    // Control is alive: its sticks reach the flight controller.
    let control = [1600, 1450, 1550, 1520];
    let pilot = [1300, 1700, 1400, 1600];
    bench.pwm = Some(control);
    bench.rc = Some(pilot);
    let from = bench.outputs.len();
    let got = bench
        .until(|b| b.first_output(from, FcSource::Control).filter(|_| b.fc_sticks == Some(sticks(control))))
        .expect("control's sticks forwarded and decoded by the flight controller");
    assert_eq!(out_sticks(&got), control);
    assert!(got.pwm_seq > 0 && got.pwm_age_ns < 5 * MS, "{got:?}");

    // Frame rate while nothing changes: fc.rate_hz, over 200 ms in which the host did not stall
    // the driver (a gap of three periods or more between two frames: the driver runs SCHED_FIFO
    // and has nothing else to do, so only a stall of the machine makes one); at most three tries.
    let expected = (0.2 * cfg.fc.rate_hz).round() as usize;
    let frame_ns = (1e9 / cfg.fc.rate_hz) as u64;
    let stall_ns = 3 * frame_ns;
    let mut counted = Vec::new();
    for _ in 0..3 {
        let from = bench.outputs.len();
        let t0 = monotonic_ns();
        bench.until(|_| (monotonic_ns() >= t0 + 300 * MS).then_some(()));
        let measured = &bench.outputs[from.saturating_sub(1)..];
        // Over the whole 300 ms, so that a stall at either edge of the window shows too. (A
        // stall longer than the watchdog may also show as passthrough frames: the PWM went
        // stale while this process, its publisher, was held up.)
        let stalled = measured.windows(2).any(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns) >= stall_ns);
        let window: Vec<_> =
            measured.iter().filter(|o| o.stamp_ns >= t0 + 50 * MS && o.stamp_ns < t0 + 250 * MS).collect();
        counted.push((window.len(), stalled));
        if !stalled {
            assert!(window.iter().all(|o| o.source == FcSource::Control as u8), "{window:?}");
            break;
        }
    }
    let (frames, stalled) = counted[counted.len() - 1];
    assert!(!stalled, "every window had a stall of the host: {counted:?}");
    assert!(frames.abs_diff(expected) <= 2, "{frames} frames in 200 ms, expected {expected} ({counted:?})");

    // Control goes silent: RC passthrough within the watchdog + 2 ms of its last stamp.
    bench.pwm = None;
    let last_pwm = bench.last_pwm_ns;
    let from = bench.outputs.len();
    let got =
        bench.until(|b| b.first_output(from, FcSource::RcPassthrough)).expect("RC passthrough after the watchdog");
    let delay = got.stamp_ns - last_pwm;
    let held_up_ns = bench.held_up_ns(from, frame_ns);
    // Never before the watchdog, unless a stall held this process (the PWM's publisher) up about
    // as long: the PWM then was stale for real.
    let stale_from_a_stall = held_up_ns + slack_ns >= watchdog_ns;
    assert!(
        (delay >= watchdog_ns || stale_from_a_stall) && delay <= watchdog_ns + slack_ns + held_up_ns,
        "passthrough {:.3} ms after the last PWM (watchdog {} ms, the host held the driver up {:.3} ms)",
        delay as f64 / 1e6,
        watchdog_ns / MS,
        held_up_ns as f64 / 1e6
    );
    assert_eq!(out_sticks(&got), pilot);
    assert_eq!(got.pwm_seq, 0);
    assert!(got.pwm_age_ns >= watchdog_ns);
    let got = bench.until(|b| (b.fc_sticks == Some(sticks(pilot))).then_some(()));
    assert!(got.is_some(), "the flight controller flies the pilot's sticks");

    // Control comes back: it takes over at once.
    let resumed = [1650, 1500, 1500, 1480];
    bench.pwm = Some(resumed);
    let from = bench.outputs.len();
    let first_resumed_ns = monotonic_ns();
    let got = bench.until(|b| b.first_output(from, FcSource::Control)).expect("control again");
    assert_eq!(out_sticks(&got), resumed);
    let held_up_ns = bench.held_up_ns(from, frame_ns);
    assert!(
        got.stamp_ns - first_resumed_ns <= slack_ns + held_up_ns,
        "control back after {:.3} ms (the host held the driver up {:.3} ms)",
        (got.stamp_ns - first_resumed_ns) as f64 / 1e6,
        held_up_ns as f64 / 1e6
    );

    // Both gone: passthrough after the watchdog, then neutral once RC is stale too.
    bench.pwm = None;
    bench.rc = None;
    let last_rc = bench.last_rc_ns;
    let from = bench.outputs.len();
    let got = bench.until(|b| b.first_output(from, FcSource::Neutral)).expect("neutral with neither input");
    let delay = got.stamp_ns - last_rc;
    let held_up_ns = bench.held_up_ns(from, frame_ns);
    assert!(
        delay >= rc_timeout_ns && delay <= rc_timeout_ns + slack_ns + held_up_ns,
        "neutral {:.3} ms after the last RC (timeout {} ms, the host held the driver up {:.3} ms)",
        delay as f64 / 1e6,
        rc_timeout_ns / MS,
        held_up_ns as f64 / 1e6
    );
    assert_eq!(out_sticks(&got), [1500; 4]);
    let failsafe_before = bench.fc.failsafe_frames();
    let got = bench
        .until(|b| (b.fc.failsafe_frames() > failsafe_before && b.fc_sticks == Some(Sticks::NEUTRAL)).then_some(()));
    assert!(got.is_some(), "failsafe-flagged frames give neutral sticks");

    drop(slave);
    let stats = driver.stop();
    while bench.fc.poll().is_some() {}
    assert_eq!(stats.write_errors, 0, "{stats:?}");
    // Five changes of source (control, passthrough, control, passthrough, neutral), more only
    // where the host held the driver up past the watchdog (the PWM then went stale for real).
    if stats.longest_tick_gap_ns < watchdog_ns {
        assert_eq!(stats.source_changes, 5, "{stats:?}");
    } else {
        assert!(stats.source_changes >= 5, "{stats:?}");
    }
    // Every frame written was decoded by the flight controller, and every one was published.
    assert!(bench.fc.frames() > 0);
    assert_eq!(stats.frames_sent, bench.fc.frames(), "frames sent vs decoded by the flight controller");
    assert_eq!(bench.fc.bytes_discarded(), 0);
}

#[test]
fn a_flight_controller_unplugged_and_plugged_back_in_gets_frames_again() {
    let inst = format!("t{}fcreplug", std::process::id());
    let _residue = InstanceResidue(inst.clone());
    let cfg = Config::load_default().unwrap();
    let (master, slave) = TTYPort::pair().unwrap();
    let device = ReplugPath::new("sbus", &slave.name().unwrap());
    let driver = start_driver(&inst, &Settings::from_config(&cfg), device.path());
    let bus = Bus::open(&inst, "test").unwrap();
    let mut bench = Bench::new(&bus, SbusReceiver::new(master, cfg.fc.channels).unwrap(), &cfg);
    let control = [1600, 1450, 1550, 1520];
    bench.pwm = Some(control);
    let got = bench.until(|b| (b.fc_sticks == Some(sticks(control))).then_some(()));
    assert!(got.is_some(), "the first flight controller flies control's sticks");

    // Unplugged: both ends of its pty close, so the driver's next write fails; another flight
    // controller appears under the same path.
    drop(slave);
    let (master, slave) = TTYPort::pair().unwrap();
    bench.fc = SbusReceiver::new(master, cfg.fc.channels).unwrap();
    bench.fc_sticks = None;
    device.plug(&slave.name().unwrap());
    let got = bench.until(|b| (b.fc_sticks == Some(sticks(control))).then_some(()));
    assert!(got.is_some(), "the flight controller plugged back in flies control's sticks");

    drop(slave);
    let stats = driver.stop();
    assert_eq!((stats.line.line_failures, stats.line.reopened, stats.write_errors), (1, 1, 1), "{stats:?}");
    assert!(stats.frames_without_line >= 1, "{stats:?}");
    assert!(bench.fc.frames() > 0);
}

/// Writes to `port` until it takes no more; true when it ended full (not after `limit` bytes).
fn fill(port: &mut TTYPort, limit: usize) -> bool {
    let junk = [0u8; 4096];
    let mut written = 0;
    while written < limit {
        match port.write(&junk) {
            Ok(0) => return true,
            Ok(n) => written += n,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => return true,
            Err(e) => panic!("filling the pty: {e}"),
        }
    }
    false
}

fn set_nonblocking(port: &TTYPort) {
    use std::os::fd::AsRawFd;
    let fd = port.as_raw_fd();
    // SAFETY: fcntl on a descriptor the port owns; F_GETFL/F_SETFL take and return ints.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    // SAFETY: as above.
    assert!(flags >= 0 && unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } >= 0);
}

/// Reads whatever the flight controller's end holds; true when it ended empty.
fn drain(master: &mut TTYPort) -> bool {
    let mut buf = [0u8; 8192];
    for _ in 0..10_000 {
        match master.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut || e.kind() == std::io::ErrorKind::WouldBlock => {
                return true
            }
            Err(e) => panic!("draining the pty: {e}"),
        }
    }
    false
}

/// A port busy for 100 ms at 100 Hz costs about ten frames: each is retried every tick while
/// it is due, and counted dropped once, when the next one is due instead.
#[test]
fn a_busy_port_counts_each_frame_it_drops_once() {
    let inst = format!("t{}fcbusy", std::process::id());
    let _residue = InstanceResidue(inst.clone());
    let cfg = Config::load_default().unwrap();
    let settings = Settings::from_config(&cfg);
    let period_ns = settings.frame_period_ns;
    let (mut master, slave) = TTYPort::pair().unwrap();
    master.set_timeout(Duration::from_millis(1)).unwrap();
    let path = slave.name().unwrap();
    let driver = start_driver(&inst, &settings, &path);
    let bus = Bus::open(&inst, "test").unwrap();
    let out_sub: iceoryx2::port::subscriber::Subscriber<Svc, FcOutput, ()> = bus.subscriber(&ipc::FC_OUTPUT).unwrap();
    let outputs = |sub: &iceoryx2::port::subscriber::Subscriber<Svc, FcOutput, ()>| {
        let mut n = 0;
        while let Ok(Some(_)) = sub.receive() {
            n += 1;
        }
        n
    };
    let end = monotonic_ns() + DEADLINE_NS;
    while outputs(&out_sub) == 0 && monotonic_ns() < end {
        assert!(drain(&mut master));
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(monotonic_ns() < end, "no frame before the port was made busy");

    // Another writer fills the line and the flight controller stops reading: the driver's
    // writes find the port busy until the line is drained 100 ms later.
    let mut filler = slave.try_clone_native().unwrap();
    filler.set_timeout(Duration::ZERO).unwrap();
    set_nonblocking(&filler);
    assert!(fill(&mut filler, 16 << 20), "the pty never filled");
    let busy_from = monotonic_ns();
    let _ = outputs(&out_sub);
    let mut sent_while_busy = 0;
    while monotonic_ns() < busy_from + 100 * MS {
        // Kept full: the pty moves bytes on to the reader's side a little at a time.
        fill(&mut filler, 16 << 20);
        sent_while_busy += outputs(&out_sub);
        std::thread::sleep(Duration::from_millis(1));
    }
    let busy_ns = monotonic_ns() - busy_from;
    let end = monotonic_ns() + DEADLINE_NS;
    while outputs(&out_sub) == 0 && monotonic_ns() < end {
        assert!(drain(&mut master));
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(monotonic_ns() < end, "no frame after the port was drained");

    drop((filler, slave));
    let stats = driver.stop();
    let periods = busy_ns / period_ns;
    assert!(
        stats.frames_dropped >= 1 && stats.frames_dropped <= periods + 2,
        "{} frames dropped in {:.1} ms busy at {:.1} ms a frame ({sent_while_busy} sent meanwhile): {stats:?}",
        stats.frames_dropped,
        busy_ns as f64 / 1e6,
        period_ns as f64 / 1e6
    );
    assert_eq!(stats.write_errors, 0, "{stats:?}");
}
