//! The bad samples a fault injection sends, built once for the live injector and the lockstep campaign.
//!
//! Each builder takes the good sample it alters (and the limits it must break) and returns the
//! faulted copy with the seq and stamp it is given; when and how often to send is the caller's.

use crate::config::FailsafeConfig;
use crate::msg::{Body, PidAxis, PoseSample, RcMode, RcSample, ServoStatus, TuneCommand};

/// Every injected sample's seq is at least this (real publishers count from 0 or 1).
pub const INJECTED_SEQ_FLOOR: u64 = 1 << 60;
/// Seq numbers each injection owns, from its [`injected_seq_base`].
pub const SEQS_PER_INJECTION: u64 = 1 << 28;
/// How old `pose-stale` stamps are.
pub const STALE_AGE_NS: u64 = 1_000_000_000;
/// XL-320 hardware error bit `servo-error` sets: overload.
pub const OVERLOAD_ERROR_BIT: u8 = 0x01;
/// How fast `pose-flood` sends NaN poses, per second: ten per cycle of the 1 kHz control loop.
pub const FLOOD_RATE_HZ: u32 = 10_000;
/// The gain `tune-bad` sends as out of range: far above any profile's bound.
pub const HUGE_GAIN: f64 = 1e9;

/// True for a seq from an injector.
pub fn is_injected_seq(seq: u64) -> bool {
    seq >= INJECTED_SEQ_FLOOR
}

/// The first seq of injection number `injection` by process `process`: the floor, then 16 bits
/// of the process and 12 bits of the injection, so that concurrent injectors never share a seq.
pub fn injected_seq_base(process: u32, injection: u64) -> u64 {
    INJECTED_SEQ_FLOOR | (u64::from(process & 0xffff) << 40) | ((injection & 0xfff) * SEQS_PER_INJECTION)
}

/// How far `pose-jump` moves the quad: twice the pose gate's limit, so that it is a jump
/// whatever the limit is configured to.
pub fn pose_jump_m(failsafe: &FailsafeConfig) -> f64 {
    2.0 * failsafe.pose_max_jump_m
}

fn restamped(good: &PoseSample, seq: u64, stamp_ns: u64) -> PoseSample {
    PoseSample { seq, stamp_ns, ..*good }
}

/// `good` with the quad position NaN (`pose-nan`, `pose-flood`).
pub fn nan_pose(good: &PoseSample, seq: u64, stamp_ns: u64) -> PoseSample {
    let mut s = restamped(good, seq, stamp_ns);
    s.body_mut(Body::Quad).position_m = [f64::NAN; 3];
    s
}

/// `good` with the quad moved [`pose_jump_m`] along world x (`pose-jump`).
pub fn jumped_pose(good: &PoseSample, failsafe: &FailsafeConfig, seq: u64, stamp_ns: u64) -> PoseSample {
    let mut s = restamped(good, seq, stamp_ns);
    s.body_mut(Body::Quad).position_m[0] += pose_jump_m(failsafe);
    s
}

/// `good`, otherwise unchanged, stamped [`STALE_AGE_NS`] before `now_ns` (`pose-stale`).
pub fn stale_pose(good: &PoseSample, seq: u64, now_ns: u64) -> PoseSample {
    restamped(good, seq, now_ns.saturating_sub(STALE_AGE_NS))
}

/// A real pose sent again unchanged, same seq and stamp, as a stuck publisher would (`pose-frozen`).
pub fn frozen_pose(real: &PoseSample) -> PoseSample {
    *real
}

/// The other position of the mode switch.
pub fn opposite_mode(mode: u8) -> u8 {
    if mode == RcMode::Auto as u8 {
        RcMode::Manual as u8
    } else {
        RcMode::Auto as u8
    }
}

/// The mode `rc-glitch` sends in its sample k: the opposite of the real switch, then the real
/// one, alternating, so that the switch never holds a position for two samples.
pub fn glitch_mode(k: u64, real_mode: u8) -> u8 {
    let opposite = opposite_mode(real_mode);
    if k % 2 == 0 {
        opposite
    } else {
        opposite_mode(opposite)
    }
}

/// `good` with the mode switch at `mode` (`rc-glitch`).
pub fn glitched_rc(good: &RcSample, mode: u8, seq: u64, stamp_ns: u64) -> RcSample {
    RcSample { mode, seq, stamp_ns, ..*good }
}

/// `good` with servo `servo`'s [`OVERLOAD_ERROR_BIT`] set (`servo-error`); an index past the
/// last servo changes no servo.
pub fn servo_error_status(good: &ServoStatus, servo: usize, seq: u64, stamp_ns: u64) -> ServoStatus {
    let mut s = ServoStatus { seq, stamp_ns, ..*good };
    if let Some(state) = s.servos.get_mut(servo) {
        state.hardware_error |= OVERLOAD_ERROR_BIT;
    }
    s
}

/// What is wrong with a `tune-bad` command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadTune {
    KpNan,
    KpHuge,
    MinAboveMax,
}

impl BadTune {
    pub const ALL: [BadTune; 3] = [BadTune::KpNan, BadTune::KpHuge, BadTune::MinAboveMax];

    pub fn name(self) -> &'static str {
        match self {
            BadTune::KpNan => "kp_nan",
            BadTune::KpHuge => "kp_huge",
            BadTune::MinAboveMax => "min_above_max",
        }
    }
}

/// A tune command for `axis` no controller may accept, its request id its seq.
pub fn bad_tune_command(axis: PidAxis, kind: BadTune, seq: u64, stamp_ns: u64) -> TuneCommand {
    let base = TuneCommand { stamp_ns, seq, request_id: seq, axis: axis as u8, ..TuneCommand::default() };
    match kind {
        BadTune::KpNan => TuneCommand { fields: TuneCommand::KP, kp: f64::NAN, ..base },
        BadTune::KpHuge => TuneCommand { fields: TuneCommand::KP, kp: HUGE_GAIN, ..base },
        BadTune::MinAboveMax => {
            TuneCommand { fields: TuneCommand::MIN | TuneCommand::MAX, min_us: 1900.0, max_us: 1100.0, ..base }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::failsafe::PoseGate;
    use crate::msg::{Rejection, SERVO_COUNT};
    use crate::Config;

    fn failsafe() -> FailsafeConfig {
        Config::load_default().expect("the shipped config loads").failsafe
    }

    fn good_pose(seq: u64, stamp_ns: u64) -> PoseSample {
        let mut s = PoseSample { seq, stamp_ns, ..PoseSample::default() };
        for body in &mut s.bodies {
            body.position_m = [1.0, 2.0, 0.5];
            body.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
            body.tracking_valid = 1;
        }
        s
    }

    /// The gate's verdict on `bad` right after it accepted `good`.
    fn verdict_after_good(
        cfg: &FailsafeConfig,
        good: &PoseSample,
        bad: &PoseSample,
        now: u64,
    ) -> Result<(), Rejection> {
        let mut gate = PoseGate::new(cfg);
        assert_eq!(gate.check(good.stamp_ns, good), Ok(()), "the good sample passes");
        gate.check(now, bad)
    }

    const T0: u64 = 10_000_000_000;

    #[test]
    fn injected_seq_bases_are_distinct_and_leave_room_for_each_injection() {
        let a = injected_seq_base(0xffff, 0xfff);
        assert!(is_injected_seq(a) && a + SEQS_PER_INJECTION - 1 < 1 << 61);
        assert_eq!(injected_seq_base(0, 0), INJECTED_SEQ_FLOOR);
        assert_ne!(injected_seq_base(7, 1), injected_seq_base(7, 2));
        assert_ne!(injected_seq_base(7, 1), injected_seq_base(8, 1));
        assert_eq!(injected_seq_base(7, 1) + SEQS_PER_INJECTION, injected_seq_base(7, 2));
        assert!(!is_injected_seq(u64::from(u32::MAX)));
    }

    #[test]
    fn a_jumped_pose_moves_only_the_quad_on_x_past_the_configured_limit_whatever_it_is() {
        for limit in [0.001, 0.3, 0.5, 2.0, 10.0] {
            let cfg = FailsafeConfig { pose_max_jump_m: limit, ..failsafe() };
            let good = good_pose(1, T0);
            let bad = jumped_pose(&good, &cfg, INJECTED_SEQ_FLOOR, T0 + 1);
            let (q, g) = (bad.body(Body::Quad).position_m, good.body(Body::Quad).position_m);
            assert!(q[0] - g[0] > limit && (q[1], q[2]) == (g[1], g[2]), "limit {limit}: {q:?}");
            assert_eq!(bad.body(Body::Pickup), good.body(Body::Pickup));
            assert_eq!((bad.seq, bad.stamp_ns), (INJECTED_SEQ_FLOOR, T0 + 1));
            assert_eq!(verdict_after_good(&cfg, &good, &bad, T0 + 1), Err(Rejection::PoseJump), "limit {limit}");
        }
        assert_eq!(pose_jump_m(&failsafe()), 2.0 * failsafe().pose_max_jump_m);
    }

    #[test]
    fn each_bad_pose_is_rejected_by_the_gate_for_its_own_reason() {
        let cfg = failsafe();
        let good = good_pose(1, T0);
        let nan = nan_pose(&good, INJECTED_SEQ_FLOOR, T0 + 1);
        assert!(nan.body(Body::Quad).position_m.iter().all(|v| v.is_nan()));
        assert!(nan.body(Body::Pickup).is_finite(), "only the quad is NaN");
        assert_eq!(verdict_after_good(&cfg, &good, &nan, T0 + 1), Err(Rejection::PoseNotFinite));

        let stale = stale_pose(&good, INJECTED_SEQ_FLOOR, T0 + 2);
        assert_eq!(stale.stamp_ns, T0 + 2 - STALE_AGE_NS);
        assert_eq!(stale.bodies, good.bodies);
        assert_eq!(verdict_after_good(&cfg, &good, &stale, T0 + 2), Err(Rejection::PoseStale));
        assert_eq!(stale_pose(&good, 1, 5).stamp_ns, 0, "no stamp before the clock's start");

        let frozen = frozen_pose(&good);
        assert_eq!(frozen, good);
        assert_eq!(verdict_after_good(&cfg, &good, &frozen, T0 + 3), Err(Rejection::PoseFrozen));
    }

    #[test]
    fn glitched_rc_flips_the_switch_and_alternates() {
        let (auto, manual) = (RcMode::Auto as u8, RcMode::Manual as u8);
        assert_eq!((opposite_mode(auto), opposite_mode(manual)), (manual, auto));
        let from_auto: Vec<u8> = (0..4).map(|k| glitch_mode(k, auto)).collect();
        assert_eq!(from_auto, [manual, auto, manual, auto]);
        let from_manual: Vec<u8> = (0..4).map(|k| glitch_mode(k, manual)).collect();
        assert_eq!(from_manual, [auto, manual, auto, manual]);
        let good = RcSample { mode: auto, seq: 3, stamp_ns: T0, ..RcSample::default() };
        let bad = glitched_rc(&good, manual, INJECTED_SEQ_FLOOR, T0 + 1);
        assert_eq!(bad, RcSample { mode: manual, seq: INJECTED_SEQ_FLOOR, stamp_ns: T0 + 1, ..good });
    }

    #[test]
    fn a_servo_error_status_sets_the_overload_bit_of_one_servo_only() {
        let mut good = ServoStatus::default();
        good.servos[2].hardware_error = 0x04;
        let bad = servo_error_status(&good, 2, INJECTED_SEQ_FLOOR, T0);
        assert_eq!(bad.servos[2].hardware_error, 0x04 | OVERLOAD_ERROR_BIT, "keeps the real bits");
        for i in (0..SERVO_COUNT).filter(|i| *i != 2) {
            assert_eq!(bad.servos[i], good.servos[i]);
        }
        assert_eq!((bad.seq, bad.stamp_ns), (INJECTED_SEQ_FLOOR, T0));
        assert_eq!(servo_error_status(&good, SERVO_COUNT, 1, T0).servos, good.servos);
    }

    #[test]
    fn bad_tune_commands_carry_the_bad_values_in_the_named_fields() {
        let nan = bad_tune_command(PidAxis::Roll, BadTune::KpNan, 7, 1);
        assert!(nan.kp.is_nan() && nan.fields == TuneCommand::KP && nan.axis == PidAxis::Roll as u8);
        let huge = bad_tune_command(PidAxis::Yaw, BadTune::KpHuge, 8, 1);
        assert!(huge.kp >= HUGE_GAIN && huge.fields == TuneCommand::KP);
        let minmax = bad_tune_command(PidAxis::Thrust, BadTune::MinAboveMax, 9, 1);
        assert!(minmax.min_us > minmax.max_us && minmax.fields == TuneCommand::MIN | TuneCommand::MAX);
        assert_eq!((minmax.seq, minmax.request_id, minmax.stamp_ns), (9, 9, 1));
    }
}
