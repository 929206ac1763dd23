//! Keeping one CPU out of idle states (its `pm_qos_resume_latency_us` at "n/a"), and putting
//! it back after a holder that died.
//!
//! The sysfs setting outlives the process that wrote it, unlike /dev/cpu_dma_latency's file
//! descriptor. So each hold is recorded in [`RECORD_DIR`] with its holder (pid and start time,
//! so that a reused pid is not taken for it) and the limit it found. The holder's
//! [`IdleGuard`], a process beside it that waits for its end, puts back what it left held;
//! should the guard have been killed with it, whoever comes next does (a control on the same
//! CPU, `quadpipe up` before and after a flight, `quadpipe check`, the unit's `ExecStopPost=`).
//! Every read-modify-write of a CPU's limit and record is done under one lock file, so two of
//! them cannot interleave.

use quadpipe_shared::process::{process_is_dead, process_start_ticks};
use quadpipe_shared::stderr_line;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// Where holds are recorded: a tmpfs, emptied at boot, as the sysfs values are reset at boot.
pub const RECORD_DIR: &str = "/run/quadpipe";

/// The value of [`resume_latency_path`] that keeps a CPU out of idle states.
pub const NO_IDLE: &str = "n/a";

/// A CPU's limit on the latency of leaving an idle state; [`NO_IDLE`] accepts none, so the CPU
/// polls when it has nothing to run.
pub fn resume_latency_path(cpu: usize) -> PathBuf {
    format!("/sys/devices/system/cpu/cpu{cpu}/power/pm_qos_resume_latency_us").into()
}

/// `cpu`'s idle-state limit now (None where it cannot be read).
pub fn idle_limit(cpu: usize) -> Option<String> {
    std::fs::read_to_string(resume_latency_path(cpu)).ok().map(|v| v.trim().to_string())
}

/// The CPU [`hold_cpu_polling`] holds, and the limit to put back ([`NO_IDLE`]: not ours to).
static POLLED_CPU: std::sync::Mutex<Option<(usize, String)>> = std::sync::Mutex::new(None);

/// Keeps `cpu` out of idle states until [`release_polled_cpu`]: it polls instead of halting, so
/// a timer wakes the loop there without an idle-state exit, and its caches stay warm. Only that
/// CPU, unlike /dev/cpu_dma_latency at 0: on a VM every CPU polling looks to the host like every
/// CPU busy, and this VM's host then took CPU time back in bursts (docs/realtime.md).
///
/// A CPU found held by a live holder (another control on it) or by hand is left to them; one
/// left held by a holder that died is taken over, with the limit that holder found.
pub fn hold_cpu_polling(cpu: usize) -> Result<(), String> {
    let online = quadpipe_shared::cpus::online_cpus();
    if !online.contains(&cpu) {
        return Err(format!(
            "CPU {cpu} is not online (online: {}): none to keep out of idle states — set control_loop.cpu",
            quadpipe_shared::cpus::format_cpu_list(&online)
        ));
    }
    let path = resume_latency_path(cpu);
    let refused = |what: &Path, e: std::io::Error| {
        format!(
            "cannot keep CPU {cpu} out of idle states ({}: {e}); it may halt between cycles and wake later — run as root, or set control_loop.poll_control_cpu = false",
            what.display()
        )
    };
    let Ok(mut slot) = POLLED_CPU.lock() else {
        return Err("cannot remember the CPU held out of idle states: its holder was poisoned by a panic".into());
    };
    if let Some((held, _)) = slot.as_ref() {
        if *held == cpu {
            return Ok(());
        }
        drop(slot);
        release_polled_cpu();
        return hold_cpu_polling(cpu);
    }
    // Whether it may be written at all, before the record's directory is asked for.
    std::fs::OpenOptions::new().write(true).open(&path).map_err(|e| refused(&path, e))?;
    let Some(me) = Holder::this_process() else {
        return Err(format!(
            "cannot keep CPU {cpu} out of idle states: this process's start time is not readable from /proc/{}/stat, so its hold could not be told from a later process given its pid; it may halt between cycles and wake later",
            std::process::id()
        ));
    };
    let _lock = RecordLock::take().map_err(|e| refused(&RecordLock::path(), e))?;
    // Read under the lock: a holder putting the CPU back meanwhile would otherwise leave this
    // one taking "n/a" for the limit it found, and the CPU held for good.
    let now = std::fs::read_to_string(&path).map_err(|e| refused(&path, e))?.trim().to_string();
    let found = Hold::read(cpu);
    let (before, taken_over) = match found {
        Some(hold) if hold.holder.is_alive() => (NO_IDLE.to_string(), None),
        Some(hold) if now == NO_IDLE => (hold.before.clone(), Some(hold)),
        _ => (now.clone(), None),
    };
    // The record first: killed between the two, a record with the limit not yet changed is
    // only forgotten, where a held CPU with no record would stay held for good.
    if before != NO_IDLE {
        (Hold { cpu, holder: me, before: before.clone() }).write().map_err(|e| refused(&Hold::path(cpu), e))?;
    }
    if let Err(e) = std::fs::write(&path, NO_IDLE) {
        // Undone: a dead holder's record taken over goes back (its CPU is still held), one of
        // this process's for a CPU it never changed goes.
        match taken_over {
            Some(hold) => {
                let _ = hold.write();
            }
            None if before != NO_IDLE => {
                let _ = std::fs::remove_file(Hold::path(cpu));
            }
            None => {}
        }
        return Err(refused(&path, e));
    }
    *slot = Some((cpu, before));
    Ok(())
}

/// Puts back the idle-state limit [`hold_cpu_polling`] found, unless it found the CPU held
/// already (by another control on the same CPU, or by hand): then it is left so, for whoever
/// holds it to put back.
pub fn release_polled_cpu() {
    let held = POLLED_CPU.lock().ok().and_then(|mut slot| slot.take());
    let Some((cpu, before)) = held.filter(|(_, before)| before != NO_IDLE) else { return };
    let _lock = RecordLock::take();
    if let Err(e) = std::fs::write(resume_latency_path(cpu), &before) {
        stderr_line!("warning: could not put CPU {cpu}'s idle-state limit back to {before:?}: {e}");
    }
    if Hold::read(cpu).is_some_and(|hold| Some(hold.holder) == Holder::this_process()) {
        let _ = std::fs::remove_file(Hold::path(cpu));
    }
}

/// What [`put_back_after_dead_holders`] did for one CPU.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PutBack {
    pub cpu: usize,
    pub limit: String,
    pub dead_pid: u32,
}

impl std::fmt::Display for PutBack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "put CPU {}'s idle-state limit back to {:?}: process {}, which held it out of idle states, died without doing so",
            self.cpu, self.limit, self.dead_pid
        )
    }
}

/// Puts back the limit of every CPU a holder that has died left held out of idle states, and
/// forgets its record. Errors are for warnings; nothing recorded is not one.
pub fn put_back_after_dead_holders() -> Vec<Result<PutBack, String>> {
    // A look without the lock first, so that nothing is created where nothing was recorded.
    if record_names().is_empty() {
        return Vec::new();
    }
    let _lock = match RecordLock::take() {
        Ok(lock) => lock,
        Err(e) => return vec![Err(format!("cannot lock {}: {e}", RecordLock::path().display()))],
    };
    // Listed again under the lock: a holder releasing meanwhile has removed its record.
    let names = record_names();
    // Records are written under the lock, so a partial one still there now is a dead writer's.
    for partial in names.iter().filter(|name| name.ends_with(PARTIAL_SUFFIX)) {
        let _ = std::fs::remove_file(Path::new(RECORD_DIR).join(partial));
    }
    let mut done = Vec::new();
    for cpu in names.iter().filter_map(|name| name.strip_prefix(RECORD_PREFIX)?.parse::<usize>().ok()) {
        let Some(hold) = Hold::read(cpu) else {
            done.push(Err(format!(
                "{} is not a hold record (pid, started, before); remove it",
                Hold::path(cpu).display()
            )));
            continue;
        };
        if hold.holder.is_alive() {
            continue;
        }
        let path = resume_latency_path(cpu);
        match std::fs::read_to_string(&path).map(|v| v.trim().to_string()) {
            Ok(limit) if limit == NO_IDLE => done.push(match std::fs::write(&path, &hold.before) {
                Ok(()) => Ok(PutBack { cpu, limit: hold.before.clone(), dead_pid: hold.holder.pid }),
                Err(e) => Err(format!("could not put CPU {cpu}'s idle-state limit back to {:?}: {e}", hold.before)),
            }),
            Ok(_) => {}
            Err(e) => done.push(Err(format!(
                "could not read {} ({e}), so the hold process {} left there was forgotten, not put back",
                path.display(),
                hold.holder.pid
            ))),
        }
        let _ = std::fs::remove_file(Hold::path(cpu));
    }
    done
}

/// The names of the records in [`RECORD_DIR`], partial ones included.
fn record_names() -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(RECORD_DIR) else { return Vec::new() };
    entries
        .flatten()
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|name| name.starts_with(RECORD_PREFIX))
        .collect()
}

/// A process beside this one that, once this one has ended however it ended (SIGKILL by hand
/// too, outside `up` and systemd), puts back what it left held out of idle states:
/// `quadpipe-control --put-back-idle-limits-after PID`. It ignores SIGINT, SIGTERM and SIGHUP
/// and needs nothing of this one but its end, so it outlives it by the time that takes.
pub struct IdleGuard(Option<std::process::Child>);

impl IdleGuard {
    /// Starts one when `wanted` (a CPU is about to be held), before this process takes any
    /// realtime setting, so that it inherits none; with a warning if it cannot. A process that
    /// is neither `quadpipe` nor `quadpipe-control` (a test harness) starts none.
    pub fn start_if(wanted: bool) -> IdleGuard {
        let Some(mut command) = wanted.then(guard_command).flatten() else { return IdleGuard(None) };
        command.arg(std::process::id().to_string());
        command.stdin(std::process::Stdio::null()).stdout(std::process::Stdio::null());
        match command.spawn() {
            Ok(child) => IdleGuard(Some(child)),
            Err(e) => {
                stderr_line!(
                    "warning: cannot start the guard that puts back the CPU held out of idle states should this process be killed ({command:?}: {e}); `quadpipe up`, `quadpipe check` or the next control would"
                );
                IdleGuard(None)
            }
        }
    }

    /// Stops the guard where no CPU was held after all (it would have nothing to put back).
    pub fn keep_if(&mut self, held: bool) {
        if let (false, Some(mut child)) = (held, self.0.take()) {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// This executable, as the command that runs the guard (the pid to follow still to add).
fn guard_command() -> Option<std::process::Command> {
    let exe = std::env::current_exe().ok()?;
    let mut command = std::process::Command::new(&exe);
    match exe.file_name()?.to_str()? {
        "quadpipe-control" => {}
        "quadpipe" => {
            command.args(["service", "control"]);
        }
        _ => return None,
    }
    command.arg("--put-back-idle-limits-after");
    Some(command)
}

/// `--put-back-idle-limits-after PID`: waits until `pid`, the process that started this one,
/// has ended, then puts back what every dead holder left held (see [`IdleGuard`]). With `pid`
/// not this process's parent (any more: it ended before this could hold it), at once, so that a
/// later process given that pid is never waited for.
pub fn guard_idle_limits_of(pid: u32) -> Vec<Result<PutBack, String>> {
    for signal in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: ignoring a signal; no handler is installed.
        unsafe { libc::signal(signal, libc::SIG_IGN) };
    }
    // SAFETY: getppid(2) has no preconditions.
    let started_by_it = || u32::try_from(unsafe { libc::getppid() }).ok() == Some(pid);
    // Once its parent has ended, this process is another's child, whatever became of the pid.
    let look_every_100_ms = || {
        while started_by_it() {
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    };
    match quadpipe_shared::process::HeldProcess::open(pid) {
        Ok(Some(held)) if started_by_it() => {
            if !held.wait_on_pidfd() {
                look_every_100_ms();
            }
        }
        Ok(_) => {}
        Err(e) => {
            stderr_line!(
                "warning: cannot wait for process {pid} on a pidfd ({e}); looking every 100 ms whether it has ended"
            );
            look_every_100_ms();
        }
    }
    put_back_after_dead_holders()
}

const RECORD_PREFIX: &str = "idle-hold-cpu";
const LOCK_FILE: &str = "idle-hold.lock";
/// A record being written: `idle-hold-cpuN.PID.partial`, renamed over the record once whole.
const PARTIAL_SUFFIX: &str = ".partial";

/// A process, told apart from a later one given the same pid by when it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Holder {
    pid: u32,
    /// [`process_start_ticks`].
    started: u64,
}

impl Holder {
    /// None where this process's start time cannot be read (its hold could not be told apart).
    fn this_process() -> Option<Holder> {
        let pid = std::process::id();
        Some(Holder { pid, started: process_start_ticks(pid)? })
    }

    fn is_alive(&self) -> bool {
        process_start_ticks(self.pid) == Some(self.started) && !process_is_dead(self.pid)
    }
}

/// One CPU's record: who holds it, and the limit to put back.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Hold {
    cpu: usize,
    holder: Holder,
    before: String,
}

impl Hold {
    fn path(cpu: usize) -> PathBuf {
        Path::new(RECORD_DIR).join(format!("{RECORD_PREFIX}{cpu}"))
    }

    fn read(cpu: usize) -> Option<Hold> {
        let text = std::fs::read_to_string(Hold::path(cpu)).ok()?;
        let field = |key: &str| text.lines().find_map(|l| l.strip_prefix(key)?.strip_prefix(' ')).map(str::trim);
        let holder = Holder { pid: field("pid")?.parse().ok()?, started: field("started")?.parse().ok()? };
        Some(Hold { cpu, holder, before: field("before").filter(|b| !b.is_empty())?.to_string() })
    }

    /// Written whole or not at all: to a file of this process's, then renamed over the record.
    fn write(&self) -> std::io::Result<()> {
        let path = Hold::path(self.cpu);
        let partial = path.with_extension(format!("{}{PARTIAL_SUFFIX}", std::process::id()));
        let text = format!("pid {}\nstarted {}\nbefore {}\n", self.holder.pid, self.holder.started, self.before);
        std::fs::write(&partial, text).and_then(|()| std::fs::rename(&partial, &path)).inspect_err(|_| {
            let _ = std::fs::remove_file(&partial);
        })
    }
}

/// An exclusive flock on [`LOCK_FILE`], released when dropped (or when the process dies).
struct RecordLock {
    _flocked: std::fs::File,
}

impl RecordLock {
    /// How long a lock held by another is waited for: its holders keep it for microseconds, so
    /// one held longer is a holder stopped (SIGSTOP, Ctrl-Z) while it had it.
    const WAIT_AT_MOST: std::time::Duration = std::time::Duration::from_secs(2);

    fn path() -> PathBuf {
        Path::new(RECORD_DIR).join(LOCK_FILE)
    }

    fn take() -> std::io::Result<RecordLock> {
        std::fs::create_dir_all(RECORD_DIR)?;
        // Opened for reading once it exists (flock needs no more), so that whoever created it
        // (root, say) does not lock out another user's process.
        let file = match std::fs::File::open(Self::path()) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(Self::path())?
            }
            opened => opened?,
        };
        let give_up = std::time::Instant::now() + Self::WAIT_AT_MOST;
        // SAFETY: flock on a descriptor this File owns.
        while unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let err = std::io::Error::last_os_error();
            if err.raw_os_error() != Some(libc::EWOULDBLOCK) && err.raw_os_error() != Some(libc::EINTR) {
                return Err(err);
            }
            if std::time::Instant::now() >= give_up {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    format!(
                        "held by another process for over {} s (one stopped while it held it? `fuser` names it)",
                        Self::WAIT_AT_MOST.as_secs()
                    ),
                ));
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        Ok(RecordLock { _flocked: file })
    }
}

/// The tests that hold and release this process's CPU (each release drops the hold).
#[cfg(test)]
pub(crate) static ONE_HOLDER_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(test)]
mod tests {
    use super::*;
    use ONE_HOLDER_AT_A_TIME as ONE_AT_A_TIME;

    /// The last online CPU, when this process may hold it; its limit before.
    fn holdable_cpu() -> Option<(usize, String)> {
        let cpu = *quadpipe_shared::cpus::online_cpus().last()?;
        let before = idle_limit(cpu)?;
        std::fs::OpenOptions::new().write(true).open(resume_latency_path(cpu)).ok()?;
        Some((cpu, before))
    }

    /// A holder that has died: a child that exited, its pid and start time as they were.
    fn dead_holder() -> Holder {
        let mut child = std::process::Command::new("sleep").arg("10").spawn().unwrap();
        let holder = Holder { pid: child.id(), started: process_start_ticks(child.id()).unwrap() };
        assert!(holder.is_alive());
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(!holder.is_alive(), "{holder:?} after it was reaped");
        holder
    }

    /// A holdable CPU not held now, left as a holder that died leaves it: held, with a record
    /// of the limit it found. That CPU, the limit and the holder.
    fn left_held_by_a_dead_holder() -> Option<(usize, String, Holder)> {
        let (cpu, before) = holdable_cpu().filter(|(_, before)| before != NO_IDLE)?;
        let dead = dead_holder();
        std::fs::write(resume_latency_path(cpu), NO_IDLE).unwrap();
        Hold { cpu, holder: dead, before: before.clone() }.write().unwrap();
        Some((cpu, before, dead))
    }

    #[test]
    fn a_holder_is_this_process_while_it_lives_and_not_a_later_one_with_its_pid() {
        let me = Holder::this_process().unwrap();
        assert!(me.is_alive());
        assert!(!Holder { started: me.started + 1, ..me }.is_alive(), "another process given the same pid");
        assert!(!Holder { pid: u32::MAX, started: 0 }.is_alive());
    }

    /// A record of this process's for a CPU no machine has (`first` on, one per test process),
    /// written; `None` where this process may not write records.
    fn record_of_a_cpu_not_there(first: usize) -> Option<Hold> {
        let cpu = first + std::process::id() as usize % 1000;
        let hold = Hold { cpu, holder: Holder::this_process()?, before: "0".into() };
        (std::fs::create_dir_all(RECORD_DIR).is_ok() && hold.write().is_ok()).then_some(hold)
    }

    #[test]
    fn a_record_reads_back_as_written_and_a_torn_one_not_at_all() {
        let _one = ONE_AT_A_TIME.lock();
        let Some(hold) = record_of_a_cpu_not_there(10_000) else { return };
        let cpu = hold.cpu;
        assert_eq!(Hold::read(cpu), Some(hold.clone()));
        std::fs::write(Hold::path(cpu), "pid 12\nstarted\n").unwrap();
        assert_eq!(Hold::read(cpu), None);
        // Not a CPU this machine has: a record put_back cannot act on is forgotten, with a warning.
        std::fs::write(Hold::path(cpu), format!("pid {}\nstarted 1\nbefore 0\n", u32::MAX)).unwrap();
        let done = put_back_after_dead_holders();
        let unreadable = resume_latency_path(cpu).display().to_string();
        assert!(
            done.iter().any(|d| d.as_ref().is_err_and(|e| e.contains(&unreadable) && e.contains("forgotten"))),
            "no warning naming {unreadable}: {done:?}"
        );
        assert!(!Hold::path(cpu).exists(), "a dead holder's record outlived the clean-up");
    }

    #[test]
    fn a_record_left_half_written_by_a_dead_writer_is_removed_and_a_whole_one_kept() {
        let _one = ONE_AT_A_TIME.lock();
        let Some(live) = record_of_a_cpu_not_there(20_000) else { return };
        let cpu = live.cpu;
        let partial = Hold::path(cpu).with_extension(format!("{}{PARTIAL_SUFFIX}", dead_holder().pid));
        std::fs::write(&partial, "pid 1\nstar").unwrap();
        put_back_after_dead_holders();
        assert!(!partial.exists(), "{} outlived the clean-up", partial.display());
        assert_eq!(Hold::read(cpu), Some(live), "a live holder's whole record");
        std::fs::remove_file(Hold::path(cpu)).unwrap();
    }

    #[test]
    fn a_cpu_held_out_of_idle_states_gets_its_limit_back_and_its_record_goes() {
        let _one = ONE_AT_A_TIME.lock();
        let Some((cpu, before)) = holdable_cpu() else { return };
        hold_cpu_polling(cpu).unwrap();
        assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE), "CPU {cpu} while held");
        if before != NO_IDLE {
            let hold = Hold::read(cpu).expect("a hold record while held");
            assert_eq!((Some(hold.holder), hold.before.as_str()), (Holder::this_process(), before.as_str()));
        }
        release_polled_cpu();
        assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu} after the release");
        assert_eq!(Hold::read(cpu), None, "the record outlived the release");
    }

    #[test]
    fn a_cpu_left_held_by_a_dead_holder_is_put_back_to_what_that_holder_found() {
        let _one = ONE_AT_A_TIME.lock();
        let Some((cpu, before, dead)) = left_held_by_a_dead_holder() else { return };
        let done = put_back_after_dead_holders();
        assert!(done.contains(&Ok(PutBack { cpu, limit: before.clone(), dead_pid: dead.pid })), "{done:?}");
        assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu} after the clean-up");
        assert_eq!(Hold::read(cpu), None);
        let again = put_back_after_dead_holders();
        assert!(!again.iter().flatten().any(|p| p.cpu == cpu), "a second clean-up: {again:?}");
    }

    #[test]
    fn a_cpu_left_held_by_a_dead_holder_is_taken_over_and_put_back_on_release() {
        let _one = ONE_AT_A_TIME.lock();
        let Some((cpu, before, _)) = left_held_by_a_dead_holder() else { return };
        hold_cpu_polling(cpu).unwrap();
        assert_eq!(Hold::read(cpu).map(|h| h.holder), Holder::this_process(), "taken over");
        let done = put_back_after_dead_holders();
        assert!(!done.iter().flatten().any(|p| p.cpu == cpu), "a live holder's CPU was put back: {done:?}");
        assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE));
        release_polled_cpu();
        assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu}: the dead holder's limit, put back");
    }

    #[test]
    fn a_cpu_found_held_by_hand_or_by_a_live_holder_is_left_held() {
        let _one = ONE_AT_A_TIME.lock();
        let Some((cpu, before)) = holdable_cpu() else { return };
        let _put_back = LimitPutBackOnDrop(cpu, before.clone());
        std::fs::write(resume_latency_path(cpu), NO_IDLE).unwrap();
        hold_cpu_polling(cpu).unwrap();
        release_polled_cpu();
        assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE), "held by hand before");
        // A live holder: a child of this test, as another control would be.
        let mut other = std::process::Command::new("sleep").arg("10").spawn().unwrap();
        let holder = Holder { pid: other.id(), started: process_start_ticks(other.id()).unwrap() };
        Hold { cpu, holder, before: "0".into() }.write().unwrap();
        hold_cpu_polling(cpu).unwrap();
        release_polled_cpu();
        assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE), "held by a live holder before");
        assert_eq!(Hold::read(cpu).map(|h| h.holder), Some(holder), "the live holder's record");
        other.kill().unwrap();
        other.wait().unwrap();
        let _ = std::fs::remove_file(Hold::path(cpu));
    }

    /// A CPU's limit put back when a test held it by hand, whether or not its assertions passed.
    struct LimitPutBackOnDrop(usize, String);

    impl Drop for LimitPutBackOnDrop {
        fn drop(&mut self) {
            let _ = std::fs::write(resume_latency_path(self.0), &self.1);
        }
    }

    #[test]
    fn a_lock_held_too_long_by_another_is_given_up_on_naming_why() {
        let _one = ONE_AT_A_TIME.lock();
        let Ok(held) = RecordLock::take() else { return };
        let waited = std::thread::spawn(RecordLock::take).join().unwrap();
        let err = waited.err().expect("a second lock while the first is held");
        assert_eq!(err.kind(), std::io::ErrorKind::TimedOut, "{err}");
        assert!(err.to_string().contains("held by another process"), "{err}");
        drop(held);
        assert!(RecordLock::take().is_ok(), "the lock once let go");
    }

    #[test]
    fn holding_another_cpu_puts_the_first_back() {
        let _one = ONE_AT_A_TIME.lock();
        let online = quadpipe_shared::cpus::online_cpus();
        let (Some(&first), Some(&second)) = (online.first(), online.last()) else { return };
        if first == second {
            return;
        }
        let before = (idle_limit(first), idle_limit(second));
        if hold_cpu_polling(first).is_err() {
            return;
        }
        hold_cpu_polling(second).unwrap();
        assert_eq!(idle_limit(first), before.0, "CPU {first} once CPU {second} is held");
        assert_eq!(idle_limit(second).as_deref(), Some(NO_IDLE));
        release_polled_cpu();
        assert_eq!((idle_limit(first), idle_limit(second)), before);
    }
}
