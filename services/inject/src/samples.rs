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
use quadpipe_shared::ipc::{self, Bus, Svc, Topic};
use quadpipe_shared::msg::{Body, PoseSample, RcMode, RcSample, ServoStatus, Stamped};
use quadpipe_shared::process::{monotonic_ns, stopping};
use std::fmt::Debug;

/// How far `pose-jump` moves the quad, metres along world x.
pub const JUMP_M: f64 = 0.5;
/// How old `pose-stale` stamps are.
pub const STALE_AGE_NS: u64 = 1_000_000_000;
/// XL-320 hardware error bit `servo-error` sets: overload.
pub const OVERLOAD_ERROR_BIT: u8 = 0x01;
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

fn fresh_pose(mut s: PoseSample, seq: u64, now: u64) -> PoseSample {
    s.stamp_ns = now;
    s.seq = seq;
    s
}

fn nan_pose(base: PoseSample, seq: u64, now: u64) -> PoseSample {
    let mut s = fresh_pose(base, seq, now);
    s.body_mut(Body::Quad).position_m = [f64::NAN; 3];
    s
}

pub(crate) fn run_pose(ports: &mut CopyPorts<PoseSample>, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    match ctx.injection.fault {
        Fault::PoseNan | Fault::PoseFlood => {
            run_copies(ports, ctx, Base::Newest, &mut |_, b, seq, now| nan_pose(b, seq, now))
        }
        Fault::PoseJump => run_copies(ports, ctx, Base::Phased(JUMP_PHASE_NS), &mut |_, b, seq, now| {
            let mut s = fresh_pose(b, seq, now);
            s.body_mut(Body::Quad).position_m[0] += JUMP_M;
            s
        }),
        Fault::PoseStale => run_copies(ports, ctx, Base::Newest, &mut |_, b, seq, now| {
            fresh_pose(b, seq, now.saturating_sub(STALE_AGE_NS))
        }),
        _ => run_copies(ports, ctx, Base::Settled(FROZEN_HOLD_NS), &mut |_, b, _, _| b),
    }
}

/// The mode `rc-glitch` sends in sample k: the opposite of the real switch, then the real
/// one, alternating, so the switch never holds a position for two samples.
pub fn glitch_mode(k: u64, real_mode: u8) -> u8 {
    let opposite = if real_mode == RcMode::Auto as u8 { RcMode::Manual } else { RcMode::Auto };
    if k % 2 == 0 {
        opposite as u8
    } else {
        (opposite as u8) ^ 1
    }
}

pub(crate) fn run_rc(ports: &mut CopyPorts<RcSample>, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    run_copies(ports, ctx, Base::Newest, &mut |k, mut s: RcSample, seq, now| {
        s.stamp_ns = now;
        s.seq = seq;
        s.mode = glitch_mode(k, s.mode);
        s
    })
}

pub(crate) fn run_servo(ports: &mut CopyPorts<ServoStatus>, ctx: &RunContext) -> Result<InjectReport, InjectError> {
    let servo = ctx.injection.param as usize;
    run_copies(ports, ctx, Base::Newest, &mut |_, mut s: ServoStatus, seq, now| {
        s.stamp_ns = now;
        s.seq = seq;
        if let Some(state) = s.servos.get_mut(servo) {
            state.hardware_error |= OVERLOAD_ERROR_BIT;
        }
        s
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glitch_mode_alternates_starting_opposite_the_real_switch() {
        let auto = RcMode::Auto as u8;
        let manual = RcMode::Manual as u8;
        let from_auto: Vec<u8> = (0..4).map(|k| glitch_mode(k, auto)).collect();
        assert_eq!(from_auto, [manual, auto, manual, auto]);
        let from_manual: Vec<u8> = (0..4).map(|k| glitch_mode(k, manual)).collect();
        assert_eq!(from_manual, [auto, manual, auto, manual]);
    }
}
