//! Realtime setup of the calling thread: pin to a CPU, SCHED_FIFO, lock memory, hold the CPU
//! latency request at 0, prefault the stack. Each step that is not permitted is reported with
//! a warning and the loop still runs.

use crate::idle_hold::{hold_cpu_polling, release_polled_cpu, IdleGuard};
use serde_json::{json, Value};

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtRequest {
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority, or `None` to stay SCHED_OTHER.
    pub priority: Option<i32>,
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 (until `restore_normal_scheduling` or exit).
    pub zero_cpu_dma_latency: bool,
    /// Keep this CPU out of idle states (until `restore_normal_scheduling`).
    pub poll_cpu: Option<usize>,
}

impl RtRequest {
    /// What `[control_loop]` asks for, or nothing at all with `no_rt`.
    pub fn from_config(lc: &quadpipe_shared::config::LoopConfig, no_rt: bool) -> Self {
        RtRequest {
            cpu: (!no_rt).then_some(lc.cpu),
            priority: (!no_rt).then_some(lc.priority),
            lock_memory: lc.lock_memory && !no_rt,
            zero_cpu_dma_latency: lc.zero_cpu_dma_latency && !no_rt,
            poll_cpu: (lc.poll_control_cpu && !no_rt).then_some(lc.cpu),
        }
    }
}

/// What was actually granted.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RtStatus {
    pub pinned_cpu: Option<usize>,
    pub fifo_priority: Option<i32>,
    pub memory_locked: bool,
    pub cpu_dma_latency_zero: bool,
    /// The CPU held out of idle states.
    pub polling_cpu: Option<usize>,
    pub warnings: Vec<String>,
}

impl RtStatus {
    pub fn to_json(&self) -> Value {
        json!({
            "pinned_cpu": self.pinned_cpu,
            "sched_fifo_priority": self.fifo_priority,
            "memory_locked": self.memory_locked,
            "cpu_dma_latency_zero": self.cpu_dma_latency_zero,
            "polling_cpu": self.polling_cpu,
            "warnings": self.warnings,
        })
    }
}

/// Stack the loop may touch, prefaulted so the first deep call does not page-fault.
const STACK_PREFAULT_BYTES: usize = 256 * 1024;

pub fn apply(req: &RtRequest) -> RtStatus {
    let mut status = RtStatus::default();
    let mut granted = |step: Result<(), String>| step.map_err(|warning| status.warnings.push(warning)).is_ok();
    let pinned_cpu = req.cpu.filter(|&cpu| granted(pin(cpu)));
    let fifo_priority = req.priority.filter(|&priority| granted(set_fifo(priority)));
    let memory_locked = req.lock_memory && granted(lock_memory());
    let cpu_dma_latency_zero = req.zero_cpu_dma_latency && granted(hold_zero_cpu_dma_latency());
    let polling_cpu = req.poll_cpu.filter(|&cpu| granted(hold_cpu_polling(cpu)));
    prefault_stack();
    RtStatus { pinned_cpu, fifo_priority, memory_locked, cpu_dma_latency_zero, polling_cpu, ..status }
}

/// [`apply`], with an [`IdleGuard`] beside this process while it holds a CPU out of idle
/// states: kept as long as that may last (to the process's end), it puts the CPU back should
/// the process be killed.
pub fn apply_with_idle_guard(req: &RtRequest) -> (RtStatus, IdleGuard) {
    let mut guard = IdleGuard::start_if(req.poll_cpu.is_some());
    let status = apply(req);
    guard.keep_if(status.polling_cpu.is_some());
    (status, guard)
}

/// CPUs online on the machine, whatever this thread is allowed now.
pub fn online_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    usize::try_from(unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }).unwrap_or(1).max(1)
}

/// Moves the calling thread to `cpu`. Not through `core_affinity::get_core_ids`: that lists
/// only the CPUs this thread may use now, so a thread spawned by one already pinned (which
/// inherits its mask) could never move to another CPU.
pub fn pin_current_thread(cpu: usize) -> bool {
    quadpipe_shared::cpus::online_cpus().contains(&cpu)
        && core_affinity::set_for_current(core_affinity::CoreId { id: cpu })
}

/// The CPU the calling thread is running on.
pub fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu has no preconditions.
    usize::try_from(unsafe { libc::sched_getcpu() }).ok()
}

/// Pins the calling thread to `cpu`, or says why not (each step here returns the warning
/// control prints when it is not granted).
fn pin(cpu: usize) -> Result<(), String> {
    let online = quadpipe_shared::cpus::online_cpus();
    if !online.contains(&cpu) {
        Err(format!(
            "CPU {cpu} is not online (online: {}); running unpinned — set control_loop.cpu",
            quadpipe_shared::cpus::format_cpu_list(&online)
        ))
    } else if pin_current_thread(cpu) {
        Ok(())
    } else {
        Err(format!("could not pin to CPU {cpu}: the scheduler refused; running unpinned"))
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority`.
fn set_fifo(priority: i32) -> Result<(), String> {
    quadpipe_shared::process::sched_fifo(priority).map_err(|err| {
        format!(
            "SCHED_FIFO priority {priority} not permitted ({err}); running SCHED_OTHER — run as root or grant CAP_SYS_NICE / an rtprio limit"
        )
    })
}

/// Locks every page of the process, now and to come.
fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        return Ok(());
    }
    let err = std::io::Error::last_os_error();
    Err(format!("mlockall not permitted ({err}); pages may fault in the loop — raise RLIMIT_MEMLOCK or run as root"))
}

/// The open /dev/cpu_dma_latency: the kernel keeps the request while it is open.
static CPU_DMA_LATENCY: std::sync::Mutex<Option<std::fs::File>> = std::sync::Mutex::new(None);

/// Holds the system's CPU latency request at 0 until [`release_cpu_dma_latency`] (or exit).
pub fn hold_zero_cpu_dma_latency() -> Result<(), String> {
    use std::io::Write;
    const PATH: &str = "/dev/cpu_dma_latency";
    let held = std::fs::OpenOptions::new().write(true).open(PATH).and_then(|mut f| {
        f.write_all(&0i32.to_ne_bytes())?;
        Ok(f)
    });
    match (held, CPU_DMA_LATENCY.lock()) {
        (Ok(file), Ok(mut slot)) => {
            *slot = Some(file);
            Ok(())
        }
        (Ok(_), Err(_)) => Err(format!("cannot keep {PATH} open: its holder was poisoned by a panic")),
        (Err(err), _) => Err(format!(
            "cannot hold {PATH} at 0 ({err}); idle CPUs may halt and timer wake-ups come later — run as root, or set control_loop.zero_cpu_dma_latency = false"
        )),
    }
}

/// Drops the request [`hold_zero_cpu_dma_latency`] holds.
pub fn release_cpu_dma_latency() {
    if let Ok(mut slot) = CPU_DMA_LATENCY.lock() {
        slot.take();
    }
}

#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; STACK_PREFAULT_BYTES];
    for i in (0..STACK_PREFAULT_BYTES).step_by(4096) {
        // SAFETY: in-bounds volatile write so the compiler keeps the touch.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&buf);
}

/// Back to SCHED_OTHER and no CPU latency request (used by tools that run a realtime phase
/// inside a larger program).
pub fn restore_normal_scheduling() {
    release_cpu_dma_latency();
    release_polled_cpu();
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as in set_fifo.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each release drops every request of the process, the CPU held out of idle states too.
    use crate::idle_hold::ONE_HOLDER_AT_A_TIME as ONE_AT_A_TIME;

    fn current_cpu_dma_latency() -> Option<i32> {
        let bytes = std::fs::read("/dev/cpu_dma_latency").ok()?;
        Some(i32::from_ne_bytes(bytes.get(..4)?.try_into().ok()?))
    }

    #[test]
    fn a_thread_spawned_by_a_pinned_thread_can_still_move_to_another_cpu() {
        if online_cpus() < 2 {
            return;
        }
        let moved = std::thread::spawn(|| {
            assert!(pin_current_thread(0));
            std::thread::spawn(|| pin_current_thread(1).then(current_cpu)).join().unwrap()
        });
        assert_eq!(moved.join().unwrap(), Some(Some(1)));
    }

    #[test]
    fn zero_cpu_dma_latency_is_held_until_released_or_explained() {
        let _one = ONE_AT_A_TIME.lock();
        let request =
            RtRequest { cpu: None, priority: None, lock_memory: false, zero_cpu_dma_latency: true, poll_cpu: None };
        let status = apply(&request);
        if !status.cpu_dma_latency_zero {
            assert!(status.warnings.iter().any(|w| w.contains("/dev/cpu_dma_latency")), "{:?}", status.warnings);
            return;
        }
        assert_eq!(current_cpu_dma_latency(), Some(0), "the system's CPU latency target while held");
        assert!(CPU_DMA_LATENCY.lock().unwrap().is_some());
        restore_normal_scheduling();
        assert!(CPU_DMA_LATENCY.lock().unwrap().is_none(), "the request outlived restore_normal_scheduling");
    }

    #[test]
    fn a_cpu_held_out_of_idle_states_gets_its_limit_back_or_the_refusal_is_explained() {
        let _one = ONE_AT_A_TIME.lock();
        let cpu = *quadpipe_shared::cpus::online_cpus().last().unwrap();
        let read = || crate::idle_hold::idle_limit(cpu);
        let before = read();
        let request = RtRequest {
            cpu: None,
            priority: None,
            lock_memory: false,
            zero_cpu_dma_latency: false,
            poll_cpu: Some(cpu),
        };
        let status = apply(&request);
        if status.polling_cpu.is_none() {
            assert!(status.warnings.iter().any(|w| w.contains("poll_control_cpu")), "{:?}", status.warnings);
            return;
        }
        assert_eq!(status.polling_cpu, Some(cpu));
        assert_eq!(read().as_deref(), Some(crate::idle_hold::NO_IDLE), "CPU {cpu} while held");
        restore_normal_scheduling();
        assert_eq!(read(), before, "CPU {cpu} after the release");
    }
}
