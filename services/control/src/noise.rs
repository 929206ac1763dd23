//! `quadpipe bench noise`: how often the machine takes control's CPU away from a thread that never
//! sleeps. A thread pinned where control runs, with its priority, locked memory and CPU latency
//! request, reads the clock in a tight loop (half of each millisecond, as control spins and
//! sleeps); every gap between two reads longer than a threshold
//! is time the CPU spent elsewhere (an interrupt, the hypervisor). From the gaps follows the
//! chance that a stage taking W µs, started while the CPU is ours, is interrupted before it ends
//! (an interruption begins within W): once that passes 1 %, the stage's p99 is the machine's,
//! not the code's.

use crate::latency::{new_histogram, summary};
use crate::rt::{self, RtStatus};
use hdrhistogram::Histogram;
use quadpipe_shared::config::Config;
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns};
use serde_json::{json, Value};
use std::sync::atomic::{AtomicBool, Ordering};

/// Stage lengths whose chance of being interrupted is reported, ns.
pub const WINDOWS_NS: [u64; 4] = [1_000, 2_000, 5_000, 10_000];

pub struct NoiseBench {
    pub seconds: f64,
    pub threshold_ns: u64,
    /// Lengths of the gaps longer than the threshold.
    pub gaps: Histogram<u64>,
    pub lost_ns: u64,
    /// Per entry of `WINDOWS_NS`: the running time from which a stage of that length would be
    /// interrupted.
    pub exposed_ns: [u64; WINDOWS_NS.len()],
    /// Time spent spinning (the sleeps between spins are not watched).
    pub elapsed_ns: u64,
    /// The CPU the spinning thread was pinned to; `None` when it was not (`--no-rt`, or the
    /// pin refused), so the gaps include migrations.
    pub cpu: Option<usize>,
    pub rt: RtStatus,
}

impl NoiseBench {
    pub fn to_json(&self) -> Value {
        let elapsed = self.elapsed_ns.max(1) as f64;
        let running = self.elapsed_ns.saturating_sub(self.lost_ns).max(1) as f64;
        let windows: serde_json::Map<String, Value> = WINDOWS_NS
            .iter()
            .zip(self.exposed_ns)
            .map(|(w, exposed)| (w.to_string(), json!(exposed as f64 / running)))
            .collect();
        json!({
            "seconds": self.seconds,
            "spun_seconds": self.elapsed_ns as f64 * 1e-9,
            "cpu": self.cpu,
            "threshold_ns": self.threshold_ns,
            "interruptions": summary(&self.gaps),
            "per_second": self.gaps.len() as f64 / (elapsed * 1e-9),
            "lost_fraction": self.lost_ns as f64 / elapsed,
            "window_hit_probability": windows,
            "rt": self.rt.to_json(),
        })
    }
}

/// Running time from which a stage of some length, started then, would still be running when
/// an interruption begins: the union of (gap start − length, gap start) over the gaps, fed in
/// time order, less the time inside earlier gaps (a stage cannot start while the CPU is away).
#[derive(Default, Clone, Copy)]
struct Exposure {
    not_before: u64,
    exposed: u64,
}

impl Exposure {
    fn add(&mut self, window: u64, start: u64, end: u64) {
        let from = start.saturating_sub(window).max(self.not_before);
        self.exposed += start.saturating_sub(from);
        self.not_before = self.not_before.max(end);
    }
}

/// Length of each spin, and of the sleep between spins: a SCHED_FIFO thread that never sleeps is
/// throttled by the kernel (`sched_rt_runtime_us`: 50 ms in every second by default), which would
/// show as the longest gaps; control itself sleeps about half of each period.
const SPIN_NS: u64 = 500_000;

/// Spins for `seconds` in all on control's CPU (with its realtime settings unless `no_rt`), in
/// turns of 0.5 ms spinning and 0.5 ms asleep, recording every gap between clock reads longer
/// than `threshold_ns` while spinning. Setting `stop` (Ctrl-C) ends it after the spin under way;
/// the figures are then of the time spun.
pub fn bench_noise(cfg: &Config, seconds: f64, threshold_ns: u64, no_rt: bool, stop: &AtomicBool) -> NoiseBench {
    let lc = &cfg.control_loop;
    let (rt, _idle_guard) = rt::apply_with_idle_guard(&rt::RtRequest::from_config(lc, no_rt));
    let mut gaps = new_histogram();
    let mut exposure = [Exposure::default(); WINDOWS_NS.len()];
    let (mut lost_ns, mut spun_ns) = (0u64, 0u64);
    let spins = (quadpipe_shared::s_to_ns(seconds) / SPIN_NS).max(1);
    let mut next_spin = monotonic_ns() + SPIN_NS;
    for _ in 0..spins {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        sleep_until_ns(next_spin);
        let start = monotonic_ns();
        let end = start + SPIN_NS;
        let mut previous = start;
        // A stage cannot have started while this thread slept.
        for e in &mut exposure {
            e.not_before = e.not_before.max(start);
        }
        loop {
            let now = monotonic_ns();
            let gap = now.saturating_sub(previous);
            if gap > threshold_ns {
                gaps.saturating_record(gap);
                lost_ns += gap;
                for (e, w) in exposure.iter_mut().zip(WINDOWS_NS) {
                    e.add(w, previous, now);
                }
            }
            previous = now;
            if now >= end {
                break;
            }
        }
        spun_ns += previous - start;
        next_spin = (next_spin + 2 * SPIN_NS).max(previous + SPIN_NS / 2);
    }
    rt::restore_normal_scheduling();
    NoiseBench {
        seconds,
        threshold_ns,
        gaps,
        lost_ns,
        exposed_ns: exposure.map(|e| e.exposed),
        elapsed_ns: spun_ns,
        cpu: rt.pinned_cpu,
        rt,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposure_is_the_union_of_the_windows_before_each_gap_outside_the_gaps() {
        let mut e = Exposure::default();
        e.add(10, 100, 105); // (90, 100): 10
        e.add(10, 110, 112); // (100, 110), but (100, 105) was the CPU away: 5 more
        e.add(10, 200, 201); // (190, 200): 10 more
        assert_eq!(e.exposed, 10 + 5 + 10);
    }

    #[test]
    fn a_gap_at_time_zero_does_not_underflow() {
        let mut e = Exposure::default();
        e.add(1_000, 0, 50);
        e.add(1_000, 60, 70);
        assert_eq!(e.exposed, 10);
    }
}
