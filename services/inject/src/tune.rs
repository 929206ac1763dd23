//! `tune-bad`: tune commands no controller may accept, then control's answer to each read back
//! from `control/tune_result`.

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
use quadpipe_shared::msg::{PidAxis, TuneAnswer, TuneCommand, TuneResult};
use quadpipe_shared::pipeline::MAX_TUNES_PER_CYCLE;
use quadpipe_shared::process::{monotonic_ns, stopping};

/// How long after the last command the injector waits for its acknowledgements.
pub const ACK_TIMEOUT_NS: u64 = 500_000_000;
/// Answers taken per poll at most.
const MAX_RECEIVE: usize = 1024;
/// Commands awaiting their answer at most (the newest): control answers within a cycle or two,
/// so at any rate this covers the commands it can still answer; an older one still unanswered
/// when its slot is needed is counted unacknowledged.
const PENDING: usize = 1 << 16;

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
        Some(TuneResult::RejectedRangeExcludesBase) => "rejected_range_excludes_base",
        Some(TuneResult::DroppedOverflow) => "dropped_overflow",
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
                | TuneResult::RejectedRangeExcludesBase
        )
    )
}

pub(crate) struct TunePorts {
    publisher: Publisher<Svc, TuneCommand, ()>,
    answers: Subscriber<Svc, TuneAnswer, ()>,
}

impl TunePorts {
    /// Subscribes to the answers before any command goes.
    pub fn open(bus: &Bus) -> Result<Self, InjectError> {
        Ok(Self { answers: bus.subscriber(&ipc::TUNE_RESULT)?, publisher: bus.publisher(&ipc::TUNE)? })
    }
}

/// One command sent, awaiting its answer.
#[derive(Debug, Clone, Copy)]
struct Sent {
    request_id: u64,
    axis: PidAxis,
    kind: BadTune,
}

/// The commands awaiting an answer, by request id (consecutive, from the first sent) in a ring
/// of the newest [`PENDING`], and what the answers said.
struct Acks {
    pending: Vec<Option<Sent>>,
    awaiting: usize,
    unacknowledged: u64,
    acks: Vec<TuneAck>,
    problems: Vec<String>,
}

impl Acks {
    fn new(count: u64) -> Self {
        let slots = count.clamp(1, PENDING as u64) as usize;
        Self { pending: vec![None; slots], awaiting: 0, unacknowledged: 0, acks: Vec::new(), problems: Vec::new() }
    }

    fn slot(&self, request_id: u64) -> usize {
        (request_id % self.pending.len() as u64) as usize
    }

    fn sent(&mut self, sent: Sent) {
        let slot = self.slot(sent.request_id);
        if self.pending[slot].replace(sent).is_some() {
            self.unacknowledged += 1;
        } else {
            self.awaiting += 1;
        }
    }

    /// Takes the answers waiting; those to other requesters' commands are passed over.
    fn take(&mut self, answers: &Subscriber<Svc, TuneAnswer, ()>) {
        for _ in 0..MAX_RECEIVE {
            let Ok(Some(sample)) = answers.receive() else { break };
            let answer = *sample.payload();
            let slot = self.slot(answer.request_id);
            let Some(sent) = self.pending[slot].take_if(|s| s.request_id == answer.request_id) else { continue };
            self.awaiting -= 1;
            self.answered(&sent, &answer);
        }
    }

    fn answered(&mut self, s: &Sent, answer: &TuneAnswer) {
        let code = answer.result;
        let rejected = is_rejection(code);
        if !rejected {
            self.problems.push(format!(
                "tune request {} ({} on {}) was not rejected: {}",
                s.request_id,
                s.kind.name(),
                s.axis.name(),
                tune_result_name(code)
            ));
        }
        self.acks.push(TuneAck {
            request_id: s.request_id,
            axis: s.axis.name().to_string(),
            sent: s.kind.name().to_string(),
            code,
            result: tune_result_name(code).to_string(),
            rejected,
        });
    }

    /// Every command still awaiting its answer counts as unacknowledged.
    fn give_up(&mut self) {
        self.unacknowledged += self.awaiting as u64;
        self.awaiting = 0;
        self.pending.fill(None);
    }
}

pub(crate) fn run(ports: &mut TunePorts, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    let mut report = ctx.report();
    let count = ctx.injection.sample_count();
    let mut acks = Acks::new(count);
    let answers = &ports.answers;
    if !wait_until(ctx.start_ns, ctx.stop, &mut || acks.take(answers)) {
        report.stopped = true;
        return Ok(report);
    }
    let mut schedule = Schedule::new(monotonic_ns(), ctx.injection.rate().unwrap_or(1.0), count);
    let seq_base = seq::next_base();
    while let Some(k) = schedule.next_slot(ctx.stop, &mut || acks.take(answers)) {
        let (axis, kind) = bad_tune(k);
        let now = monotonic_ns();
        let command = bad_tune_command(axis, kind, seq_base + report.published, now);
        ipc::publish(&ports.publisher, &command)?;
        report.note_published(now, command.seq);
        acks.sent(Sent { request_id: command.request_id, axis, kind });
    }
    report.skipped = schedule.skipped;
    report.stopped = stopping(ctx.stop) && report.published + report.skipped < count;
    // Wait for the answers (control answers each command it takes within a cycle).
    let deadline = monotonic_ns() + ACK_TIMEOUT_NS;
    while acks.awaiting > 0 && monotonic_ns() < deadline {
        acks.take(answers);
        if !wait_until((monotonic_ns() + 1_000_000).min(deadline), ctx.stop, &mut || {}) {
            break;
        }
    }
    acks.take(answers);
    acks.give_up();
    report.tune_unacknowledged = acks.unacknowledged;
    report.tune_acks = acks.acks;
    report.problems.extend(acks.problems);
    if report.tune_unacknowledged > 0 {
        report.problems.push(format!(
            "{} of {} tune commands got no answer from control within {} s of the last (is control running? a \
             command beyond control's {MAX_TUNES_PER_CYCLE} a cycle is answered as dropped, not left unanswered)",
            report.tune_unacknowledged,
            report.published,
            ACK_TIMEOUT_NS as f64 * 1e-9
        ));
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
