//! The systemd units of config/systemd/ name real binaries and options and keep `quadpipe up`'s
//! restart policy, and a process started as a `Type=notify` service tells systemd when it is
//! ready, how it is doing (control feeds its watchdog while its loop goes on) and when it
//! stops, and leaves nothing in shared memory.

mod common;

use common::{instance, repo_root, KillOnDrop};
use quadpipe_shared::{ipc, Config};
use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// One unit file: each `Section.Key`'s values, in order.
type Unit = BTreeMap<String, Vec<String>>;

fn unit(path: &Path) -> Unit {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut keys = Unit::new();
    let mut section = String::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            section = name.to_string();
            continue;
        }
        let (key, value) =
            line.split_once('=').unwrap_or_else(|| panic!("{}: {line:?} is not key=value", path.display()));
        assert!(!section.is_empty(), "{}: {key} before any section", path.display());
        keys.entry(format!("{section}.{key}")).or_default().push(value.to_string());
    }
    keys
}

fn one<'a>(unit: &'a Unit, key: &str, file: &str) -> &'a str {
    match unit.get(key).map(Vec::as_slice) {
        Some([value]) => value,
        other => panic!("{file}: {key} should be given once, is {other:?}"),
    }
}

/// The `NAME=value` lines of the environment file.
fn environment_file() -> BTreeMap<String, String> {
    let text = std::fs::read_to_string(repo_root().join("config/systemd/quadpipe.env")).unwrap();
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (k, v) = l.split_once('=').unwrap_or_else(|| panic!("quadpipe.env: {l:?} is not NAME=value"));
            (k.to_string(), v.to_string())
        })
        .collect()
}

fn service_units() -> Vec<(String, Unit)> {
    let dir = repo_root().join("config/systemd");
    let mut units: Vec<_> = std::fs::read_dir(&dir)
        .expect("config/systemd exists")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "service"))
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), unit(&p)))
        .collect();
    units.sort_by(|a, b| a.0.cmp(&b.0));
    units
}

fn built_binary(name: &str) -> &'static str {
    match name {
        "quadpipe-control" => env!("CARGO_BIN_EXE_quadpipe-control"),
        "quadpipe-mocap" => env!("CARGO_BIN_EXE_quadpipe-mocap"),
        "quadpipe-rc" => env!("CARGO_BIN_EXE_quadpipe-rc"),
        "quadpipe-servo" => env!("CARGO_BIN_EXE_quadpipe-servo"),
        "quadpipe-fc" => env!("CARGO_BIN_EXE_quadpipe-fc"),
        other => panic!("{other} is not a quadpipe service binary"),
    }
}

#[test]
fn every_unit_starts_a_service_binary_with_options_it_has_and_up_s_restart_policy() {
    let cfg = Config::load(&repo_root().join("config/default.toml")).unwrap();
    let supervisor = &cfg.supervisor;
    let units = service_units();
    let names: Vec<&str> = units.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "quadpipe-control.service",
            "quadpipe-fc.service",
            "quadpipe-mocap.service",
            "quadpipe-rc.service",
            "quadpipe-servo.service"
        ]
    );
    let env = environment_file();
    for (file, unit) in &units {
        assert_eq!(one(unit, "Service.Type", file), "notify", "{file}");
        assert_eq!(one(unit, "Service.EnvironmentFile", file), "/etc/quadpipe/quadpipe.env", "{file}");
        assert_eq!(one(unit, "Unit.PartOf", file), "quadpipe.target", "{file}");
        let timeout: f64 = one(unit, "Service.TimeoutStartSec", file).parse().unwrap();
        assert_eq!(timeout, supervisor.ready_timeout_s, "{file}: up's time to be ready");
        let exec: Vec<&str> = one(unit, "Service.ExecStart", file).split_whitespace().collect();
        let binary = Path::new(exec[0]).file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(format!("{binary}.service"), *file, "{file} starts {binary}");
        let help = Command::new(built_binary(&binary)).arg("--help").output().unwrap();
        assert!(help.status.success(), "{binary} --help");
        let help = String::from_utf8_lossy(&help.stdout);
        for option in exec.iter().filter(|a| a.starts_with("--")) {
            assert!(help.contains(&format!("{option} ")), "{file}: {binary} has no {option}:\n{help}");
        }
        for variable in exec.iter().filter_map(|a| a.strip_prefix("${").and_then(|a| a.strip_suffix('}'))) {
            assert!(env.contains_key(variable), "{file}: ${{{variable}}} is not set in quadpipe.env");
        }
        // Alive but stalled is dead too, as under `up` (pings come every quarter of it).
        let watchdog: f64 = one(unit, "Service.WatchdogSec", file).parse().unwrap();
        assert!((1.0..=10.0).contains(&watchdog), "{file}: WatchdogSec {watchdog}");
        let restart = one(unit, "Service.Restart", file);
        if binary == "quadpipe-control" {
            // When control dies, the flight controller's watchdog hands over to the pilot.
            assert_eq!(restart, "no", "{file}");
        } else {
            assert_eq!(restart, supervisor.restart.name(), "{file}: as up's supervisor.restart");
            // A window opened by the first start after the last one ended: a driver that ran a
            // while gets `burst` restarts in it, as up allows max_restarts in its window.
            let burst: u32 = one(unit, "Unit.StartLimitBurst", file).parse().unwrap();
            let window: f64 = one(unit, "Unit.StartLimitIntervalSec", file).parse().unwrap();
            assert_eq!(burst, supervisor.max_restarts, "{file}");
            assert_eq!(window, supervisor.restart_window_s, "{file}");
            assert_eq!(one(unit, "Service.RestartPreventExitStatus", file), "2", "{file}: a config error");
        }
    }
    for key in ["QUADPIPE_CONFIG", "QUADPIPE_INSTANCE"] {
        assert!(env.contains_key(key), "quadpipe.env sets no {key}");
    }
    let target = unit(&repo_root().join("config/systemd/quadpipe.target"));
    let wanted: Vec<&str> = one(&target, "Unit.Wants", "quadpipe.target").split_whitespace().collect();
    let mut wanted_sorted = wanted.clone();
    wanted_sorted.sort();
    assert_eq!(wanted_sorted, names, "quadpipe.target wants every unit");
}

/// The datagrams sent to `socket` until one starts with `until`, at most `within`.
fn messages_until(socket: &UnixDatagram, until: &str, within: Duration) -> Vec<String> {
    let deadline = Instant::now() + within;
    let mut seen = Vec::new();
    let mut buf = [0u8; 4096];
    while let Some(left) = deadline.checked_duration_since(Instant::now()).filter(|d| !d.is_zero()) {
        socket.set_read_timeout(Some(left)).unwrap();
        let n = match socket.recv(&mut buf) {
            Ok(n) => n,
            // A receive with a timeout is not restarted after a signal (signal(7)), nor after
            // this process was stopped and continued: try again for the time left.
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => break,
            Err(e) => {
                seen.push(format!("(receive failed: {e})"));
                break;
            }
        };
        let message = String::from_utf8_lossy(&buf[..n]).into_owned();
        let done = message.starts_with(until);
        seen.push(message);
        if done {
            break;
        }
    }
    seen
}

/// A socket for `$NOTIFY_SOCKET`, in a directory of its own.
fn notify_socket(test: &str) -> (UnixDatagram, std::path::PathBuf) {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("notify-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("notify.sock");
    (UnixDatagram::bind(&path).unwrap(), path)
}

/// Started without `up` (which places its children), a service other than control moves every
/// thread off control's CPU by itself, onto the others this test may use.
fn assert_keeps_off_control_cpu(binary: &str, pid: u32) {
    let control = Config::load(&repo_root().join("config/default.toml")).unwrap().control_loop.cpu;
    let expected = common::cpus_off(control);
    let threads = common::cpus_of_each_thread(pid);
    assert!(!threads.is_empty(), "{binary}: no thread of process {pid} in /proc");
    for (tid, cpus) in threads {
        assert_eq!(cpus, expected, "{binary} thread {tid}: control's CPU is {control}");
    }
}

/// `binary ARGS` on `inst` with the shipped config and `$NOTIFY_SOCKET`, its output dropped.
fn started_as_by_systemd(binary: &str, args: &[&str], inst: &str, socket_path: &Path) -> Command {
    let mut command = Command::new(built_binary(binary));
    command
        .args(args)
        .args(["--instance", inst, "--config"])
        .arg(repo_root().join("config/default.toml"))
        .env("NOTIFY_SOCKET", socket_path)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    command
}

/// Starts `binary ARGS` as systemd starts a `Type=notify` unit, checks that it says `READY=1`,
/// then (if `status_starts`) a `STATUS=` line starting so, and `STOPPING=1` on SIGTERM, exits 0
/// and, the only process of its instance, leaves nothing in shared memory. Returns what it sent
/// up to its READY=1.
fn notifies_systemd(binary: &str, args: &[&str], status_starts: Option<&str>) -> Vec<String> {
    let (socket, socket_path) = notify_socket(binary);
    let inst = instance(&format!("sd{}", &binary["quadpipe-".len()..]));
    let _on_failure = ipc::InstanceResidue(inst.clone());
    let mut child = KillOnDrop(Some(started_as_by_systemd(binary, args, &inst, &socket_path).spawn().unwrap()));
    let to_ready = messages_until(&socket, "READY=1", Duration::from_secs(10));
    assert_eq!(to_ready.last().map(String::as_str), Some("READY=1\n"), "{binary} before READY: {to_ready:?}");
    if binary != "quadpipe-control" {
        assert_keeps_off_control_cpu(binary, child.0.as_ref().unwrap().id());
    }
    if let Some(start) = status_starts {
        let to_status = messages_until(&socket, "STATUS=", Duration::from_secs(10));
        let status = to_status.last().cloned().unwrap_or_default();
        assert!(status.starts_with(&format!("STATUS={start}")), "{binary}: no status line: {to_status:?}");
    }
    let pid = child.0.as_ref().unwrap().id();
    common::kill(pid, libc::SIGTERM);
    let to_stopping = messages_until(&socket, "STOPPING=1", Duration::from_secs(10));
    assert_eq!(to_stopping.last().map(String::as_str), Some("STOPPING=1\n"), "{binary} after SIGTERM: {to_stopping:?}");
    let exit = child.0.take().unwrap().wait().unwrap();
    assert!(exit.success(), "{binary} exited {exit}");
    assert_eq!(ipc::residual_files(&inst), Vec::<String>::new(), "{binary}, its instance's last process, left files");
    let _ = std::fs::remove_file(&socket_path);
    to_ready
}

#[test]
fn control_started_by_systemd_says_ready_then_its_status_then_stopping() {
    notifies_systemd("quadpipe-control", &["--no-rt", "--duration", "30"], Some("cycles "));
}

#[test]
fn control_under_systemds_watchdog_beats_while_its_loop_goes_on_and_not_while_it_is_stopped() {
    // --quiet prints no status line, but the watchdog is still fed.
    feeds_the_watchdog_while_it_runs_and_not_while_it_is_stopped(
        "quadpipe-control",
        &["--no-rt", "--quiet", "--duration", "30"],
    );
}

#[test]
fn a_driver_under_systemds_watchdog_feeds_it_from_its_loop_and_not_while_it_is_stopped() {
    feeds_the_watchdog_while_it_runs_and_not_while_it_is_stopped("quadpipe-mocap", &["--listen", "127.0.0.1:0"]);
}

/// Started with `$WATCHDOG_USEC` (1 s, as systemd's `WatchdogSec=1` would), `binary` sends
/// `WATCHDOG=1` from READY on, none while it is stopped (SIGSTOP), and again once continued.
fn feeds_the_watchdog_while_it_runs_and_not_while_it_is_stopped(binary: &str, args: &[&str]) {
    let (socket, socket_path) = notify_socket(&format!("watchdog-{binary}"));
    let inst = instance(&format!("wd{}", &binary["quadpipe-".len()..]));
    let _on_failure = ipc::InstanceResidue(inst.clone());
    let mut child = KillOnDrop(Some(
        started_as_by_systemd(binary, args, &inst, &socket_path).env("WATCHDOG_USEC", "1000000").spawn().unwrap(),
    ));
    let pid = child.0.as_ref().unwrap().id();
    let to_ready = messages_until(&socket, "READY=1", Duration::from_secs(10));
    assert_eq!(to_ready.last().map(String::as_str), Some("READY=1\n"), "{binary}: {to_ready:?}");
    for _ in 0..3 {
        let beat = messages_until(&socket, "WATCHDOG=1", Duration::from_secs(2));
        assert_eq!(beat.last().map(String::as_str), Some("WATCHDOG=1\n"), "{binary}: {beat:?}");
    }
    common::kill(pid, libc::SIGSTOP);
    let deadline = Instant::now() + Duration::from_secs(5);
    while !common::every_thread_stopped(pid) {
        assert!(Instant::now() < deadline, "{binary} did not stop");
        std::thread::sleep(Duration::from_millis(2));
    }
    // What it sent before it stopped is in the socket already.
    socket.set_nonblocking(true).unwrap();
    let mut buf = [0u8; 4096];
    while socket.recv(&mut buf).is_ok() {}
    socket.set_nonblocking(false).unwrap();
    let while_stopped = messages_until(&socket, "WATCHDOG=1", Duration::from_millis(1500));
    assert!(while_stopped.is_empty(), "a stopped {binary} fed the watchdog: {while_stopped:?}");
    common::kill(pid, libc::SIGCONT);
    let beat = messages_until(&socket, "WATCHDOG=1", Duration::from_secs(2));
    assert_eq!(beat.last().map(String::as_str), Some("WATCHDOG=1\n"), "{binary} after SIGCONT: {beat:?}");
    common::kill(pid, libc::SIGTERM);
    let to_stopping = messages_until(&socket, "STOPPING=1", Duration::from_secs(10));
    assert_eq!(to_stopping.last().map(String::as_str), Some("STOPPING=1\n"), "{binary}: {to_stopping:?}");
    assert!(child.0.take().unwrap().wait().unwrap().success(), "{binary} exited");
    let _ = std::fs::remove_file(&socket_path);
}

#[test]
fn a_network_driver_started_by_systemd_says_ready_then_stopping() {
    let to_ready = notifies_systemd("quadpipe-mocap", &["--listen", "127.0.0.1:0"], None);
    assert!(to_ready.iter().any(|m| m.starts_with("STATUS=receiving NatNet on 127.0.0.1:")), "{to_ready:?}");
}

#[test]
fn a_serial_driver_started_by_systemd_says_ready_then_stopping() {
    // The servo bus's other end stays open, unanswered, for as long as the driver runs.
    let (_master, slave) = serialport::TTYPort::pair().expect("a pty pair");
    let port = serialport::SerialPort::name(&slave).expect("the pty has a name");
    let to_ready = notifies_systemd("quadpipe-servo", &["--port", &port], None);
    let serving = format!("STATUS=serving the servo bus on {port} ");
    assert!(to_ready.iter().any(|m| m.starts_with(&serving)), "{serving:?} not in {to_ready:?}");
}

#[test]
fn up_as_a_systemd_service_is_ready_once_every_child_is_and_its_children_say_nothing() {
    let _one = common::one_up_at_a_time();
    let (socket, socket_path) = notify_socket("up");
    let inst = instance("sdup");
    let up = Command::new(common::quadpipe_bin())
        .args(["up", "--mission", "hover", "--duration", "4", "--quiet", "--json", "--instance", &inst, "--run-dir"])
        .arg(socket_path.with_file_name("run"))
        .current_dir(repo_root())
        .env("NOTIFY_SOCKET", &socket_path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let to_stopping = messages_until(&socket, "STOPPING=1", Duration::from_secs(40));
    let out = up.wait_with_output().unwrap();
    assert!(out.status.success(), "up exited {}", out.status);
    let readies = to_stopping.iter().filter(|m| m.as_str() == "READY=1\n").count();
    assert_eq!(readies, 1, "one READY=1, from up, not one per child: {to_stopping:?}");
    assert_eq!(to_stopping.first().map(String::as_str), Some("READY=1\n"), "{to_stopping:?}");
    assert!(to_stopping.iter().any(|m| m.starts_with("STATUS=")), "no status line: {to_stopping:?}");
    assert_eq!(to_stopping.last().map(String::as_str), Some("STOPPING=1\n"), "{to_stopping:?}");
    let _ = std::fs::remove_file(&socket_path);
}

/// Control holds its CPU out of idle states, a setting of the kernel's that outlives it. Killed
/// (as its unit's watchdog kills it), it cannot put it back; its unit's `ExecStopPost=`, which
/// systemd runs however the service ended, does.
#[test]
fn a_control_killed_under_systemd_with_its_guard_leaves_its_cpu_polling_until_the_unit_s_exec_stop_post() {
    let _one = common::one_up_at_a_time();
    let control_unit = unit(&repo_root().join("config/systemd/quadpipe-control.service"));
    let post: Vec<&str> =
        one(&control_unit, "Service.ExecStopPost", "quadpipe-control.service").split_whitespace().collect();
    assert_eq!(post, ["/usr/local/bin/quadpipe-control", "--put-back-idle-limits"]);
    let help = Command::new(built_binary("quadpipe-control")).arg("--help").output().unwrap();
    assert!(String::from_utf8_lossy(&help.stdout).contains("--put-back-idle-limits "), "not in control's --help");

    use quadpipe_control::idle_hold::{idle_limit, resume_latency_path, NO_IDLE};
    let cpu = Config::load(&repo_root().join("config/default.toml")).unwrap().control_loop.cpu;
    let Some(before) = idle_limit(cpu).filter(|limit| limit != NO_IDLE) else { return };
    if std::fs::OpenOptions::new().write(true).open(resume_latency_path(cpu)).is_err() {
        return; // Control may not hold it: nothing is left to put back.
    }
    let (socket, socket_path) = notify_socket("idle-hold");
    let inst = instance("sdidle");
    let _residue = ipc::InstanceResidue(inst.clone());
    let mut child = KillOnDrop(Some(
        started_as_by_systemd("quadpipe-control", &["--quiet", "--duration", "30"], &inst, &socket_path)
            .spawn()
            .unwrap(),
    ));
    let to_ready = messages_until(&socket, "READY=1", Duration::from_secs(10));
    assert_eq!(to_ready.last().map(String::as_str), Some("READY=1\n"), "{to_ready:?}");
    assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE), "CPU {cpu} while control runs");
    let pid = child.0.as_ref().unwrap().id();
    // Its guard too, as systemd's kill of the unit's cgroup would.
    common::kill_idle_guard_of(pid);
    common::kill(pid, libc::SIGKILL);
    child.0.take().unwrap().wait().unwrap();
    assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE), "CPU {cpu} once control and its guard were killed");

    let stop_post = Command::new(built_binary("quadpipe-control")).args(&post[1..]).output().unwrap();
    let said = String::from_utf8_lossy(&stop_post.stderr);
    assert!(stop_post.status.success(), "ExecStopPost exited {}: {said}", stop_post.status);
    assert!(said.contains(&format!("put CPU {cpu}'s idle-state limit back to {before:?}: process {pid}")), "{said}");
    assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu} after ExecStopPost");
    let again = Command::new(built_binary("quadpipe-control")).args(&post[1..]).output().unwrap();
    assert!(again.status.success() && again.stderr.is_empty(), "a second ExecStopPost: {again:?}");
    let _ = std::fs::remove_file(&socket_path);
}
