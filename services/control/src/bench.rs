//! Benchmarks of the realtime machinery (issue 5): the control loop's wake lateness against a
//! bare timer loop with the same pinning, priority and schedule, in the same run; and one hop
//! of a pose-sized sample through iceoryx2 against UDP and a Unix socket on this machine.

use crate::cycle::{ControlLoop, Ports};
use crate::latency::{new_histogram, summary};
use crate::rt::{self, RtStatus};
use hdrhistogram::Histogram;
use quadpipe_shared::config::Config;
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{Event, PoseSample, RcMode, RcSample, ServoStatus};
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns, wait_until_ns};
use serde_json::{json, Value};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

/// Result of `bench loop`.
pub struct LoopBench {
    pub control: Histogram<u64>,
    pub bare: Histogram<u64>,
    pub deadline_ns: u64,
    pub cycles: u64,
    pub rt: RtStatus,
    pub spin_us: f64,
    /// The control loop's own stage histograms over the run.
    pub control_stages: Value,
    pub control_causes: LateCauses,
    pub bare_causes: LateCauses,
    /// Each pair of adjacent cycles (one of each loop) compared: missed the deadline, and late
    /// by more than 1 µs.
    pub miss_pairs: PairedCount,
    pub late_pairs: PairedCount,
    /// Stopped by SIGINT / SIGTERM before `seconds` had passed.
    pub stopped_early: bool,
}

/// Pairs of adjacent cycles, one of each loop in random order, sorted by which of the two met a
/// criterion (missed the deadline, say). Because the order is drawn independently of anything on
/// the machine, if control's work changed nothing each pair where only one loop met it would be
/// a fair coin: the excess (control − bare) then has mean 0 and standard deviation
/// √(those pairs). That is the noise any run of this length carries, whatever the machine does.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PairedCount {
    pub both: u64,
    pub control_only: u64,
    pub bare_only: u64,
}

impl PairedCount {
    fn note(&mut self, control: bool, bare: bool) {
        match (control, bare) {
            (true, true) => self.both += 1,
            (true, false) => self.control_only += 1,
            (false, true) => self.bare_only += 1,
            (false, false) => {}
        }
    }

    /// Control's count minus bare's.
    pub fn excess(&self) -> i64 {
        self.control_only as i64 - self.bare_only as i64
    }

    /// Half-width of the two-sided 95 % band of the excess that the random order alone gives
    /// (normal approximation of the fair coins).
    pub fn order_noise_95(&self) -> f64 {
        1.96 * ((self.control_only + self.bare_only) as f64).sqrt()
    }

    fn to_json(self) -> Value {
        json!({
            "both": self.both,
            "control_only": self.control_only,
            "bare_only": self.bare_only,
            "excess": self.excess(),
            "order_noise_95": self.order_noise_95(),
        })
    }
}

/// The target of SPEC §10 for misses: control's no more than bare's + this share of cycles.
pub const ALLOWED_EXCESS_MISS_SHARE: f64 = 1e-4;

/// The misses target read against the run's own noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissVerdict {
    pub allowed_excess: f64,
    pub met: bool,
    /// The excess lies inside the random order's 95 % band: no evidence that control misses more.
    pub inside_order_noise: bool,
    /// Cycles of each loop a run would need for the band to shrink to the allowance, at this
    /// run's rate of pairs where only one loop missed (the band grows as √cycles, the allowance as
    /// cycles).
    pub cycles_to_resolve: u64,
}

impl MissVerdict {
    pub fn of(pairs: &PairedCount, cycles: u64) -> MissVerdict {
        let allowed_excess = ALLOWED_EXCESS_MISS_SHARE * cycles as f64;
        let excess = pairs.excess() as f64;
        let noise = pairs.order_noise_95();
        let cycles_to_resolve = if noise <= allowed_excess || allowed_excess <= 0.0 {
            cycles
        } else {
            (cycles as f64 * (noise / allowed_excess).powi(2)).ceil() as u64
        };
        MissVerdict {
            allowed_excess,
            met: excess <= allowed_excess,
            inside_order_noise: excess <= noise,
            cycles_to_resolve,
        }
    }
}

/// What the cycles of one loop that woke more than 1 µs late were doing when their scheduled
/// wake-up (the "deadline" of the names) passed, each as `[late, missed]` (missed: later than
/// the `wake_lateness` deadline). Both loops wait the same way; only control has work (the
/// warm-up) in its wait.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LateCauses {
    /// The timer woke after the deadline: there was no spin and no warm-up.
    pub timer_woke_after_deadline: [u64; 2],
    /// The work before the deadline (control's warm-up) ended after it.
    pub early_work_ended_after_deadline: [u64; 2],
    /// The wait had done its work and was spinning: an interruption spanned the deadline.
    pub interrupted_in_the_last_spin: [u64; 2],
}

impl LateCauses {
    /// Accounts one cycle woken `late_ns` after `scheduled_ns`; `early_work_end_ns` is when
    /// the wait's early work ended (`None`: the timer woke too late for it).
    fn note(&mut self, scheduled_ns: u64, late_ns: u64, miss_ns: u64, early_work_end_ns: Option<u64>) {
        if late_ns <= 1_000 {
            return;
        }
        let cause = match early_work_end_ns {
            None => &mut self.timer_woke_after_deadline,
            Some(end) if end > scheduled_ns => &mut self.early_work_ended_after_deadline,
            Some(_) => &mut self.interrupted_in_the_last_spin,
        };
        cause[0] += 1;
        cause[1] += u64::from(late_ns > miss_ns);
    }

    fn to_json(self) -> Value {
        let pair = |[late, missed]: [u64; 2]| json!({ "late": late, "missed": missed });
        json!({
            "timer_woke_after_deadline": pair(self.timer_woke_after_deadline),
            "early_work_ended_after_deadline": pair(self.early_work_ended_after_deadline),
            "interrupted_in_the_last_spin": pair(self.interrupted_in_the_last_spin),
        })
    }
}

impl LoopBench {
    pub fn to_json(&self) -> Value {
        let p99 = |h: &Histogram<u64>| h.value_at_quantile(0.99).max(1) as f64;
        // Both loops spin to the deadline, so most cycles wake within nanoseconds of it and p99
        // falls in the tail of host interruptions only when more than 1 % of cycles were late.
        let late_over_1us = |h: &Histogram<u64>| h.len() - h.count_between(0, 1_000);
        let verdict = MissVerdict::of(&self.miss_pairs, self.cycles);
        json!({
            "control": summary(&self.control),
            "bare": summary(&self.bare),
            "p99_ratio": p99(&self.control) / p99(&self.bare),
            "deadline_ns": self.deadline_ns,
            "cycles": self.cycles,
            "control_misses": self.miss_pairs.both + self.miss_pairs.control_only,
            "bare_misses": self.miss_pairs.both + self.miss_pairs.bare_only,
            "control_late_over_1us": late_over_1us(&self.control),
            "bare_late_over_1us": late_over_1us(&self.bare),
            "control_late_causes": self.control_causes.to_json(),
            "bare_late_causes": self.bare_causes.to_json(),
            "miss_pairs": self.miss_pairs.to_json(),
            "late_over_1us_pairs": self.late_pairs.to_json(),
            "misses_target": json!({
                "allowed_excess": verdict.allowed_excess,
                "met": verdict.met,
                "inside_order_noise": verdict.inside_order_noise,
                "cycles_to_resolve": verdict.cycles_to_resolve,
            }),
            "stopped_early": self.stopped_early,
            "spin_us": self.spin_us,
            "rt": self.rt.to_json(),
            "control_stages": self.control_stages,
        })
    }
}

/// Pairs of cycles (one of each loop) that `bench_loop` runs for `seconds` of each at `rate_hz`.
pub fn loop_pairs(seconds: f64, rate_hz: f64) -> u64 {
    ((seconds * rate_hz).round() as u64).max(1)
}

/// The private iceoryx2 instances of `bench ipc` and `bench loop` are these and the pid.
const IPC_INSTANCE_KIND: &str = "benchipc";
const LOOP_INSTANCE_KIND: &str = "bench";

/// Runs the bare timer loop and the control loop in turns of one cycle on one schedule at
/// `rate_hz`, `seconds × rate_hz` cycles each (so each loop wakes every other period on
/// average, 1 to 3 periods apart, and the run takes `2 × seconds`), pinned to the configured
/// CPU with SCHED_FIFO, locked memory and /dev/cpu_dma_latency held at 0 when configured and
/// permitted.
/// The control loop gets live inputs from a publisher thread on another CPU (pose 120 Hz, RC
/// 50 Hz in AUTO / HOVER, servo status 100 Hz) on a private iceoryx2 instance, so it flies the
/// outer loop.
///
/// Turns of one cycle on one unbroken schedule: this VM's late wake-ups come in bursts of 1–9
/// consecutive cycles (a host preemption of a few ms, then the catch-up cycles). With turns of
/// 10 cycles a burst fell on one loop, and the two loops' miss counts differed by up to 34 (of
/// ~150) in 20 s runs; with turns of one a burst splits between them.
///
/// `pairs_done` counts the pairs run (for a progress display on another thread); setting `stop`
/// ends the run after the current pair, with the figures of the pairs run.
pub fn bench_loop(
    cfg: &Config,
    seconds: f64,
    rate_hz: f64,
    no_rt: bool,
    pairs_done: &AtomicU64,
    stop: &AtomicBool,
) -> Result<LoopBench, String> {
    let period = (1e9 / rate_hz).round() as u64;
    let pairs = loop_pairs(seconds, rate_hz);
    clean_after_dead_runs(LOOP_INSTANCE_KIND);
    let instance = format!("{LOOP_INSTANCE_KIND}{}", std::process::id());
    let bus = Bus::open(&instance, "quadpipe-bench-loop").map_err(|e| e.to_string())?;
    let mut control = ControlLoop::new(cfg, Ports::open(&bus).map_err(|e| e.to_string())?);

    let feeder_stop = Arc::new(AtomicBool::new(false));
    let feeder = spawn_feeder(&instance, cfg.control_loop.cpu, Arc::clone(&feeder_stop))?;

    let lc = &cfg.control_loop;
    let (status, _idle_guard) = rt::apply_with_idle_guard(&rt::RtRequest::from_config(lc, no_rt));
    let deadline_ns = (lc.deadlines.wake_lateness_us * 1000.0).round() as u64;
    let mut bare = new_histogram();
    let mut control_lateness = new_histogram();
    // Both loops wait the same way (config control_loop.spin_us: sleep, then spin to the
    // deadline); only the control loop has work to do.
    let spin_ns = quadpipe_shared::s_to_ns(lc.spin_us * 1e-6);
    let warm_ns = quadpipe_shared::s_to_ns(lc.warm_up_us * 1e-6);
    // The early work of both loops notes when it ended (for the late causes); with no warm-up
    // configured it runs at the deadline and is only that note.
    let early_ns = warm_ns.max(1);
    let (mut control_causes, mut bare_causes) = (LateCauses::default(), LateCauses::default());
    // Which loop goes first in each pair is drawn at random (a fixed seed: the same order
    // every run), so that nothing periodic on the machine lines up with one of them.
    let mut order = 0x9E37_79B9_7F4A_7C15u64;
    // One absolute schedule for both: a cycle woken late is followed by catch-up cycles that
    // wake at once, and those fall to both loops alike.
    let (mut miss_pairs, mut late_pairs) = (PairedCount::default(), PairedCount::default());
    let mut pairs_run = 0;
    let mut next = monotonic_ns() + period;
    while pairs_run < pairs && !stop.load(Ordering::Relaxed) {
        order ^= order << 13;
        order ^= order >> 7;
        order ^= order << 17;
        let bare_first = order & 1 == 0;
        // Whether each loop's cycle of this pair was late by over 1 µs / missed, [control, bare].
        let (mut late_1us, mut missed) = ([false; 2], [false; 2]);
        for control_turn in [!bare_first, bare_first] {
            let mut early_end = None;
            let late = if control_turn {
                let wake = wait_until_ns(next, spin_ns, early_ns, || {
                    if warm_ns > 0 {
                        control.warm_up(next);
                    }
                    early_end = Some(monotonic_ns());
                });
                let late = wake.saturating_sub(next);
                control.run_cycle(next, wake);
                control_lateness.saturating_record(late.max(1));
                control_causes.note(next, late, deadline_ns, early_end);
                late
            } else {
                let wake = wait_until_ns(next, spin_ns, early_ns, || early_end = Some(monotonic_ns()));
                let late = wake.saturating_sub(next);
                bare.saturating_record(late.max(1));
                bare_causes.note(next, late, deadline_ns, early_end);
                late
            };
            let side = usize::from(!control_turn);
            late_1us[side] = late > 1_000;
            missed[side] = late > deadline_ns;
            next += period;
        }
        late_pairs.note(late_1us[0], late_1us[1]);
        miss_pairs.note(missed[0], missed[1]);
        pairs_run += 1;
        pairs_done.store(pairs_run, Ordering::Relaxed);
    }
    rt::restore_normal_scheduling();
    feeder_stop.store(true, Ordering::Relaxed);
    let _ = feeder.join();
    let mut control_stages = control.stages.to_json();
    control_stages["warm_ups_skipped"] = json!(control.warm_ups_skipped());
    control_stages["warm_up_stages_cut"] = json!(control.warm_up_stages_cut);
    control_stages["warm_up_stalls"] = control.warm_up_stalls_json();
    drop(control);
    drop(bus);
    let _ = ipc::cleanup_dead_nodes(&instance);
    ipc::remove_instance_residue(&instance);
    Ok(LoopBench {
        control: control_lateness,
        bare,
        deadline_ns,
        cycles: pairs_run,
        rt: status,
        spin_us: lc.spin_us,
        control_stages,
        control_causes,
        bare_causes,
        miss_pairs,
        late_pairs,
        stopped_early: pairs_run < pairs,
    })
}

/// Publishes synthetic pose, RC and servo samples at their rates, on a CPU other than
/// control's, until `stop`.
fn spawn_feeder(
    instance: &str,
    control_cpu: usize,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, String> {
    ipc::validate_instance(instance).map_err(|e| e.to_string())?;
    let instance = instance.to_string();
    Ok(std::thread::spawn(move || {
        if let Some(cpu) = (0..rt::online_cpus()).find(|&c| c != control_cpu) {
            rt::pin_current_thread(cpu);
        }
        let Ok(bus) = Bus::open(&instance, "quadpipe-bench-feeder") else { return };
        let (Ok(pose), Ok(rc), Ok(servo)) =
            (bus.publisher(&ipc::POSE), bus.publisher(&ipc::RC), bus.publisher(&ipc::SERVO_STATUS))
        else {
            return;
        };
        let mut k = 0u64;
        let start = monotonic_ns();
        while !stop.load(Ordering::Relaxed) {
            k += 1;
            sleep_until_ns(start + k * 1_000_000);
            let now = monotonic_ns();
            if k % 8 == 0 {
                let mut p = PoseSample { stamp_ns: now, seq: k / 8, ..PoseSample::default() };
                p.bodies[0].tracking_valid = 1;
                p.bodies[0].orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
                // A slow circle, so the outer loop has something to correct.
                let t = now as f64 * 1e-9;
                p.bodies[0].position_m = [0.05 * t.sin(), 0.05 * t.cos(), 1.0];
                let _ = ipc::publish(&pose, &p);
            }
            if k % 20 == 0 {
                // The pilot has selected AUTO / HOVER: the control loop flies the outer loop.
                let r = RcSample {
                    stamp_ns: now,
                    seq: k / 20,
                    channels_us: [1500; 8],
                    mode: RcMode::Auto as u8,
                    event: Event::Hover as u8,
                    ..RcSample::default()
                };
                let _ = ipc::publish(&rc, &r);
            }
            if k % 10 == 0 {
                let mut s = ServoStatus { stamp_ns: now, seq: k / 10, ..ServoStatus::default() };
                for servo in &mut s.servos {
                    servo.position = 512;
                    servo.responding = 1;
                }
                let _ = ipc::publish(&servo, &s);
            }
        }
    }))
}

/// The transports `bench ipc` measures, one round each, in the order it measures them.
pub const IPC_TRANSPORTS: [&str; 7] =
    ["iceoryx2", "iceoryx2_loan_at_send", "iceoryx2_blackboard", "udp", "udp_polled", "uds", "floor"];

/// SPEC §10: one iceoryx2 hop at p50 ≤ 1 µs, and at least 20× below UDP on loopback in the
/// same run.
pub const HOP_P50_MAX_NS: u64 = 1_000;
pub const UDP_OVER_ICEORYX2_MIN: f64 = 20.0;

/// Result of `bench ipc`: one-way latency of one pose-sized sample, sender stamp to the
/// receiver holding it, per transport.
pub struct IpcBench {
    pub results: Vec<(&'static str, Hop)>,
    pub messages: u64,
    pub gap_us: f64,
    /// How long before each send the iceoryx2 sender loaned its sample (none when not less
    /// than the gap).
    pub loan_ahead_us: f64,
}

impl IpcBench {
    /// What makes a transport's figures untrustworthy: samples that never arrived (a broken
    /// receiver leaves an empty histogram, whose p50 reads 0), or both ends on one CPU.
    pub fn warnings(&self) -> Vec<String> {
        let two_cpus = rt::online_cpus() > 1;
        let mut out = Vec::new();
        for (name, h) in &self.results {
            let taken = h.delivered.len();
            if taken < h.sent {
                out.push(format!("{name}: {taken} of {} samples arrived; its ratios are left out", h.sent));
            }
            if two_cpus && (h.sender_cpu.is_none() || h.sender_cpu == h.receiver_cpu) {
                out.push(format!("{name}: sender and receiver ran on one CPU ({:?}): pinning failed", h.sender_cpu));
            }
        }
        out
    }

    /// The run read against SPEC §10's hop targets; `null` where a transport's samples did not
    /// all arrive. `floor_over_p50_max`: the one-slot floor itself was over the p50 limit, so no
    /// shared-memory transport could have met it in this run (a busy or cold machine).
    fn targets(&self, p50: &dyn Fn(&str) -> Option<f64>) -> Value {
        let iceoryx2 = p50("iceoryx2");
        let ratio = p50("udp").zip(iceoryx2).map(|(udp, iox)| udp / iox);
        json!({
            "iceoryx2_p50_max_ns": HOP_P50_MAX_NS,
            "iceoryx2_p50_met": iceoryx2.map(|p| p <= HOP_P50_MAX_NS as f64),
            "udp_over_iceoryx2_min": UDP_OVER_ICEORYX2_MIN,
            "udp_over_iceoryx2_met": ratio.map(|r| r >= UDP_OVER_ICEORYX2_MIN),
            "floor_over_p50_max": p50("floor").map(|p| p > HOP_P50_MAX_NS as f64),
        })
    }

    fn complete(&self, name: &str) -> Option<&Hop> {
        self.results.iter().find(|(n, h)| *n == name && h.sent > 0 && h.delivered.len() >= h.sent).map(|(_, h)| h)
    }
}

impl IpcBench {
    pub fn to_json(&self) -> Value {
        let mut out = serde_json::Map::new();
        let mut send = serde_json::Map::new();
        let mut gave_up = serde_json::Map::new();
        let mut cpus = serde_json::Map::new();
        for (name, h) in &self.results {
            out.insert(name.to_string(), summary(&h.delivered));
            send.insert(name.to_string(), summary(&h.send));
            gave_up.insert(name.to_string(), json!(h.gave_up));
            cpus.insert(name.to_string(), json!({"sender": h.sender_cpu, "receiver": h.receiver_cpu}));
        }
        out.insert("send".into(), Value::Object(send));
        out.insert("sender_gave_up".into(), Value::Object(gave_up));
        out.insert("cpus".into(), Value::Object(cpus));
        let p50 = |name: &str| self.complete(name).map(|h| h.delivered.value_at_quantile(0.5).max(1) as f64);
        if let (Some(udp), Some(iox)) = (p50("udp"), p50("iceoryx2")) {
            out.insert("udp_over_iceoryx2_p50".into(), json!(udp / iox));
        }
        if let (Some(uds), Some(iox)) = (p50("uds"), p50("iceoryx2")) {
            out.insert("uds_over_iceoryx2_p50".into(), json!(uds / iox));
        }
        if let (Some(udp), Some(floor)) = (p50("udp"), p50("floor")) {
            out.insert("udp_over_floor_p50".into(), json!(udp / floor));
        }
        out.insert("targets".into(), self.targets(&p50));
        out.insert("messages".into(), json!(self.messages));
        out.insert("gap_us".into(), json!(self.gap_us));
        let loaned_ahead = self.loan_ahead_us > 0.0 && self.loan_ahead_us < self.gap_us;
        out.insert("loan_ahead_us".into(), json!(if loaned_ahead { self.loan_ahead_us } else { 0.0 }));
        out.insert("payload_bytes".into(), json!(std::mem::size_of::<PoseSample>()));
        out.insert("warnings".into(), json!(self.warnings()));
        Value::Object(out)
    }
}

/// One transport's figures: stamp → the receiver holding the sample, and stamp → the sender's
/// send call returned (iceoryx2's returns before the receiver looks; a socket's may return
/// after the kernel has woken the receiver and handed it the datagram).
pub struct Hop {
    /// Samples sent: `messages`, or fewer when the run was stopped.
    pub sent: u64,
    pub delivered: Histogram<u64>,
    pub send: Histogram<u64>,
    /// Samples the sender stopped waiting for (the receiver had not taken them in 5 ms) before
    /// sending the next; a queue delivers them later, the one-slot floor may not.
    pub gave_up: u64,
    /// The CPUs the sender and the receiver ran on at the end.
    pub sender_cpu: Option<usize>,
    pub receiver_cpu: Option<usize>,
}

/// A one-way hop measured ping-pong style: the sender stamps and sends one sample, the
/// receiver (on another CPU) takes it and records now − stamp, and only then, `gap_ns` after
/// the previous one (as between real samples), does the sender send the next: no sample
/// queues behind another, and a blocked receiver has gone idle again.
fn hop<S, M, R>(stop: &AtomicBool, messages: u64, gap_ns: u64, cpus: (usize, usize), send: S, make_recv: M) -> Hop
where
    S: FnMut(&PoseSample),
    M: FnOnce() -> R + Send,
    R: FnMut() -> Option<Held>,
{
    hop_prepared(stop, messages, gap_ns, cpus, (0, || {}), send, make_recv)
}

/// [`hop`], with `prepare.1` run `prepare.0` ns before each send is due (0: never), as the
/// mocap driver loans its sample ahead of the next frame. Setting `stop` ends it after the
/// sample in flight.
fn hop_prepared<P, S, M, R>(
    stop: &AtomicBool,
    messages: u64,
    gap_ns: u64,
    cpus: (usize, usize),
    (lead_ns, mut prepare): (u64, P),
    mut send: S,
    make_recv: M,
) -> Hop
where
    P: FnMut(),
    S: FnMut(&PoseSample),
    M: FnOnce() -> R + Send,
    R: FnMut() -> Option<Held>,
{
    /// How long the sender waits for one sample to arrive before sending the next.
    const ACK_TIMEOUT_NS: u64 = 5_000_000;
    const LAST_ACK_TIMEOUT_NS: u64 = 1_000_000_000;
    const SPIN_GAP_BELOW_NS: u64 = 100_000;
    const ACK_SPIN_NS: u64 = 50_000;
    let received = AtomicU64::new(0);
    let ready = AtomicBool::new(false);
    let finished = AtomicBool::new(false);
    let mut hist = new_histogram();
    let mut send_hist = new_histogram();
    let mut gave_up = 0;
    let mut sent = 0;
    let (mut sender_cpu, mut receiver_cpu) = (None, None);
    std::thread::scope(|scope| {
        let (received, ready, finished) = (&received, &ready, &finished);
        let receiver = scope.spawn(move || {
            rt::pin_current_thread(cpus.1);
            let mut recv = make_recv();
            let mut h = new_histogram();
            ready.store(true, Ordering::Release);
            while !finished.load(Ordering::Acquire) {
                if let Some(held) = recv() {
                    h.saturating_record(held.at_ns.saturating_sub(held.pose.stamp_ns).max(1));
                    received.store(held.pose.seq, Ordering::Release);
                }
            }
            (h, rt::current_cpu())
        });
        rt::pin_current_thread(cpus.0);
        while !ready.load(Ordering::Acquire) {
            std::hint::spin_loop();
        }
        let mut next = monotonic_ns() + gap_ns;
        for i in 1..=messages {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            sent = i;
            // Short gaps are spun (the sender stays warm, as a busy publisher is); long ones
            // slept (as a driver waiting for its device is).
            let wait_until = |t: u64| {
                if gap_ns < SPIN_GAP_BELOW_NS {
                    while monotonic_ns() < t {
                        std::hint::spin_loop();
                    }
                } else {
                    sleep_until_ns(t);
                }
            };
            if lead_ns > 0 && lead_ns < gap_ns {
                wait_until(next - lead_ns);
                prepare();
            }
            wait_until(next);
            next += gap_ns;
            let mut p = PoseSample { seq: i, ..PoseSample::default() };
            p.stamp_ns = monotonic_ns();
            send(&p);
            send_hist.saturating_record(monotonic_ns().saturating_sub(p.stamp_ns).max(1));
            // Spin for the receiver's acknowledgement, but not for long without yielding: the
            // kernel's network softirq may need this CPU to deliver a datagram.
            let give_up = p.stamp_ns + ACK_TIMEOUT_NS;
            let spin_until = p.stamp_ns + ACK_SPIN_NS;
            while received.load(Ordering::Acquire) < i {
                let now = monotonic_ns();
                if now >= give_up {
                    gave_up += 1;
                    break;
                }
                if now < spin_until {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
        // Nothing comes after the last sample to carry it, so it gets longer than the others: a
        // receiver descheduled past ACK_TIMEOUT_NS would otherwise be stopped before reading it.
        let last_deadline = monotonic_ns() + LAST_ACK_TIMEOUT_NS;
        let last_was_late = received.load(Ordering::Acquire) < sent;
        while received.load(Ordering::Acquire) < sent && monotonic_ns() < last_deadline {
            std::thread::yield_now();
        }
        if last_was_late && received.load(Ordering::Acquire) >= sent {
            gave_up -= 1;
        }
        finished.store(true, Ordering::Release);
        sender_cpu = rt::current_cpu();
        (hist, receiver_cpu) = receiver.join().unwrap_or_else(|_| (new_histogram(), None));
    });
    Hop { sent, delivered: hist, send: send_hist, gave_up, sender_cpu, receiver_cpu }
}

/// A pose as its receiver has it in hand, and when: before an iceoryx2 sample is released,
/// after a datagram is read.
struct Held {
    pose: PoseSample,
    at_ns: u64,
}

impl Held {
    fn now(pose: PoseSample) -> Self {
        Held { at_ns: monotonic_ns(), pose }
    }
}

fn as_bytes(p: &PoseSample) -> &[u8] {
    // SAFETY: PoseSample is repr(C), Copy and fully initialised (padding fields included).
    unsafe { std::slice::from_raw_parts((p as *const PoseSample).cast::<u8>(), std::mem::size_of::<PoseSample>()) }
}

fn from_bytes(b: &[u8]) -> Option<PoseSample> {
    if b.len() != std::mem::size_of::<PoseSample>() {
        return None;
    }
    let mut p = PoseSample::default();
    // SAFETY: sizes checked; every bit pattern is a valid PoseSample (integers and floats).
    unsafe { std::ptr::copy_nonoverlapping(b.as_ptr(), (&mut p as *mut PoseSample).cast::<u8>(), b.len()) };
    Some(p)
}

/// [`hop`] over a socket: the pose's bytes as one datagram each way.
fn datagram_hop(
    stop: &AtomicBool,
    messages: u64,
    gap_ns: u64,
    cpus: (usize, usize),
    send: impl Fn(&[u8]) -> std::io::Result<usize>,
    mut recv: impl FnMut(&mut [u8]) -> std::io::Result<usize> + Send,
) -> Hop {
    hop(
        stop,
        messages,
        gap_ns,
        cpus,
        |p| {
            let _ = send(as_bytes(p));
        },
        move || {
            let mut buf = [0u8; 1024];
            move || recv(&mut buf).ok().and_then(|n| from_bytes(&buf[..n])).map(Held::now)
        },
    )
}

const POSE_WORDS: usize = std::mem::size_of::<PoseSample>() / 8;
const _: () = assert!(POSE_WORDS * 8 == std::mem::size_of::<PoseSample>());

/// One pose-sized slot in memory both CPUs see, and a sequence number stored after it: no
/// transport at all, only the cache lines a pose fills moving from one CPU to the other. Any
/// shared-memory hop (iceoryx2's included) costs at least this on the machine, so UDP's hop over
/// this one is the most any shared-memory transport could be below UDP here.
#[repr(C, align(64))]
struct SharedSlot {
    words: [AtomicU64; POSE_WORDS],
    seq: AtomicU64,
}

impl SharedSlot {
    fn new() -> Self {
        Self { words: std::array::from_fn(|_| AtomicU64::new(0)), seq: AtomicU64::new(0) }
    }

    fn write(&self, p: &PoseSample) {
        for (word, bytes) in self.words.iter().zip(as_bytes(p).chunks_exact(8)) {
            word.store(u64::from_ne_bytes(bytes.try_into().unwrap_or_default()), Ordering::Relaxed);
        }
        self.seq.store(p.seq, Ordering::Release);
    }

    /// The pose, once its sequence number differs from `last_seq`. The sender writes the next
    /// only after this one was taken (or given up on), so a read is never torn in practice.
    fn read_new(&self, last_seq: &mut u64) -> Option<PoseSample> {
        let seq = self.seq.load(Ordering::Acquire);
        if seq == *last_seq {
            return None;
        }
        *last_seq = seq;
        let mut bytes = [0u8; POSE_WORDS * 8];
        for (word, out) in self.words.iter().zip(bytes.chunks_exact_mut(8)) {
            out.copy_from_slice(&word.load(Ordering::Relaxed).to_ne_bytes());
        }
        from_bytes(&bytes)
    }
}

/// The iceoryx2 round: the pose published as the mocap driver does, its sample loaned
/// `loan_ahead_ns` before it is due (0: when it is sent).
fn iceoryx2_hop(
    stop: &AtomicBool,
    messages: u64,
    gap_ns: u64,
    cpus: (usize, usize),
    loan_ahead_ns: u64,
) -> Result<Hop, String> {
    let instance = format!("{IPC_INSTANCE_KIND}{}", std::process::id());
    let bus = Bus::open(&instance, "quadpipe-bench-ipc-tx").map_err(|e| e.to_string())?;
    let publisher = bus.publisher(&ipc::POSE).map_err(|e| e.to_string())?;
    let rx_instance = instance.clone();
    let loan = std::cell::RefCell::new(None);
    let hop = hop_prepared(
        stop,
        messages,
        gap_ns,
        cpus,
        (loan_ahead_ns, || *loan.borrow_mut() = publisher.loan_uninit().ok()),
        |p| {
            let _ = ipc::publish_loaned(&publisher, loan.borrow_mut().take(), p);
        },
        move || {
            let rx = Bus::open(&rx_instance, "quadpipe-bench-ipc-rx")
                .and_then(|bus| bus.subscriber(&ipc::POSE).map(|sub| (bus, sub)));
            move || match &rx {
                // Timed while the sample is held, before it is released.
                Ok((_, sub)) => sub.receive().ok().flatten().map(|s| Held::now(*s.payload())),
                Err(_) => None,
            }
        },
    );
    drop((loan, publisher, bus));
    let _ = ipc::cleanup_dead_nodes(&instance);
    ipc::remove_instance_residue(&instance);
    Ok(hop)
}

/// The blackboard round: the pose as the value of one entry of an iceoryx2 blackboard (its
/// key-value pattern: the writer overwrites the entry in shared memory, a reader sees the newest
/// value and nothing queues), the least machinery iceoryx2 puts between two processes, against
/// the queue of publish-subscribe the pipeline runs on. The reader polls the entry's
/// generation and takes the value when it changes.
fn iceoryx2_blackboard_hop(stop: &AtomicBool, messages: u64, gap_ns: u64, cpus: (usize, usize)) -> Result<Hop, String> {
    const SERVICE: &str = "bench/pose_blackboard";
    const POSE_KEY: u8 = 0;
    let instance = format!("{IPC_INSTANCE_KIND}{}", std::process::id());
    let bus = Bus::open(&instance, "quadpipe-bench-ipc-blackboard").map_err(|e| e.to_string())?;
    let failed = |what: &'static str| move |e: &dyn std::fmt::Debug| format!("blackboard {SERVICE}: {what}: {e:?}");
    let name = iceoryx2::prelude::ServiceName::new(SERVICE).map_err(|e| failed("name")(&e))?;
    let service = bus
        .node
        .service_builder(&name)
        .blackboard_creator::<u8>()
        .add_with_default::<PoseSample>(POSE_KEY)
        .max_readers(1)
        .create()
        .map_err(|e| failed("creating")(&e))?;
    let writer = service.writer_builder().create().map_err(|e| failed("writer")(&e))?;
    let entry = writer.entry::<PoseSample>(&POSE_KEY).map_err(|e| failed("writer's entry")(&e))?;
    let reader = service.reader_builder().create().map_err(|e| failed("reader")(&e))?;
    let reader_entry = reader.entry::<PoseSample>(&POSE_KEY).map_err(|e| failed("reader's entry")(&e))?;
    let read_entry = &reader_entry;
    let hop = hop(
        stop,
        messages,
        gap_ns,
        cpus,
        |p| entry.update_with_copy(*p),
        move || {
            let mut newest = read_entry.get();
            move || {
                if read_entry.is_up_to_date(&newest) {
                    return None;
                }
                newest = read_entry.get();
                Some(Held::now(*newest))
            }
        },
    );
    // Every handle holds the node; its files go only once the last is dropped.
    drop((entry, writer, reader_entry, reader, service, bus));
    let _ = ipc::cleanup_dead_nodes(&instance);
    ipc::remove_instance_residue(&instance);
    Ok(hop)
}

/// Cleans the iceoryx2 resources of earlier runs of a benchmark whose process died (SIGKILL, a
/// crash): their private instances are named `{kind}{pid}`, so no later run would otherwise
/// ever clean them. Returns the instances cleaned.
pub fn clean_after_dead_runs(kind: &str) -> Vec<String> {
    let prefix = ipc::file_prefix(kind);
    let prefix = prefix.trim_end_matches('_');
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return Vec::new() };
    let mut instances: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let pid = name.strip_prefix(prefix)?.split('_').next()?;
            (!pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())).then(|| pid.to_string())
        })
        .filter(|pid| *pid != std::process::id().to_string() && !std::path::Path::new("/proc").join(pid).exists())
        .map(|pid| format!("{kind}{pid}"))
        .collect();
    instances.sort();
    instances.dedup();
    for instance in &instances {
        let _ = ipc::cleanup_dead_nodes(instance);
        ipc::remove_instance_residue(instance);
    }
    instances
}

/// iceoryx2 (the receiver polls, as the control loop does) against UDP on 127.0.0.1 and a Unix
/// datagram socket (the receivers block, as LCM's do), UDP once more with its receiver polling
/// too, and the floor under any shared-memory hop on this machine ([`SharedSlot`]). Sender on
/// CPU 0, receiver on CPU 1, as the drivers and control run.
///
/// `loan_ahead_ns`: how long before it is due the iceoryx2 sender loans its sample (the mocap
/// driver's `loan_ahead_us`); the round with the loan taken at send time is measured too.
/// So is iceoryx2's blackboard, the newest-value pattern with the least machinery in the way.
///
/// Setting `stop` (Ctrl-C) ends the run after the sample in flight, each transport's resources
/// released; the figures are of the samples sent (`stopped_early`). `round_done` hears of each
/// round as it ends (its name in [`IPC_TRANSPORTS`], figures and number, from 1).
pub fn bench_ipc(
    messages: u64,
    gap_us: f64,
    loan_ahead_ns: u64,
    stop: &AtomicBool,
    round_done: &mut dyn FnMut(&str, &Hop, usize),
) -> Result<IpcBench, String> {
    clean_after_dead_runs(IPC_INSTANCE_KIND);
    let gap_ns = quadpipe_shared::s_to_ns(gap_us * 1e-6).max(1_000);
    let cpus = if rt::online_cpus() > 1 { (0, 1) } else { (0, 0) };
    let mut results: Vec<(&'static str, Hop)> = Vec::with_capacity(IPC_TRANSPORTS.len());
    let mut finish = |name: &'static str, hop: Hop| {
        round_done(name, &hop, results.len() + 1);
        results.push((name, hop));
    };
    finish("iceoryx2", iceoryx2_hop(stop, messages, gap_ns, cpus, loan_ahead_ns)?);
    finish("iceoryx2_loan_at_send", iceoryx2_hop(stop, messages, gap_ns, cpus, 0)?);
    finish("iceoryx2_blackboard", iceoryx2_blackboard_hop(stop, messages, gap_ns, cpus)?);

    // Blocking, as LCM's receivers do; then polled without blocking, as iceoryx2 is read, so
    // that the wake-up of a blocked receiver shows on its own.
    let udp_hop = |polled: bool| -> Result<Hop, String> {
        let rx = std::net::UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
        let tx = std::net::UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
        tx.connect(rx.local_addr().map_err(|e| e.to_string())?).map_err(|e| e.to_string())?;
        if polled {
            rx.set_nonblocking(true).map_err(|e| e.to_string())?;
        } else {
            rx.set_read_timeout(Some(std::time::Duration::from_millis(2))).map_err(|e| e.to_string())?;
        }
        Ok(datagram_hop(stop, messages, gap_ns, cpus, |d| tx.send(d), move |buf| rx.recv(buf)))
    };
    finish("udp", udp_hop(false)?);
    finish("udp_polled", udp_hop(true)?);

    let (a, b) = std::os::unix::net::UnixDatagram::pair().map_err(|e| e.to_string())?;
    b.set_read_timeout(Some(std::time::Duration::from_millis(2))).map_err(|e| e.to_string())?;
    finish("uds", datagram_hop(stop, messages, gap_ns, cpus, |d| a.send(d), move |buf| b.recv(buf)));
    let slot = &SharedSlot::new();
    let floor = hop(
        stop,
        messages,
        gap_ns,
        cpus,
        |p| slot.write(p),
        move || {
            let mut last_seq = 0;
            move || slot.read_new(&mut last_seq).map(Held::now)
        },
    );
    finish("floor", floor);
    Ok(IpcBench { results, messages, gap_us, loan_ahead_us: loan_ahead_ns as f64 / 1e3 })
}

#[cfg(test)]
mod tests {
    use super::{Hop, IpcBench, LateCauses, MissVerdict, PairedCount};
    use crate::latency::new_histogram;

    #[test]
    fn a_prepared_hop_prepares_each_sample_between_the_last_send_and_its_own() {
        use quadpipe_shared::process::monotonic_ns;
        let (messages, gap_ns, lead_ns) = (50, 300_000, 100_000);
        let prepared = std::cell::RefCell::new(Vec::new());
        let sent = std::cell::RefCell::new(Vec::new());
        let slot = &super::SharedSlot::new();
        let never = &std::sync::atomic::AtomicBool::new(false);
        let hop = super::hop_prepared(
            never,
            messages,
            gap_ns,
            (0, usize::from(super::rt::online_cpus() > 1)),
            (lead_ns, || prepared.borrow_mut().push(monotonic_ns())),
            |p| {
                sent.borrow_mut().push(p.stamp_ns);
                slot.write(p)
            },
            move || {
                let mut last_seq = 0;
                move || slot.read_new(&mut last_seq).map(super::Held::now)
            },
        );
        let (prepared, sent) = (prepared.into_inner(), sent.into_inner());
        assert_eq!((prepared.len(), sent.len()), (messages as usize, messages as usize), "one preparation per sample");
        for (i, at) in prepared.iter().enumerate() {
            assert!(*at < sent[i], "sample {i} prepared before it was sent");
            assert!(i == 0 || *at > sent[i - 1], "sample {i} prepared after the one before was sent");
        }
        assert!(hop.delivered.len() + hop.gave_up >= messages);
        let unprepared = std::cell::Cell::new(0);
        super::hop_prepared(
            never,
            10,
            gap_ns,
            (0, 0),
            (gap_ns, || unprepared.set(unprepared.get() + 1)),
            |p| slot.write(p),
            move || {
                let mut last_seq = 0;
                move || slot.read_new(&mut last_seq).map(super::Held::now)
            },
        );
        assert_eq!(unprepared.get(), 0, "a lead not shorter than the gap prepares nothing");
    }

    #[test]
    fn a_transport_whose_samples_did_not_all_arrive_gets_no_ratio_and_a_warning() {
        let hop = |taken: u64| {
            let mut delivered = new_histogram();
            for _ in 0..taken {
                delivered.saturating_record(5_000);
            }
            Hop { sent: 100, delivered, send: new_histogram(), gave_up: 0, sender_cpu: Some(0), receiver_cpu: Some(1) }
        };
        let all = IpcBench {
            results: vec![("iceoryx2", hop(100)), ("udp", hop(100)), ("uds", hop(100)), ("floor", hop(100))],
            messages: 100,
            gap_us: 1000.0,
            loan_ahead_us: 100.0,
        };
        assert!(all.warnings().is_empty(), "{:?}", all.warnings());
        assert_eq!(all.to_json()["udp_over_iceoryx2_p50"], 1.0);
        let targets = &all.to_json()["targets"];
        assert_eq!(targets["iceoryx2_p50_met"], false, "5 us: {targets}");
        assert_eq!(targets["udp_over_iceoryx2_met"], false, "a ratio of 1: {targets}");
        assert_eq!(targets["floor_over_p50_max"], true, "{targets}");
        // A receiver that never got going: an empty histogram, whose p50 reads 0.
        let broken = IpcBench { results: vec![("iceoryx2", hop(0)), ("udp", hop(100))], ..all };
        let v = broken.to_json();
        assert!(v.get("udp_over_iceoryx2_p50").is_none(), "{v}");
        assert!(v["targets"]["iceoryx2_p50_met"].is_null() && v["targets"]["udp_over_iceoryx2_met"].is_null(), "{v}");
        assert_eq!(v["warnings"].as_array().map(Vec::len), Some(1), "{v}");
    }

    #[test]
    fn pairs_sort_by_which_loop_missed_and_the_order_noise_grows_with_the_split_pairs() {
        let mut p = PairedCount::default();
        for (control, bare) in [(true, true), (true, false), (true, false), (false, true), (false, false)] {
            p.note(control, bare);
        }
        assert_eq!((p.both, p.control_only, p.bare_only, p.excess()), (1, 2, 1, 1));
        assert!((p.order_noise_95() - 1.96 * 3f64.sqrt()).abs() < 1e-12);
        for _ in 0..97 {
            p.note(false, true);
        }
        assert_eq!((p.excess(), p.order_noise_95()), (-96, 1.96 * 10.0));
    }

    #[test]
    fn the_misses_target_is_read_against_the_allowance_and_the_runs_own_noise() {
        let pairs = |control_only, bare_only| PairedCount { both: 10, control_only, bare_only };
        // 20 000 cycles allow an excess of 2.
        let met = MissVerdict::of(&pairs(21, 19), 20_000);
        assert!(met.met && met.inside_order_noise, "{met:?}");
        assert!((met.allowed_excess - 2.0).abs() < 1e-9);
        // ±1.96·√40 ≈ ±12.4 is 6.2× the allowance: 6.2² × 20 000 cycles resolve it.
        assert_eq!(met.cycles_to_resolve, (20_000.0 * (1.96 * 40f64.sqrt() / 2.0).powi(2)).ceil() as u64);
        let noisy = MissVerdict::of(&pairs(25, 15), 20_000);
        assert!(!noisy.met && noisy.inside_order_noise, "{noisy:?}");
        let clear = MissVerdict::of(&pairs(40, 0), 20_000);
        assert!(!clear.met && !clear.inside_order_noise, "{clear:?}");
        // Once the noise is inside the allowance, this run was long enough.
        let resolved = MissVerdict::of(&pairs(3, 1), 1_000_000);
        assert_eq!(resolved.cycles_to_resolve, 1_000_000);
    }

    #[test]
    fn a_late_cycle_is_put_down_to_what_its_wait_was_doing_at_the_deadline() {
        let mut c = LateCauses::default();
        let (deadline, miss) = (1_000_000, 200_000);
        c.note(deadline, 900, miss, None); // within 1 us: not late
        c.note(deadline, 5_000, miss, None);
        c.note(deadline, 300_000, miss, None);
        c.note(deadline, 40_000, miss, Some(deadline + 39_000));
        c.note(deadline, 3_000, miss, Some(deadline - 20_000));
        c.note(deadline, 1_000, miss, Some(deadline + 1)); // exactly 1 us: not late
        assert_eq!(c.timer_woke_after_deadline, [2, 1]);
        assert_eq!(c.early_work_ended_after_deadline, [1, 0]);
        assert_eq!(c.interrupted_in_the_last_spin, [1, 0]);
    }
}
