//! `quadpipe check`: whether this machine gives the control loop what its configuration asks
//! for, before a flight or a deployment: its CPU and SCHED_FIFO (tried on a thread of this
//! process that sleeps throughout, so nothing runs on control's CPU or at a realtime priority;
//! what it costs a flight it runs beside is in docs/realtime.md), locked memory (from this process's capability and limit), the CPU
//! latency request (held for a moment, as control holds it); then the machine's settings that
//! bear on control's wake-ups, shared memory, and what the instance left there. Each finding
//! that is not ok says what to change.
//!
//! Each check reads what it needs, then a pure `judge_*` function gives the finding, so that the
//! verdicts are tested on any machine.

use super::{print_json, CliError, ConfigArg};
use quadpipe_control::{idle_hold, rt};
use quadpipe_shared::{cpus, ipc, Config};
use quadpipe_shared::{stdout_line, stdout_text};
use serde::Serialize;
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// The iceoryx2 instance to look for in shared memory [default: $QUADPIPE_INSTANCE, else main].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Also remove what dead processes of the instance left in shared memory (as `up` and every
    /// service do as they start), and the instance's shared segment when nothing of it runs.
    #[arg(long)]
    clean: bool,
    /// Print `{"config", "instance", "checks": [{"check", "verdict", "found", "advice"}],
    /// "failed", "warned"}`; a verdict is ok, warn, fail or skip, and advice is null for ok
    /// and skip.
    #[arg(long)]
    json: bool,
}

/// How a finding bears on the control loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Ok,
    /// Control runs as configured, but its wake-ups may come later than this machine could give.
    Warn,
    /// Control would run without something its configuration asks for, or not at all.
    Fail,
    /// Not checked: what it is about does not exist (see the finding that failed).
    Skip,
}

#[derive(Debug, Clone, Serialize)]
pub struct Finding {
    pub check: &'static str,
    pub verdict: Verdict,
    pub found: String,
    /// What to change, for a finding that warns or fails.
    pub advice: Option<String>,
}

impl Finding {
    fn ok(check: &'static str, found: String) -> Self {
        Finding { check, verdict: Verdict::Ok, found, advice: None }
    }
    fn warn(check: &'static str, found: String, advice: String) -> Self {
        Finding { check, verdict: Verdict::Warn, found, advice: Some(advice) }
    }
    fn fail(check: &'static str, found: String, advice: String) -> Self {
        Finding { check, verdict: Verdict::Fail, found, advice: Some(advice) }
    }
    fn skip(check: &'static str, found: String) -> Self {
        Finding { check, verdict: Verdict::Skip, found, advice: None }
    }
}

pub fn run(args: &CheckArgs) -> Result<(), CliError> {
    let path = args.config.path();
    let cfg = Config::load(&path)?;
    let instance = args.instance.clone().unwrap_or_else(ipc::instance_from_env);
    ipc::validate_instance(&instance).map_err(|e| CliError::Usage(e.to_string()))?;
    let file = path.display().to_string();

    // Where the other processes would go, from here, before this one moves off control's CPU.
    let allowed = cpus::cpus_allowed_now();
    cpus::keep_off_control_cpu_or_warn("check", &cfg);
    let cpu = cfg.control_loop.cpu;
    let online = cpus::online_cpus();
    let per_cpu = |check: &'static str, judge: &dyn Fn() -> Finding| match online.contains(&cpu) {
        true => judge(),
        false => Finding::skip(check, format!("CPU {cpu} is not online (control_cpu)")),
    };
    let findings = vec![
        control_cpu(&cfg, &file, &online, &allowed),
        sched_fifo(&cfg, &file),
        memory_lock(&cfg, &file),
        per_cpu("cpu_latency", &|| cpu_latency(&cfg, &file)),
        rt_throttle(&cfg, &file),
        per_cpu("isolation", &|| isolation(cpu, &allowed)),
        per_cpu("frequency", &|| frequency(cpu)),
        clock(cfg.control_loop.rate_hz),
        kernel(),
        shared_memory(),
        instance_residue(&instance, args.clean),
    ];
    let count = |v: Verdict| findings.iter().filter(|f| f.verdict == v).count();
    let (failed, warned) = (count(Verdict::Fail), count(Verdict::Warn));
    if args.json {
        print_json(&serde_json::json!({
            "config": file,
            "instance": instance,
            "checks": findings,
            "failed": failed,
            "warned": warned,
        }));
    } else {
        stdout_line!("quadpipe check: {file}, instance {instance}");
        stdout_text!("{}", describe(&findings));
    }
    match failed {
        0 => {
            if !args.json {
                stdout_line!("{warned} warning(s), nothing failed: control gets what its configuration asks for");
            }
            Ok(())
        }
        n => Err(CliError::Failed(format!(
            "{n} check(s) failed: control would run without what its configuration asks for (see each one's advice)"
        ))),
    }
}

fn describe(findings: &[Finding]) -> String {
    let mut out = String::new();
    for f in findings {
        let verdict = match f.verdict {
            Verdict::Ok => "ok",
            Verdict::Warn => "warn",
            Verdict::Fail => "FAIL",
            Verdict::Skip => "skip",
        };
        out += &format!("  {verdict:<5} {:<14} {}\n", f.check, f.found);
        if let Some(advice) = &f.advice {
            out += &format!("  {:<5} {:<14} → {advice}\n", "", "");
        }
    }
    out
}

/// A thread of this process that only waits, so that a CPU or a scheduling policy can be tried
/// on it by its thread id: every change is undone before it wakes, so it never runs on control's
/// CPU nor at a realtime priority.
struct Parked {
    tid: libc::pid_t,
    wake: Option<mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Parked {
    fn start() -> Result<Self, String> {
        let (tid_tx, tid_rx) = mpsc::channel();
        let (wake, woken) = mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("check-parked".into())
            .spawn(move || {
                // SAFETY: gettid has no preconditions.
                let _ = tid_tx.send(unsafe { libc::gettid() });
                let _ = woken.recv();
            })
            .map_err(|e| format!("cannot start a thread to try it on: {e}"))?;
        let tid = tid_rx.recv().map_err(|_| "the thread to try it on ended at once".to_string())?;
        let parked = Parked { tid, wake: Some(wake), thread: Some(thread) };
        parked.wait_until_asleep()?;
        Ok(parked)
    }

    /// A change to a running thread takes effect at once; one to a sleeping thread only when it
    /// wakes, by when it is undone (unless a signal wakes it in the microseconds between). Asleep
    /// means sleeping in a futex wait, its channel's, not on the way to it.
    fn wait_until_asleep(&self) -> Result<(), String> {
        let task = format!("/proc/self/task/{}", self.tid);
        let asleep = || {
            let stat = std::fs::read_to_string(format!("{task}/stat")).ok();
            let state = stat.and_then(|s| s.rsplit_once(')')?.1.trim().chars().next());
            let syscall = std::fs::read_to_string(format!("{task}/syscall")).ok();
            let number = syscall.and_then(|s| s.split_whitespace().next()?.parse::<libc::c_long>().ok());
            state == Some('S') && number == Some(libc::SYS_futex)
        };
        let deadline = Instant::now() + Duration::from_secs(5);
        while !asleep() {
            if Instant::now() >= deadline {
                return Err("the thread to try it on did not go to sleep within 5 s".into());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    /// Whether the system lets this process's threads onto `cpu`.
    fn try_cpu(&self, cpu: usize) -> Tried {
        let size = std::mem::size_of::<libc::cpu_set_t>();
        // SAFETY: sched_getaffinity/sched_setaffinity on a thread of this process, with a
        // cpu_set_t we own and its size.
        unsafe {
            let mut before: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(self.tid, size, &mut before) != 0 {
                return Tried::Untried(format!("cannot read its CPUs: {}", std::io::Error::last_os_error()));
            }
            let only = cpus::cpu_set(&[cpu]);
            if libc::sched_setaffinity(self.tid, size, &only) != 0 {
                return Tried::Refused(std::io::Error::last_os_error().to_string());
            }
            if libc::sched_setaffinity(self.tid, size, &before) != 0 {
                return Tried::Untried(format!("granted, but not undone: {}", std::io::Error::last_os_error()));
            }
        }
        Tried::Granted
    }

    /// Whether the system lets this process's threads run SCHED_FIFO at `priority`.
    fn try_fifo(&self, priority: i32) -> Tried {
        let fifo = libc::sched_param { sched_priority: priority };
        let normal = libc::sched_param { sched_priority: 0 };
        // SAFETY: sched_setscheduler on a thread of this process with a valid param.
        unsafe {
            if libc::sched_setscheduler(self.tid, libc::SCHED_FIFO, &fifo) != 0 {
                return Tried::Refused(std::io::Error::last_os_error().to_string());
            }
            if libc::sched_setscheduler(self.tid, libc::SCHED_OTHER, &normal) != 0 {
                return Tried::Untried(format!("granted, but not undone: {}", std::io::Error::last_os_error()));
            }
        }
        Tried::Granted
    }
}

impl Drop for Parked {
    fn drop(&mut self) {
        self.wake.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// What trying a CPU or a priority on a parked thread gave.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Tried {
    Granted,
    /// The kernel refused it (its error).
    Refused(String),
    /// It could not be tried (the thread to try it on, or undoing it, failed).
    Untried(String),
}

impl Tried {
    fn on_parked(attempt: impl FnOnce(&Parked) -> Tried) -> Tried {
        match Parked::start() {
            Ok(parked) => attempt(&parked),
            Err(e) => Tried::Untried(e),
        }
    }
}

/// A check whose probe could not run: no verdict on the machine.
fn untried(check: &'static str, why: String) -> Finding {
    Finding::warn(check, format!("could not be tried: {why}"), "run check again".into())
}

fn control_cpu(cfg: &Config, file: &str, online: &[usize], allowed: &[usize]) -> Finding {
    let cpu = cfg.control_loop.cpu;
    let tried = online.contains(&cpu).then(|| Tried::on_parked(|parked| parked.try_cpu(cpu)));
    judge_control_cpu(cpu, online, tried, allowed, file)
}

fn judge_control_cpu(cpu: usize, online: &[usize], tried: Option<Tried>, allowed: &[usize], file: &str) -> Finding {
    const CHECK: &str = "control_cpu";
    let online_list = cpus::format_cpu_list(online);
    match tried {
        None => {
            return Finding::fail(
                CHECK,
                format!("control_loop.cpu = {cpu} in {file}, but CPU {cpu} is not online here (online: {online_list})"),
                format!("set control_loop.cpu in {file} to one of {online_list}"),
            )
        }
        Some(Tried::Refused(why)) => {
            return Finding::fail(
                CHECK,
                format!("control_loop.cpu = {cpu} in {file}: the system refuses it ({why})"),
                "the CPU is outside this process's cgroup cpuset (systemd's AllowedCPUs=, a container's --cpuset-cpus): allow it there, or pick another in control_loop.cpu".into(),
            )
        }
        Some(Tried::Untried(why)) => return untried(CHECK, why),
        Some(Tried::Granted) => {}
    }
    let others: Vec<usize> = allowed.iter().copied().filter(|c| *c != cpu).collect();
    if others.is_empty() {
        Finding::warn(
            CHECK,
            format!("control can pin itself to CPU {cpu}, but from here the other processes have no other CPU and would share it"),
            "allow the processes started from here more CPUs (their cgroup's cpuset, `taskset`)".into(),
        )
    } else {
        Finding::ok(
            CHECK,
            format!(
                "control can pin itself to CPU {cpu} (online: {online_list}); the other processes keep to {}",
                cpu_list(&others)
            ),
        )
    }
}

fn sched_fifo(cfg: &Config, file: &str) -> Finding {
    let priority = cfg.control_loop.priority;
    let tried = Tried::on_parked(|parked| parked.try_fifo(priority));
    judge_sched_fifo(priority, cfg.mocap.priority, tried, &rtprio_limit(), privileged(CAP_SYS_NICE), file)
}

fn judge_sched_fifo(
    priority: i32,
    mocap_priority: i32,
    tried: Tried,
    rtprio_limit: &str,
    privileged: bool,
    file: &str,
) -> Finding {
    const CHECK: &str = "sched_fifo";
    let why = match tried {
        Tried::Granted => {
            let mocap = match mocap_priority {
                0 => String::new(),
                p => format!(", and the mocap driver at {p} (mocap.priority)"),
            };
            return Finding::ok(
                CHECK,
                format!("control can run SCHED_FIFO at priority {priority} (control_loop.priority){mocap}"),
            );
        }
        Tried::Untried(why) => return untried(CHECK, why),
        Tried::Refused(why) => why,
    };
    let found = format!(
        "SCHED_FIFO at priority {priority} (control_loop.priority) is not permitted ({why}; rtprio limit {rtprio_limit})"
    );
    let advice = match privileged {
        true => "this process may set any priority (CAP_SYS_NICE), so its cgroup has no realtime time \
                 (cpu.rt_runtime_us = 0 under CONFIG_RT_GROUP_SCHED): give the cgroup realtime runtime, or run control outside it"
            .to_string(),
        false => format!(
            "run control as root, or grant it CAP_SYS_NICE, or an rtprio limit of at least {priority} \
             (LimitRTPRIO={priority} in its systemd unit; `rtprio` in limits.conf); or lower control_loop.priority in {file} \
             (file capabilities given to quadpipe-control are not seen from here)"
        ),
    };
    Finding::fail(CHECK, found, advice)
}

fn rtprio_limit() -> String {
    match soft_limit(libc::RLIMIT_RTPRIO) {
        Some(None) => "unlimited".into(),
        Some(Some(n)) => n.to_string(),
        None => "unknown".into(),
    }
}

/// The soft limit of `resource`: `Some(None)` when unlimited, `None` when it cannot be read.
fn soft_limit(resource: libc::__rlimit_resource_t) -> Option<Option<u64>> {
    let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit fills a struct we own.
    if unsafe { libc::getrlimit(resource, &mut limit) } != 0 {
        return None;
    }
    Some((limit.rlim_cur != libc::RLIM_INFINITY).then_some(limit.rlim_cur))
}

const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// Whether this process holds `capability` (its effective set, from /proc) where the kernel
/// checks it: in the first user namespace. A container's own namespace grants capabilities that
/// mlockall and SCHED_FIFO do not honour, so there this says no.
fn privileged(capability: u32) -> bool {
    let first_namespace = std::fs::read_to_string("/proc/self/uid_map")
        .is_ok_and(|map| map.split_whitespace().collect::<Vec<_>>() == ["0", "0", "4294967295"]);
    let Ok(status) = std::fs::read_to_string("/proc/self/status") else { return false };
    if !first_namespace {
        return false;
    }
    status
        .lines()
        .find_map(|line| line.strip_prefix("CapEff:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        .is_some_and(|caps| caps & (1 << capability) != 0)
}

/// mlockall of current pages needs the whole address space within the memlock limit (or
/// CAP_IPC_LOCK). Control's, with room: 34 MB of VmSize (all of it locked) in /proc during
/// `quadpipe up --mission pick-place --record F` (2026-12-23), the iceoryx2 segments most of it.
const CONTROL_ADDRESS_SPACE_BYTES: u64 = 48 << 20;

fn memory_lock(cfg: &Config, file: &str) -> Finding {
    let limit = soft_limit(libc::RLIMIT_MEMLOCK).unwrap_or(Some(0));
    judge_memory_lock(cfg.control_loop.lock_memory, privileged(CAP_IPC_LOCK), limit, file)
}

fn judge_memory_lock(asked: bool, may_lock_any: bool, limit: Option<u64>, file: &str) -> Finding {
    const CHECK: &str = "memory_lock";
    if !asked {
        return Finding::warn(
            CHECK,
            format!("not asked for (control_loop.lock_memory = false in {file}): a page can fault in the loop"),
            format!("set control_loop.lock_memory = true in {file}"),
        );
    }
    let grant = "run control as root, or grant it CAP_IPC_LOCK, or an unlimited memlock limit (LimitMEMLOCK=infinity in its systemd unit)";
    match (may_lock_any, limit) {
        (true, _) => Finding::ok(CHECK, "control can lock all its memory (CAP_IPC_LOCK)".into()),
        (false, None) => Finding::ok(CHECK, "control can lock all its memory (memlock limit unlimited)".into()),
        (false, Some(limit)) if limit < CONTROL_ADDRESS_SPACE_BYTES => Finding::fail(
            CHECK,
            format!(
                "the memlock limit is {} and there is no CAP_IPC_LOCK: control's mlockall needs its whole address space, about {}, within it",
                size_text(limit),
                size_text(CONTROL_ADDRESS_SPACE_BYTES)
            ),
            grant.into(),
        ),
        (false, Some(limit)) => Finding::warn(
            CHECK,
            format!(
                "the memlock limit is {}, without CAP_IPC_LOCK: enough for control's address space today (about {}), and every page it maps later counts too",
                size_text(limit),
                size_text(CONTROL_ADDRESS_SPACE_BYTES)
            ),
            grant.into(),
        ),
    }
}

fn cpu_latency(cfg: &Config, file: &str) -> Finding {
    const CHECK: &str = "cpu_latency";
    let lc = &cfg.control_loop;
    if !lc.poll_control_cpu && !lc.zero_cpu_dma_latency {
        return Finding::warn(
            CHECK,
            format!(
                "not asked for (control_loop.poll_control_cpu and zero_cpu_dma_latency = false in {file}): control's CPU may halt between cycles, and wake later"
            ),
            format!("set control_loop.poll_control_cpu = true in {file}"),
        );
    }
    let mut held = Vec::new();
    let mut put_back = Vec::new();
    if lc.poll_control_cpu {
        // What a dead control left held is put back first, as `up` would, and said so.
        put_back = idle_hold::put_back_after_dead_holders()
            .into_iter()
            .map(|done| done.map_or_else(|why| format!("could not clean up: {why}"), |p| p.to_string()))
            .collect();
        // Held and put back at once (a flight beside it already holds it: nothing changes).
        match idle_hold::hold_cpu_polling(lc.cpu) {
            Ok(()) => {
                idle_hold::release_polled_cpu();
                held.push(format!("keep CPU {} out of idle states", lc.cpu));
            }
            Err(why) => {
                return Finding::fail(
                    CHECK,
                    why,
                    format!(
                        "let control write {} and {} (root, or a udev rule and a tmpfiles.d entry giving its group write access)",
                        idle_hold::resume_latency_path(lc.cpu).display(),
                        idle_hold::RECORD_DIR
                    ),
                )
            }
        }
    }
    if lc.zero_cpu_dma_latency {
        match rt::hold_zero_cpu_dma_latency() {
            Ok(()) => {
                rt::release_cpu_dma_latency();
                held.push("hold /dev/cpu_dma_latency at 0 (every CPU polls)".into());
            }
            Err(why) => {
                return Finding::fail(
                    CHECK,
                    why,
                    "let control open /dev/cpu_dma_latency for writing (root, or a udev rule giving its group write access)"
                        .into(),
                )
            }
        }
    }
    let put_back = if put_back.is_empty() { String::new() } else { format!(" (and {})", put_back.join("; ")) };
    Finding::ok(CHECK, format!("control can {}{put_back}", held.join(" and ")))
}

fn rt_throttle(cfg: &Config, file: &str) -> Finding {
    let read = |name: &str| -> Option<i64> {
        std::fs::read_to_string(format!("/proc/sys/kernel/{name}")).ok()?.trim().parse().ok()
    };
    let limit = read("sched_rt_runtime_us").zip(read("sched_rt_period_us"));
    judge_rt_throttle(limit, cfg.control_loop.spin_us, cfg.control_loop.rate_hz, file)
}

/// Control spins `spin_us` of each period under SCHED_FIFO: the kernel's limit on realtime
/// threads, `(runtime, period)` in µs, must leave it at least that much.
fn judge_rt_throttle(limit: Option<(i64, i64)>, spin_us: f64, rate_hz: f64, file: &str) -> Finding {
    const CHECK: &str = "rt_throttle";
    let Some((runtime, period)) = limit else {
        return Finding::ok(CHECK, "this kernel exposes no realtime throttle (/proc/sys/kernel/sched_rt_*)".into());
    };
    if runtime < 0 {
        return Finding::ok(CHECK, "realtime threads are not throttled (sched_rt_runtime_us = -1)".into());
    }
    let share = runtime as f64 / period.max(1) as f64;
    let cycle_us = 1e6 / rate_hz;
    let busy = (spin_us / cycle_us).min(1.0);
    let found = format!(
        "realtime threads may run {runtime} µs of every {period} µs ({:.0} %); control spins at least {spin_us} µs of each {cycle_us:.0} µs cycle ({:.0} %)",
        share * 100.0,
        busy * 100.0
    );
    if share > busy {
        Finding::ok(CHECK, found)
    } else {
        Finding::fail(
            CHECK,
            found,
            format!("raise /proc/sys/kernel/sched_rt_runtime_us, or lower control_loop.spin_us in {file}"),
        )
    }
}

fn isolation(cpu: usize, allowed: &[usize]) -> Finding {
    let listed = |name: &str| {
        std::fs::read_to_string(format!("/sys/devices/system/cpu/{name}"))
            .map(|s| cpus::parse_cpu_list(&s))
            .unwrap_or_default()
    };
    let others: Vec<usize> = allowed.iter().copied().filter(|c| *c != cpu).collect();
    judge_isolation(cpu, &listed("isolated"), &listed("nohz_full"), &others)
}

fn judge_isolation(cpu: usize, isolated: &[usize], nohz_full: &[usize], others: &[usize]) -> Finding {
    const CHECK: &str = "isolation";
    let interrupts = match others.is_empty() {
        true => String::new(),
        false => format!(" irqaffinity={}", cpus::format_cpu_list(others)),
    };
    let advice = format!(
        "boot with isolcpus={cpu} nohz_full={cpu}{interrupts} (isolcpus does not move interrupts); `quadpipe bench noise` shows what still reaches it"
    );
    match (isolated.contains(&cpu), nohz_full.contains(&cpu)) {
        (true, true) => Finding::ok(CHECK, format!("CPU {cpu} is isolated (isolcpus) and tickless (nohz_full)")),
        (true, false) => Finding::warn(
            CHECK,
            format!("CPU {cpu} is isolated (isolcpus), but its timer tick still runs (no nohz_full)"),
            advice,
        ),
        (false, _) => Finding::warn(
            CHECK,
            format!("CPU {cpu} is not isolated: the kernel may run its own threads there (quadpipe's other processes keep off it)"),
            advice,
        ),
    }
}

fn frequency(cpu: usize) -> Finding {
    let path = format!("/sys/devices/system/cpu/cpu{cpu}/cpufreq/scaling_governor");
    let governor = std::fs::read_to_string(&path).ok().map(|s| s.trim().to_string());
    judge_frequency(cpu, governor.as_deref(), &path)
}

fn judge_frequency(cpu: usize, governor: Option<&str>, path: &str) -> Finding {
    const CHECK: &str = "frequency";
    match governor {
        None => Finding::ok(CHECK, format!("CPU {cpu} exposes no frequency scaling (no {path})")),
        Some("performance") => Finding::ok(CHECK, format!("CPU {cpu}'s governor is performance")),
        Some(governor) => Finding::warn(
            CHECK,
            format!("CPU {cpu}'s governor is {governor}: it may slow down between cycles and take time to speed up"),
            format!("echo performance > {path}"),
        ),
    }
}

/// Clock sources a process reads through the vDSO, without a system call (kvm-clock only when
/// the host says its TSC is stable, which the kernel checks).
const VDSO_CLOCKSOURCES: [&str; 4] = ["tsc", "kvm-clock", "arch_sys_counter", "hyperv_clocksource_tsc_page"];

fn clock(rate_hz: f64) -> Finding {
    let mut resolution = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_getres fills a struct we own.
    let resolution_ns = match unsafe { libc::clock_getres(libc::CLOCK_MONOTONIC, &mut resolution) } {
        0 => resolution.tv_sec.saturating_mul(1_000_000_000).saturating_add(resolution.tv_nsec),
        _ => i64::MAX,
    };
    let dir = "/sys/devices/system/clocksource/clocksource0";
    let read = |name: &str| std::fs::read_to_string(format!("{dir}/{name}")).ok();
    let current = read("current_clocksource").map(|s| s.trim().to_string());
    let available = read("available_clocksource").unwrap_or_default();
    judge_clock(resolution_ns, current.as_deref(), &available.split_whitespace().collect::<Vec<_>>(), rate_hz)
}

fn judge_clock(resolution_ns: i64, current: Option<&str>, available: &[&str], rate_hz: f64) -> Finding {
    const CHECK: &str = "clock";
    if resolution_ns > 1_000 {
        return Finding::fail(
            CHECK,
            format!(
                "CLOCK_MONOTONIC resolves {resolution_ns} ns: no high-resolution timers, so a {rate_hz} Hz schedule cannot be kept"
            ),
            "use a kernel with CONFIG_HIGH_RES_TIMERS".into(),
        );
    }
    match current {
        None => Finding::ok(CHECK, "high-resolution timers (the clock source is not shown)".into()),
        Some(source) if VDSO_CLOCKSOURCES.contains(&source) => Finding::ok(
            CHECK,
            format!(
                "high-resolution timers; the clock source is {source}, read without a system call{}",
                if source == "kvm-clock" { " when the host's TSC is stable" } else { "" }
            ),
        ),
        Some(source) => {
            let better: Vec<&str> = available.iter().copied().filter(|s| VDSO_CLOCKSOURCES.contains(s)).collect();
            let advice = match better.first() {
                Some(b) => format!(
                    "{b} is available: try clocksource={b} at boot (unless the kernel marked it unstable here: see dmesg)"
                ),
                None => "no clock source here is known to be read without a system call; clock reads stay dear".into(),
            };
            Finding::warn(
                CHECK,
                format!(
                    "the clock source is {source}: each clock read may be a system call, and control reads it several times a cycle"
                ),
                advice,
            )
        }
    }
}

fn kernel() -> Finding {
    // SAFETY: uname fills a struct we own; its fields are NUL-terminated.
    let version = unsafe {
        let mut name: libc::utsname = std::mem::zeroed();
        match libc::uname(&mut name) {
            0 => format!(
                "{} {}",
                std::ffi::CStr::from_ptr(name.release.as_ptr()).to_string_lossy(),
                std::ffi::CStr::from_ptr(name.version.as_ptr()).to_string_lossy()
            ),
            _ => "unknown".to_string(),
        }
    };
    let realtime = std::fs::read_to_string("/sys/kernel/realtime").is_ok_and(|s| s.trim() == "1");
    judge_kernel(&version, realtime)
}

fn judge_kernel(version: &str, realtime: bool) -> Finding {
    const CHECK: &str = "kernel";
    if realtime || version.contains("PREEMPT_RT") {
        Finding::ok(CHECK, format!("{version}: PREEMPT_RT"))
    } else {
        Finding::warn(
            CHECK,
            format!("{version}: not PREEMPT_RT, so a kernel path that does not preempt can delay control's wake-up"),
            "a PREEMPT_RT kernel bounds that; `quadpipe bench loop` measures what this one gives".into(),
        )
    }
}

/// What one instance's services take in /dev/shm while `quadpipe up` runs, rounded up (15.7 MB
/// in 37 files by `du -sb /dev/shm` during `quadpipe up --mission pick-place --record F`,
/// 2026-12-23; the services' buffers are sized when they are created, so it does not grow).
const INSTANCE_SHM_BYTES: u64 = 16 << 20;

fn shared_memory() -> Finding {
    let dir = c"/dev/shm";
    // SAFETY: statvfs fills a struct we own; access reads a NUL-terminated path.
    let (free, writable) = unsafe {
        let mut stat: libc::statvfs = std::mem::zeroed();
        let found = libc::statvfs(dir.as_ptr(), &mut stat) == 0;
        (found.then(|| stat.f_bavail.saturating_mul(stat.f_frsize)), libc::access(dir.as_ptr(), libc::W_OK) == 0)
    };
    judge_shared_memory(free, writable)
}

fn judge_shared_memory(free: Option<u64>, writable: bool) -> Finding {
    const CHECK: &str = "shared_memory";
    const DIR: &str = "/dev/shm";
    let Some(free) = free else {
        return Finding::fail(CHECK, format!("there is no {DIR}"), format!("mount a tmpfs on {DIR}"));
    };
    let found = format!("{DIR}: {} free", size_text(free));
    if !writable {
        return Finding::fail(
            CHECK,
            format!("{found}, but this process may not create files there"),
            format!("let it write to {DIR}"),
        );
    }
    if free < INSTANCE_SHM_BYTES {
        return Finding::fail(
            CHECK,
            format!("{found}: an instance takes about {}", size_text(INSTANCE_SHM_BYTES)),
            format!("free some of {DIR}, or remount it larger (mount -o remount,size=… {DIR})"),
        );
    }
    Finding::ok(CHECK, format!("{found} (an instance takes about {})", size_text(INSTANCE_SHM_BYTES)))
}

fn size_text(bytes: u64) -> String {
    match bytes < 1 << 20 {
        true => format!("{} KiB", bytes >> 10),
        false => format!("{:.0} MiB", bytes as f64 / f64::from(1 << 20)),
    }
}

fn instance_residue(instance: &str, clean: bool) -> Finding {
    let cleaned = clean.then(|| {
        let before = ipc::residual_files(instance).len();
        let nodes = ipc::cleanup_dead_nodes(instance).map_err(|e| e.to_string());
        let segment = ipc::remove_instance_residue(instance);
        let after = ipc::residual_files(instance).len();
        describe_clean(nodes, &segment, before.saturating_sub(after))
    });
    let census = ipc::node_census(instance).map_err(|e| e.to_string());
    let wont_stop = WontStop {
        stopped: quadpipe_inject::kill::stopped_service_processes(instance),
        stuck: quadpipe_inject::kill::stuck_service_processes(instance),
    };
    judge_instance(instance, census, &wont_stop, &ipc::residual_files(instance), cleaned.as_deref())
}

fn describe_clean(nodes: Result<ipc::Cleanup, String>, segment: &ipc::ResidueRemoval, files_removed: usize) -> String {
    let nodes = match nodes {
        // With nothing of the instance running, the rest of what they left went by name.
        Ok(c) if c.failed > 0 && *segment == ipc::ResidueRemoval::Removed => format!(
            "{} dead process(es)' resources, and what {} more left that iceoryx2 could not remove",
            c.removed, c.failed
        ),
        Ok(c) if c.failed > 0 => format!("{} dead process(es)' resources, {} not", c.removed, c.failed),
        Ok(c) => format!("{} dead process(es)' resources", c.removed),
        Err(e) => format!("no dead process's resources ({e})"),
    };
    let segment = match segment {
        ipc::ResidueRemoval::Removed => String::new(),
        ipc::ResidueRemoval::InUse => "; the instance's segment stays, in use".into(),
        ipc::ResidueRemoval::Busy => "; the instance's segment stays: a process was joining it".into(),
        ipc::ResidueRemoval::BadInstance => String::new(),
        ipc::ResidueRemoval::Failed(e) => format!("; the instance's segment stays ({e})"),
    };
    format!("--clean removed {nodes}, {files_removed} file(s){segment}")
}

/// The instance's service processes SIGTERM will not end, as `NAME pid N`.
#[derive(Default)]
struct WontStop {
    /// Stopped by a signal.
    stopped: Vec<String>,
    /// In uninterruptible sleep (stuck in the kernel).
    stuck: Vec<String>,
}

fn judge_instance(
    instance: &str,
    census: Result<ipc::NodeCensus, String>,
    wont_stop: &WontStop,
    files: &[String],
    cleaned: Option<&str>,
) -> Finding {
    const CHECK: &str = "instance";
    let cleaned = cleaned.map(|c| format!(" ({c})")).unwrap_or_default();
    let census = match census {
        Ok(census) => census,
        Err(e) => {
            return Finding::warn(
                CHECK,
                format!("cannot list the processes of instance {instance}: {e}{cleaned}"),
                "run check as the user the flight runs as".into(),
            )
        }
    };
    if census.inaccessible > 0 {
        return Finding::warn(
            CHECK,
            format!(
                "{} process(es) of instance {instance} may not be read by this user: it may be flying{cleaned}",
                census.inaccessible
            ),
            "run check as the user the flight runs as (--clean leaves such an instance alone)".into(),
        );
    }
    if census.dead > 0 {
        let advice = match cleaned.is_empty() {
            true => format!(
                "`quadpipe check --instance {instance} --clean` removes them (as any quadpipe process of the instance does as it starts)"
            ),
            false => format!(
                "--clean could not remove them: stop the instance, run check as the user that ran it, or remove its files (qp_{instance}_…) under /dev/shm and /tmp/iceoryx2"
            ),
        };
        return Finding::warn(
            CHECK,
            format!(
                "{} process(es) of instance {instance} died and left their resources in shared memory{cleaned}",
                census.dead
            ),
            advice,
        );
    }
    if census.undefined > 0 {
        return Finding::warn(
            CHECK,
            format!(
                "{} process(es) of instance {instance} are in no state iceoryx2 can tell (starting, stopping, or damaged){cleaned}",
                census.undefined
            ),
            format!(
                "run check again; if it stays once the instance is stopped, remove its files (qp_{instance}_…) under /dev/shm and /tmp/iceoryx2"
            ),
        );
    }
    let wont_end = [
        (
            &wont_stop.stopped,
            "stopped by a signal",
            format!("a stopped process does not end on SIGTERM until continued: {}", super::up::CONTINUE_OR_KILL),
        ),
        (&wont_stop.stuck, "stuck in the kernel", format!("a process {}", super::up::STUCK)),
    ];
    for (processes, how, advice) in wont_end {
        if !census.alive.is_empty() && !processes.is_empty() {
            return Finding::warn(
                CHECK,
                format!(
                    "instance {instance} is running: {} process(es) ({}), but {how}: {}{cleaned}",
                    census.alive.len(),
                    census.alive.join(", "),
                    processes.join(", ")
                ),
                advice,
            );
        }
    }
    if !census.alive.is_empty() {
        return Finding::ok(
            CHECK,
            format!(
                "instance {instance} is running: {} process(es) ({}){cleaned}",
                census.alive.len(),
                census.alive.join(", ")
            ),
        );
    }
    match files.first() {
        None => Finding::ok(CHECK, format!("nothing of instance {instance} in shared memory{cleaned}")),
        Some(first) => Finding::warn(
            CHECK,
            format!(
                "nothing of instance {instance} runs, but {} file(s) of it are left ({first}{}){cleaned}",
                files.len(),
                if files.len() > 1 { ", …" } else { "" }
            ),
            format!("`quadpipe check --instance {instance} --clean` removes them"),
        ),
    }
}

fn cpu_list(cpus: &[usize]) -> String {
    match cpus.len() {
        1 => format!("CPU {}", cpus[0]),
        _ => format!("CPUs {}", cpus::format_cpu_list(cpus)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_cpu_verdicts_name_the_key_and_what_is_online() {
        let judge = |tried, allowed: &[usize]| judge_control_cpu(3, &[0, 1, 3], tried, allowed, "f.toml");
        let offline = judge_control_cpu(2, &[0, 1, 3], None, &[0, 1, 3], "f.toml");
        assert_eq!(offline.verdict, Verdict::Fail);
        assert!(offline.found.contains("control_loop.cpu = 2 in f.toml"), "{}", offline.found);
        assert!(offline.found.contains("online: 0-1,3"), "{}", offline.found);
        let refused = judge(Some(Tried::Refused("Invalid argument".into())), &[0, 1]);
        assert_eq!(refused.verdict, Verdict::Fail);
        assert!(refused.advice.unwrap().contains("AllowedCPUs="));
        assert_eq!(judge(Some(Tried::Untried("no thread".into())), &[0, 1]).verdict, Verdict::Warn);
        assert_eq!(judge(Some(Tried::Granted), &[3]).verdict, Verdict::Warn, "the others would share control's CPU");
        let granted = judge(Some(Tried::Granted), &[0, 1, 3]);
        assert_eq!(granted.verdict, Verdict::Ok);
        assert!(granted.found.ends_with("keep to CPUs 0-1"), "{}", granted.found);
        assert_eq!(cpu_list(&[0]), "CPU 0");
    }

    #[test]
    fn a_clean_says_what_it_removed_and_what_stays() {
        let cleanup = ipc::Cleanup { alive: 1, removed: 2, failed: 1 };
        let text = describe_clean(Ok(cleanup), &ipc::ResidueRemoval::InUse, 5);
        assert_eq!(
            text,
            "--clean removed 2 dead process(es)' resources, 1 not, 5 file(s); the instance's segment stays, in use"
        );
        let gone = describe_clean(Ok(ipc::Cleanup::default()), &ipc::ResidueRemoval::Removed, 3);
        assert_eq!(gone, "--clean removed 0 dead process(es)' resources, 3 file(s)");
        let swept = describe_clean(Ok(ipc::Cleanup { failed: 2, ..cleanup }), &ipc::ResidueRemoval::Removed, 9);
        assert_eq!(
            swept,
            "--clean removed 2 dead process(es)' resources, and what 2 more left that iceoryx2 could not remove, 9 file(s)"
        );
        let dead = Ok(ipc::NodeCensus { dead: 1, ..Default::default() });
        let after_clean = judge_instance("main", dead, &WontStop::default(), &[], Some(&text));
        assert!(after_clean.advice.unwrap().contains("could not remove them"), "no second --clean offered");
        assert_eq!(size_text(64 << 10), "64 KiB");
    }

    #[test]
    fn each_finding_that_is_not_ok_says_what_to_change() {
        let text = describe(&[
            Finding::ok("clock", "fine".into()),
            Finding::warn("isolation", "shared".into(), "isolcpus".into()),
        ]);
        assert_eq!(text.lines().count(), 3, "{text}");
        assert!(text.lines().nth(2).unwrap().contains("→ isolcpus"), "{text}");
    }

    #[test]
    fn the_throttle_must_leave_more_than_control_spins() {
        let judge = |limit| judge_rt_throttle(limit, 500.0, 1000.0, "f.toml").verdict;
        assert_eq!(judge(Some((950_000, 1_000_000))), Verdict::Ok);
        assert_eq!(judge(Some((500_000, 1_000_000))), Verdict::Fail, "exactly control's spin is not enough");
        assert_eq!(judge(Some((-1, 1_000_000))), Verdict::Ok);
        assert_eq!(judge(None), Verdict::Ok);
        let fail = judge_rt_throttle(Some((100_000, 1_000_000)), 500.0, 1000.0, "f.toml");
        assert!(fail.advice.unwrap().contains("control_loop.spin_us in f.toml"));
    }

    #[test]
    fn memory_lock_needs_the_capability_or_a_limit_control_fits() {
        let judge = |cap, limit| judge_memory_lock(true, cap, limit, "f.toml").verdict;
        assert_eq!(judge(true, Some(0)), Verdict::Ok);
        assert_eq!(judge(false, None), Verdict::Ok);
        assert_eq!(judge(false, Some(8 << 20)), Verdict::Fail);
        assert_eq!(judge(false, Some(CONTROL_ADDRESS_SPACE_BYTES)), Verdict::Warn);
        assert_eq!(judge_memory_lock(false, true, None, "f.toml").verdict, Verdict::Warn, "not asked for");
    }

    #[test]
    fn sched_fifo_advice_depends_on_what_the_process_already_holds() {
        let refused = || Tried::Refused("Operation not permitted".to_string());
        let plain = judge_sched_fifo(80, 60, refused(), "0", false, "f.toml");
        assert_eq!(plain.verdict, Verdict::Fail);
        assert!(plain.advice.unwrap().contains("LimitRTPRIO=80"));
        let capable = judge_sched_fifo(80, 60, refused(), "0", true, "f.toml");
        assert!(capable.advice.unwrap().contains("cpu.rt_runtime_us"));
        let granted = judge_sched_fifo(80, 0, Tried::Granted, "0", false, "f.toml");
        assert_eq!(granted.verdict, Verdict::Ok);
        assert!(!granted.found.contains("mocap"), "{}", granted.found);
    }

    #[test]
    fn isolation_frequency_clock_and_kernel_verdicts() {
        assert_eq!(judge_isolation(1, &[1], &[1], &[0]).verdict, Verdict::Ok);
        assert_eq!(judge_isolation(1, &[1], &[], &[0]).verdict, Verdict::Warn);
        let shared = judge_isolation(3, &[], &[], &[0, 1, 2]);
        assert_eq!(shared.verdict, Verdict::Warn);
        assert!(shared.advice.unwrap().contains("isolcpus=3 nohz_full=3 irqaffinity=0-2"));
        assert_eq!(judge_frequency(1, None, "p").verdict, Verdict::Ok);
        assert_eq!(judge_frequency(1, Some("performance"), "p").verdict, Verdict::Ok);
        assert_eq!(judge_frequency(1, Some("powersave"), "p").verdict, Verdict::Warn);
        assert_eq!(judge_clock(1, Some("tsc"), &["tsc", "hpet"], 1000.0).verdict, Verdict::Ok);
        let hpet = judge_clock(1, Some("hpet"), &["hpet", "tsc"], 1000.0);
        assert_eq!(hpet.verdict, Verdict::Warn);
        assert!(hpet.advice.unwrap().contains("clocksource=tsc"));
        let only = judge_clock(1, Some("acpi_pm"), &["acpi_pm"], 1000.0);
        assert!(only.advice.unwrap().contains("no clock source here"));
        assert_eq!(judge_clock(4_000_000, Some("tsc"), &[], 1000.0).verdict, Verdict::Fail);
        assert_eq!(judge_kernel("6.6.0-rt #1 SMP PREEMPT_RT", false).verdict, Verdict::Ok);
        assert_eq!(judge_kernel("6.6.0 #1 SMP PREEMPT_DYNAMIC", true).verdict, Verdict::Ok);
        assert_eq!(judge_kernel("6.6.0 #1 SMP PREEMPT_DYNAMIC", false).verdict, Verdict::Warn);
    }

    #[test]
    fn shared_memory_must_exist_be_writable_and_hold_an_instance() {
        assert_eq!(judge_shared_memory(None, false).verdict, Verdict::Fail);
        assert_eq!(judge_shared_memory(Some(1 << 30), false).verdict, Verdict::Fail);
        assert_eq!(judge_shared_memory(Some(INSTANCE_SHM_BYTES - 1), true).verdict, Verdict::Fail);
        assert_eq!(judge_shared_memory(Some(INSTANCE_SHM_BYTES), true).verdict, Verdict::Ok);
    }

    #[test]
    fn an_instance_that_cannot_be_read_may_be_flying_and_is_not_offered_clean() {
        let census = |alive: &[&str], dead, inaccessible| {
            Ok(ipc::NodeCensus {
                alive: alive.iter().map(|s| s.to_string()).collect(),
                dead,
                inaccessible,
                undefined: 0,
            })
        };
        let unreadable =
            judge_instance("main", census(&[], 0, 2), &WontStop::default(), &["/dev/shm/qp_main_x".into()], None);
        assert_eq!(unreadable.verdict, Verdict::Warn);
        assert!(!unreadable.advice.unwrap().contains("`quadpipe check"), "no --clean offered");
        let dead = judge_instance("main", census(&["quadpipe-spy"], 1, 0), &WontStop::default(), &[], None);
        assert!(dead.found.starts_with("1 process(es)") && dead.advice.unwrap().contains("--clean"));
        assert_eq!(
            judge_instance("main", census(&["quadpipe-control"], 0, 0), &WontStop::default(), &[], None).verdict,
            Verdict::Ok
        );
        let stopped_mocap = WontStop { stopped: vec!["mocap pid 7".into()], ..Default::default() };
        let stopped = judge_instance("main", census(&["quadpipe-mocap"], 0, 0), &stopped_mocap, &[], None);
        assert_eq!(stopped.verdict, Verdict::Warn);
        assert!(stopped.found.contains("mocap pid 7") && stopped.advice.unwrap().contains("kill -CONT"));
        let stuck_mocap = WontStop { stuck: vec!["mocap pid 7".into()], ..Default::default() };
        let stuck = judge_instance("main", census(&["quadpipe-mocap"], 0, 0), &stuck_mocap, &[], None);
        assert_eq!(stuck.verdict, Verdict::Warn);
        assert!(stuck.found.contains("stuck in the kernel: mocap pid 7"), "{}", stuck.found);
        assert!(stuck.advice.unwrap().contains("no signal ends"));
        let left =
            judge_instance("main", census(&[], 0, 0), &WontStop::default(), &["/dev/shm/qp_main_x".into()], None);
        assert_eq!(left.verdict, Verdict::Warn);
        assert_eq!(judge_instance("main", census(&[], 0, 0), &WontStop::default(), &[], None).verdict, Verdict::Ok);
        assert_eq!(
            judge_instance("main", Err("denied".into()), &WontStop::default(), &[], None).verdict,
            Verdict::Warn
        );
    }
}
