//! Child processes of `quadpipe up`: spawn, wait for READY, forward logs, notice exits, stop.
//!
//! Protocol (shared::process): a child prints `READY` on stdout when serving and may end with
//! one JSON line (its summary); its stderr is its log. A child's exit shows up as the end of its
//! stdout, so the supervisor reacts to events rather than polling.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use quadpipe_shared::process::{describe_process_state, monotonic_ns, process_state};

use super::terminal::Terminal;

/// Something that happened to a child.
#[derive(Debug)]
pub enum ChildEvent {
    Ready {
        name: String,
        generation: u32,
    },
    Summary {
        name: String,
        json: serde_json::Value,
    },
    /// Its stdout closed: it exited (`at`, `at_ns`: when the reader saw that, which may be
    /// well before the supervisor gets to the event, during another child's restart).
    Exited {
        name: String,
        generation: u32,
        at: Instant,
        at_ns: u64,
    },
}

/// How `up` finds the binary of a service: the `quadpipe-NAME` beside this executable when it
/// is at least as new, else this executable's hidden `service NAME` subcommand (same code).
/// Its children do not inherit `$NOTIFY_SOCKET`: under systemd, `up` is the service.
pub fn service_command(name: &str) -> Command {
    let me = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("quadpipe"));
    let sibling = me.with_file_name(format!("quadpipe-{name}"));
    let newer_or_same = |a: &Path, b: &Path| {
        let m = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
        matches!((m(a), m(b)), (Some(x), Some(y)) if x >= y)
    };
    let mut c = if sibling.exists() && newer_or_same(&sibling, &me) {
        Command::new(sibling)
    } else {
        let mut c = Command::new(me);
        c.arg("service").arg(name);
        c
    };
    c.env_remove("NOTIFY_SOCKET");
    c
}

/// A child's watchdog: a datagram socket of its own, named in Linux's abstract namespace (so
/// no file is left behind however `up` ends, and no path is too long), that `up` gives it as
/// `$NOTIFY_SOCKET`, with `$WATCHDOG_USEC`, as systemd would; its main loop sends `WATCHDOG=1`
/// there (`process::WatchdogFeeder`, every quarter of the interval) while it goes on. A thread
/// reads the socket for as long as the child may send, so that its queue never fills (the
/// child's READY, STATUS and STOPPING go there too), and notes when it was last fed.
pub struct ChildWatchdog {
    /// `@` and the name, as `$NOTIFY_SOCKET` gives it.
    address: String,
    fed_ns: Arc<AtomicU64>,
    /// When the reader last came back from the socket: hunger is counted up to then, so that
    /// `up` itself paused (Ctrl-Z, a host stall) does not take feeds still queued for misses.
    looked_ns: Arc<AtomicU64>,
    closing: Arc<AtomicBool>,
}

impl ChildWatchdog {
    fn bind(name: &str) -> std::io::Result<Self> {
        use std::os::linux::net::SocketAddrExt;
        let socket = UnixDatagram::bind_addr(&std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?)?;
        // How soon the reader sees `closing`.
        socket.set_read_timeout(Some(Duration::from_millis(100)))?;
        let fed_ns = Arc::new(AtomicU64::new(monotonic_ns()));
        let looked_ns = Arc::new(AtomicU64::new(monotonic_ns()));
        let closing = Arc::new(AtomicBool::new(false));
        let (fed, looked, closed) = (Arc::clone(&fed_ns), Arc::clone(&looked_ns), Arc::clone(&closing));
        std::thread::Builder::new().name("watchdog".into()).spawn(move || {
            let mut buf = [0u8; 512];
            while !closed.load(Ordering::Relaxed) {
                match socket.recv(&mut buf) {
                    Ok(n) if buf[..n].split(|b| *b == b'\n').any(|line| line == b"WATCHDOG=1") => {
                        fed.store(monotonic_ns(), Ordering::Relaxed);
                    }
                    Ok(_) => {}
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                    Err(_) => std::thread::sleep(Duration::from_millis(100)),
                }
                looked.store(monotonic_ns(), Ordering::Relaxed);
            }
        })?;
        Ok(Self { address: format!("@{name}"), fed_ns, looked_ns, closing })
    }

    /// How long the child went without feeding the watchdog, up to the reader's last look at
    /// the socket (a feed sent since then may be waiting there).
    pub fn hungry_for(&self, now_ns: u64) -> Duration {
        let looked = self.looked_ns.load(Ordering::Relaxed).min(now_ns);
        Duration::from_nanos(looked.saturating_sub(self.fed_ns.load(Ordering::Relaxed)))
    }

    /// Counts from now (it has just said READY, which comes before its loop's first feed).
    pub fn restart_count(&self) {
        let now = monotonic_ns();
        self.fed_ns.store(now, Ordering::Relaxed);
        self.looked_ns.store(now, Ordering::Relaxed);
    }
}

impl Drop for ChildWatchdog {
    fn drop(&mut self) {
        // The reader ends within its read timeout, and the name is free again with its socket.
        self.closing.store(true, Ordering::Relaxed);
    }
}

pub struct Supervised {
    pub name: String,
    pub args: Vec<String>,
    pub child: Option<Child>,
    pub generation: u32,
    pub restarts: Vec<Instant>,
    pub exits: Vec<String>,
    pub cpus: Option<Vec<usize>>,
    /// With a watchdog: what its sockets' names begin with, and the interval it is given.
    pub watchdog_every: Option<(String, Duration)>,
    pub watchdog: Option<ChildWatchdog>,
    /// When `up` SIGKILLed the process now running (a stall, a restart not ready in time).
    pub sigkilled_at: Option<Instant>,
    /// Why the last process could not be stopped, if it outlived its SIGKILL (`stop`).
    pub left_behind: Option<String>,
}

impl Supervised {
    pub fn new(name: &str, args: Vec<String>, cpus: Option<Vec<usize>>) -> Self {
        Self {
            name: name.to_string(),
            args,
            child: None,
            generation: 0,
            restarts: Vec::new(),
            exits: Vec::new(),
            cpus,
            watchdog_every: None,
            watchdog: None,
            sigkilled_at: None,
            left_behind: None,
        }
    }

    /// Starts (or restarts) the process; its stdout and stderr are read by threads that send
    /// events and append to `log`.
    pub fn spawn(&mut self, events: &Sender<ChildEvent>, log: &Arc<Mutex<Log>>) -> std::io::Result<()> {
        self.generation += 1;
        self.sigkilled_at = None;
        let mut cmd = service_command(&self.name);
        cmd.args(&self.args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        self.watchdog = None;
        if let Some((prefix, every)) = &self.watchdog_every {
            match ChildWatchdog::bind(&format!("{prefix}/{}.{}", self.name, self.generation)) {
                Ok(watchdog) => {
                    cmd.env("NOTIFY_SOCKET", &watchdog.address).env("WATCHDOG_USEC", every.as_micros().to_string());
                    cmd.env_remove("WATCHDOG_PID");
                    self.watchdog = Some(watchdog);
                }
                Err(e) => {
                    if let Ok(mut l) = log.lock() {
                        l.note(&format!("warning: no watchdog for {} (a stall will not be noticed): {e}", self.name));
                    }
                }
            }
        }
        // Its own process group, so a terminal's Ctrl-C reaches only `up`, which then stops the
        // children in order; and SIGTERM if `up` itself dies, so none is orphaned.
        cmd.process_group(0);
        // The CPU set is applied before exec, so that every thread the child starts inherits it.
        let cpus = self.cpus.as_deref().map(quadpipe_shared::cpus::cpu_set);
        let supervisor = std::process::id();
        // SAFETY: prctl, getppid, _exit and sched_setaffinity are async-signal-safe system calls
        // on values made before the fork; nothing else runs between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                // `up` died between the fork and the prctl: no signal will come, so go now.
                if u32::try_from(libc::getppid()).ok() != Some(supervisor) {
                    libc::_exit(1);
                }
                if let Some(set) = &cpus {
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set);
                }
                Ok(())
            });
        }
        let mut child = cmd.spawn()?;
        let name = self.name.clone();
        let generation = self.generation;
        if let Some(out) = child.stdout.take() {
            let events = events.clone();
            let name = name.clone();
            std::thread::spawn(move || {
                for_each_line(out, |line| {
                    let line = line.trim();
                    if line == quadpipe_shared::process::READY_LINE {
                        let _ = events.send(ChildEvent::Ready { name: name.clone(), generation });
                    } else if let Ok(json) = serde_json::from_str::<serde_json::Value>(line) {
                        let _ = events.send(ChildEvent::Summary { name: name.clone(), json });
                    }
                });
                let (at, at_ns) = (Instant::now(), quadpipe_shared::process::monotonic_ns());
                let _ = events.send(ChildEvent::Exited { name, generation, at, at_ns });
            });
        }
        if let Some(err) = child.stderr.take() {
            let log = Arc::clone(log);
            std::thread::spawn(move || {
                for_each_line(err, |line| {
                    if let Ok(mut l) = log.lock() {
                        l.child_line(&name, line);
                    }
                });
            });
        }
        self.child = Some(child);
        Ok(())
    }

    /// Reaps the child after its stdout closed; returns its exit status.
    pub fn reap(&mut self) -> Option<ExitStatus> {
        let mut child = self.child.take()?;
        let status = child.wait().ok();
        if let Some(s) = status {
            self.exits.push(describe_status(&s));
        }
        status
    }

    /// SIGKILLs the running process (once; it is not waited for: its exit comes as any other).
    pub fn kill(&mut self) {
        if let Some(child) = self.child.as_mut() {
            let _ = child.kill();
            self.sigkilled_at.get_or_insert_with(Instant::now);
        }
    }

    /// The running process's pid, while `up` SIGKILLed it `timeout` ago or more and it is
    /// still there (not even a zombie): stuck in the kernel, uninterruptible.
    pub fn outlived_its_sigkill(&mut self, timeout: Duration) -> Option<u32> {
        let killed_at = self.sigkilled_at?;
        let pid = self.child.as_ref()?.id();
        (killed_at.elapsed() >= timeout && !self.has_exited()).then_some(pid)
    }

    /// Whether the running process has exited (true when none runs), found without reaping it:
    /// its zombie keeps its pid, and so its process group's number, this child's until `reap`
    /// or `stop` reaps it, so that `stop` never signals a group whose number another process may
    /// have taken since (which a `try_wait` here, reaping it early, would allow).
    pub fn has_exited(&self) -> bool {
        let Some(child) = self.child.as_ref() else { return true };
        let pid: libc::id_t = child.id();
        loop {
            // SAFETY: waitid(2) of our own child into a zeroed siginfo_t we own; WNOWAIT leaves
            // it waitable, WNOHANG does not block.
            let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
            let r = unsafe { libc::waitid(libc::P_PID, pid, &mut info, libc::WEXITED | libc::WNOHANG | libc::WNOWAIT) };
            if r == 0 {
                // SAFETY: waitid filled `info` (si_pid stays 0 while the child runs).
                return unsafe { info.si_pid() } != 0;
            }
            if std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted {
                // Not waitable (ECHILD): it is not running as this child any more.
                return true;
            }
        }
    }

    /// SIGTERM (and SIGCONT, so that a stopped child handles it), then SIGKILL after `timeout`
    /// (at once for one SIGKILLed already); then, within the same `timeout`, what it started in
    /// its process group (control's idle guard, which ends once it has put control's CPU back),
    /// SIGKILLed if still there. A process still there `timeout` after its SIGKILL (in the
    /// kernel: a hung device, a frozen cgroup) is left behind, said so in `left_behind`, rather
    /// than waited for without end.
    pub fn stop(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        let deadline = Instant::now() + timeout;
        let group = child.id();
        // Exited already: reaped here and now. Nothing reaps it earlier (`has_exited` leaves the
        // zombie), so until this moment its pid was still its own, and the group's number stays
        // taken while any member is left: the group step below cannot reach another's group
        // (no more than after the other branches' reaping, with which it has just returned).
        let (status, exit) = if let Ok(Some(status)) = child.try_wait() {
            (Some(status), describe_status(&status))
        } else if let Some(killed_at) = self.sigkilled_at {
            let status = exit_by(child, (killed_at + timeout).max(Instant::now() + Duration::from_millis(100)));
            (status, status.as_ref().map(describe_status).unwrap_or_default())
        } else {
            signal(child.id(), libc::SIGTERM);
            signal(child.id(), libc::SIGCONT);
            match exit_by(child, deadline) {
                Some(status) => (Some(status), describe_status(&status)),
                None => {
                    let _ = child.kill();
                    let status = exit_by(child, Instant::now() + timeout);
                    let exit = status.as_ref().map(|s| format!("{} (killed after {timeout:?})", describe_status(s)));
                    (status, exit.unwrap_or_default())
                }
            }
        };
        if status.is_some() {
            self.exits.push(exit);
        } else {
            let state = describe_process_state(process_state(child.id()));
            let why =
                format!("not exited {timeout:?} after SIGKILL, its process {state}: left behind as pid {}", child.id());
            self.exits.push(why.clone());
            self.left_behind = Some(why);
        }
        self.child = None;
        // A leader left behind keeps its group: what else is in it is SIGKILLed at once.
        let group_deadline = match status {
            Some(_) => deadline.max(Instant::now() + Duration::from_millis(500)),
            None => Instant::now(),
        };
        wait_for_group_to_end(group, group_deadline);
        status
    }

    /// Whether another restart fits the policy (at most `max` within `window`).
    pub fn may_restart(&mut self, max: u32, window: Duration) -> bool {
        let now = Instant::now();
        self.restarts.retain(|t| now.duration_since(*t) < window);
        if self.restarts.len() as u32 >= max {
            return false;
        }
        self.restarts.push(now);
        true
    }
}

/// The child's exit status once it has exited, polled until `deadline`.
fn exit_by(child: &mut Child, deadline: Instant) -> Option<ExitStatus> {
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits until no process is left in process group `group` (its leader reaped already), or
/// SIGKILLs what is left at `deadline`.
fn wait_for_group_to_end(group: u32, deadline: Instant) {
    let Ok(group) = libc::pid_t::try_from(group) else { return };
    // SAFETY: kill(2) of a process group with signal 0 only asks whether any member exists.
    while unsafe { libc::kill(-group, 0) } == 0 {
        if Instant::now() >= deadline {
            // SAFETY: as above; the group was made for a child of ours (`process_group(0)`).
            unsafe { libc::kill(-group, libc::SIGKILL) };
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

pub fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) with a pid we spawned.
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

pub fn describe_status(s: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}{}", if sig == libc::SIGKILL { " (SIGKILL)" } else { "" }),
        _ => "unknown exit".to_string(),
    }
}

/// Waits for one child's READY (or its exit) for at most `timeout`; other events that arrive
/// meanwhile are handed to `other`, which answers the start's failure if one is (another
/// child's exit, say). An exit that comes once a shutdown was requested is the shutdown's (the
/// children may get the signal together with `up`: a systemd stop signals the whole unit), so
/// the start is then interrupted rather than failed.
pub fn wait_ready(
    events: &Receiver<ChildEvent>,
    name: &str,
    generation: u32,
    timeout: Duration,
    stop: &std::sync::atomic::AtomicBool,
    other: &mut dyn FnMut(ChildEvent) -> Option<String>,
) -> Result<(), String> {
    let deadline = Instant::now() + timeout;
    loop {
        if quadpipe_shared::process::stopping(stop) {
            return Err(INTERRUPTED.to_string());
        }
        let left = deadline.saturating_duration_since(Instant::now()).min(Duration::from_millis(20));
        match events.recv_timeout(left) {
            Ok(ChildEvent::Ready { name: n, generation: g }) if n == name && g == generation => return Ok(()),
            Ok(ChildEvent::Exited { .. }) if quadpipe_shared::process::stopping(stop) => {
                return Err(INTERRUPTED.to_string());
            }
            Ok(ChildEvent::Exited { name: n, generation: g, .. }) if n == name && g == generation => {
                return Err(format!("{name} exited before it was ready (see its log)"));
            }
            Ok(e) => {
                if let Some(failed) = other(e) {
                    return Err(failed);
                }
            }
            Err(_) if Instant::now() >= deadline => return Err(format!("{name} was not ready within {timeout:?}")),
            Err(_) => {}
        }
    }
}

/// What `wait_ready` answers when a shutdown was requested meanwhile.
pub const INTERRUPTED: &str = "interrupted";

/// The run's log: children's stderr lines, prefixed, to the terminal and to files.
pub struct Log {
    pub echo: bool,
    pub dir: PathBuf,
    files: std::collections::HashMap<String, std::fs::File>,
    terminal: Terminal,
}

impl Log {
    pub fn new(dir: &Path, echo: bool) -> Self {
        Self { echo, dir: dir.to_path_buf(), files: Default::default(), terminal: Terminal::stderr() }
    }

    /// A log for unit tests: its lines go nowhere (its files, under a directory that does not
    /// exist, fall back to /dev/null).
    #[cfg(test)]
    pub fn discarding() -> Self {
        let terminal = Terminal::new(std::io::sink(), super::terminal::QUEUE_LINES);
        Self {
            echo: false,
            dir: PathBuf::from("/nonexistent/quadpipe-unit-tests"),
            files: Default::default(),
            terminal,
        }
    }

    /// Waits (at most `timeout`) until the terminal has every line queued for it.
    pub fn flush_terminal(&self, timeout: Duration) -> bool {
        self.terminal.flush(timeout)
    }

    /// Lines the terminal did not get (all are in the files).
    pub fn terminal_dropped(&self) -> u64 {
        self.terminal.dropped()
    }

    pub fn child_line(&mut self, name: &str, line: &str) {
        if self.echo {
            self.terminal.say(format!("[{name}] {line}"));
        }
        let path = self.dir.join(format!("{name}.log"));
        let file = self.files.entry(name.to_string()).or_insert_with(|| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .unwrap_or_else(|_| std::fs::File::create("/dev/null").expect("/dev/null exists"))
        });
        let _ = writeln!(file, "{line}");
    }

    /// A line of the supervisor's own: always to the terminal, and to up.log.
    pub fn note(&mut self, line: &str) {
        self.terminal.say(format!("up: {line}"));
        let echo = std::mem::replace(&mut self.echo, false);
        self.child_line("up", line);
        self.echo = echo;
    }
}

/// Calls `f` with each line a child writes, until the pipe closes. A line that is not UTF-8 is
/// passed on with replacement characters: it must neither end the reading (the child, still
/// running, would then die of a broken pipe on its next line) nor look like the child's exit.
fn for_each_line(pipe: impl std::io::Read, mut f: impl FnMut(&str)) {
    let mut reader = BufReader::new(pipe);
    let mut buf = Vec::with_capacity(256);
    loop {
        buf.clear();
        match reader.read_until(b'\n', &mut buf) {
            Ok(0) => return,
            Ok(_) => {
                let text = String::from_utf8_lossy(&buf);
                f(text.trim_end_matches(['\n', '\r']));
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => return,
        }
    }
}
