//! Waiting at start for a serial driver's device to appear: a USB adapter still being enumerated
//! at boot, or its `/dev/serial/by-id/…` link not made yet by udev. A driver started a moment
//! before its device would otherwise fail at once (and, under systemd, spend its few restarts in
//! as many seconds); with this it waits up to `supervisor.device_wait_s`, saying so once, and
//! then fails naming the path, the key and the file. Once the line is up, a device that goes
//! away is [`reconnect`](crate::reconnect)'s business.
//!
//! The device counts as there once this process may read and write it: udev gives a new
//! `/dev/ttyUSB0` its group (`dialout`) a moment after the kernel makes the node, and a driver
//! that is not root would fail on the node in between.
//!
//! The wait is a bounded poll of the path, not an inotify watch: the directory the path is in
//! (`/dev/serial/by-id`) may itself not exist yet, and a look every 20 ms costs nothing.

use crate::stderr_line;
use std::ffi::CString;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// How often the path is looked at while waiting.
pub const POLL_INTERVAL: Duration = Duration::from_millis(20);

/// Why the device is not there.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DeviceWaitError {
    #[error(
        "{path} did not appear within {waited_s} s (supervisor.device_wait_s in {config}); check the \
         device is plugged in and the path (a /dev/serial/by-id/ name survives replugging)"
    )]
    Missing { path: String, waited_s: f64, config: String },
    #[error(
        "{path} is there but this process (uid {uid}) may not read and write it, after {waited_s} s \
         (supervisor.device_wait_s in {config}); check the device's group (dialout, say) and the \
         user's groups"
    )]
    NotAccessible { path: String, uid: u32, waited_s: f64, config: String },
    #[error("stopped while waiting for {path} to appear")]
    Stopped { path: String },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Presence {
    Absent,
    /// There, but this process may not read and write it (yet).
    Forbidden,
    Usable,
}

fn presence(path: &str) -> Presence {
    let Ok(c_path) = CString::new(path) else {
        return Presence::Absent;
    };
    if !Path::new(path).exists() {
        return Presence::Absent;
    }
    // SAFETY: access(2) on a NUL-terminated path.
    if unsafe { libc::access(c_path.as_ptr(), libc::R_OK | libc::W_OK) } == 0 {
        Presence::Usable
    } else {
        Presence::Forbidden
    }
}

/// Returns at once when `path` is there for this process; otherwise logs one line (and tells
/// systemd, when it started this process) and looks again every [`POLL_INTERVAL`] until it is,
/// `wait` has passed, or `stop` is set. `config` is the file `wait` came from, for the message.
pub fn wait_for_device(
    driver: &str,
    path: &str,
    wait: Duration,
    config: &Path,
    stop: &AtomicBool,
) -> Result<(), DeviceWaitError> {
    if presence(path) == Presence::Usable {
        return Ok(());
    }
    let waiting = format!("waiting up to {} s for {path} to appear", wait.as_secs_f64());
    stderr_line!("{driver}: {waiting}");
    crate::process::notify_status(&waiting);
    let started = Instant::now();
    loop {
        if crate::process::stopping(stop) {
            return Err(DeviceWaitError::Stopped { path: path.to_string() });
        }
        let waited = started.elapsed();
        if waited >= wait {
            let (waited_s, config) = (wait.as_secs_f64(), config.display().to_string());
            let path = path.to_string();
            return Err(match presence(&path) {
                Presence::Absent => DeviceWaitError::Missing { path, waited_s, config },
                // SAFETY: getuid(2) cannot fail.
                _ => DeviceWaitError::NotAccessible { path, uid: unsafe { libc::getuid() }, waited_s, config },
            });
        }
        std::thread::sleep(POLL_INTERVAL.min(wait - waited));
        if presence(path) == Presence::Usable {
            let appeared = format!("{path} appeared after {:.2} s", started.elapsed().as_secs_f64());
            stderr_line!("{driver}: {appeared}");
            crate::process::notify_status(&appeared);
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: &str = "/etc/quadpipe/default.toml";

    #[test]
    fn a_present_device_is_taken_at_once_and_a_missing_one_fails_after_the_wait() {
        let stop = AtomicBool::new(false);
        let there = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
        assert_eq!(wait_for_device("t", there, Duration::ZERO, Path::new(CONFIG), &stop), Ok(()));

        let missing = "/nonexistent/quadpipe-device-missing";
        let started = Instant::now();
        let result = wait_for_device("t", missing, Duration::from_millis(60), Path::new(CONFIG), &stop);
        assert!(matches!(result, Err(DeviceWaitError::Missing { .. })), "{result:?}");
        assert!(started.elapsed() >= Duration::from_millis(60));
        let message = result.unwrap_err().to_string();
        for needle in [missing, "within 0.06 s", "supervisor.device_wait_s", CONFIG] {
            assert!(message.contains(needle), "{needle:?} not in {message}");
        }
    }

    #[test]
    fn a_stop_request_ends_the_wait() {
        let stop = AtomicBool::new(true);
        let result =
            wait_for_device("t", "/nonexistent/quadpipe-device", Duration::from_secs(60), Path::new(CONFIG), &stop);
        assert_eq!(result, Err(DeviceWaitError::Stopped { path: "/nonexistent/quadpipe-device".into() }));
    }
}
