//! The flight core under arbitrary input: whatever the samples and stamps, `Pipeline::step`
//! never panics, its PWM stays within the flight controller's range and its servo goals within
//! the XL-320's.

use proptest::prelude::*;
use quadpipe_shared::failsafe::gate::RC_VALID_US;
use quadpipe_shared::msg::{
    PoseSample, RcSample, RigidBody, ServoState, ServoStatus, TuneCommand, BODY_COUNT, PWM_MAX_US, PWM_MIN_US,
    RC_CHANNELS, SERVO_COUNT,
};
use quadpipe_shared::proto::xl320::POSITION_MAX;
use quadpipe_shared::{Config, Inputs, Pipeline};

const MS: u64 = 1_000_000;
/// Where most runs' clock starts: far enough from 0 that stamps "before" it exist.
const T0: u64 = 1_000_000 * MS;

// The strategies are boxed: unboxed, one cycle's nested strategy and value-tree types are
// large enough to overflow a test thread's stack in a debug build.

/// Mostly plausible values, sometimes the ones that break arithmetic.
fn coordinate() -> BoxedStrategy<f64> {
    prop_oneof![
        6 => -5.0..5.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => prop_oneof![Just(f64::MAX), Just(-f64::MAX), Just(1e300), Just(f64::MIN_POSITIVE)],
        1 => any::<f64>(),
    ]
    .boxed()
}

fn quaternion() -> BoxedStrategy<[f64; 4]> {
    prop_oneof![
        3 => Just([0.0, 0.0, 0.0, 1.0]),
        2 => [coordinate(), coordinate(), coordinate(), coordinate()],
        1 => Just([0.0; 4]),
    ]
    .boxed()
}

/// A sample's stamp relative to the cycle's `now`, or one unrelated to it.
#[derive(Debug, Clone, Copy)]
enum Stamp {
    /// `now` minus this many ns (negative: from the future).
    Before(i64),
    Absolute(u64),
}

impl Stamp {
    fn at(self, now: u64) -> u64 {
        match self {
            Stamp::Before(ns) => now.saturating_add_signed(-ns),
            Stamp::Absolute(ns) => ns,
        }
    }
}

fn stamp() -> BoxedStrategy<Stamp> {
    prop_oneof![
        10 => (0..30 * MS as i64).prop_map(Stamp::Before),
        1 => (-100 * MS as i64..0).prop_map(Stamp::Before),
        1 => prop_oneof![Just(0), Just(u64::MAX), any::<u64>()].prop_map(Stamp::Absolute),
    ]
    .boxed()
}

/// Where a run's clock starts: at the end of the range it saturates there.
fn start() -> BoxedStrategy<u64> {
    prop_oneof![8 => Just(T0), 1 => Just(0), 1 => Just(u64::MAX - 1_000 * MS), 1 => Just(u64::MAX)].boxed()
}

/// How the cycle's `now` follows the previous one's.
#[derive(Debug, Clone, Copy)]
enum Clock {
    Advance(u64),
    Back(u64),
}

fn clock() -> BoxedStrategy<Clock> {
    prop_oneof![20 => (0..25 * MS).prop_map(Clock::Advance), 1 => (0..200 * MS).prop_map(Clock::Back)].boxed()
}

/// A body where the quad hovers, moving little from sample to sample (so that the pose gate
/// takes it and the flight core flies), or one with arbitrary coordinates.
fn rigid_body() -> BoxedStrategy<RigidBody> {
    let near = || -0.05..0.05f64;
    let sane = ([near(), near(), near()], [near(), near(), near()])
        .prop_map(|([x, y, z], [qx, qy, qz])| (1u8, [x, y, 1.0 + z], [qx, qy, qz, 1.0]));
    let wild = (any::<u8>(), [coordinate(), coordinate(), coordinate()], quaternion());
    (any::<u32>(), prop_oneof![4 => sane, 1 => wild])
        .prop_map(|(id, (tracking_valid, position_m, orientation_xyzw))| RigidBody {
            id,
            tracking_valid,
            position_m,
            orientation_xyzw,
            ..RigidBody::default()
        })
        .boxed()
}

fn pose() -> BoxedStrategy<(Stamp, PoseSample)> {
    (stamp(), any::<u64>(), any::<u64>(), [rigid_body(), rigid_body(), rigid_body()])
        .prop_map(|(stamp, seq, frame_number, bodies): (_, _, _, [RigidBody; BODY_COUNT])| {
            (stamp, PoseSample { seq, frame_number, bodies, ..PoseSample::default() })
        })
        .boxed()
}

/// An RC frame; `None` in mode and event means the pilot's choice for the whole run (a switch
/// that flickers every frame would never let AUTO engage).
#[derive(Debug, Clone, Copy)]
struct RcFrame {
    stamp: Stamp,
    sample: RcSample,
    mode: Option<u8>,
    event: Option<u8>,
}

fn rc() -> BoxedStrategy<RcFrame> {
    // The RC gate's whole band reaches beyond the PWM range at both ends: the output clamps.
    let sane_channels = proptest::array::uniform(RC_VALID_US);
    let any_channels = any::<[u16; RC_CHANNELS]>();
    let switch = || prop_oneof![12 => Just(None), 1 => any::<u8>().prop_map(Some)];
    (
        stamp(),
        any::<u64>(),
        prop_oneof![4 => sane_channels, 1 => any_channels],
        switch(),
        switch(),
        prop_oneof![12 => Just(0u8), 1 => any::<u8>()],
    )
        .prop_map(|(stamp, seq, channels_us, mode, event, receiver_failsafe)| RcFrame {
            stamp,
            sample: RcSample { seq, channels_us, receiver_failsafe, ..RcSample::default() },
            mode,
            event,
        })
        .boxed()
}

fn servo_state() -> BoxedStrategy<ServoState> {
    (
        prop_oneof![4 => 0..=POSITION_MAX, 1 => any::<u16>()],
        any::<i16>(),
        any::<i16>(),
        any::<u8>(),
        prop_oneof![4 => Just(0u8), 1 => any::<u8>()],
        prop_oneof![4 => Just(1u8), 1 => any::<u8>()],
    )
        .prop_map(|(position, speed, load, moving, hardware_error, responding)| ServoState {
            position,
            speed,
            load,
            moving,
            hardware_error,
            responding,
            ..ServoState::default()
        })
        .boxed()
}

fn servo() -> BoxedStrategy<(Stamp, ServoStatus)> {
    (stamp(), any::<u64>(), [servo_state(), servo_state(), servo_state(), servo_state()])
        .prop_map(|(stamp, seq, servos): (_, _, [ServoState; SERVO_COUNT])| {
            (stamp, ServoStatus { seq, servos, ..ServoStatus::default() })
        })
        .boxed()
}

fn pulse_width() -> BoxedStrategy<f64> {
    prop_oneof![3 => 800.0..2200.0f64, 1 => coordinate()].boxed()
}

fn tune() -> BoxedStrategy<TuneCommand> {
    (any::<u64>(), any::<u8>(), any::<u8>(), [coordinate(), coordinate(), coordinate()], [pulse_width(), pulse_width()])
        .prop_map(|(request_id, axis, fields, [kp, ki, kd], [min_us, max_us])| TuneCommand {
            request_id,
            axis: axis % 5,
            fields,
            kp,
            ki,
            kd,
            min_us,
            max_us,
            ..TuneCommand::default()
        })
        .boxed()
}

/// The samples of one cycle; each input is often missing.
#[derive(Debug, Clone)]
struct Cycle {
    clock: Clock,
    poses: Vec<(Stamp, PoseSample)>,
    rc: Vec<RcFrame>,
    servo: Vec<(Stamp, ServoStatus)>,
    tune: Vec<TuneCommand>,
    overflowed: u64,
}

fn cycle() -> BoxedStrategy<Cycle> {
    use proptest::collection::vec;
    (
        clock(),
        vec(pose(), 0..=2),
        vec(rc(), 0..=2),
        vec(servo(), 0..=2),
        prop_oneof![9 => Just(Vec::new()), 1 => vec(tune(), 1..=2)],
        prop_oneof![9 => Just(0u64), 1 => any::<u64>()],
    )
        .prop_map(|(clock, poses, rc, servo, tune, overflowed)| Cycle { clock, poses, rc, servo, tune, overflowed })
        .boxed()
}

fn stamped<T: Copy>(now: u64, samples: &[(Stamp, T)], set: impl Fn(&mut T, u64)) -> Vec<T> {
    samples
        .iter()
        .map(|&(stamp, mut sample)| {
            set(&mut sample, stamp.at(now));
            sample
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_input_never_panics_and_outputs_stay_in_range(
        start in start(),
        pilot in (0..=1u8, 0..=3u8),
        cycles in proptest::collection::vec(cycle(), 200..=300),
    ) {
        let cfg = Config::load_default().expect("default config");
        let mut pipeline = Pipeline::new(&cfg);
        let mut now = start;
        for (i, c) in cycles.iter().enumerate() {
            now = match c.clock {
                Clock::Advance(ns) => now.saturating_add(ns),
                Clock::Back(ns) => now.saturating_sub(ns),
            };
            let poses = stamped(now, &c.poses, |s, t| s.stamp_ns = t);
            let rc: Vec<RcSample> = c
                .rc
                .iter()
                .map(|f| RcSample {
                    stamp_ns: f.stamp.at(now),
                    mode: f.mode.unwrap_or(pilot.0),
                    event: f.event.unwrap_or(pilot.1),
                    ..f.sample
                })
                .collect();
            let servo = stamped(now, &c.servo, |s, t| s.stamp_ns = t);
            let inputs = Inputs { poses: &poses, rc: &rc, servo: &servo, tune: &c.tune, overflowed: c.overflowed };
            let out = pipeline.step(now, &inputs);

            let p = &out.pwm;
            for (stick, us) in [("thrust", p.thrust_us), ("pitch", p.pitch_us), ("roll", p.roll_us), ("yaw", p.yaw_us)] {
                prop_assert!((PWM_MIN_US..=PWM_MAX_US).contains(&us), "cycle {i}: {stick} {us} µs");
            }
            prop_assert!(p.mode().is_some(), "cycle {i}: PWM mode {}", p.mode);
            for (servo, &goal) in out.servo_goal.goal.iter().enumerate() {
                prop_assert!(goal <= POSITION_MAX, "cycle {i}: servo {servo} goal {goal}");
            }
        }
    }
}
