//! Time the hypervisor kept this virtual machine's CPUs from running ("steal", the eighth
//! figure of a `cpuN` line of /proc/stat). On a shared VM a CPU can stand still for 100 ms
//! while the host runs something else: the control loop wakes that late, a driver's samples
//! stop, failsafes trip. Nothing inside the guest causes or can prevent it, so a run reports it
//! beside its misses, to tell the host's stalls from the stack's.
//!
//! The file is parsed here rather than with the `procfs` crate, whose per-CPU list drops the
//! CPU numbers: with a CPU offline, its positions are not the CPUs.

use serde_json::{json, Value};

/// One CPU's steal counter, in clock ticks (`USER_HZ`) since boot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuSteal {
    pub cpu: usize,
    pub ticks: u64,
}

/// The steal counter of each `cpuN` line of a /proc/stat text (not the `cpu` total). A CPU
/// line without the field (kernels before 2.6.11) counts 0; a line that does not parse is left out.
pub fn parse_proc_stat(text: &str) -> Vec<CpuSteal> {
    text.lines()
        .filter_map(|line| {
            let mut fields = line.split_ascii_whitespace();
            let cpu = fields.next()?.strip_prefix("cpu")?.parse::<usize>().ok()?;
            let values: Vec<u64> = fields.map(str::parse).collect::<Result<_, _>>().ok()?;
            // user nice system idle iowait irq softirq steal ...
            (values.len() >= 4).then(|| CpuSteal { cpu, ticks: values.get(7).copied().unwrap_or(0) })
        })
        .collect()
}

/// Nanoseconds per /proc/stat tick.
fn ns_per_tick() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    1_000_000_000 / u64::try_from(hz).ok().filter(|&hz| hz > 0).unwrap_or(100)
}

/// A CPU that lost at least [`StealMeter::BURST_NS`] in one look of the meter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StealBurst {
    pub cpu: usize,
    pub ns: u64,
}

/// Steal per CPU from a start, and what each look found since the last one.
#[derive(Debug, Clone)]
pub struct StealMeter {
    ns_per_tick: u64,
    start: Vec<CpuSteal>,
    last: Vec<CpuSteal>,
    /// (seconds since the start, the burst), in order.
    bursts: Vec<(f64, StealBurst)>,
}

impl StealMeter {
    /// Steal this long on one CPU between two looks is reported as a burst: two ticks at
    /// 100 Hz, and more than any wait the control loop or a driver tolerates.
    pub const BURST_NS: u64 = 20_000_000;
    /// Bursts kept for the summary; later ones still count in the totals.
    const MAX_BURSTS: usize = 64;

    /// Starts counting now; None where /proc/stat cannot be read or has no CPU lines.
    pub fn start() -> Option<Self> {
        Self::from_text(&std::fs::read_to_string("/proc/stat").ok()?, ns_per_tick())
    }

    fn from_text(text: &str, ns_per_tick: u64) -> Option<Self> {
        let start = parse_proc_stat(text);
        (!start.is_empty()).then(|| Self { ns_per_tick, last: start.clone(), start, bursts: Vec::new() })
    }

    /// Reads /proc/stat again; the CPUs that lost a burst since the last look.
    pub fn look(&mut self, at_s: f64) -> Vec<StealBurst> {
        match std::fs::read_to_string("/proc/stat") {
            Ok(text) => self.look_at(&text, at_s),
            Err(_) => Vec::new(),
        }
    }

    fn look_at(&mut self, text: &str, at_s: f64) -> Vec<StealBurst> {
        let now = parse_proc_stat(text);
        let bursts: Vec<StealBurst> = now
            .iter()
            .filter_map(|c| {
                let before = self.last.iter().find(|l| l.cpu == c.cpu)?;
                let ns = c.ticks.saturating_sub(before.ticks).saturating_mul(self.ns_per_tick);
                (ns >= Self::BURST_NS).then_some(StealBurst { cpu: c.cpu, ns })
            })
            .collect();
        let room = Self::MAX_BURSTS.saturating_sub(self.bursts.len());
        self.bursts.extend(bursts.iter().take(room).map(|b| (at_s, *b)));
        if !now.is_empty() {
            self.last = now;
        }
        bursts
    }

    /// Steal per CPU from the start to the last look, ns.
    pub fn totals(&self) -> Vec<(usize, u64)> {
        self.last
            .iter()
            .filter_map(|c| {
                let start = self.start.iter().find(|s| s.cpu == c.cpu)?;
                Some((c.cpu, c.ticks.saturating_sub(start.ticks).saturating_mul(self.ns_per_tick)))
            })
            .collect()
    }

    /// `{"ms_by_cpu": {"0": ms, ...}, "bursts": [{"t_s", "cpu", "ms"}], "burst_ms": ..}`.
    pub fn to_json(&self) -> Value {
        let ms_by_cpu: serde_json::Map<String, Value> =
            self.totals().into_iter().map(|(cpu, ns)| (cpu.to_string(), json!(ns as f64 / 1e6))).collect();
        let bursts: Vec<Value> = self
            .bursts
            .iter()
            .map(|(t, b)| json!({ "t_s": (t * 10.0).round() / 10.0, "cpu": b.cpu, "ms": b.ns as f64 / 1e6 }))
            .collect();
        json!({ "ms_by_cpu": ms_by_cpu, "bursts": bursts, "burst_ms": Self::BURST_NS as f64 / 1e6 })
    }

    /// One line: the steal of each CPU, and the bursts; None when the host took nothing.
    pub fn describe(&self) -> Option<String> {
        let totals = self.totals();
        if totals.iter().all(|(_, ns)| *ns == 0) {
            return None;
        }
        let per_cpu: Vec<String> =
            totals.iter().map(|(cpu, ns)| format!("CPU {cpu} {:.0} ms", *ns as f64 / 1e6)).collect();
        let bursts = match self.bursts.len() {
            0 => String::new(),
            n => format!("; {n} burst(s) of {:.0} ms or more between two looks", Self::BURST_NS as f64 / 1e6),
        };
        Some(format!("the host did not run this machine's CPUs (steal): {}{bursts}", per_cpu.join(", ")))
    }
}

/// A note for the log about the bursts of one look a second after the last, None when there
/// were none.
pub fn burst_note(bursts: &[StealBurst]) -> Option<String> {
    if bursts.is_empty() {
        return None;
    }
    let each: Vec<String> = bursts.iter().map(|b| format!("CPU {} for {:.0} ms", b.cpu, b.ns as f64 / 1e6)).collect();
    Some(format!(
        "host: the hypervisor did not run {} in the last second (steal); misses and failsafes about now may be the host's",
        each.join(" and ")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const STAT: &str = "cpu  1365721 0 106531 1826432 4426 0 1137 1192 0 0\n\
        cpu0 504651 0 48796 1097021 1658 0 559 599 0 0\n\
        cpu1 861070 0 57734 729410 2767 0 578 593 0 0\n\
        intr 123 4 5\n";

    fn stat_with(steal0: u64, steal2: u64) -> String {
        format!("cpu 1 2 3 4 5 6 7 8 0 0\ncpu0 1 2 3 4 5 6 7 {steal0} 0 0\ncpu2 1 2 3 4 5 6 7 {steal2} 0 0\n")
    }

    #[test]
    fn the_steal_of_each_numbered_cpu_is_read_and_the_total_line_is_not() {
        assert_eq!(parse_proc_stat(STAT), vec![CpuSteal { cpu: 0, ticks: 599 }, CpuSteal { cpu: 1, ticks: 593 }]);
    }

    #[test]
    fn an_old_kernels_line_without_steal_counts_zero_and_garbage_is_left_out() {
        let text = "cpu0 1 2 3 4\ncpu1 1 2 x 4 5 6 7 8\ncpuX 1 2 3 4 5 6 7 8\ncpu3 1 2\n";
        assert_eq!(parse_proc_stat(text), vec![CpuSteal { cpu: 0, ticks: 0 }]);
    }

    #[test]
    fn a_look_reports_the_cpus_that_lost_a_burst_and_the_totals_keep_the_cpu_numbers() {
        // 100 Hz: a tick is 10 ms. CPU 2 stands for a machine whose CPU 1 is offline.
        let mut meter = StealMeter::from_text(&stat_with(100, 50), 10_000_000).unwrap();
        assert_eq!(meter.look_at(&stat_with(101, 60), 1.0), vec![StealBurst { cpu: 2, ns: 100_000_000 }]);
        assert_eq!(meter.look_at(&stat_with(102, 60), 2.0), vec![], "10 ms is no burst");
        assert_eq!(meter.totals(), vec![(0, 20_000_000), (2, 100_000_000)]);
        let v = meter.to_json();
        assert_eq!(v["ms_by_cpu"]["2"], 100.0);
        assert_eq!(v["ms_by_cpu"]["0"], 20.0);
        assert_eq!(v["bursts"][0]["cpu"], 2);
        assert_eq!(v["bursts"].as_array().unwrap().len(), 1);
        let line = meter.describe().unwrap();
        assert!(line.contains("CPU 2 100 ms") && line.contains("1 burst(s)"), "{line}");
    }

    #[test]
    fn a_counter_that_went_back_or_a_file_that_went_empty_reports_nothing() {
        let mut meter = StealMeter::from_text(&stat_with(100, 50), 10_000_000).unwrap();
        assert!(meter.look_at(&stat_with(90, 50), 1.0).is_empty());
        assert!(meter.look_at("", 2.0).is_empty());
        assert_eq!(meter.totals(), vec![(0, 0), (2, 0)]);
        assert_eq!(meter.describe(), None);
        assert!(StealMeter::from_text("intr 1 2\n", 10_000_000).is_none());
    }

    #[test]
    fn the_burst_note_names_each_cpu_and_its_loss() {
        assert_eq!(burst_note(&[]), None);
        let line = burst_note(&[StealBurst { cpu: 1, ns: 100_000_000 }]).unwrap();
        assert!(line.contains("CPU 1 for 100 ms"), "{line}");
    }

    #[test]
    fn this_machine_can_be_metered() {
        // Every Linux has /proc/stat with its CPUs; a guest's steal may be zero.
        let mut meter = StealMeter::start().expect("/proc/stat readable");
        meter.look(0.0);
        assert_eq!(meter.totals().len(), crate::cpus::online_cpus().len());
    }
}
