//! The systemd units of config/systemd/ name real binaries and options and keep `quadpipe up`'s
//! restart policy, and a process started as a `Type=notify` service tells systemd when it is
//! ready, how it is doing and when it stops, and leaves nothing in shared memory.

mod common;

use common::{instance, repo_root};
use quadpipe_shared::{ipc, Config};
use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// One unit file: each key's values, in order, whatever its section.
fn unit(path: &Path) -> BTreeMap<String, Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut keys = BTreeMap::<String, Vec<String>>::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with('[') {
            continue;
        }
        let (key, value) =
            line.split_once('=').unwrap_or_else(|| panic!("{}: {line:?} is not key=value", path.display()));
        keys.entry(key.to_string()).or_default().push(value.to_string());
    }
    keys
}

fn one<'a>(unit: &'a BTreeMap<String, Vec<String>>, key: &str, file: &str) -> &'a str {
    match unit.get(key).map(Vec::as_slice) {
        Some([value]) => value,
        other => panic!("{file}: {key} should be given once, is {other:?}"),
    }
}

fn service_units() -> Vec<(String, BTreeMap<String, Vec<String>>)> {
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
    for (file, unit) in &units {
        assert_eq!(one(unit, "Type", file), "notify", "{file}");
        let exec: Vec<&str> = one(unit, "ExecStart", file).split_whitespace().collect();
        let binary = Path::new(exec[0]).file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(format!("{binary}.service"), *file, "{file} starts {binary}");
        let help = Command::new(built_binary(&binary)).arg("--help").output().unwrap();
        assert!(help.status.success(), "{binary} --help");
        let help = String::from_utf8_lossy(&help.stdout);
        for option in exec.iter().filter(|a| a.starts_with("--")) {
            assert!(help.contains(&format!("{option} ")), "{file}: {binary} has no {option}:\n{help}");
        }
        let restart = one(unit, "Restart", file);
        if binary == "quadpipe-control" {
            // When control dies, the flight controller's watchdog hands over to the pilot.
            assert_eq!(restart, "no", "{file}");
        } else {
            assert_eq!(restart, "on-failure", "{file}");
            let burst: u32 = one(unit, "StartLimitBurst", file).parse().unwrap();
            let window: f64 = one(unit, "StartLimitIntervalSec", file).parse().unwrap();
            assert_eq!(burst, supervisor.max_restarts + 1, "{file}: the first start and max_restarts restarts");
            assert_eq!(window, supervisor.restart_window_s, "{file}");
        }
    }
    let target = unit(&repo_root().join("config/systemd/quadpipe.target"));
    let wanted: Vec<&str> = one(&target, "Wants", "quadpipe.target").split_whitespace().collect();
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
        let Ok(n) = socket.recv(&mut buf) else { break };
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

#[test]
fn control_started_by_systemd_says_ready_then_its_status_then_stopping() {
    let (socket, socket_path) = notify_socket("control");
    let inst = instance("sdnotify");
    let mut control = Command::new(built_binary("quadpipe-control"))
        .args(["--no-rt", "--instance", &inst, "--duration", "30"])
        .arg("--config")
        .arg(repo_root().join("config/default.toml"))
        .env("NOTIFY_SOCKET", &socket_path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();

    let to_ready = messages_until(&socket, "READY=1", Duration::from_secs(10));
    assert_eq!(to_ready.last().map(String::as_str), Some("READY=1\n"), "before READY: {to_ready:?}");
    let to_status = messages_until(&socket, "STATUS=", Duration::from_secs(10));
    let status = to_status.last().cloned().unwrap_or_default();
    assert!(status.starts_with("STATUS=cycles ") && status.contains("| quad "), "no status line: {to_status:?}");

    common::kill(control.id(), libc::SIGTERM);
    let to_stopping = messages_until(&socket, "STOPPING=1", Duration::from_secs(10));
    assert_eq!(to_stopping.last().map(String::as_str), Some("STOPPING=1\n"), "after SIGTERM: {to_stopping:?}");
    let exit = control.wait().unwrap();
    assert!(exit.success(), "control exited {exit}");
    let left = ipc::residual_files(&inst);
    ipc::remove_instance_residue(&inst);
    assert_eq!(left, Vec::<String>::new(), "the instance's last process to stop leaves nothing behind");
    let _ = std::fs::remove_file(&socket_path);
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
