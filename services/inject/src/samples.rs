//! Sample faults: copies of the real publisher's newest sample, altered, published beside it
//! on the same service at a fixed rate.

use crate::context::RunContext;
use crate::error::InjectError;
use crate::fault::Fault;
use crate::latest::RealSamples;
use crate::report::InjectReport;
use crate::schedule::{wait_until, Schedule};
use crate::seq;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::ZeroCopySend;
use quadpipe_shared::fault_samples::{
    frozen_pose, glitch_mode, glitched_rc, jumped_pose, nan_pose, servo_error_status, stale_pose,
};
pub use quadpipe_shared::fault_samples::{OVERLOAD_ERROR_BIT, STALE_AGE_NS};
use quadpipe_shared::ipc::{self, Bus, Svc, Topic};
use quadpipe_shared::msg::{PoseSample, RcSample, ServoStatus, Stamped};
use quadpipe_shared::process::{monotonic_ns, stopping};
use std::fmt::Debug;

/// `pose-frozen` repeats a real sample only once it has been out this long, so a reader
/// draining every control cycle has taken the original first and sees the copy as a repeat.
pub const FROZEN_HOLD_NS: u64 = 2_000_000;
/// `pose-jump` starts this long after a real sample arrives, mid-way to the next one, so no
/// newer real sample can reach a reader before the jump does (a reader that took a newer
/// real sample first would see the jump as out of date, not as a jump).
pub const JUMP_PHASE_NS: u64 = 2_000_000;

/// A publisher on a service and a subscriber tracking its real publisher.
pub(crate) struct CopyPorts<T: ZeroCopySend + Debug + Copy + Stamped + 'static> {
    publisher: Publisher<Svc, T, ()>,
    real: RealSamples<T>,
}

impl<T: ZeroCopySend + Debug + Copy + Stamped + 'static> CopyPorts<T> {
    pub fn open(bus: &Bus, topic: &Topic<T>) -> Result<Self, InjectError> {
        let publisher = bus.publisher(topic)?;
        let subscriber = bus.subscriber(topic)?;
        let own = publisher.id();
        Ok(Self { publisher, real: RealSamples::new(subscriber, own) })
    }
}

/// Which real sample a copy starts from, and when the first copy goes out.
#[derive(Debug, Clone, Copy)]
enum Base {
    /// The newest; start at once.
    Newest,
    /// The newest one held for the given time (see [`FROZEN_HOLD_NS`]).
    Settled(u64),
    /// The newest; start this long after the next real sample arrives (see [`JUMP_PHASE_NS`]).
    Phased(u64),
}

/// Builds injected sample k from the real `base`, with the injection's `seq` and `now`.
type Alter<'f, T> = &'f mut dyn FnMut(u64, T, u64, u64) -> T;

fn run_copies<T: ZeroCopySend + Debug + Copy + Stamped + 'static>(
    ports: &mut CopyPorts<T>,
    ctx: &RunContext,
    base: Base,
    alter: Alter<T>,
) -> Result<InjectReport, InjectError> {
    let mut report = ctx.report();
    let real = &mut ports.real;
    if !wait_until(ctx.start_ns, ctx.stop, &mut || real.refresh()) {
        report.stopped = true;
        return Ok(report);
    }
    let service = ctx.injection.fault.service();
    if !real.wait_first(ctx.stop, service, ctx.instance)? {
        report.stopped = true;
        return Ok(report);
    }
    let first_due = match base {
        Base::Newest => Some(0),
        Base::Settled(hold) => real.newest_received_ns().map(|r| r + hold),
        Base::Phased(phase) => match real.wait_next(ctx.stop, service, ctx.instance)? {
            true => real.newest_received_ns().map(|r| r + phase),
            false => None,
        },
    };
    if !first_due.is_some_and(|due| wait_until(due, ctx.stop, &mut || real.refresh())) {
        report.stopped = true;
        return Ok(report);
    }
    let rate = ctx.injection.rate().unwrap_or(1.0);
    let count = ctx.injection.sample_count();
    let mut schedule = Schedule::new(monotonic_ns(), rate, count);
    let seq_base = seq::next_base();
    while let Some(k) = schedule.next_slot(ctx.stop, &mut || real.refresh()) {
        real.refresh();
        let now = monotonic_ns();
        let source = match base {
            Base::Newest | Base::Phased(_) => real.newest(),
            Base::Settled(hold) => real.settled(now, hold),
        };
        let Some(source) = source else { break };
        // Seq numbers follow what was sent, not the slots: a skipped slot is not a lost sample.
        let sample = alter(k, source, seq_base + report.published, now);
        ipc::publish(&ports.publisher, &sample)?;
        report.note_published(now, sample.seq());
    }
    report.skipped = schedule.skipped;
    report.stopped = stopping(ctx.stop) && report.published + report.skipped < count;
    Ok(report)
}

pub(crate) fn run_pose(ports: &mut CopyPorts<PoseSample>, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    match ctx.injection.fault {
        Fault::PoseNan | Fault::PoseFlood => {
            run_copies(ports, ctx, Base::Newest, &mut |_, b, seq, now| nan_pose(&b, seq, now))
        }
        Fault::PoseJump => {
            let failsafe = ctx.injection.failsafe_limits()?;
            run_copies(ports, ctx, Base::Phased(JUMP_PHASE_NS), &mut |_, b, seq, now| {
                jumped_pose(&b, &failsafe, seq, now)
            })
        }
        Fault::PoseStale => run_copies(ports, ctx, Base::Newest, &mut |_, b, seq, now| stale_pose(&b, seq, now)),
        _ => run_copies(ports, ctx, Base::Settled(FROZEN_HOLD_NS), &mut |_, b, _, _| frozen_pose(&b)),
    }
}

pub(crate) fn run_rc(ports: &mut CopyPorts<RcSample>, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    run_copies(ports, ctx, Base::Newest, &mut |k, s: RcSample, seq, now| {
        glitched_rc(&s, glitch_mode(k, s.mode), seq, now)
    })
}

pub(crate) fn run_servo(ports: &mut CopyPorts<ServoStatus>, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    let servo = ctx.injection.param as usize;
    run_copies(ports, ctx, Base::Newest, &mut |_, s: ServoStatus, seq, now| servo_error_status(&s, servo, seq, now))
}
