//! Helpers shared by the integration tests: run the real binaries, make scratch configs.
#![allow(dead_code)]

use quadpipe_control::idle_hold;
use std::io::{BufRead, BufReader, Read};
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

pub fn quadpipe_bin() -> &'static str {
    env!("CARGO_BIN_EXE_quadpipe")
}

/// How long [`quadpipe`] waits for a command: far longer than any test's takes, so that only
/// one that would never end (a bound or a refusal gone) reaches it, and fails the test rather
/// than hanging it.
pub const QUADPIPE_DEADLINE: Duration = Duration::from_secs(120);

/// Runs `quadpipe ARGS` from the repository root and waits for it, at most
/// [`QUADPIPE_DEADLINE`].
pub fn quadpipe(args: &[&str]) -> Output {
    quadpipe_within(args, QUADPIPE_DEADLINE)
}

/// Runs `quadpipe ARGS` from the repository root and waits at most `within` for it (see
/// [`output_within`]).
pub fn quadpipe_within(args: &[&str], within: Duration) -> Output {
    output_within(Command::new(quadpipe_bin()).args(args).current_dir(repo_root()), within)
}

/// What `command` printed and how it exited, as `Command::output` gives them, waiting at most
/// `within`: past that it is killed with every process it started, and the test fails naming
/// the command.
pub fn output_within(command: &mut Command, within: Duration) -> Output {
    let program = Path::new(command.get_program()).file_name().unwrap_or(command.get_program());
    let shown =
        std::iter::once(program).chain(command.get_args()).map(|a| a.to_string_lossy()).collect::<Vec<_>>().join(" ");
    let deadline = Instant::now() + within;
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("`{shown}` does not start: {e}"));
    let stdout = read_to_end(child.stdout.take().expect("piped"));
    let stderr = read_to_end(child.stderr.take().expect("piped"));
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait for the child") {
            break status;
        }
        if Instant::now() >= deadline {
            kill_with_descendants(child.id());
            let _ = child.wait();
            let said = stderr.recv_timeout(Duration::from_secs(1)).unwrap_or_default();
            panic!(
                "`{shown}` did not finish within {} s: killed it and what it started; its stderr: {}",
                within.as_secs_f64(),
                String::from_utf8_lossy(&said)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    // A process it started and left running would hold the pipes open.
    let left = |what| format!("`{shown}` exited ({status}) but its {what} stayed open past the deadline");
    let left_for = || deadline.saturating_duration_since(Instant::now()).max(Duration::from_secs(1));
    let stdout = stdout.recv_timeout(left_for()).unwrap_or_else(|_| panic!("{}", left("stdout")));
    let stderr = stderr.recv_timeout(left_for()).unwrap_or_else(|_| panic!("{}", left("stderr")));
    Output { status, stdout, stderr }
}

/// All of `stream`, as a reader thread receives it at its end.
fn read_to_end(mut stream: impl Read + Send + 'static) -> Receiver<Vec<u8>> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut all = Vec::new();
        let _ = stream.read_to_end(&mut all);
        let _ = tx.send(all);
    });
    rx
}

/// SIGKILLs `pid` and every process below it. It is stopped first, so that it starts no more
/// while its tree is read: killed first, its children would be reparented out of sight.
pub fn kill_with_descendants(pid: u32) {
    kill(pid, libc::SIGSTOP);
    let mut tree = vec![pid];
    let mut next = 0;
    while let Some(&parent) = tree.get(next) {
        let children = children_of(parent);
        for &child in &children {
            kill(child, libc::SIGSTOP);
        }
        tree.extend(children);
        next += 1;
    }
    for &p in &tree {
        kill(p, libc::SIGKILL);
    }
}

/// The processes whose parent is `pid` now, from /proc.
pub fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| {
            let child = entry.file_name().to_str()?.parse::<u32>().ok()?;
            let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
            let parent = stat.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse::<u32>().ok()?;
            (parent == pid).then_some(child)
        })
        .collect()
}

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh copy of `config/` under the target directory, for a test to edit.
pub fn temp_config_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("config-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    copy_dir(&repo_root().join("config"), &dir);
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// A unique iceoryx2 instance name for one test.
pub fn instance(test: &str) -> String {
    format!("t{}{}", std::process::id() % 100_000, test)
}

pub fn kill(pid: u32, signal: i32) {
    // SAFETY: kill(2) on a pid the test found among its own children's descendants.
    unsafe { libc::kill(pid as libc::pid_t, signal) };
}

/// Held by every test that starts `quadpipe up`: on a 2-core machine two whole stacks at once
/// would measure each other rather than themselves.
pub fn one_up_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The faults a stall of this shared VM raises on its own, with nothing injected or killed:
/// every input stream held back past its timeout at once (seen in CI: pose, RC and servo status
/// missing in the same cycle).
pub const FROM_A_STALL: [&str; 5] = ["pose_missing", "pose_resuming", "rc_missing", "servo_missing", "input_overflow"];

/// The faults a stall may have raised in this run of `up` (its summary `s`): [`FROM_A_STALL`],
/// and a servo reported not responding when the servo driver waited for a reply in vain (its
/// `reply_timeouts`; seen in CI: the simulator, which answers for the servos, held up on the
/// drivers' CPU). Nothing a test injects touches the servo line.
pub fn stall_faults(s: &serde_json::Value) -> Vec<&'static str> {
    let mut faults = FROM_A_STALL.to_vec();
    let reply_timeouts = s["drivers"]["servo"]["servo"]["reply_timeouts"].as_u64();
    assert!(reply_timeouts.is_some(), "the servo driver's summary counts reply timeouts: {}", s["drivers"]);
    if reply_timeouts > Some(0) {
        faults.push("servo_not_responding");
    }
    faults
}

/// A failsafe event of `up`'s summary that is nominal with no fault on.
pub fn all_clear(e: &serde_json::Value) -> bool {
    e["failsafe"] == "nominal" && e["faults"].as_array().is_some_and(|f| f.is_empty())
}

/// Asserts that `up`'s failsafe was back to nominal with no fault at `settled_s` (seconds on the
/// clock of `failsafe_events`' `t_s`) or at an event after it, and that after that only a
/// stall's timeouts ([`stall_faults`]) followed: a stall of the host in the last half second
/// leaves the run in a hold that says nothing about what the test did before.
pub fn assert_recovered_by(s: &serde_json::Value, settled_s: f64) {
    let all: Vec<&serde_json::Value> = s["failsafe_events"].as_array().into_iter().flatten().collect();
    let t = |e: &serde_json::Value| e["t_s"].as_f64().unwrap_or_else(|| panic!("no t_s: {e}"));
    let in_force_then = all.iter().rposition(|e| t(e) <= settled_s);
    let clear_at = (in_force_then.unwrap_or(0)..all.len())
        .find(|&i| all_clear(all[i]))
        .unwrap_or_else(|| panic!("never all clear from {settled_s} s on: {}", s["failsafe_events"]));
    let after: Vec<&str> = all[clear_at..]
        .iter()
        .flat_map(|e| e["faults"].as_array().into_iter().flatten())
        .filter_map(|f| f.as_str())
        .collect();
    let from_a_stall = stall_faults(s);
    assert!(
        after.iter().all(|f| from_a_stall.contains(f)),
        "after recovering at {} s, only a stall's timeouts may follow: {} (servo reply timeouts: {})",
        t(all[clear_at]),
        s["failsafe_events"],
        s["drivers"]["servo"]["servo"]["reply_timeouts"]
    );
    if !all_clear(all[all.len() - 1]) {
        eprintln!("note: the run ended in a stall's hold: {}", s["final_state"]);
    }
}

/// The lines of `stream`, as a reader thread receives them.
pub fn lines_of(stream: impl Read + Send + 'static) -> Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// The lines received until one contains `needle` (which is last), at most `within`.
pub fn lines_until(lines: &Receiver<String>, needle: &str, within: Duration) -> Vec<String> {
    let deadline = Instant::now() + within;
    let mut seen = Vec::new();
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match lines.recv_timeout(left) {
            Ok(line) => {
                let done = line.contains(needle);
                seen.push(line);
                if done {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    seen
}

/// A child killed (SIGKILL) and reaped if a test fails before it stopped.
pub struct KillOnDrop(pub Option<std::process::Child>);

impl KillOnDrop {
    pub fn new(child: std::process::Child) -> Self {
        Self(Some(child))
    }

    pub fn id(&self) -> u32 {
        self.0.as_ref().expect("the child is still held").id()
    }

    /// Waits at most `within` for the child to exit, and hands back its status.
    pub fn wait_within(&mut self, within: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + within;
        let child = self.0.as_mut().expect("the child is still held");
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                self.0 = None;
                return status;
            }
            assert!(Instant::now() < deadline, "the child did not exit within {within:?}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Starts `command` with its stdout and stderr read line by line, killed on drop.
pub fn spawn_reading_lines(command: &mut Command) -> (KillOnDrop, Receiver<String>, Receiver<String>) {
    let mut child =
        command.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().expect("it starts");
    let stdout = lines_of(child.stdout.take().unwrap());
    let stderr = lines_of(child.stderr.take().unwrap());
    (KillOnDrop::new(child), stdout, stderr)
}

/// The CPUs a thread may run on, from /proc (`Cpus_allowed_list`, e.g. `0`, `0-1`, `0,2-3`).
/// `None` when the thread has gone.
pub fn allowed_cpus(pid: u32, tid: u32) -> Option<Vec<usize>> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/status")).ok()?;
    let list = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?.trim();
    let mut cpus = Vec::new();
    for part in list.split(',').filter(|p| !p.is_empty()) {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
            cpus.extend(a..=b);
        }
    }
    Some(cpus)
}

/// The threads of process `pid` now.
pub fn threads(pid: u32) -> Vec<u32> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse().ok())
        .collect()
}

/// Whether every thread of process `pid` is stopped by a signal (a group stop reaches the
/// threads one by one: the process's own state can say stopped while another thread runs on).
pub fn every_thread_stopped(pid: u32) -> bool {
    let tids = threads(pid);
    !tids.is_empty()
        && tids.iter().all(|tid| {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/task/{tid}/stat")).unwrap_or_default();
            stat.rsplit_once(')').and_then(|(_, rest)| rest.trim_start().chars().next()) == Some('T')
        })
}

/// The CPUs each thread of process `pid` may run on (a thread that ended meanwhile is left out).
pub fn cpus_of_each_thread(pid: u32) -> Vec<(u32, Vec<usize>)> {
    threads(pid).into_iter().filter_map(|tid| Some((tid, allowed_cpus(pid, tid)?))).collect()
}

/// Where a process that keeps off `control_cpu` runs when started by this test: on the other
/// CPUs the test may use, or, when control's is the only one, there.
pub fn cpus_off(control_cpu: usize) -> Vec<usize> {
    let others = quadpipe_shared::cpus::cpus_allowed_now_except(control_cpu);
    if others.is_empty() {
        quadpipe_shared::cpus::cpus_allowed_now()
    } else {
        others
    }
}

/// The guard a control (or `bench loop`) starts beside itself while it holds its CPU out of
/// idle states (`quadpipe-control --put-back-idle-limits-after PID`), found by its command line.
pub fn idle_guard_of(pid: u32) -> Option<u32> {
    let tail = format!("\0--put-back-idle-limits-after\0{pid}\0");
    std::fs::read_dir("/proc").into_iter().flatten().flatten().find_map(|entry| {
        let guard = entry.file_name().to_str()?.parse::<u32>().ok()?;
        let cmdline = std::fs::read(entry.path().join("cmdline")).ok()?;
        let alive = !quadpipe_shared::process::process_is_dead(guard);
        (alive && cmdline.ends_with(tail.as_bytes())).then_some(guard)
    })
}

/// Waits (bounded) until `done()`, and fails naming `what` if it takes longer than `within`.
/// Whether `pid` has a handler installed for `signal` (its `SigCgt` mask in /proc).
pub fn catches(pid: u32, signal: i32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let mask =
        status.lines().find_map(|l| l.strip_prefix("SigCgt:")).and_then(|m| u64::from_str_radix(m.trim(), 16).ok());
    mask.is_some_and(|mask| mask & (1 << (signal - 1)) != 0)
}

pub fn until(what: &str, within: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + within;
    while !done() {
        assert!(Instant::now() < deadline, "{what}: not within {within:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Kills `pid`'s idle guard (as a kill of the whole process group or cgroup would) and waits
/// until it is gone, so that what the process leaves held stays held for the test to see.
pub fn kill_idle_guard_of(pid: u32) {
    let guard = idle_guard_of(pid).unwrap_or_else(|| panic!("process {pid} has no idle guard"));
    kill(guard, libc::SIGKILL);
    until(&format!("guard {guard} gone after SIGKILL"), Duration::from_secs(5), || {
        quadpipe_shared::process::process_is_dead(guard)
    });
}

/// Control's CPU and its idle-state limit now, when this test may hold it and it is not held.
pub fn holdable_control_cpu() -> Option<(usize, String)> {
    let cfg = quadpipe_shared::Config::load(&repo_root().join("config/default.toml")).unwrap();
    let cpu = cfg.control_loop.cpu;
    let before = idle_hold::idle_limit(cpu).filter(|limit| limit != idle_hold::NO_IDLE)?;
    std::fs::OpenOptions::new().write(true).open(idle_hold::resume_latency_path(cpu)).ok()?;
    Some((cpu, before))
}

/// Control started by hand (`program SERVICE_ARGS --instance INST ...`, outside `up` and
/// systemd) for `seconds`, on the repository's config, its output dropped.
pub fn control_by_hand(program: &str, service_args: &[&str], inst: &str, seconds: &str) -> KillOnDrop {
    let run_dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("guard-{inst}"));
    KillOnDrop::new(
        Command::new(program)
            .args(service_args)
            .args(["--instance", inst, "--quiet", "--duration", seconds, "--config"])
            .arg(repo_root().join("config/default.toml"))
            .arg("--run-dir")
            .arg(run_dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// The write end of a pipe whose read end is closed: every write to it fails (EPIPE), as to a
/// terminal that is gone.
pub fn closed_pipe() -> Stdio {
    let mut fds = [0; 2];
    // SAFETY: pipe2(2) fills `fds` with two new descriptors (close-on-exec, so that no other
    // test's child inherits the read end), owned from here on by the `OwnedFd`s.
    assert_eq!(unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) }, 0);
    // SAFETY: both are open and owned by nothing else.
    let (read, write) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
    drop(read);
    Stdio::from(write)
}
