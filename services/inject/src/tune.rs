//! `tune-bad`: tune commands no controller may accept, then control's acknowledgements read
//! back from `control/telemetry`.

use crate::context::RunContext;
use crate::error::InjectError;
use crate::report::{InjectReport, TuneAck};
use crate::schedule::{wait_until, Schedule};
use crate::seq;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use quadpipe_shared::fault_samples::bad_tune_command;
pub use quadpipe_shared::fault_samples::BadTune;
use quadpipe_shared::ipc::{self, Bus, Svc};
use quadpipe_shared::msg::{PidAxis, Telemetry, TuneCommand, TuneResult};
use quadpipe_shared::process::{monotonic_ns, stopping};

/// How long after the last command the injector waits for its acknowledgements.
pub const ACK_TIMEOUT_NS: u64 = 500_000_000;
/// Telemetry samples taken per poll at most.
const MAX_RECEIVE: usize = 1024;

/// Command k: the three bad kinds in turn, each on every axis (thrust first), cycling.
pub fn bad_tune(k: u64) -> (PidAxis, BadTune) {
    let kind = BadTune::ALL[(k % 3) as usize];
    let axis = PidAxis::ALL[((k / 3) % 4) as usize];
    (axis, kind)
}

pub fn tune_result_name(code: u8) -> &'static str {
    match TuneResult::from_u8(code) {
        Some(TuneResult::None) => "none",
        Some(TuneResult::Applied) => "applied",
        Some(TuneResult::RejectedAxis) => "rejected_axis",
        Some(TuneResult::RejectedNotFinite) => "rejected_not_finite",
        Some(TuneResult::RejectedOutOfBounds) => "rejected_out_of_bounds",
        Some(TuneResult::RejectedMinAboveMax) => "rejected_min_above_max",
        None => "unknown",
    }
}

fn is_rejection(code: u8) -> bool {
    matches!(
        TuneResult::from_u8(code),
        Some(
            TuneResult::RejectedAxis
                | TuneResult::RejectedNotFinite
                | TuneResult::RejectedOutOfBounds
                | TuneResult::RejectedMinAboveMax
        )
    )
}

pub(crate) struct TunePorts {
    publisher: Publisher<Svc, TuneCommand, ()>,
    telemetry: Subscriber<Svc, Telemetry, ()>,
}

impl TunePorts {
    pub fn open(bus: &Bus) -> Result<Self, InjectError> {
        Ok(Self { publisher: bus.publisher(&ipc::TUNE)?, telemetry: bus.subscriber(&ipc::TELEMETRY)? })
    }
}

/// One command sent and its acknowledgement, once seen.
struct Sent {
    request_id: u64,
    axis: PidAxis,
    kind: BadTune,
    result: Option<u8>,
}

fn take_acks(telemetry: &Subscriber<Svc, Telemetry, ()>, sent: &mut [Sent]) {
    for _ in 0..MAX_RECEIVE {
        let Ok(Some(sample)) = telemetry.receive() else { break };
        let (id, code) = (sample.payload().tune_request_id, sample.payload().tune_result);
        if let Some(s) = sent.iter_mut().find(|s| s.request_id == id && s.result.is_none()) {
            s.result = Some(code);
        }
    }
}

pub(crate) fn run(ports: &mut TunePorts, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    let mut report = ctx.report();
    let count = ctx.injection.sample_count();
    let mut sent: Vec<Sent> = Vec::with_capacity(count.min(1 << 16) as usize);
    let telemetry = &ports.telemetry;
    if !wait_until(ctx.start_ns, ctx.stop, &mut || take_acks(telemetry, &mut [])) {
        report.stopped = true;
        return Ok(report);
    }
    let mut schedule = Schedule::new(monotonic_ns(), ctx.injection.rate().unwrap_or(1.0), count);
    let seq_base = seq::next_base();
    while let Some(k) = schedule.next_slot(ctx.stop, &mut || take_acks(telemetry, &mut sent)) {
        let (axis, kind) = bad_tune(k);
        let now = monotonic_ns();
        let command = bad_tune_command(axis, kind, seq_base + report.published, now);
        ipc::publish(&ports.publisher, &command)?;
        report.note_published(now, command.seq);
        sent.push(Sent { request_id: command.request_id, axis, kind, result: None });
    }
    report.skipped = schedule.skipped;
    report.stopped = stopping(ctx.stop) && report.published + report.skipped < count;
    // Wait for the acknowledgements (control shows each in its telemetry within a cycle).
    let deadline = monotonic_ns() + ACK_TIMEOUT_NS;
    while sent.iter().any(|s| s.result.is_none()) && monotonic_ns() < deadline {
        take_acks(telemetry, &mut sent);
        if !wait_until((monotonic_ns() + 1_000_000).min(deadline), ctx.stop, &mut || {}) {
            break;
        }
    }
    take_acks(telemetry, &mut sent);
    for s in &sent {
        let Some(code) = s.result else {
            report.tune_unacknowledged += 1;
            continue;
        };
        let rejected = is_rejection(code);
        if !rejected {
            report.problems.push(format!(
                "tune request {} ({} on {}) was not rejected: {}",
                s.request_id,
                s.kind.name(),
                s.axis.name(),
                tune_result_name(code)
            ));
        }
        report.tune_acks.push(TuneAck {
            request_id: s.request_id,
            axis: s.axis.name().to_string(),
            sent: s.kind.name().to_string(),
            code,
            result: tune_result_name(code).to_string(),
            rejected,
        });
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twelve_commands_cover_every_bad_kind_on_every_axis() {
        let mut seen: Vec<(PidAxis, BadTune)> = (0..12).map(bad_tune).collect();
        seen.dedup();
        assert_eq!(seen.len(), 12);
        for axis in PidAxis::ALL {
            for kind in BadTune::ALL {
                assert!(seen.contains(&(axis, kind)), "{axis:?} {kind:?}");
            }
        }
    }
}
