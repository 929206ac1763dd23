//! The RC driver against the simulator's Spektrum receiver over a real pseudo-terminal, at
//! both resolutions: channels, mode and event reach `rc/input`; lost frames publish nothing;
//! a receiver unplugged and plugged back in is served again.

use quadpipe_rc::{open, RcDriver, Stats};
use quadpipe_shared::config::{Config, RcConfig};
use quadpipe_shared::devices::rc_event_channel_us;
use quadpipe_shared::failsafe::RcGate;
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{Event, RcMode, RcSample};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::proto::spektrum::{encode_frames, System, FRAME_LEN};
use quadpipe_shared::test_support::{InstanceResidue, ReplugPath, ServingThread};
use quadpipe_sim::emulate::spektrum::SpektrumTransmitter;
use serialport::{SerialPort, TTYPort};
use std::io::Write;
use std::time::{Duration, Instant};

const DEADLINE: Duration = Duration::from_secs(5);

fn instance(suffix: &str) -> String {
    format!("t{}{}", std::process::id(), suffix)
}

fn rc_config(resolution: u16) -> RcConfig {
    let mut rc = Config::load_default().unwrap().rc.clone();
    rc.resolution = resolution;
    rc
}

type Running = ServingThread<Stats>;

fn start_driver(instance: &str, cfg: &RcConfig, path: &str) -> Running {
    let (cfg, path, instance) = (cfg.clone(), path.to_string(), instance.to_string());
    ServingThread::start(
        DEADLINE,
        move || {
            let port = open(&path, cfg.baud).expect("open the pty");
            let bus = Bus::open(&instance, "rc").expect("bus");
            let driver = RcDriver::new(&cfg, port, &bus).expect("driver");
            (bus, driver)
        },
        RcDriver::run,
    )
}

type Sub = iceoryx2::port::subscriber::Subscriber<ipc::Svc, RcSample, ()>;

/// One test's driver: a transmitter on a fresh pty, the driver reading its slave end on an
/// instance of its own, and a subscriber to what it publishes. Fields drop in order, the
/// instance's residue last.
struct Rig {
    cfg: RcConfig,
    tx: SpektrumTransmitter,
    slave: TTYPort,
    sub: Sub,
    _bus: Bus,
    driver: Running,
    _residue: InstanceResidue,
}

impl Rig {
    fn start(suffix: &str, resolution: u16) -> Rig {
        let (master, slave) = TTYPort::pair().unwrap();
        let path = slave.name().unwrap();
        Rig::on(suffix, resolution, (master, slave), &path)
    }

    /// The driver opens `path`, which leads to `pty`'s slave end.
    fn on(suffix: &str, resolution: u16, (master, slave): (TTYPort, TTYPort), path: &str) -> Rig {
        let inst = instance(suffix);
        let residue = InstanceResidue(inst.clone());
        let cfg = rc_config(resolution);
        let tx = SpektrumTransmitter::new(master, resolution).unwrap();
        let driver = start_driver(&inst, &cfg, path);
        let bus = Bus::open(&inst, "test").unwrap();
        let sub = bus.subscriber(&ipc::RC).unwrap();
        Rig { cfg, tx, slave, sub, _bus: bus, driver, _residue: residue }
    }

    /// Closes the test's slave end, stops the driver and returns its counts.
    fn stop(self) -> Stats {
        let Rig { slave, driver, .. } = self;
        drop(slave);
        driver.stop()
    }
}

/// Sends `channels` at the receiver's frame rate until a sample satisfies `want`.
fn transmit_until(
    tx: &mut SpektrumTransmitter,
    sub: &Sub,
    channels: &[u16; 8],
    want: impl Fn(&RcSample) -> bool,
) -> Option<RcSample> {
    let end = Instant::now() + DEADLINE;
    while Instant::now() < end {
        tx.send(channels).unwrap();
        std::thread::sleep(tx.frame_period());
        while let Ok(Some(sample)) = sub.receive() {
            if want(sample.payload()) {
                return Some(*sample.payload());
            }
        }
    }
    None
}

fn near(a: u16, b: u16) -> bool {
    a.abs_diff(b) <= 1
}

fn channels(cfg: &RcConfig, sticks: [u16; 4], mode_us: u16, event: Event) -> [u16; 8] {
    let mut ch = [1500u16; 8];
    ch[cfg.thrust_channel] = sticks[0];
    ch[cfg.roll_channel] = sticks[1];
    ch[cfg.pitch_channel] = sticks[2];
    ch[cfg.yaw_channel] = sticks[3];
    ch[cfg.mode_channel] = mode_us;
    ch[cfg.event_channel] = rc_event_channel_us(event, cfg);
    ch[6] = 1234;
    ch[7] = 1800;
    ch
}

fn decodes_transmitter_frames(resolution: u16, suffix: &str) {
    let mut rig = Rig::start(suffix, resolution);
    let cfg = rig.cfg.clone();

    let cases = [
        ([1500, 1500, 1500, 1500], 1000, Event::Hover, RcMode::Manual),
        ([1100, 1600, 1400, 1550], 2000, Event::PickPlace, RcMode::Auto),
        ([1900, 1250, 1750, 1300], 2000, Event::Chase, RcMode::Auto),
        ([1500, 1500, 1500, 1500], 1200, Event::Transit, RcMode::Manual),
    ];
    let mut last: Option<RcSample> = None;
    for (sticks, mode_us, event, mode) in cases {
        let ch = channels(&cfg, sticks, mode_us, event);
        let got =
            transmit_until(&mut rig.tx, &rig.sub, &ch, |s| s.channels_us.iter().zip(ch).all(|(a, b)| near(*a, b)))
                .unwrap_or_else(|| panic!("{resolution}: no sample carrying {ch:?}"));
        assert_eq!(got.mode(), Some(mode), "{resolution}: {got:?}");
        assert_eq!(got.event(), Some(event), "{resolution}: {got:?}");
        assert_eq!(got.receiver_failsafe, 0);
        if let Some(prev) = last {
            assert!(got.seq > prev.seq && got.stamp_ns > prev.stamp_ns);
        }
        last = Some(got);
    }
    let stats = rig.stop();
    assert!(stats.published >= 4, "{stats:?}");
    assert_eq!(stats.assembly.lost_cycles, 0, "{stats:?}");
}

#[test]
fn decodes_2048_resolution_frames_into_rc_input() {
    decodes_transmitter_frames(2048, "rc2048");
}

#[test]
fn decodes_1024_resolution_frames_into_rc_input() {
    decodes_transmitter_frames(1024, "rc1024");
}

/// The frame pair a 2048-resolution DSMX receiver sends for these channels.
fn frame_pair(channels: &[u16; 8]) -> [u8; 2 * FRAME_LEN] {
    let mut frames = [[0u8; FRAME_LEN]; 2];
    assert_eq!(encode_frames(System::Dsmx11ms2048, 0, channels, &mut frames).unwrap(), 2);
    let mut bytes = [0u8; 2 * FRAME_LEN];
    bytes[..FRAME_LEN].copy_from_slice(&frames[0]);
    bytes[FRAME_LEN..].copy_from_slice(&frames[1]);
    bytes
}

/// A driver held up for more than a frame period finds two cycles in one read: what it
/// publishes advances in stamp, so control's gate takes the newest sticks instead of keeping
/// the older ones and counting the newer as frozen.
#[test]
fn a_late_read_of_two_cycles_publishes_the_newest_and_control_accepts_it() {
    let (mut master, slave) = TTYPort::pair().unwrap();
    let inst = instance("rclate");
    let _residue = InstanceResidue(inst.clone());
    let cfg = rc_config(2048);
    let driver = start_driver(&inst, &cfg, &slave.name().unwrap());
    let bus = Bus::open(&inst, "test").unwrap();
    let sub: Sub = bus.subscriber(&ipc::RC).unwrap();

    let older = channels(&cfg, [1300, 1400, 1600, 1450], 1000, Event::Hover);
    let newer = channels(&cfg, [1700, 1600, 1400, 1550], 1000, Event::Hover);
    let mut late_read = frame_pair(&older).to_vec();
    late_read.extend_from_slice(&frame_pair(&newer));
    let mut samples: Vec<RcSample> = Vec::new();
    let end = Instant::now() + DEADLINE;
    while samples.len() < 5 && Instant::now() < end {
        master.write_all(&late_read).unwrap();
        std::thread::sleep(Duration::from_millis(u64::from(System::Dsmx11ms2048.frame_period_ms())));
        while let Ok(Some(sample)) = sub.receive() {
            samples.push(*sample.payload());
        }
    }
    drop(slave);
    let stats = driver.stop();
    assert!(samples.len() >= 5, "{} samples in {DEADLINE:?}: {stats:?}", samples.len());
    let mut gate = RcGate::new(&Config::load_default().unwrap().failsafe);
    for s in &samples {
        assert_eq!(gate.check(monotonic_ns(), s), Ok(()), "{s:?} after {samples:?}");
    }
    let last = samples.last().unwrap();
    assert!(last.channels_us.iter().zip(newer).all(|(a, b)| near(*a, b)), "{last:?}");
    assert!(stats.assembly.superseded_cycles >= 1, "{stats:?}");
}

#[test]
fn a_receiver_reporting_lost_frames_publishes_nothing() {
    let mut rig = Rig::start("rclost", 2048);
    let (cfg, tx, sub) = (rig.cfg.clone(), &mut rig.tx, &rig.sub);

    let normal = channels(&cfg, [1500; 4], 1000, Event::Hover);
    let got = transmit_until(tx, sub, &normal, |s| near(s.channels_us[0], 1500));
    assert!(got.is_some(), "the link works");

    // Every frame pair reports a new loss while carrying full throttle.
    let fading = channels(&cfg, [1900, 1500, 1500, 1500], 1000, Event::Hover);
    let not_a_lost_cycle = |sample: &RcSample| {
        assert!(!near(sample.channels_us[0], 1900), "a cycle with lost frames was published: {sample:?}");
    };
    for _ in 0..20 {
        tx.lose_frames(1);
        tx.send(&fading).unwrap();
        std::thread::sleep(tx.frame_period());
        while let Ok(Some(sample)) = sub.receive() {
            not_a_lost_cycle(sample.payload());
        }
    }
    // Then other sticks, with no new loss: once they are out, the driver has taken every byte
    // of the lost frames before them, and whatever it published for those is checked here on
    // the way, rather than taken for the recovery below.
    let settled = channels(&cfg, [1700, 1500, 1500, 1500], 1000, Event::Hover);
    let got = transmit_until(tx, sub, &settled, |s| {
        not_a_lost_cycle(s);
        near(s.channels_us[0], 1700)
    });
    assert!(got.is_some(), "published again once no frames are lost");
    // And the sticks of the lost frames get through too.
    let got = transmit_until(tx, sub, &fading, |s| near(s.channels_us[0], 1900));
    assert!(got.is_some(), "full throttle once no frames are lost");
    let stats = rig.stop();
    assert!(stats.assembly.lost_cycles >= 10, "{stats:?}");
}

#[test]
fn a_receiver_unplugged_and_plugged_back_in_is_reopened_and_rc_input_resumes() {
    let pty = TTYPort::pair().unwrap();
    let device = ReplugPath::new("spektrum", &pty.1.name().unwrap());
    let mut rig = Rig::on("rcreplug", 2048, pty, device.path());
    let cfg = rig.cfg.clone();
    let before = channels(&cfg, [1500; 4], 1000, Event::Hover);
    let got =
        transmit_until(&mut rig.tx, &rig.sub, &before, |s| s.channels_us.iter().zip(before).all(|(a, b)| near(*a, b)));
    assert!(got.is_some(), "the first receiver works");

    // Unplugged: both ends of its pty close, so the driver's line hangs up; another receiver
    // appears under the same path.
    let (master, slave) = TTYPort::pair().unwrap();
    rig.slave = slave;
    rig.tx = SpektrumTransmitter::new(master, 2048).unwrap();
    device.plug(&rig.slave.name().unwrap());
    let after = channels(&cfg, [1700, 1400, 1600, 1450], 2000, Event::PickPlace);
    let got =
        transmit_until(&mut rig.tx, &rig.sub, &after, |s| s.channels_us.iter().zip(after).all(|(a, b)| near(*a, b)));
    assert!(got.is_some(), "rc/input resumes from the receiver plugged back in");
    let stats = rig.stop();
    assert_eq!((stats.line.line_failures, stats.line.reopened), (1, 1), "{stats:?}");
    assert!(stats.line.longest_outage_ns >= quadpipe_shared::reconnect::FIRST_RETRY_NS, "{stats:?}");
}
