//! The driver's stderr: one line per state change, and a counters line at most every 5 s.

use crate::bus::BusStats;
use crate::driver::{DriverCounters, DriverEvent, ALERT_DETAIL_UNKNOWN, SERVO_NAMES};
use crate::error::OnPort;
use quadpipe_shared::msg::{ServoState, SERVO_COUNT};
use quadpipe_shared::proto::dynamixel::DecoderStats;
use quadpipe_shared::proto::xl320::{HardwareError, MODEL_NUMBER};
use quadpipe_shared::stderr_line;
use std::fmt;

/// Shortest time between two counters lines.
pub const COUNTERS_EVERY_NS: u64 = 5_000_000_000;

const PREFIX: &str = "quadpipe-servo";

/// Writes [`DriverEvent`]s to stderr, naming the port they happened on.
pub struct StderrLog {
    port: String,
    next_counters_ns: u64,
}

impl StderrLog {
    pub fn new(port: &str, now_ns: u64) -> Self {
        Self { port: port.to_string(), next_counters_ns: now_ns.saturating_add(COUNTERS_EVERY_NS) }
    }

    pub fn event(&mut self, event: &DriverEvent<'_>) {
        stderr_line!("{PREFIX}: {}", Shown { event, port: &self.port });
    }

    /// Prints the counters line if one is due.
    pub fn counters(&mut self, now_ns: u64, line: &CountersLine<'_>) {
        if now_ns >= self.next_counters_ns {
            self.next_counters_ns = now_ns.saturating_add(COUNTERS_EVERY_NS);
            stderr_line!("{PREFIX}: {line}");
        }
    }
}

/// Everything the counters line shows.
pub struct CountersLine<'a> {
    pub driver: DriverCounters,
    pub bus: BusStats,
    pub decoder: DecoderStats,
    pub published: u64,
    pub overruns: u64,
    pub states: &'a [ServoState; SERVO_COUNT],
}

impl fmt::Display for CountersLine<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let d = &self.driver;
        let b = &self.bus;
        write!(
            f,
            "cycles={} overruns={} published={} goals={} goals_rejected={} responding=",
            d.cycles, self.overruns, self.published, d.goals_taken, d.goals_rejected
        )?;
        for s in self.states {
            write!(f, "{}", u8::from(s.responding != 0))?;
        }
        write!(
            f,
            " sent={} replies={} timeouts={} retries={} fallback_reads={} skipped_reads={} \
             lost={} back={} stale={} unrelated={} crc_errors={} garbage_bytes={} port_errors={}",
            b.sent,
            b.replies,
            b.timeouts,
            b.retries,
            d.fallback_reads,
            d.skipped_reads,
            d.lost,
            d.back,
            b.stale,
            b.unrelated,
            self.decoder.crc_errors,
            self.decoder.garbage_bytes,
            d.port_errors
        )
    }
}

/// "joint 2 (id 2)".
pub struct ServoName {
    pub servo: usize,
    pub id: u8,
}

impl fmt::Display for ServoName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = SERVO_NAMES.get(self.servo).copied().unwrap_or("servo");
        write!(f, "{name} (id {})", self.id)
    }
}

/// The named bits of a hardware error status: "overload, overheating".
pub struct HardwareBits(pub u8);

impl fmt::Display for HardwareBits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let e = HardwareError(self.0);
        let mut sep = "";
        for (set, name) in [
            (e.overload(), "overload"),
            (e.overheating(), "overheating"),
            (e.input_voltage(), "input voltage"),
            (e.unknown_bits() != 0, "unknown bits"),
        ] {
            if set {
                write!(f, "{sep}{name}")?;
                sep = ", ";
            }
        }
        Ok(())
    }
}

struct Shown<'a> {
    event: &'a DriverEvent<'a>,
    port: &'a str,
}

impl fmt::Display for Shown<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let port = self.port;
        match *self.event {
            DriverEvent::Found { servo, id, info } => {
                let name = ServoName { servo, id };
                if info.model_number == MODEL_NUMBER {
                    write!(f, "{name}: XL-320 (model {}), firmware {}", info.model_number, info.firmware)
                } else {
                    write!(
                        f,
                        "{name}: model {} is not an XL-320 ({MODEL_NUMBER}); driving it as one",
                        info.model_number
                    )
                }
            }
            DriverEvent::Lost { servo, id, tries, error } => {
                write!(f, "{} is not responding: {}", ServoName { servo, id }, OnPort { error, port })?;
                if !error.is_silence() {
                    write!(f, " ({tries} failed tr{} in a row)", if tries == 1 { "y" } else { "ies" })?;
                }
                write!(f, "; serving the others")
            }
            DriverEvent::Back { servo, id } => {
                write!(f, "{} answers again", ServoName { servo, id })
            }
            DriverEvent::HardwareError { servo, id, bits: 0 } => {
                write!(f, "{}: hardware error cleared", ServoName { servo, id })
            }
            DriverEvent::HardwareError { servo, id, bits: ALERT_DETAIL_UNKNOWN } => write!(
                f,
                "{} reports a hardware error whose status could not be read yet (published as {:#04x})",
                ServoName { servo, id },
                ALERT_DETAIL_UNKNOWN
            ),
            DriverEvent::HardwareError { servo, id, bits } => {
                write!(f, "{} reports hardware error {bits:#04x} ({})", ServoName { servo, id }, HardwareBits(bits))
            }
            DriverEvent::PortFailed { error } => {
                write!(f, "{}; every servo counts as not responding until the line works again", OnPort { error, port })
            }
            DriverEvent::PortBack => write!(f, "serial line {port} works again"),
            DriverEvent::GoalRejected { servo, goal } => write!(
                f,
                "refused a control/servo_goal sample: goal {goal} for {} is above 1023; \
                 keeping the last goals",
                SERVO_NAMES.get(servo).copied().unwrap_or("servo")
            ),
        }
    }
}
