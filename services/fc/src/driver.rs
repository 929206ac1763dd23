//! The output stage's loop: every millisecond (absolute time) take the newest `control/pwm`
//! and `rc/input` samples, let the watchdog pick the source, and send an S.BUS frame at the
//! configured rate, or at once when the source changes; publish `fc/output` for every frame
//! sent.

use crate::output::{self, frame, SbusPort, Written};
use crate::watchdog::{RcMap, Selection, Watchdog};
use quadpipe_shared::ipc::{self, Bus, IpcError, SeqTracker, Svc};
use quadpipe_shared::msg::{FcOutput, FcSource, PwmCommand, RcSample};
use quadpipe_shared::process::sched_fifo as try_sched_fifo;
use quadpipe_shared::process::RateLimit;
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns, stopping};
use quadpipe_shared::reconnect::{LineStats, Reconnect};
use quadpipe_shared::stderr_line;
use quadpipe_shared::{s_to_ns, Config};
use serialport::{SerialPort, TTYPort};
use std::fmt;
use std::sync::atomic::AtomicBool;

/// The watchdog's evaluation period.
pub const TICK_NS: u64 = 1_000_000;
/// Falling further behind than this restarts the tick grid instead of catching up in a burst.
const MAX_LAG_NS: u64 = 20 * TICK_NS;
/// Samples taken per topic per tick at most (topic buffers are smaller).
const MAX_DRAIN: usize = 64;
const LOG_INTERVAL_NS: u64 = 1_000_000_000;

#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// S.BUS channels of thrust, roll, pitch, yaw.
    pub sbus_channels: [usize; 4],
    pub frame_period_ns: u64,
    pub pwm_watchdog_ns: u64,
    pub rc_timeout_ns: u64,
    pub rc_map: RcMap,
    /// SCHED_FIFO priority of the loop thread: the control loop's (`control_loop.priority`),
    /// since the stage that takes over from a dead controller must be as punctual as it.
    pub fifo_priority: Option<i32>,
}

impl Settings {
    pub fn from_config(cfg: &Config) -> Self {
        Settings {
            sbus_channels: cfg.fc.channels,
            frame_period_ns: s_to_ns(1.0 / cfg.fc.rate_hz).max(TICK_NS),
            pwm_watchdog_ns: s_to_ns(cfg.failsafe.pwm_watchdog_s),
            rc_timeout_ns: s_to_ns(cfg.failsafe.rc_timeout_s),
            rc_map: RcMap::from_config(&cfg.rc),
            fifo_priority: Some(cfg.control_loop.priority),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("cannot open S.BUS port {path}: {source}")]
    Open { path: String, source: serialport::Error },
    #[error("{0}")]
    DeviceMissing(#[from] quadpipe_shared::device_wait::DeviceWaitError),
    #[error("{0}")]
    Ipc(#[from] IpcError),
}

/// Counts since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stats {
    pub frames_sent: u64,
    /// Frames sent per [`FcSource`]: control, RC passthrough, neutral.
    pub frames_by_source: [u64; 3],
    pub source_changes: u64,
    /// Frames not sent because the port stayed busy until the next one was due (a busy port
    /// is retried every tick, and a frame that goes out late is not dropped).
    pub frames_dropped: u64,
    /// Writes that failed: each took the line down until it was reopened.
    pub write_errors: u64,
    /// Frames not sent because the line was down.
    pub frames_without_line: u64,
    /// Failures of the serial line and its reopens.
    pub line: LineStats,
    pub publish_errors: u64,
    pub pwm_received: u64,
    /// `control/pwm` samples that never arrived (gaps in control's sequence): overwritten in
    /// the subscriber's buffer while this loop was not running.
    pub pwm_lost: u64,
    pub rc_received: u64,
    /// Samples stamped in the future or older than the one held.
    pub samples_ignored: u64,
    /// Ticks that came so late the grid was restarted.
    pub late_ticks: u64,
    /// The longest time between two ticks: above `control/pwm`'s buffer (16 periods of
    /// control) this loop did not keep up, and PWM samples may be lost.
    pub longest_tick_gap_ns: u64,
}

struct Ports {
    pwm: iceoryx2::port::subscriber::Subscriber<Svc, PwmCommand, ()>,
    rc: iceoryx2::port::subscriber::Subscriber<Svc, RcSample, ()>,
    output: iceoryx2::port::publisher::Publisher<Svc, FcOutput, ()>,
}

pub struct FcDriver {
    /// `None` while the line is down and being reopened.
    port: Option<SbusPort>,
    line: Reconnect,
    ports: Ports,
    settings: Settings,
    watchdog: Watchdog,
    /// The source the watchdog picked last (logged on change).
    selected: Option<FcSource>,
    pwm_seq: SeqTracker,
    last_tick_ns: Option<u64>,
    /// The source of the last frame actually sent (a change is sent at once).
    sent: Option<FcSource>,
    next_frame_ns: u64,
    seq: u64,
    stats: Stats,
    publish_log: RateLimit,
}

impl FcDriver {
    /// Takes the opened port and creates the ports on the bus: after this the output stage is
    /// serving (the binary prints READY). A line that fails later is reopened under the
    /// port's path (see [`quadpipe_shared::reconnect`]); meanwhile no frame goes out, which a
    /// flight controller takes as the loss of its receiver.
    pub fn new(settings: &Settings, port: TTYPort, bus: &Bus) -> Result<Self, DriverError> {
        let path = port.name().unwrap_or_default();
        Ok(FcDriver {
            port: Some(SbusPort::new(port)),
            line: Reconnect::new("quadpipe-fc", path),
            ports: Ports {
                pwm: bus.subscriber(&ipc::PWM)?,
                rc: bus.subscriber(&ipc::RC)?,
                output: bus.publisher(&ipc::FC_OUTPUT)?,
            },
            settings: settings.clone(),
            watchdog: Watchdog::new(settings.pwm_watchdog_ns, settings.rc_timeout_ns, settings.rc_map),
            selected: None,
            pwm_seq: SeqTracker::default(),
            last_tick_ns: None,
            sent: None,
            next_frame_ns: 0,
            seq: 0,
            stats: Stats::default(),
            publish_log: RateLimit::new(LOG_INTERVAL_NS),
        })
    }

    pub fn stats(&self) -> Stats {
        Stats {
            samples_ignored: self.watchdog.ignored(),
            pwm_lost: self.pwm_seq.lost(),
            line: self.line.stats(),
            ..self.stats
        }
    }

    /// Serves until `stop` is set, one [`FcDriver::tick`] per millisecond; returns the counts.
    /// Asks for SCHED_FIFO for the calling thread first.
    pub fn run(&mut self, stop: &AtomicBool) -> Stats {
        if let Some(priority) = self.settings.fifo_priority {
            if let Err(e) = try_sched_fifo(priority) {
                stderr_line!(
                    "quadpipe-fc: SCHED_FIFO priority {priority} not permitted ({e}); the watchdog may react late on a busy machine — run as root or grant CAP_SYS_NICE"
                );
            }
        }
        let mut next = monotonic_ns();
        let mut watchdog = quadpipe_shared::process::WatchdogFeeder::from_env();
        while !stopping(stop) {
            self.tick();
            next += TICK_NS;
            let now = monotonic_ns();
            watchdog.feed(now);
            if now > next + MAX_LAG_NS {
                self.stats.late_ticks += 1;
                next = now;
            }
            sleep_until_ns(next);
        }
        self.stats()
    }

    /// Takes the waiting samples, evaluates the watchdog, sends a frame if one is due.
    pub fn tick(&mut self) {
        let started_ns = monotonic_ns();
        if let Some(last) = self.last_tick_ns.replace(started_ns) {
            self.stats.longest_tick_gap_ns = self.stats.longest_tick_gap_ns.max(started_ns.saturating_sub(last));
        }
        self.take_samples();
        // Read after draining: every sample taken was stamped before this.
        let now_ns = monotonic_ns();
        let selection = self.watchdog.select(now_ns);
        if self.selected != Some(selection.source) {
            self.stats.source_changes += u64::from(self.selected.is_some());
            log_change(now_ns, self.selected, &selection);
            self.selected = Some(selection.source);
        }
        let changed = self.sent != Some(selection.source);
        if changed || now_ns >= self.next_frame_ns {
            self.send(now_ns, &selection, changed);
        }
    }

    fn take_samples(&mut self) {
        for _ in 0..MAX_DRAIN {
            let Ok(Some(sample)) = self.ports.pwm.receive() else {
                break;
            };
            self.stats.pwm_received += 1;
            self.pwm_seq.note(sample.origin(), sample.payload().seq);
            self.watchdog.take_pwm(monotonic_ns(), sample.payload());
        }
        for _ in 0..MAX_DRAIN {
            let Ok(Some(sample)) = self.ports.rc.receive() else {
                break;
            };
            self.stats.rc_received += 1;
            self.watchdog.take_rc(monotonic_ns(), sample.payload());
        }
    }

    fn send(&mut self, now_ns: u64, selection: &Selection, off_schedule: bool) {
        if self.port.is_none() {
            self.port = self.line.reopen(now_ns, output::open).map(SbusPort::new);
        }
        let Some(port) = self.port.as_mut() else {
            // Counted once per frame period, as if sent: the next reopen is tried at the next.
            self.stats.frames_without_line += 1;
            self.sent = Some(selection.source);
            self.next_frame_ns = next_on_grid(self.next_frame_ns, self.settings.frame_period_ns, now_ns);
            return;
        };
        let failsafe = selection.source == FcSource::Neutral;
        let bytes = frame(&selection.sticks, &self.settings.sbus_channels, failsafe);
        match port.write_frame(&bytes) {
            Ok(Written::Sent) => {}
            Ok(Written::Dropped) => {
                // Left due, so that the next tick tries again; dropped once its successor is due.
                let period_ns = self.settings.frame_period_ns;
                if now_ns >= self.next_frame_ns.saturating_add(period_ns) {
                    self.stats.frames_dropped += 1;
                    self.next_frame_ns = last_on_grid(self.next_frame_ns, period_ns, now_ns);
                }
                return;
            }
            Err(e) => {
                self.stats.write_errors += 1;
                self.port = None;
                self.line.failed(now_ns, &e);
                return;
            }
        }
        let sent_ns = monotonic_ns();
        self.sent = Some(selection.source);
        if !off_schedule || now_ns >= self.next_frame_ns {
            self.next_frame_ns = next_on_grid(self.next_frame_ns, self.settings.frame_period_ns, now_ns);
        }
        self.stats.frames_sent += 1;
        if let Some(n) = self.stats.frames_by_source.get_mut(selection.source as usize) {
            *n += 1;
        }
        self.publish(sent_ns, selection);
    }

    fn publish(&mut self, sent_ns: u64, selection: &Selection) {
        let [thrust_us, roll_us, pitch_us, yaw_us] = selection.sticks;
        let sample = FcOutput {
            stamp_ns: sent_ns,
            seq: self.seq + 1,
            pwm_seq: selection.pwm_seq,
            pwm_age_ns: selection.pwm_age_ns,
            thrust_us,
            roll_us,
            pitch_us,
            yaw_us,
            source: selection.source as u8,
            _pad: [0; 7],
        };
        match ipc::publish(&self.ports.output, &sample) {
            Ok(_) => self.seq += 1,
            Err(e) => {
                self.stats.publish_errors += 1;
                if let Some(held) = self.publish_log.allow(sent_ns) {
                    stderr_line!("quadpipe-fc: publishing fc/output failed: {e} ({held} more not shown)");
                }
            }
        }
    }
}

/// The next frame time on the `period` grid after `now_ns`; a grid left behind (a first
/// frame, a stall) restarts at `now_ns`.
fn next_on_grid(due_ns: u64, period_ns: u64, now_ns: u64) -> u64 {
    let next = due_ns.saturating_add(period_ns);
    if next <= now_ns {
        now_ns.saturating_add(period_ns)
    } else {
        next
    }
}

/// The latest frame time on the `period` grid at or before `now_ns` (`due_ns` itself when
/// that is not yet past).
fn last_on_grid(due_ns: u64, period_ns: u64, now_ns: u64) -> u64 {
    let periods = now_ns.saturating_sub(due_ns) / period_ns.max(1);
    due_ns.saturating_add(periods.saturating_mul(period_ns))
}

fn log_change(now_ns: u64, from: Option<FcSource>, to: &Selection) {
    let from = from.map_or("start", FcSource::name);
    stderr_line!(
        "quadpipe-fc: at {}.{:06} ms: output source {from} -> {} (PWM age {}, RC age {})",
        now_ns / 1_000_000,
        now_ns % 1_000_000,
        to.source.name(),
        Age(to.pwm_age_ns),
        Age(to.rc_age_ns),
    );
}

/// A sample age for the log, without allocating.
struct Age(u64);

impl fmt::Display for Age {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0 == u64::MAX {
            f.write_str("none yet")
        } else {
            write!(f, "{:.3} ms", self.0 as f64 / 1e6)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_grid_advances_by_the_period_and_restarts_after_a_stall() {
        assert_eq!(next_on_grid(100, 10, 101), 110);
        assert_eq!(next_on_grid(100, 10, 100), 110);
        assert_eq!(next_on_grid(100, 10, 125), 135);
        assert_eq!(next_on_grid(0, 10, 5_000), 5_010);
    }

    #[test]
    fn the_last_grid_time_is_the_due_one_or_the_latest_passed() {
        assert_eq!(last_on_grid(100, 10, 95), 100);
        assert_eq!(last_on_grid(100, 10, 109), 100);
        assert_eq!(last_on_grid(100, 10, 110), 110);
        assert_eq!(last_on_grid(100, 10, 137), 130);
    }
}
