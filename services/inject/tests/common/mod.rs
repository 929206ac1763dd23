//! Test benches for the injector: a fake "real" publisher, and a recorder standing in for
//! control, each on its own thread and node, on an instance of its own. Every wait has a
//! deadline.
#![allow(dead_code)]

use iceoryx2::prelude::ZeroCopySend;
use quadpipe_inject::{is_injected_seq, InjectReport, Injection};
use quadpipe_shared::config::FailsafeConfig;
use quadpipe_shared::ipc::{self, Bus, Topic};
use quadpipe_shared::msg::{Body, PoseSample, RigidBody, Stamped};
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns};
use quadpipe_shared::Config;
use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

/// Longest any thread of a test runs, or any test waits for something.
pub const PATIENCE: Duration = Duration::from_secs(15);
pub const MS: u64 = 1_000_000;
/// How long after its stamp a fresh sample may reach the recorder: its thread, descheduled on a
/// loaded machine, drains late. Still far below the stale fault's one second.
pub const FRESH_NS: u64 = 100 * MS;

/// A unique iceoryx2 instance for one test.
pub fn instance(suffix: &str) -> String {
    format!("t{}{}", std::process::id() % 100_000, suffix)
}

/// Not every test binary that includes this module uses it.
#[allow(unused_imports)]
pub use quadpipe_shared::test_support::InstanceResidue as Residue;

pub fn config() -> Config {
    Config::load_default().expect("the shipped config loads")
}

pub fn failsafe_config() -> FailsafeConfig {
    config().failsafe
}

fn deadline() -> u64 {
    monotonic_ns() + PATIENCE.as_nanos() as u64
}

/// The real publisher of a service: `make(seq, now)` at `rate_hz` until stopped.
pub struct FakePublisher {
    /// `UniquePublisherId::value()` of its publisher.
    pub id: u128,
    stop: Arc<AtomicBool>,
    published: Arc<AtomicU64>,
    thread: Option<JoinHandle<u64>>,
}

impl FakePublisher {
    pub fn start<T, F>(instance: &str, topic: &'static Topic<T>, rate_hz: f64, mut make: F) -> Self
    where
        T: ZeroCopySend + Debug + Copy + 'static,
        F: FnMut(u64, u64) -> T + Send + 'static,
    {
        let stop = Arc::new(AtomicBool::new(false));
        let published = Arc::new(AtomicU64::new(0));
        let (tx, rx) = mpsc::channel();
        let thread = {
            let (stop, published, instance) = (Arc::clone(&stop), Arc::clone(&published), instance.to_string());
            std::thread::spawn(move || {
                let bus = Bus::open(&instance, "fake-real").expect("bus");
                let publisher = bus.publisher(topic).expect("publisher");
                tx.send(publisher.id().value()).expect("ready");
                let period = (1e9 / rate_hz) as u64;
                let end = deadline();
                let mut next = monotonic_ns();
                let mut seq = 0u64;
                while !stop.load(Ordering::Relaxed) && next < end {
                    sleep_until_ns(next);
                    seq += 1;
                    ipc::publish(&publisher, &make(seq, monotonic_ns())).expect("publish");
                    published.store(seq, Ordering::Release);
                    next += period;
                }
                seq
            })
        };
        let id = rx.recv_timeout(PATIENCE).expect("fake publisher ready");
        Self { id, stop, published, thread: Some(thread) }
    }

    /// Waits (bounded by [`PATIENCE`]) until it has published `more` samples beyond those it had
    /// when called. A subscriber has a sample in its queue once it is published.
    pub fn wait_for_more(&self, more: u64) {
        let target = self.published.load(Ordering::Acquire) + more;
        let end = deadline();
        while self.published.load(Ordering::Acquire) < target {
            assert!(monotonic_ns() < end, "the fake publisher did not publish {more} more samples within {PATIENCE:?}");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Stops it; returns how many samples it published.
    pub fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or(0, |t| t.join().expect("fake publisher thread"))
    }
}

impl Drop for FakePublisher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One sample as the stand-in for control received it.
#[derive(Debug, Clone, Copy)]
pub struct Received<T> {
    pub sample: T,
    pub origin: u128,
    pub received_ns: u64,
}

/// Stands in for control: drains a service every 200 µs and keeps everything, in order.
pub struct Recorder<T: Send + 'static> {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Vec<Received<T>>>>,
}

impl<T: ZeroCopySend + Debug + Copy + Send + 'static> Recorder<T> {
    pub fn start(instance: &str, topic: &'static Topic<T>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = mpsc::channel();
        let thread = {
            let (stop, instance) = (Arc::clone(&stop), instance.to_string());
            std::thread::spawn(move || {
                let bus = Bus::open(&instance, "fake-control").expect("bus");
                let subscriber = bus.subscriber(topic).expect("subscriber");
                tx.send(()).expect("ready");
                let mut got = Vec::new();
                let end = deadline();
                while !stop.load(Ordering::Relaxed) && monotonic_ns() < end {
                    while let Ok(Some(s)) = subscriber.receive() {
                        got.push(Received {
                            sample: *s.payload(),
                            origin: s.origin().value(),
                            received_ns: monotonic_ns(),
                        });
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                while let Ok(Some(s)) = subscriber.receive() {
                    got.push(Received {
                        sample: *s.payload(),
                        origin: s.origin().value(),
                        received_ns: monotonic_ns(),
                    });
                }
                got
            })
        };
        rx.recv_timeout(PATIENCE).expect("recorder ready");
        Self { stop, thread: Some(thread) }
    }

    /// Stops it; returns what it received. A sample published before the call is in its queue
    /// already (iceoryx2 delivers in the send call), and it drains the queue before it stops.
    pub fn finish(mut self) -> Vec<Received<T>> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or_else(Vec::new, |t| t.join().expect("recorder thread"))
    }
}

impl<T: Send + 'static> Drop for Recorder<T> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The samples not from `real`.
pub fn not_from<T: Copy>(got: &[Received<T>], real: u128) -> Vec<Received<T>> {
    got.iter().filter(|r| r.origin != real).copied().collect()
}

/// A healthy pose: every body tracked, level, the quad drifting slowly along x.
pub fn good_pose(seq: u64, now: u64) -> PoseSample {
    let body = |id: u32, p: [f64; 3]| RigidBody {
        id,
        tracking_valid: 1,
        position_m: p,
        orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        ..RigidBody::default()
    };
    let mut s = PoseSample { stamp_ns: now, seq, frame_number: seq, ..PoseSample::default() };
    *s.body_mut(Body::Quad) = body(1, [0.001 * (seq % 100) as f64, 0.0, 1.0]);
    *s.body_mut(Body::Pickup) = body(2, [1.5, 0.0, 0.75]);
    *s.body_mut(Body::Dropoff) = body(3, [-0.5, 1.0, 0.0]);
    s
}

/// Runs `injection` on this thread, with a stop flag nobody sets.
pub fn run(instance: &str, injection: &Injection) -> InjectReport {
    let stop = AtomicBool::new(false);
    quadpipe_inject::inject(instance, injection, &stop).expect("injection runs")
}

/// A rate-driven injection of `slots` slots sent each one, or skipped it because this shared
/// machine descheduled the injector past its lag bound (by design, and reported as `skipped`);
/// most were sent, and every one sent arrived (`received`).
pub fn assert_every_slot(report: &InjectReport, slots: u64, received: usize) {
    assert_eq!(report.published + report.skipped, slots, "{report:?}");
    assert!(report.published * 2 >= slots, "most slots sent: {report:?}");
    assert_eq!(received as u64, report.published, "every sample sent arrives: {report:?}");
}

/// Injected samples carry seq numbers from the injected range, strictly increasing.
pub fn assert_injected_seqs<T: Stamped>(samples: &[T]) {
    for s in samples {
        assert!(is_injected_seq(s.seq()), "seq {} is not from the injected range", s.seq());
    }
    for w in samples.windows(2) {
        assert!(w[1].seq() > w[0].seq(), "seq not increasing: {} then {}", w[0].seq(), w[1].seq());
    }
}

/// Each stamp is fresh: no later than its receipt, and at most `max_age_ns` before it.
pub fn assert_fresh<T: Stamped>(got: &[Received<T>], max_age_ns: u64) {
    for r in got {
        let stamp = r.sample.stamp_ns();
        assert!(stamp <= r.received_ns, "stamp {stamp} after receipt {}", r.received_ns);
        assert!(r.received_ns - stamp <= max_age_ns, "stamp {} ns old at receipt", r.received_ns - stamp);
    }
}

/// Sets a stop flag once a sample of interest has arrived: for a test that stops an injection
/// once it is under way, rather than after a time it hopes is long enough. Subscribed when
/// [`StopOnFirst::start`] returns; its thread ends when it has set the flag, when someone else
/// has, or after [`PATIENCE`] (setting the flag then too, so that what it stops still ends).
pub struct StopOnFirst {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<bool>>,
}

impl StopOnFirst {
    /// Watches `topic` and sets `stop` on the first sample for which `wanted` holds.
    pub fn start<T, F>(instance: &str, topic: &'static Topic<T>, stop: &Arc<AtomicBool>, mut wanted: F) -> Self
    where
        T: ZeroCopySend + Debug + Copy + Send + 'static,
        F: FnMut(&Received<T>) -> bool + Send + 'static,
    {
        let (tx, rx) = mpsc::channel();
        let thread = {
            let (stop, instance) = (Arc::clone(stop), instance.to_string());
            std::thread::spawn(move || {
                let bus = Bus::open(&instance, "stop-on-first").expect("bus");
                let subscriber = bus.subscriber(topic).expect("subscriber");
                tx.send(()).expect("ready");
                let end = deadline();
                let mut seen = false;
                while !seen && !stop.load(Ordering::Relaxed) && monotonic_ns() < end {
                    while let Ok(Some(s)) = subscriber.receive() {
                        let r =
                            Received { sample: *s.payload(), origin: s.origin().value(), received_ns: monotonic_ns() };
                        if wanted(&r) {
                            seen = true;
                            break;
                        }
                    }
                    if !seen {
                        std::thread::sleep(Duration::from_micros(200));
                    }
                }
                stop.store(true, Ordering::Relaxed);
                seen
            })
        };
        rx.recv_timeout(PATIENCE).expect("stop-on-first watcher ready");
        Self { stop: Arc::clone(stop), thread: Some(thread) }
    }

    /// Whether it saw the sample it waited for (false: the flag was set otherwise, or its
    /// patience ran out).
    pub fn saw_it(mut self) -> bool {
        self.thread.take().is_some_and(|t| t.join().expect("stop-on-first thread"))
    }
}

impl Drop for StopOnFirst {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
