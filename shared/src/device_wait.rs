//! Waiting at start for a serial driver's device to appear: a USB adapter still being enumerated
//! at boot, or its `/dev/serial/by-id/…` link not made yet by udev. A driver started a moment
//! before its device would otherwise fail at once (and, under systemd, spend its few restarts in
//! as many seconds); with this it waits up to `supervisor.device_wait_s`, saying so once, and
//! then fails naming the path and the key. Once the line is up, a device that goes away is
//! [`reconnect`](crate::reconnect)'s business.
//!
//! The wait is a bounded poll of the path, not an inotify watch: the directory the path is in
//! (`/dev/serial/by-id`) may itself not exist yet, and a look every 20 ms costs nothing.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// How often the path is looked at while waiting.
pub const POLL_INTERVAL: Duration = Duration::from_millis(20);

/// Why the device is not there.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DeviceWaitError {
    #[error(
        "{path} did not appear within {waited_s} s (config supervisor.device_wait_s); check the device is \
         plugged in and the path (a /dev/serial/by-id/ name survives replugging)"
    )]
    Missing { path: String, waited_s: f64 },
    #[error("stopped while waiting for {path} to appear")]
    Stopped { path: String },
}

/// Returns at once when `path` exists; otherwise logs one line (and tells systemd, when it started
/// this process) and looks again every [`POLL_INTERVAL`] until it exists, `wait` has passed, or
/// `stop` is set.
pub fn wait_for_device(driver: &str, path: &str, wait: Duration, stop: &AtomicBool) -> Result<(), DeviceWaitError> {
    let present = || Path::new(path).exists();
    if present() {
        return Ok(());
    }
    let waiting = format!("waiting up to {} s for {path} to appear", wait.as_secs_f64());
    eprintln!("{driver}: {waiting}");
    crate::process::notify_status(&waiting);
    let started = Instant::now();
    loop {
        if crate::process::stopping(stop) {
            return Err(DeviceWaitError::Stopped { path: path.to_string() });
        }
        let waited = started.elapsed();
        if waited >= wait {
            return Err(DeviceWaitError::Missing { path: path.to_string(), waited_s: wait.as_secs_f64() });
        }
        std::thread::sleep(POLL_INTERVAL.min(wait - waited));
        if present() {
            eprintln!("{driver}: {path} appeared after {:.2} s", started.elapsed().as_secs_f64());
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_present_device_is_taken_at_once_and_a_missing_one_fails_after_the_wait() {
        let stop = AtomicBool::new(false);
        let there = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
        assert_eq!(wait_for_device("t", there, Duration::ZERO, &stop), Ok(()));

        let missing = "/nonexistent/quadpipe-device-missing";
        let started = Instant::now();
        let result = wait_for_device("t", missing, Duration::from_millis(60), &stop);
        assert!(matches!(result, Err(DeviceWaitError::Missing { .. })), "{result:?}");
        assert!(started.elapsed() >= Duration::from_millis(60));
        let message = result.unwrap_err().to_string();
        assert!(message.contains("missing") && message.contains("supervisor.device_wait_s"), "{message}");
    }

    #[test]
    fn a_stop_request_ends_the_wait() {
        let stop = AtomicBool::new(true);
        let result = wait_for_device("t", "/nonexistent/quadpipe-device", Duration::from_secs(60), &stop);
        assert_eq!(result, Err(DeviceWaitError::Stopped { path: "/nonexistent/quadpipe-device".into() }));
    }
}
