//! The driver's loop: `control/servo_goal` in, one [`Driver::cycle`] on the bus,
//! `servo/status` out, at the configured rate on an absolute schedule.

use crate::bus::ServoBus;
use crate::driver::{Driver, DriverCounters};
use crate::error::{BusError, OnPort};
use crate::log::{CountersLine, StderrLog};
use crate::port::Port;
use iceoryx2::port::subscriber::Subscriber;
use quadpipe_shared::config::ServoConfig;
use quadpipe_shared::ipc::{self, IpcError, Svc};
use quadpipe_shared::msg::{ServoGoal, ServoStatus};
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns, stopping};
use quadpipe_shared::reconnect::{LineStats, Reconnect};
use quadpipe_shared::stderr_line;
use std::fmt;
use std::sync::atomic::AtomicBool;

/// The iceoryx2 node name of the servo driver.
pub const NODE_NAME: &str = "servo";
/// Samples taken from the goal subscriber per cycle at most (its buffer holds 16).
const MAX_GOALS_PER_CYCLE: usize = 64;
/// The share of each period the bus may use; the rest is slack for the publish and the wake-up.
const BUS_SHARE_PERCENT: u64 = 95;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("{0}")]
    Ipc(#[from] IpcError),
    #[error("{0}")]
    Line(String),
}

/// What a run did, for the last log line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeSummary {
    pub driver: DriverCounters,
    pub published: u64,
    pub publish_errors: u64,
    pub overruns: u64,
    pub line: LineStats,
}

impl fmt::Display for ServeSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} cycles, {} status samples published ({} failed), {} overruns, {} goals taken, line reopened {} times",
            self.driver.cycles,
            self.published,
            self.publish_errors,
            self.overruns,
            self.driver.goals_taken,
            self.line.reopened
        )
    }
}

/// Serves the bus until `stop` is set: opens the instance's IPC, pings the servos and enables
/// torque, calls `ready`, then cycles at `cfg.rate_hz`. A line that fails is reopened under its
/// name (see [`quadpipe_shared::reconnect`]); meanwhile every servo is published as not
/// responding. Torque is left as it is on the way out.
pub fn serve<P: Port>(
    bus: &mut ServoBus<P>,
    cfg: &ServoConfig,
    instance: &str,
    stop: &AtomicBool,
    ready: impl FnOnce(),
) -> Result<ServeSummary, ServeError> {
    let node = ipc::Bus::open(instance, NODE_NAME)?;
    let publisher = node.publisher(&ipc::SERVO_STATUS)?;
    let goals = node.subscriber(&ipc::SERVO_GOAL)?;
    let mut log = StderrLog::new(bus.port_name(), monotonic_ns());
    let mut driver = Driver::new(cfg);
    let mut line = Reconnect::new("quadpipe-servo", bus.port_name());
    driver.start(bus, &mut |e| log.event(&e)).map_err(|e| line_error(bus, &e))?;
    ready();

    let period_ns = (1e9 / cfg.rate_hz).round().max(1.0) as u64;
    let bus_ns = period_ns / 100 * BUS_SHARE_PERCENT;
    let mut summary = ServeSummary::default();
    let mut status = ServoStatus::default();
    let mut next_ns = monotonic_ns();
    let mut watchdog = quadpipe_shared::process::WatchdogFeeder::from_env();
    while !stopping(stop) {
        watchdog.feed(monotonic_ns());
        let goal = newest(&goals);
        status.servos = driver.cycle(bus, goal.as_ref(), next_ns + bus_ns, &mut |e| log.event(&e));
        if !driver.line_up() {
            let now = monotonic_ns();
            line.failed(now, &"no servo can be reached through it");
            if line.reopen(now, |_| bus.reopen()).is_some() {
                driver.line_reopened();
            }
        }
        status.seq += 1;
        status.stamp_ns = monotonic_ns();
        match ipc::publish(&publisher, &status) {
            Ok(_) => summary.published += 1,
            Err(e) => {
                if summary.publish_errors == 0 {
                    stderr_line!("quadpipe-servo: cannot publish servo/status: {e}");
                }
                summary.publish_errors += 1;
            }
        }
        let now = monotonic_ns();
        log.counters(
            now,
            &CountersLine {
                driver: driver.counters(),
                bus: bus.stats(),
                decoder: bus.decoder_stats(),
                published: summary.published,
                overruns: summary.overruns,
                states: driver.states(),
            },
        );
        next_ns += period_ns;
        if now > next_ns {
            summary.overruns += 1;
            // More than a period behind: start afresh rather than run a burst of late cycles.
            if now - next_ns > period_ns {
                next_ns = now;
            }
        }
        sleep_until_ns(next_ns);
    }
    summary.driver = driver.counters();
    summary.line = line.stats();
    Ok(summary)
}

/// The newest goal sample waiting, if any (older ones are dropped).
fn newest(subscriber: &Subscriber<Svc, ServoGoal, ()>) -> Option<ServoGoal> {
    let mut newest = None;
    for _ in 0..MAX_GOALS_PER_CYCLE {
        match subscriber.receive() {
            Ok(Some(sample)) => newest = Some(*sample.payload()),
            Ok(None) | Err(_) => break,
        }
    }
    newest
}

fn line_error<P: Port>(bus: &ServoBus<P>, error: &BusError) -> ServeError {
    ServeError::Line(OnPort { error, port: bus.port_name() }.to_string())
}
