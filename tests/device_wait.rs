//! A serial driver started before its device exists (a USB adapter still enumerating at boot)
//! waits for it up to `supervisor.device_wait_s`: it serves once the device appears, fails
//! naming the path and the key when it does not, and stops cleanly if asked to while waiting.

mod common;

use common::{instance, lines_until, repo_root, spawn_reading_lines, temp_config_dir, KillOnDrop};
use quadpipe_shared::ipc;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

const SERIAL_DRIVERS: [(&str, &str); 3] = [
    ("quadpipe-rc", env!("CARGO_BIN_EXE_quadpipe-rc")),
    ("quadpipe-servo", env!("CARGO_BIN_EXE_quadpipe-servo")),
    ("quadpipe-fc", env!("CARGO_BIN_EXE_quadpipe-fc")),
];

/// A path in a directory of this test's own, with nothing at it yet.
fn absent_device(test: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("device-wait-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("ttyQP0")
}

/// A driver process whose output lines arrive on channels; killed if a test fails first.
struct Driver {
    child: KillOnDrop,
    stdout: Receiver<String>,
    stderr: Receiver<String>,
}

impl Driver {
    fn start(binary: &str, device: &Path, inst: &str, config: &Path) -> Driver {
        let (child, stdout, stderr) = spawn_reading_lines(
            Command::new(binary).arg("--port").arg(device).args(["--instance", inst, "--config"]).arg(config),
        );
        Driver { child, stdout, stderr }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits for the exit, at most 10 s.
    fn exit_code(&mut self) -> Option<i32> {
        self.child.wait_within(Duration::from_secs(10)).code()
    }
}

/// A copy of the repository's configuration, in a directory named after `test`, whose serial
/// drivers wait 0.3 s for their device.
fn config_waiting_0_3_s(test: &str) -> PathBuf {
    let config = temp_config_dir(test).join("default.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    assert!(text.contains("device_wait_s = 5.0"), "config/default.toml changed: mend this test");
    std::fs::write(&config, text.replace("device_wait_s = 5.0", "device_wait_s = 0.3")).unwrap();
    config
}

fn found(lines: &[String], needle: &str) -> bool {
    lines.last().is_some_and(|l| l.contains(needle))
}

/// Every line still to come from a process that has exited (its pipe is closed).
fn rest(lines: &Receiver<String>) -> Vec<String> {
    let mut seen = Vec::new();
    while let Ok(line) = lines.recv_timeout(Duration::from_secs(5)) {
        seen.push(line);
    }
    seen
}

#[test]
fn a_serial_driver_started_before_its_device_serves_once_the_device_appears() {
    let config = repo_root().join("config/default.toml");
    for (name, binary) in SERIAL_DRIVERS {
        let device = absent_device(name);
        let inst = instance(&format!("dw{}", &name["quadpipe-".len()..]));
        let _on_failure = ipc::InstanceResidue(inst.clone());
        let mut driver = Driver::start(binary, &device, &inst, &config);

        let before = lines_until(&driver.stderr, "waiting up to", Duration::from_secs(10));
        assert!(found(&before, &format!("waiting up to 5 s for {}", device.display())), "{name}: {before:?}");

        // The device appears as udev makes a /dev/serial/by-id/ link: a symlink to the tty.
        let (_master, slave) = serialport::TTYPort::pair().expect("a pty pair");
        let tty = serialport::SerialPort::name(&slave).expect("the pty has a name");
        std::os::unix::fs::symlink(&tty, &device).unwrap();

        let ready = lines_until(&driver.stdout, "READY", Duration::from_secs(10));
        assert_eq!(ready, ["READY"], "{name} did not serve the device once it appeared");
        let appeared = lines_until(&driver.stderr, "appeared after", Duration::from_secs(1));
        assert!(found(&appeared, "appeared after"), "{name}: {appeared:?}");

        common::kill(driver.pid(), libc::SIGTERM);
        assert_eq!(driver.exit_code(), Some(0), "{name} after SIGTERM");
        assert_eq!(ipc::residual_files(&inst), Vec::<String>::new(), "{name} left files");
        let _ = std::fs::remove_dir_all(device.parent().unwrap());
    }
}

#[test]
fn a_device_that_never_appears_fails_the_driver_naming_the_path_and_the_key() {
    let config = config_waiting_0_3_s("devicewait");
    for (name, binary) in SERIAL_DRIVERS {
        let device = absent_device(&format!("never-{name}"));
        let inst = instance(&format!("dn{}", &name["quadpipe-".len()..]));
        let _on_failure = ipc::InstanceResidue(inst.clone());
        let started = Instant::now();
        let mut driver = Driver::start(binary, &device, &inst, &config);
        assert_eq!(driver.exit_code(), Some(1), "{name}");
        assert!(started.elapsed() >= Duration::from_millis(300), "{name} gave up before device_wait_s");
        let stderr = rest(&driver.stderr);
        let message = stderr.last().cloned().unwrap_or_default();
        let (path, file) = (device.display().to_string(), config.display().to_string());
        for needle in [path.as_str(), "did not appear within 0.3 s", "supervisor.device_wait_s", file.as_str()] {
            assert!(message.contains(needle), "{name}: {needle:?} not in {stderr:?}");
        }
        let stdout = rest(&driver.stdout);
        assert!(!stdout.iter().any(|l| l.contains("READY")), "{name} said READY without its device: {stdout:?}");
        assert_eq!(ipc::residual_files(&inst), Vec::<String>::new(), "{name} left files");
        let _ = std::fs::remove_dir_all(device.parent().unwrap());
    }
}

#[test]
fn a_driver_whose_device_never_appears_with_its_stderr_gone_still_exits_with_its_own_code() {
    let config = config_waiting_0_3_s("devicewaitgone");
    for (name, binary) in SERIAL_DRIVERS {
        let device = absent_device(&format!("gone-{name}"));
        let inst = instance(&format!("dg{}", &name["quadpipe-".len()..]));
        let _on_failure = ipc::InstanceResidue(inst.clone());
        let mut command = Command::new(binary);
        command.arg("--port").arg(&device).args(["--instance", &inst, "--config"]).arg(&config);
        let mut driver = KillOnDrop::new(command.stdout(Stdio::null()).stderr(common::closed_pipe()).spawn().unwrap());
        // 1 names the missing device (to nobody); a panic at the first line would be 101.
        assert_eq!(driver.wait_within(Duration::from_secs(10)).code(), Some(1), "{name}");
        let _ = std::fs::remove_dir_all(device.parent().unwrap());
    }
}

#[test]
fn a_device_this_user_may_not_use_is_waited_for_and_then_named_as_such() {
    // SAFETY: getuid(2) cannot fail.
    if unsafe { libc::getuid() } != 0 {
        eprintln!("skipped: needs root, to run the driver as another user");
        return;
    }
    let config = config_waiting_0_3_s("devicemode");
    // The node as the kernel makes it, before udev gives it its group: root's alone.
    let device = absent_device("mode");
    std::fs::write(&device, b"").unwrap();
    std::fs::set_permissions(&device, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let (name, binary) = SERIAL_DRIVERS[0];
    let inst = instance("dwmode");
    let mut child = Command::new(binary);
    std::os::unix::process::CommandExt::uid(&mut child, 65534);
    let out = child.arg("--port").arg(&device).args(["--instance", &inst, "--config"]).arg(&config).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("waiting up to 0.3 s"), "{name}: {stderr}");
    for needle in ["is there but this process (uid 65534) may not read and write it", "supervisor.device_wait_s"] {
        assert!(stderr.contains(needle), "{name}: {needle:?} not in {stderr}");
    }
    assert!(!String::from_utf8_lossy(&out.stdout).contains("READY"), "{out:?}");
    let _ = std::fs::remove_dir_all(device.parent().unwrap());
}

#[test]
fn a_driver_waiting_for_its_device_stops_cleanly_on_sigterm() {
    let config = repo_root().join("config/default.toml");
    for (name, binary) in SERIAL_DRIVERS {
        let device = absent_device(&format!("stop-{name}"));
        let inst = instance(&format!("ds{}", &name["quadpipe-".len()..]));
        let _on_failure = ipc::InstanceResidue(inst.clone());
        let mut driver = Driver::start(binary, &device, &inst, &config);
        let before = lines_until(&driver.stderr, "waiting up to", Duration::from_secs(10));
        assert!(found(&before, "waiting up to"), "{name}: {before:?}");
        common::kill(driver.pid(), libc::SIGTERM);
        assert_eq!(driver.exit_code(), Some(0), "{name} stopped while waiting");
        let after = lines_until(&driver.stderr, "stopped while waiting", Duration::from_secs(1));
        assert!(found(&after, "stopped while waiting"), "{name}: {after:?}");
        assert_eq!(ipc::residual_files(&inst), Vec::<String>::new(), "{name} left files");
        let _ = std::fs::remove_dir_all(device.parent().unwrap());
    }
}

#[test]
fn device_wait_s_over_half_of_ready_timeout_s_is_a_config_error() {
    let dir = temp_config_dir("devicewaitover");
    let config = dir.join("default.toml");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, text.replace("device_wait_s = 5.0", "device_wait_s = 5.5")).unwrap();
    let out = Command::new(SERIAL_DRIVERS[0].1)
        .args(["--port", "/nonexistent/tty", "--instance", &instance("dwover"), "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let file = config.display().to_string();
    for needle in ["supervisor.device_wait_s", "5.5", "half of `supervisor.ready_timeout_s` (5 s)", file.as_str()] {
        assert!(stderr.contains(needle), "{needle:?} not in {stderr}");
    }
}
