//! The simulated XL-320 bus on a real pty: a background thread holds the standard world and
//! the emulator, ticks the world in real time and polls the emulator, until dropped.

#![allow(dead_code)]

pub mod line;

use quadpipe_servo::port;
use quadpipe_servo::{ServoBus, Timing};
use quadpipe_shared::config::ServoConfig;
use quadpipe_shared::msg::{Event, SERVO_COUNT};
use quadpipe_shared::Config;
use quadpipe_sim::emulate::servo_bus::{EmulatorStats, ServoBusEmulator};
use quadpipe_sim::world::{World, WorldSetup};
use serialport::{SerialPort, TTYPort};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long any test waits for something to happen before failing.
pub const PATIENCE: Duration = Duration::from_secs(10);
/// Most world ticks the thread catches up in one go after it was descheduled.
const MAX_CATCH_UP_TICKS: u64 = 50;
/// Longest the simulated bus serves, far beyond any test's use of one: a [`SimBus`] never
/// dropped (leaked, or kept by a test that forgot it) stops by itself.
pub const SERVE_AT_MOST: Duration = Duration::from_secs(120);

#[derive(Default)]
struct Shared {
    unplugged: Option<usize>,
    hardware_error: Option<(usize, u8)>,
    noise: bool,
    /// The world's present positions (the last known one for an unplugged servo).
    positions: [u16; SERVO_COUNT],
    stats: EmulatorStats,
    ticks: u64,
    /// Bumped by every change from the test; `applied` is the last one the thread acted on.
    generation: u64,
    applied: u64,
    /// The thread stopped serving after [`SERVE_AT_MOST`].
    expired: bool,
}

pub struct SimBus {
    pub path: String,
    /// Held open so the pty stays up between drivers opening and closing it.
    _slave: TTYPort,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

pub fn config() -> Config {
    Config::load_default().expect("the shipped config loads")
}

/// The shipped servo settings with generous timing, so that a loaded test machine (the
/// emulator thread descheduled for tens of milliseconds) does not make a servo look lost:
/// 10 Hz, 20 ms reply timeout, 2 retries.
pub fn relaxed_servo_config() -> ServoConfig {
    let mut servo = config().servo.clone();
    servo.rate_hz = 10.0;
    servo.reply_timeout_ms = 20.0;
    servo.retries = 2;
    servo
}

impl SimBus {
    pub fn start() -> SimBus {
        let (master, slave) = TTYPort::pair().expect("a pty pair");
        let path = slave.name().expect("the slave has a path");
        let shared = Arc::new(Mutex::new(Shared::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let shared = Arc::clone(&shared);
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || serve_world(master, &shared, &stop))
        };
        let sim = SimBus { path, _slave: slave, shared, stop, thread: Some(thread) };
        sim.wait_for(|s| s.ticks > 0);
        sim
    }

    /// A bus master on the pty with `servo`'s timing.
    pub fn open(&self, servo: &ServoConfig) -> ServoBus<TTYPort> {
        let port = port::open(&self.path, servo.baud).expect("the pty opens");
        ServoBus::new(port, &self.path, Timing::from_config(servo))
    }

    /// Unplugs world servo `servo` (`None`: plugs every servo in); returns once the emulator
    /// acts on it.
    pub fn unplug(&self, servo: Option<usize>) {
        self.change(|s| s.unplugged = servo);
    }

    pub fn set_hardware_error(&self, fault: Option<(usize, u8)>) {
        self.change(|s| s.hardware_error = fault);
    }

    pub fn set_noise(&self, on: bool) {
        self.change(|s| s.noise = on);
    }

    fn change(&self, f: impl FnOnce(&mut Shared)) {
        let generation = {
            let mut s = self.lock();
            f(&mut s);
            s.generation += 1;
            s.generation
        };
        self.wait_for(|s| s.applied >= generation);
    }

    pub fn positions(&self) -> [u16; SERVO_COUNT] {
        self.lock().positions
    }

    pub fn stats(&self) -> EmulatorStats {
        self.lock().stats
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wait_for(&self, done: impl Fn(&Shared) -> bool) {
        let until = Instant::now() + PATIENCE;
        loop {
            let s = self.lock();
            if done(&s) {
                return;
            }
            let expired = s.expired;
            drop(s);
            assert!(!expired, "the simulated bus stopped serving after {SERVE_AT_MOST:?}");
            assert!(Instant::now() < until, "the simulated bus does not respond");
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

impl Drop for SimBus {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn build_world(cfg: &Config) -> World {
    let world_cfg = cfg.load_world().expect("the standard world loads");
    World::new(&WorldSetup {
        world: &world_cfg,
        arm: &cfg.arm,
        servo: &cfg.servo,
        rc: &cfg.rc,
        mocap_ids: [cfg.mocap.quad_id, cfg.mocap.pickup_id, cfg.mocap.dropoff_id],
        mission: Event::PickPlace,
        seed: 7,
    })
}

fn serve_world(master: TTYPort, shared: &Mutex<Shared>, stop: &AtomicBool) {
    let cfg = config();
    let mut world = build_world(&cfg);
    let mut emulator = ServoBusEmulator::new(master, cfg.servo.ids).expect("the emulator starts");
    let tick_ns = u128::from(world.tick_ns());
    let start = Instant::now();
    let mut ticks = 0u64;
    while !stop.load(Ordering::Relaxed) {
        if start.elapsed() >= SERVE_AT_MOST {
            shared.lock().unwrap_or_else(|e| e.into_inner()).expired = true;
            eprintln!("the simulated servo bus stops serving after {SERVE_AT_MOST:?}: was its SimBus never dropped?");
            return;
        }
        {
            let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
            world.faults_mut().unplug_only(s.unplugged);
            world.faults_mut().servo_hardware_error = s.hardware_error;
            emulator.set_noise(s.noise);
            s.applied = s.generation;
        }
        emulator.poll(&mut world);
        let due = (start.elapsed().as_nanos() / tick_ns) as u64;
        let behind = due.saturating_sub(ticks).min(MAX_CATCH_UP_TICKS);
        for _ in 0..behind {
            world.tick();
        }
        ticks += behind;
        let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
        for i in 0..SERVO_COUNT {
            if let Some(r) = world.read_servo(i) {
                s.positions[i] = r.position;
            }
        }
        s.stats = emulator.stats();
        s.ticks = ticks;
        drop(s);
        std::thread::sleep(Duration::from_micros(100));
    }
}

/// Polls `probe` until it returns `Some`, failing the test after [`PATIENCE`].
pub fn eventually<T>(what: &str, mut probe: impl FnMut() -> Option<T>) -> T {
    let until = Instant::now() + PATIENCE;
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(Instant::now() < until, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}
