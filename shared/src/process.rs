//! What every quadpipe process does the same way: read the one monotonic clock, notice a
//! shutdown request, tell its supervisor it is ready, and exit with the agreed codes.
//!
//! Protocol with the supervisor (`quadpipe up`): a process writes `READY` as one line on
//! stdout once it is serving, and may end with one line of JSON (its summary); everything
//! else goes to stderr. Under systemd (`Type=notify`), the same moments go to `$NOTIFY_SOCKET`.

use crate::stderr_line;
use sd_notify::NotifyState;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The line a process prints on stdout when it is serving.
pub const READY_LINE: &str = "READY";

/// Exit code for bad arguments or configuration (nothing started).
pub const EXIT_CONFIG: u8 = 2;
/// Exit code for a failure at run time (a device that cannot be opened, say).
pub const EXIT_RUNTIME: u8 = 1;

/// CLOCK_MONOTONIC in nanoseconds: the clock every sample is stamped with (SPEC §2).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A flag set by SIGINT, SIGTERM or SIGHUP (the terminal closed, an ssh session dropped: by
/// default it would kill the process with no clean-up); loops check it and shut down cleanly.
pub fn shutdown_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGHUP] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(&flag)) {
            stderr_line!("warning: cannot handle signal {signal}: {e}; stop this process with SIGKILL");
        }
    }
    flag
}

/// True once a shutdown was requested.
pub fn stopping(flag: &AtomicBool) -> bool {
    flag.load(Ordering::Relaxed)
}

/// Tells the supervisor this process is serving: `READY` on stdout for `quadpipe up`, and
/// `READY=1` to systemd when it started this process as a `Type=notify` service.
pub fn notify_ready() {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{READY_LINE}");
    let _ = out.flush();
    notify_systemd_ready();
}

/// `READY=1` to systemd alone (`quadpipe up`, whose stdout is its summary).
pub fn notify_systemd_ready() {
    notify_service_manager(&[NotifyState::Ready]);
}

/// One line for `systemctl status` (nothing when systemd did not start this process).
pub fn notify_status(line: &str) {
    notify_service_manager(&[NotifyState::Status(line)]);
}

/// Feeds the watchdog of whoever started this process: systemd (`WatchdogSec=` of its unit) or
/// `quadpipe up`, which both set `$WATCHDOG_USEC` and `$NOTIFY_SOCKET`. A service calls
/// [`WatchdogFeeder::feed`] from its main loop; `WATCHDOG=1` goes out at most every quarter of
/// the interval, on a socket connected once, so feeding allocates nothing. Without a watchdog
/// it does nothing.
#[derive(Debug)]
pub struct WatchdogFeeder {
    socket: Option<std::os::unix::net::UnixDatagram>,
    every_ns: u64,
    next_ns: u64,
    warned: bool,
}

impl WatchdogFeeder {
    pub fn from_env() -> Self {
        let every_ns = sd_notify::watchdog_enabled().map_or(0, |d| (d.as_nanos() / 4) as u64);
        let socket = std::env::var_os("NOTIFY_SOCKET").filter(|_| every_ns > 0).and_then(|path| {
            notify_socket(&path)
                .map_err(|e| {
                    stderr_line!(
                        "warning: cannot feed the watchdog at $NOTIFY_SOCKET = {}: {e}",
                        path.to_string_lossy()
                    )
                })
                .ok()
        });
        Self { socket, every_ns, next_ns: 0, warned: false }
    }

    /// The interval between two pings, when there is a watchdog to feed.
    pub fn every(&self) -> Option<std::time::Duration> {
        self.socket.as_ref().map(|_| std::time::Duration::from_nanos(self.every_ns))
    }

    /// `WATCHDOG=1`, when a quarter of the interval has passed since the last one.
    pub fn feed(&mut self, now_ns: u64) {
        let Some(socket) = &self.socket else { return };
        if now_ns < self.next_ns {
            return;
        }
        self.next_ns = now_ns.saturating_add(self.every_ns);
        if let Err(e) = socket.send(b"WATCHDOG=1\n") {
            if !std::mem::replace(&mut self.warned, true) {
                stderr_line!("warning: cannot feed the watchdog: {e}");
            }
        }
    }
}

/// A socket connected to `$NOTIFY_SOCKET`: a path, or with a leading `@` a name in Linux's
/// abstract namespace (systemd in a container, `quadpipe up`). Non-blocking, so that a manager
/// slow to read cannot hold a service's loop, or its shutdown, up.
fn notify_socket(path: &std::ffi::OsStr) -> std::io::Result<std::os::unix::net::UnixDatagram> {
    use std::os::unix::ffi::OsStrExt;
    let socket = std::os::unix::net::UnixDatagram::unbound()?;
    match path.as_bytes().strip_prefix(b"@") {
        Some(name) => {
            use std::os::linux::net::SocketAddrExt;
            socket.connect_addr(&std::os::unix::net::SocketAddr::from_abstract_name(name)?)?
        }
        None => socket.connect(path)?,
    }
    socket.set_nonblocking(true)?;
    Ok(socket)
}

/// Tells systemd this process is shutting down (nothing when systemd did not start it).
pub fn notify_stopping() {
    notify_service_manager(&[NotifyState::Stopping]);
}

/// Sends to `$NOTIFY_SOCKET` when it is set; a failure is reported once, and the process goes
/// on (systemd then times the start out, which says more than a process that died here).
fn notify_service_manager(states: &[NotifyState]) {
    static WARNED: AtomicBool = AtomicBool::new(false);
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else { return };
    let message: String = states.iter().map(|state| format!("{state}\n")).collect();
    if let Err(e) = notify_socket(&path).and_then(|socket| socket.send(message.as_bytes())) {
        if !WARNED.swap(true, Ordering::Relaxed) {
            stderr_line!("warning: cannot notify systemd at $NOTIFY_SOCKET = {}: {e}", path.to_string_lossy());
        }
    }
}

/// Prints the final summary line on stdout.
pub fn print_summary(summary: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{summary}");
    let _ = out.flush();
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (TIMER_ABSTIME: no drift,
/// and a late wake-up does not push the next one back).
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Waits for the absolute time `deadline_ns`: sleeps until `spin_ns` before it (so that a
/// late timer wake-up costs no lateness unless it is later than that), spins until `early_ns`
/// before it, runs `early` once (work that can be done ahead, such as warming caches: as late
/// as possible, so they are still warm), then spins to the deadline. With `spin_ns = 0` it
/// only sleeps. Returns the time it woke (≥ the deadline).
///
/// A timer that wakes after the deadline skips `early`: the work only makes the cycle after it
/// shorter, and running it then would make a cycle that is already late later by the work
/// itself (in `bench loop` that alone gave the control loop more missed deadlines than the
/// bare loop it is judged against).
pub fn wait_until_ns(deadline_ns: u64, spin_ns: u64, early_ns: u64, early: impl FnOnce()) -> u64 {
    wait_until_on(&MonotonicClock, deadline_ns, spin_ns, early_ns, early)
}

/// The clock and timer `wait_until_ns` waits on: CLOCK_MONOTONIC in a process, a scripted one
/// in tests (a real timer's lateness cannot be chosen, so only a scripted one can show what
/// happens when it wakes on time and when it wakes too late).
pub trait WaitClock {
    fn now_ns(&self) -> u64;
    fn sleep_until_ns(&self, deadline_ns: u64);
}

/// CLOCK_MONOTONIC with `clock_nanosleep(TIMER_ABSTIME)`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl WaitClock for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
    #[inline]
    fn sleep_until_ns(&self, deadline_ns: u64) {
        sleep_until_ns(deadline_ns)
    }
}

/// `wait_until_ns` on any clock.
pub fn wait_until_on<C: WaitClock>(
    clock: &C,
    deadline_ns: u64,
    spin_ns: u64,
    early_ns: u64,
    early: impl FnOnce(),
) -> u64 {
    if spin_ns == 0 {
        clock.sleep_until_ns(deadline_ns);
        return clock.now_ns();
    }
    let wake_early = deadline_ns.saturating_sub(spin_ns);
    if clock.now_ns() < wake_early {
        clock.sleep_until_ns(wake_early);
    }
    let early_ns = early_ns.min(spin_ns);
    let start_early_work = deadline_ns.saturating_sub(early_ns);
    let mut now = clock.now_ns();
    while now < start_early_work {
        std::hint::spin_loop();
        now = clock.now_ns();
    }
    if early_ns > 0 && now < deadline_ns {
        early();
    }
    loop {
        let now = clock.now_ns();
        if now >= deadline_ns {
            return now;
        }
        std::hint::spin_loop();
    }
}

/// Rate-limited reports: a flood of bad input must not become a flood of log lines. Allows one
/// report per interval and counts the ones it held back.
#[derive(Debug, Clone, Copy)]
pub struct RateLimit {
    interval_ns: u64,
    last_ns: Option<u64>,
    suppressed: u64,
}

impl RateLimit {
    pub const fn new(interval_ns: u64) -> Self {
        RateLimit { interval_ns, last_ns: None, suppressed: 0 }
    }

    /// `Some(n)` when a report may be written now, `n` being how many were held back since
    /// the last one; `None` when this one is held back.
    pub fn allow(&mut self, now_ns: u64) -> Option<u64> {
        let due = self.last_ns.is_none_or(|last| now_ns.saturating_sub(last) >= self.interval_ns);
        if due {
            self.last_ns = Some(now_ns);
            Some(std::mem::take(&mut self.suppressed))
        } else {
            self.suppressed += 1;
            None
        }
    }
}

#[cfg(test)]
mod rate_limit_tests {
    use super::RateLimit;

    #[test]
    fn holds_back_reports_inside_the_interval_and_counts_them() {
        let mut r = RateLimit::new(1_000);
        assert_eq!(r.allow(0), Some(0));
        assert_eq!(r.allow(10), None);
        assert_eq!(r.allow(999), None);
        assert_eq!(r.allow(1_000), Some(2));
        assert_eq!(r.allow(1_500), None);
        assert_eq!(r.allow(3_000), Some(1));
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1..99).
pub fn sched_fifo(priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: sets the scheduling policy of the calling thread (pid 0) with a valid param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The state letter of process `pid` from /proc/PID/stat (`R`, `S`, `D`, `T`, `t`, `Z`, ...);
/// `None` once it is gone.
pub fn process_state(pid: u32) -> Option<char> {
    stat_after_command(pid)?.trim_start().chars().next()
}

/// When process `pid` started, in clock ticks after boot (/proc/PID/stat field 22): with its
/// pid, it tells a process apart from a later one given the same pid.
pub fn process_start_ticks(pid: u32) -> Option<u64> {
    // The fields after the command name start at field 3 (the state).
    stat_after_command(pid)?.split_whitespace().nth(22 - 3)?.parse().ok()
}

/// The fields of /proc/PID/stat after the command name, which is in parentheses and may hold
/// spaces and parentheses: they follow the last ')'.
fn stat_after_command(pid: u32) -> Option<String> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')').map(|(_, rest)| rest.to_string())
}

/// Whether process `pid` has ended (gone, or a zombie: it cannot go on).
pub fn process_is_dead(pid: u32) -> bool {
    matches!(process_state(pid), None | Some('Z' | 'X'))
}

/// Sends `signal` to `pid`: `Ok(false)` when the process was already gone.
pub fn send_signal(pid: u32, signal: libc::c_int) -> std::io::Result<bool> {
    let raw = libc::pid_t::try_from(pid).map_err(|_| std::io::Error::from_raw_os_error(libc::ESRCH))?;
    // SAFETY: kill(2) with a pid read from /proc and a valid signal number.
    if unsafe { libc::kill(raw, signal) } == 0 {
        return Ok(true);
    }
    let err = std::io::Error::last_os_error();
    if err.raw_os_error() == Some(libc::ESRCH) {
        Ok(false)
    } else {
        Err(err)
    }
}

/// A process held by a pidfd, so that a signal sent later (a frozen process's SIGCONT, a long
/// `--for` after its SIGSTOP) reaches that process or none, never one that was given its pid
/// after it died, and so that its end can be waited for without being its parent. Kernels
/// before 5.3 have no pidfd: it falls back to the pid then.
pub struct HeldProcess {
    pub pid: u32,
    pidfd: Option<std::os::fd::OwnedFd>,
}

impl HeldProcess {
    /// `Ok(None)` when the process is already gone.
    pub fn open(pid: u32) -> std::io::Result<Option<Self>> {
        let raw = libc::pid_t::try_from(pid).map_err(|_| std::io::Error::from_raw_os_error(libc::ESRCH))?;
        // SAFETY: pidfd_open(2) takes a pid and flags and returns a new descriptor or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, raw, 0) };
        if fd >= 0 {
            use std::os::fd::FromRawFd;
            // SAFETY: the descriptor was just made for us, and nothing else owns it.
            let pidfd = unsafe { std::os::fd::OwnedFd::from_raw_fd(fd as std::os::fd::RawFd) };
            return Ok(Some(Self { pid, pidfd: Some(pidfd) }));
        }
        let err = std::io::Error::last_os_error();
        match err.raw_os_error() {
            Some(libc::ESRCH) => Ok(None),
            Some(libc::ENOSYS) => Ok(Some(Self { pid, pidfd: None })),
            _ => Err(err),
        }
    }

    /// `Ok(false)` when the process is gone (a zombie included: it cannot go on).
    pub fn signal(&self, signal: libc::c_int) -> std::io::Result<bool> {
        let Some(pidfd) = &self.pidfd else { return send_signal(self.pid, signal) };
        use std::os::fd::AsRawFd;
        // SAFETY: pidfd_send_signal(2) on our descriptor, a valid signal, no siginfo, no flags.
        let sent = unsafe {
            libc::syscall(
                libc::SYS_pidfd_send_signal,
                pidfd.as_raw_fd(),
                signal,
                std::ptr::null::<libc::siginfo_t>(),
                0,
            )
        };
        if sent == 0 {
            return Ok(process_state(self.pid) != Some('Z'));
        }
        let err = std::io::Error::last_os_error();
        if err.raw_os_error() == Some(libc::ESRCH) {
            Ok(false)
        } else {
            Err(err)
        }
    }

    /// Blocks until the process has ended (a zombie counts): on its pidfd, which becomes
    /// readable then, or without one by looking every 100 ms.
    pub fn wait_until_gone(&self) {
        if !self.wait_on_pidfd() {
            while !process_is_dead(self.pid) {
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
        }
    }

    /// Blocks on its pidfd until the process has ended; `false` at once where there is no pidfd
    /// or it cannot be waited on (the caller must look another way).
    pub fn wait_on_pidfd(&self) -> bool {
        let Some(pidfd) = &self.pidfd else { return false };
        use std::os::fd::AsRawFd;
        let mut ready = libc::pollfd { fd: pidfd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        loop {
            // SAFETY: poll(2) on one pollfd of ours, no timeout.
            if unsafe { libc::poll(&mut ready, 1, -1) } > 0 {
                return true;
            }
            if std::io::Error::last_os_error().raw_os_error() != Some(libc::EINTR) {
                return false;
            }
        }
    }
}

/// What a state letter of [`process_state`] means, for messages.
pub fn describe_process_state(state: Option<char>) -> &'static str {
    match state {
        None => "gone",
        Some('R') => "running",
        Some('S') => "sleeping",
        Some('D') => "in uninterruptible sleep (waiting on a device or the disk, or frozen)",
        Some('T') => "stopped by a signal (SIGSTOP or SIGTSTP)",
        Some('t') => "stopped by a debugger",
        Some('Z') | Some('X') => "dead",
        Some(_) => "in an unusual state",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A child `sleep`, and a way to wait (bounded) until it is a zombie.
    fn sleeping_child(seconds: &str) -> std::process::Child {
        std::process::Command::new("sleep").arg(seconds).spawn().expect("sleep starts")
    }

    fn until_zombie(pid: u32) {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while process_state(pid) != Some('Z') {
            assert!(std::time::Instant::now() < deadline, "{pid} did not die");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    #[test]
    fn a_held_process_is_signalled_while_it_lives_and_reads_as_gone_once_dead_or_reaped() {
        let mut child = sleeping_child("10");
        let held = HeldProcess::open(child.id()).unwrap().expect("it is alive");
        assert!(held.signal(libc::SIGSTOP).unwrap());
        assert!(held.signal(libc::SIGCONT).unwrap());
        child.kill().unwrap();
        until_zombie(child.id());
        assert!(process_is_dead(child.id()));
        assert!(!held.signal(libc::SIGCONT).unwrap(), "a zombie cannot go on");
        child.wait().unwrap();
        assert!(!held.signal(libc::SIGCONT).unwrap(), "reaped: its pid may be another's now");
        assert!(HeldProcess::open(child.id()).unwrap().is_none());
        assert!(!process_is_dead(std::process::id()));
    }

    #[test]
    fn waiting_for_a_held_process_returns_once_it_has_ended_and_not_before() {
        let mut child = sleeping_child("10");
        let pid = child.id();
        let held = HeldProcess::open(pid).unwrap().expect("it is alive");
        let (done, waited) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            held.wait_until_gone();
            let _ = done.send(process_state(pid));
        });
        let early = waited.recv_timeout(std::time::Duration::from_millis(300));
        assert!(early.is_err(), "returned while {pid} lived: {early:?}");
        child.kill().unwrap();
        let state = waited.recv_timeout(std::time::Duration::from_secs(10)).expect("still waiting 10 s after the kill");
        assert_eq!(state, Some('Z'), "ended, not yet reaped");
        child.wait().unwrap();
    }

    #[test]
    fn the_watchdog_is_fed_a_quarter_interval_apart_and_not_at_all_without_one() {
        let dir = std::env::temp_dir().join(format!("qp-feeder-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let socket = std::os::unix::net::UnixDatagram::bind(&path).unwrap();
        socket.set_nonblocking(true).unwrap();
        let socket_of = |interval_ns: u64| WatchdogFeeder {
            socket: Some(
                std::os::unix::net::UnixDatagram::unbound().and_then(|s| s.connect(&path).map(|()| s)).unwrap(),
            ),
            every_ns: interval_ns / 4,
            next_ns: 0,
            warned: false,
        };
        let mut feeder = socket_of(1_000_000_000);
        for now in [1_000, 200_000_000, 250_001_000, 400_000_000, 500_001_000] {
            feeder.feed(now);
        }
        let mut buf = [0u8; 64];
        let mut got = Vec::new();
        while let Ok(n) = socket.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        assert_eq!(got, ["WATCHDOG=1\n"; 3], "at 1 µs, 250 ms and 500 ms");
        // systemd in a container may name an abstract socket instead.
        use std::os::linux::net::SocketAddrExt;
        let name = format!("qp-feeder-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let abstract_socket = std::os::unix::net::UnixDatagram::bind_addr(&addr).unwrap();
        let sender = notify_socket(std::ffi::OsStr::new(&format!("@{name}"))).unwrap();
        sender.send(b"WATCHDOG=1\n").unwrap();
        let n = abstract_socket.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"WATCHDOG=1\n");
        let mut none = WatchdogFeeder { socket: None, every_ns: 0, next_ns: 0, warned: false };
        none.feed(1_000_000_000);
        assert_eq!(none.every(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_stopped_child_reads_as_stopped_and_a_reaped_one_as_gone() {
        let mut child = std::process::Command::new("sleep").arg("10").spawn().expect("sleep starts");
        // SAFETY: kill(2) on the child just spawned.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGSTOP) };
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while process_state(child.id()) != Some('T') && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        let state = process_state(child.id());
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(describe_process_state(state), "stopped by a signal (SIGSTOP or SIGTSTP)");
        assert_eq!(process_state(child.id()), None, "reaped");
        assert_eq!(describe_process_state(None), "gone");
    }

    #[test]
    fn a_process_started_later_has_a_later_start_and_a_reaped_one_none() {
        let me = process_start_ticks(std::process::id()).expect("this process's start");
        let mut child = std::process::Command::new("sleep").arg("10").spawn().expect("sleep starts");
        let started = process_start_ticks(child.id());
        let _ = child.kill();
        let _ = child.wait();
        assert!(started.is_some_and(|s| s >= me), "child {started:?}, this process {me}");
        assert_eq!(process_start_ticks(std::process::id()), Some(me), "read again");
        assert_eq!(process_start_ticks(child.id()), None, "reaped");
    }

    #[test]
    fn monotonic_clock_advances_and_sleep_until_reaches_the_deadline() {
        let a = monotonic_ns();
        let deadline = a + 2_000_000;
        sleep_until_ns(deadline);
        let b = monotonic_ns();
        assert!(b >= deadline, "woke {} ns early", deadline - b);
    }

    /// A clock that advances `step_ns` on every reading and whose timer wakes `late_ns` after
    /// the time asked for; it records when it was asked to sleep until.
    struct ScriptedClock {
        now: std::cell::Cell<u64>,
        step_ns: u64,
        late_ns: u64,
        slept_until: std::cell::Cell<Option<u64>>,
    }

    impl ScriptedClock {
        fn at(now: u64, step_ns: u64, late_ns: u64) -> Self {
            ScriptedClock { now: now.into(), step_ns, late_ns, slept_until: None.into() }
        }
    }

    impl WaitClock for ScriptedClock {
        fn now_ns(&self) -> u64 {
            let now = self.now.get() + self.step_ns;
            self.now.set(now);
            now
        }
        fn sleep_until_ns(&self, deadline_ns: u64) {
            self.slept_until.set(Some(deadline_ns));
            self.now.set(self.now.get().max(deadline_ns + self.late_ns));
        }
    }

    #[test]
    fn an_on_time_timer_sleeps_to_the_spin_window_runs_the_early_work_in_it_and_returns_at_the_deadline() {
        let deadline = 10_000_000;
        for late_ns in [0, 50_000, 699_000] {
            let clock = ScriptedClock::at(5_000_000, 1_000, late_ns);
            let mut early_at = None;
            let woke = wait_until_on(&clock, deadline, 1_000_000, 300_000, || early_at = Some(clock.now.get()));
            assert_eq!(clock.slept_until.get(), Some(9_000_000), "timer late by {late_ns} ns");
            let early_at = early_at.unwrap_or_else(|| panic!("early work skipped, timer late by {late_ns} ns"));
            assert!((deadline - 300_000..deadline).contains(&early_at), "early work at {early_at}");
            assert!((deadline..deadline + 1_000).contains(&woke), "returned at {woke}");
        }
    }

    #[test]
    fn a_timer_that_wakes_after_the_deadline_skips_the_early_work_and_returns_when_it_woke() {
        let clock = ScriptedClock::at(5_000_000, 1_000, 2_000_000);
        let mut ran = false;
        let woke = wait_until_on(&clock, 10_000_000, 1_000_000, 300_000, || ran = true);
        assert!(!ran, "early work ran after the deadline");
        assert_eq!(woke, 11_002_000, "the second reading after the late wake-up");
    }

    #[test]
    fn a_deadline_already_past_neither_sleeps_nor_runs_the_early_work() {
        let clock = ScriptedClock::at(10_000_000, 1_000, 0);
        let mut ran = false;
        let woke = wait_until_on(&clock, 9_000_000, 1_000_000, 300_000, || ran = true);
        assert!(!ran, "early work ran after the deadline");
        assert_eq!(clock.slept_until.get(), None);
        assert_eq!(woke, 10_003_000, "the third reading of the clock");
    }

    #[test]
    fn without_a_spin_window_it_only_sleeps() {
        let clock = ScriptedClock::at(0, 1_000, 30_000);
        let mut ran = false;
        let woke = wait_until_on(&clock, 1_000_000, 0, 300_000, || ran = true);
        assert!(!ran);
        assert_eq!(clock.slept_until.get(), Some(1_000_000));
        assert_eq!(woke, 1_031_000, "the first reading after the wake-up");
    }

    #[test]
    fn on_the_real_clock_it_never_returns_before_the_deadline_nor_runs_the_early_work_outside_its_window() {
        let deadline = monotonic_ns() + 3_000_000;
        let mut early_at = None;
        let woke = wait_until_ns(deadline, 1_000_000, 300_000, || early_at = Some(monotonic_ns()));
        assert!(woke >= deadline, "returned {} ns early", deadline - woke);
        // Whether it ran depends on how late this machine's timer woke; when it did, it ran in its window.
        if let Some(at) = early_at {
            assert!((deadline - 300_000..deadline).contains(&at), "early work ran at {at}, deadline {deadline}");
        }
    }
}
