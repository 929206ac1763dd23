//! Reopening a serial device whose line failed: a USB adapter pulled and plugged back, a
//! receiver that browned out, the simulator's pseudo-terminal replaced. The driver keeps
//! running (its stream simply stops, which is the failsafe's business downstream) and tries
//! the same path again, first after [`FIRST_RETRY_NS`], then at intervals doubling up to
//! [`MAX_RETRY_NS`]: a device that comes back under its path (udev's `/dev/serial/by-id/…`
//! names stay put across a replug) is served again within about a second, and a device that
//! stays away costs one `open(2)` a second.
//!
//! [`Reconnect`] decides when and logs what happened; the driver does the opening, so the
//! policy is the same for every driver whatever its port type.

use crate::process::RateLimit;
use crate::stderr_line;
use std::fmt::Display;

/// The first reopen comes this long after the line failed (a device being re-enumerated is
/// rarely back sooner).
pub const FIRST_RETRY_NS: u64 = 50_000_000;
/// Reopens are never further apart than this.
pub const MAX_RETRY_NS: u64 = 1_000_000_000;
/// A failed reopen is logged at most this often.
const LOG_INTERVAL_NS: u64 = 5_000_000_000;

/// What happened to the line since start, for the driver's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LineStats {
    /// Times the line failed while it was up.
    pub line_failures: u64,
    /// Times it was reopened.
    pub reopened: u64,
    /// Reopens that failed (the device was not there yet).
    pub failed_reopens: u64,
    /// The longest time from a failure to the reopen that ended it.
    pub longest_outage_ns: u64,
}

/// The reopen schedule of one device.
#[derive(Debug)]
pub struct Reconnect {
    driver: &'static str,
    path: String,
    /// When the line failed; `None` while it is up.
    down_since_ns: Option<u64>,
    next_try_ns: u64,
    backoff_ns: u64,
    stats: LineStats,
    failed_log: RateLimit,
}

impl Reconnect {
    /// For `driver` (its name starts each log line) serving the device at `path`.
    pub fn new(driver: &'static str, path: impl Into<String>) -> Self {
        Reconnect {
            driver,
            path: path.into(),
            down_since_ns: None,
            next_try_ns: 0,
            backoff_ns: FIRST_RETRY_NS,
            stats: LineStats::default(),
            failed_log: RateLimit::new(LOG_INTERVAL_NS),
        }
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    pub fn is_up(&self) -> bool {
        self.down_since_ns.is_none()
    }

    pub fn stats(&self) -> LineStats {
        self.stats
    }

    /// The line failed at `now_ns` with `error`: the driver drops its port. Logged once per
    /// outage; a failure while already down changes nothing.
    pub fn failed(&mut self, now_ns: u64, error: &dyn Display) {
        if self.down_since_ns.is_some() {
            return;
        }
        self.down_since_ns = Some(now_ns);
        self.backoff_ns = FIRST_RETRY_NS;
        self.next_try_ns = now_ns.saturating_add(FIRST_RETRY_NS);
        self.stats.line_failures += 1;
        stderr_line!(
            "{}: the line to {} failed ({error}); reopening it in {} ms, then at least once a second, until it is back",
            self.driver,
            self.path,
            FIRST_RETRY_NS / 1_000_000
        );
    }

    /// True while the line is down and a reopen is due.
    pub fn due(&self, now_ns: u64) -> bool {
        self.down_since_ns.is_some() && now_ns >= self.next_try_ns
    }

    /// When down and due, calls `open` with the path; its port on success (logged with the
    /// outage's length), `None` when not due or the device is not there yet.
    pub fn reopen<P, E: Display>(&mut self, now_ns: u64, open: impl FnOnce(&str) -> Result<P, E>) -> Option<P> {
        if !self.due(now_ns) {
            return None;
        }
        let since = self.down_since_ns?;
        match open(&self.path) {
            Ok(port) => {
                let outage_ns = now_ns.saturating_sub(since);
                self.down_since_ns = None;
                self.stats.reopened += 1;
                self.stats.longest_outage_ns = self.stats.longest_outage_ns.max(outage_ns);
                stderr_line!(
                    "{}: reopened {} after {:.0} ms without it",
                    self.driver,
                    self.path,
                    outage_ns as f64 / 1e6
                );
                Some(port)
            }
            Err(e) => {
                self.stats.failed_reopens += 1;
                self.backoff_ns = self.backoff_ns.saturating_mul(2).min(MAX_RETRY_NS);
                self.next_try_ns = now_ns.saturating_add(self.backoff_ns);
                if let Some(held) = self.failed_log.allow(now_ns) {
                    stderr_line!(
                        "{}: {} is still not there ({e}); {} tries so far ({held} not shown), next in {} ms",
                        self.driver,
                        self.path,
                        self.stats.failed_reopens,
                        self.backoff_ns / 1_000_000
                    );
                }
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn absent(_: &str) -> Result<(), &'static str> {
        Err("no such device")
    }

    #[test]
    fn a_failed_line_is_reopened_after_a_backoff_that_doubles_up_to_a_second() {
        let mut line = Reconnect::new("test", "/dev/ttyX");
        assert!(line.is_up() && !line.due(0));
        line.failed(1_000 * MS, &"EIO");
        assert!(!line.is_up());
        assert!(!line.due(1_000 * MS + FIRST_RETRY_NS - 1));
        let mut now = 1_000 * MS + FIRST_RETRY_NS;
        let mut gaps = Vec::new();
        for _ in 0..7 {
            assert!(line.due(now));
            assert_eq!(line.reopen(now, absent), None);
            let next = (now..now + 2 * MAX_RETRY_NS).step_by(MS as usize).find(|&t| line.due(t)).unwrap();
            gaps.push((next - now) / MS);
            now = next;
        }
        assert_eq!(gaps, [100, 200, 400, 800, 1000, 1000, 1000]);
        assert_eq!(line.reopen(now, |path| Ok::<_, &str>(path.to_string())), Some("/dev/ttyX".to_string()));
        assert!(line.is_up() && !line.due(now + MAX_RETRY_NS));
        let stats = line.stats();
        assert_eq!((stats.line_failures, stats.reopened, stats.failed_reopens), (1, 1, 7));
        assert_eq!(stats.longest_outage_ns, now - 1_000 * MS);
    }

    #[test]
    fn a_failure_while_down_does_not_restart_the_outage_and_a_new_one_starts_the_backoff_afresh() {
        let mut line = Reconnect::new("test", "/dev/ttyX");
        line.failed(0, &"EIO");
        assert_eq!(line.reopen(FIRST_RETRY_NS, absent), None);
        line.failed(FIRST_RETRY_NS + MS, &"EIO again");
        assert_eq!(line.stats().line_failures, 1);
        assert!(!line.due(FIRST_RETRY_NS + MS));
        assert!(line.reopen(3 * FIRST_RETRY_NS, |_| Ok::<_, &str>(())).is_some());
        line.failed(10 * MAX_RETRY_NS, &"EIO");
        assert!(line.due(10 * MAX_RETRY_NS + FIRST_RETRY_NS));
        assert_eq!(line.stats().line_failures, 2);
    }
}
