//! The samples that cross process boundaries (SPEC §3).
//!
//! Every type is `#[repr(C)]`, fixed-size and `ZeroCopySend`, so a publisher loans it in shared
//! memory and writes it in place. Flags and enumerations travel as plain integers: a hostile or
//! buggy publisher can put any bit pattern in shared memory, and a `bool` or Rust `enum` holding
//! an invalid pattern would be undefined behaviour on read. Typed accessors decode them and
//! report values that are out of range instead.
//!
//! Every sample carries `stamp_ns` (CLOCK_MONOTONIC when published) and a per-publisher `seq`.

use crate::proto::xl320::POSITION_MAX;
use iceoryx2::prelude::ZeroCopySend;

/// Number of tracked rigid bodies in a pose sample.
pub const BODY_COUNT: usize = 3;
/// Number of RC channels carried.
pub const RC_CHANNELS: usize = 8;
/// Number of Dynamixel servos: three arm joints and the gripper.
pub const SERVO_COUNT: usize = 4;
/// Index of the gripper in servo arrays.
pub const GRIPPER: usize = 3;
/// PWM neutral, in microseconds.
pub const PWM_NEUTRAL_US: u16 = 1500;
/// PWM bounds, in microseconds.
pub const PWM_MIN_US: u16 = 1000;
pub const PWM_MAX_US: u16 = 2000;

/// Role of a tracked rigid body; its index in [`PoseSample::bodies`].
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Body {
    Quad = 0,
    Pickup = 1,
    Dropoff = 2,
}

impl Body {
    pub const ALL: [Body; BODY_COUNT] = [Body::Quad, Body::Pickup, Body::Dropoff];

    pub fn name(self) -> &'static str {
        match self {
            Body::Quad => "quad",
            Body::Pickup => "pickup",
            Body::Dropoff => "dropoff",
        }
    }
}

/// One tracked rigid body, already in the world frame (z up).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RigidBody {
    /// Motion-capture rigid-body id.
    pub id: u32,
    /// Non-zero when the motion-capture system tracks the body in this frame.
    pub tracking_valid: u8,
    pub _pad: [u8; 3],
    /// Mean marker error reported by the motion-capture system, metres.
    pub mean_error_m: f32,
    pub _pad2: u32,
    pub position_m: [f64; 3],
    /// Orientation quaternion, (x, y, z, w), world frame.
    pub orientation_xyzw: [f64; 4],
}

impl RigidBody {
    pub fn is_tracked(&self) -> bool {
        self.tracking_valid != 0
    }

    pub fn is_finite(&self) -> bool {
        self.position_m.iter().all(|v| v.is_finite()) && self.orientation_xyzw.iter().all(|v| v.is_finite())
    }
}

/// `mocap/pose`: the rigid bodies of one motion-capture frame. 120 Hz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PoseSample {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Motion-capture frame number.
    pub frame_number: u64,
    /// Indexed by [`Body`].
    pub bodies: [RigidBody; BODY_COUNT],
}

impl PoseSample {
    pub fn body(&self, body: Body) -> &RigidBody {
        &self.bodies[body as usize]
    }

    pub fn body_mut(&mut self, body: Body) -> &mut RigidBody {
        &mut self.bodies[body as usize]
    }
}

/// Flight mode chosen on the RC mode switch.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum RcMode {
    #[default]
    Manual = 0,
    Auto = 1,
}

impl RcMode {
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(RcMode::Manual),
            1 => Some(RcMode::Auto),
            _ => None,
        }
    }
}

/// Mission event chosen on the RC event selector.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum Event {
    #[default]
    Hover = 0,
    Transit = 1,
    PickPlace = 2,
    Chase = 3,
}

impl Event {
    pub const ALL: [Event; 4] = [Event::Hover, Event::Transit, Event::PickPlace, Event::Chase];

    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(Event::Hover),
            1 => Some(Event::Transit),
            2 => Some(Event::PickPlace),
            3 => Some(Event::Chase),
            _ => None,
        }
    }

    /// The name used on the command line (`--mission`).
    pub fn name(self) -> &'static str {
        match self {
            Event::Hover => "hover",
            Event::Transit => "transit",
            Event::PickPlace => "pick-place",
            Event::Chase => "chase",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }
}

/// `rc/input`: one RC receiver frame. 50 Hz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RcSample {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Channel pulse widths in microseconds, in receiver order.
    pub channels_us: [u16; RC_CHANNELS],
    /// [`RcMode`] decoded from the mode channel by the RC driver.
    pub mode: u8,
    /// [`Event`] decoded from the event channel by the RC driver.
    pub event: u8,
    /// Non-zero when the receiver reports a failsafe / lost link.
    pub receiver_failsafe: u8,
    pub _pad: [u8; 5],
}

impl RcSample {
    pub fn mode(&self) -> Option<RcMode> {
        RcMode::from_u8(self.mode)
    }

    pub fn event(&self) -> Option<Event> {
        Event::from_u8(self.event)
    }
}

/// One servo's status as read back from the bus.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ServoState {
    /// Present position, 0..1023 counts over 300°.
    pub position: u16,
    /// Present speed, signed counts (XL-320 units, about 0.111 rpm).
    pub speed: i16,
    /// Present load, signed, -1023..1023 (XL-320 units, about 0.1 % of max torque).
    pub load: i16,
    /// Non-zero while the servo moves towards its goal.
    pub moving: u8,
    /// XL-320 hardware error status bits (0 = healthy).
    pub hardware_error: u8,
    /// Non-zero when the servo answered in this cycle; otherwise the other fields are stale.
    pub responding: u8,
    pub _pad: [u8; 7],
}

impl ServoState {
    /// The position is one an XL-320 can report (a corrupt reply can carry any 16 bits).
    pub fn position_in_range(&self) -> bool {
        self.position <= POSITION_MAX
    }

    /// Answered, no hardware error, and a position that can be used.
    pub fn is_healthy(&self) -> bool {
        self.responding != 0 && self.hardware_error == 0 && self.position_in_range()
    }
}

/// `servo/status`: every servo of the arm. 100 Hz.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ServoStatus {
    pub stamp_ns: u64,
    pub seq: u64,
    pub servos: [ServoState; SERVO_COUNT],
}

/// Who commands the flight controller.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum PwmMode {
    /// RC sticks passed through.
    #[default]
    Manual = 0,
    /// The outer-loop controller.
    Auto = 1,
    /// A failsafe reaction (level, hold, land).
    Failsafe = 2,
}

impl PwmMode {
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(PwmMode::Manual),
            1 => Some(PwmMode::Auto),
            2 => Some(PwmMode::Failsafe),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            PwmMode::Manual => "manual",
            PwmMode::Auto => "auto",
            PwmMode::Failsafe => "failsafe",
        }
    }
}

/// `control/pwm`: stick commands for the flight controller. Every control cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PwmCommand {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Stamp of the newest pose sample this command was computed from (0: none yet).
    pub source_stamp_ns: u64,
    pub thrust_us: u16,
    pub pitch_us: u16,
    pub roll_us: u16,
    pub yaw_us: u16,
    /// [`PwmMode`].
    pub mode: u8,
    pub _pad: [u8; 7],
}

impl PwmCommand {
    pub fn neutral() -> Self {
        Self {
            thrust_us: PWM_NEUTRAL_US,
            pitch_us: PWM_NEUTRAL_US,
            roll_us: PWM_NEUTRAL_US,
            yaw_us: PWM_NEUTRAL_US,
            ..Self::default()
        }
    }

    pub fn mode(&self) -> Option<PwmMode> {
        PwmMode::from_u8(self.mode)
    }
}

/// `control/servo_goal`: goal positions for the arm and gripper. Every control cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ServoGoal {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Goal positions, 0..1023 counts.
    pub goal: [u16; SERVO_COUNT],
    /// Non-zero: torque on.
    pub torque_enable: [u8; SERVO_COUNT],
    pub _pad: [u8; 4],
}

/// The PID loops that can be tuned.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PidAxis {
    Thrust = 0,
    Pitch = 1,
    Roll = 2,
    Yaw = 3,
}

impl PidAxis {
    pub const ALL: [PidAxis; 4] = [PidAxis::Thrust, PidAxis::Pitch, PidAxis::Roll, PidAxis::Yaw];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            PidAxis::Thrust => "thrust",
            PidAxis::Pitch => "pitch",
            PidAxis::Roll => "roll",
            PidAxis::Yaw => "yaw",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }
}

/// `control/tune`: new gains for one PID. Only the fields named in `fields` change; each of
/// those must be finite and inside the bounds of config `[tune]`, or the whole command is
/// rejected.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TuneCommand {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Identifies the requester, echoed in the acknowledgement.
    pub request_id: u64,
    /// [`PidAxis`].
    pub axis: u8,
    /// Bit set of [`TuneCommand::KP`] .. [`TuneCommand::MAX`].
    pub fields: u8,
    pub _pad: [u8; 6],
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub min_us: f64,
    pub max_us: f64,
}

impl TuneCommand {
    pub const KP: u8 = 1;
    pub const KI: u8 = 2;
    pub const KD: u8 = 4;
    pub const MIN: u8 = 8;
    pub const MAX: u8 = 16;
}

/// Outcome of the last tune command, reported in telemetry.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum TuneResult {
    #[default]
    None = 0,
    Applied = 1,
    RejectedAxis = 2,
    RejectedNotFinite = 3,
    RejectedOutOfBounds = 4,
    RejectedMinAboveMax = 5,
    /// The output range left the PID's base (where its output rests) outside it.
    RejectedRangeExcludesBase = 6,
    /// Not looked at: more commands arrived for one cycle than it takes
    /// ([`crate::pipeline::MAX_TUNES_PER_CYCLE`]), and this was among the oldest. Answered by
    /// control's input stage, not by the core.
    DroppedOverflow = 7,
}

impl TuneResult {
    pub fn from_u8(v: u8) -> Option<Self> {
        match v {
            0 => Some(TuneResult::None),
            1 => Some(TuneResult::Applied),
            2 => Some(TuneResult::RejectedAxis),
            3 => Some(TuneResult::RejectedNotFinite),
            4 => Some(TuneResult::RejectedOutOfBounds),
            5 => Some(TuneResult::RejectedMinAboveMax),
            6 => Some(TuneResult::RejectedRangeExcludesBase),
            7 => Some(TuneResult::DroppedOverflow),
            _ => None,
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            TuneResult::None => "no tune command received",
            TuneResult::Applied => "applied",
            TuneResult::RejectedAxis => "rejected: unknown PID axis",
            TuneResult::RejectedNotFinite => "rejected: a gain or limit is NaN or infinite",
            TuneResult::RejectedOutOfBounds => "rejected: a gain or limit is outside the bounds in config [tune]",
            TuneResult::RejectedMinAboveMax => "rejected: min_us is above max_us",
            TuneResult::RejectedRangeExcludesBase => {
                "rejected: the output range min_us..max_us does not contain the PID's base"
            }
            TuneResult::DroppedOverflow => {
                "not applied: more tune commands arrived together than control takes in one cycle; send it again"
            }
        }
    }
}

/// The bound a rejected tune command broke, in [`TuneAnswer::bound_kind`].
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TuneBound {
    None = 0,
    /// Gains are never negative.
    Zero = 1,
    KpMax = 2,
    KiMax = 3,
    KdMax = 4,
    OutputMinUs = 5,
    OutputMaxUs = 6,
    /// The PID's base output.
    BaseUs = 7,
    /// The command's (or the PID's) upper output limit.
    MaxUs = 8,
}

impl TuneBound {
    pub fn from_u8(v: u8) -> Option<Self> {
        use TuneBound::*;
        [None, Zero, KpMax, KiMax, KdMax, OutputMinUs, OutputMaxUs, BaseUs, MaxUs].get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            TuneBound::None => "none",
            TuneBound::Zero => "0",
            TuneBound::KpMax => "config [tune] kp_max",
            TuneBound::KiMax => "config [tune] ki_max",
            TuneBound::KdMax => "config [tune] kd_max",
            TuneBound::OutputMinUs => "config [tune] output_min_us",
            TuneBound::OutputMaxUs => "config [tune] output_max_us",
            TuneBound::BaseUs => "the PID's base_us",
            TuneBound::MaxUs => "max_us",
        }
    }
}

/// `control/tune_result`: control's answer to one tune command, one per command it took, so
/// that commands landing in the same cycle each hear theirs (telemetry shows only the last).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TuneAnswer {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The command's `request_id`.
    pub request_id: u64,
    /// The command's `axis`, as sent.
    pub axis: u8,
    /// [`TuneResult`].
    pub result: u8,
    /// The [`TuneCommand`] field bit (`KP` .. `MAX`) a rejection is about; 0 for none.
    pub field: u8,
    /// [`TuneBound`] that field broke.
    pub bound_kind: u8,
    pub _pad: [u8; 4],
    /// The value the field would have had.
    pub value: f64,
    /// The bound it broke.
    pub bound: f64,
    /// Gains in force for the axis after the command (zero for an unknown axis).
    pub gains: PidGains,
}

impl TuneAnswer {
    /// The result, with the field, its value and the bound it broke for a rejection.
    pub fn describe(&self) -> String {
        let result = TuneResult::from_u8(self.result);
        let field = tune_field_name(self.field);
        let bound = TuneBound::from_u8(self.bound_kind).unwrap_or(TuneBound::None).name();
        let (value, limit) = (self.value, self.bound);
        match result {
            Some(TuneResult::RejectedNotFinite) => format!("rejected: {field} is {value}, not a finite number"),
            Some(TuneResult::RejectedOutOfBounds) => {
                let side = if value < limit { "below" } else { "above" };
                format!("rejected: {field} {value} is {side} {bound} {limit}, outside the bounds in config [tune]")
            }
            Some(TuneResult::RejectedMinAboveMax) => format!("rejected: min_us {value} is above {bound} {limit}"),
            Some(TuneResult::RejectedRangeExcludesBase) => {
                let side = if value > limit { "above" } else { "below" };
                let pid = PidAxis::from_u8(self.axis).map_or("", PidAxis::name);
                format!("rejected: {field} {value} is {side} the {pid} PID's base {limit} us, which the output range must contain")
            }
            Some(other) => other.describe().to_string(),
            Option::None => format!("unknown tune result {}", self.result),
        }
    }
}

/// The name of one [`TuneCommand`] field bit.
pub fn tune_field_name(bit: u8) -> &'static str {
    match bit {
        TuneCommand::KP => "kp",
        TuneCommand::KI => "ki",
        TuneCommand::KD => "kd",
        TuneCommand::MIN => "min_us",
        TuneCommand::MAX => "max_us",
        _ => "no field",
    }
}

/// Gains in force for one PID, reported in telemetry.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub base_us: f64,
    pub min_us: f64,
    pub max_us: f64,
}

/// Why input samples were dropped; index into [`Telemetry::rejected`].
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Rejection {
    PoseNotFinite = 0,
    PoseJump = 1,
    PoseStale = 2,
    PoseFrozen = 3,
    PoseUntracked = 4,
    RcInvalid = 5,
    RcStale = 6,
    RcFrozen = 7,
    ServoStale = 8,
    ServoFrozen = 9,
    TuneInvalid = 10,
    InputOverflow = 11,
    /// The RC mode switch changed and changed back within the debounce time.
    RcModeFlicker = 12,
}

pub const REJECTION_COUNT: usize = 13;

impl Rejection {
    pub const ALL: [Rejection; REJECTION_COUNT] = [
        Rejection::PoseNotFinite,
        Rejection::PoseJump,
        Rejection::PoseStale,
        Rejection::PoseFrozen,
        Rejection::PoseUntracked,
        Rejection::RcInvalid,
        Rejection::RcStale,
        Rejection::RcFrozen,
        Rejection::ServoStale,
        Rejection::ServoFrozen,
        Rejection::TuneInvalid,
        Rejection::InputOverflow,
        Rejection::RcModeFlicker,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Rejection::PoseNotFinite => "pose_not_finite",
            Rejection::PoseJump => "pose_jump",
            Rejection::PoseStale => "pose_stale",
            Rejection::PoseFrozen => "pose_frozen",
            Rejection::PoseUntracked => "pose_untracked",
            Rejection::RcInvalid => "rc_invalid",
            Rejection::RcStale => "rc_stale",
            Rejection::RcFrozen => "rc_frozen",
            Rejection::ServoStale => "servo_stale",
            Rejection::ServoFrozen => "servo_frozen",
            Rejection::TuneInvalid => "tune_invalid",
            Rejection::InputOverflow => "input_overflow",
            Rejection::RcModeFlicker => "rc_mode_flicker",
        }
    }
}

/// `control/telemetry`: what the flight core decided this cycle. Every control cycle.
///
/// State fields hold the `as u8` values of the `fsm` and `failsafe` enums; use their
/// `from_u8` to decode.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Telemetry {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Control cycles stepped, this one included: the cycle a recording and `replay` number N
    /// (from 0, as its record's seq) reads N + 1 here.
    pub cycle: u64,
    /// [`RcMode`] in force.
    pub mode: u8,
    /// [`Event`] in force.
    pub event: u8,
    /// `fsm::QuadState`.
    pub quad_state: u8,
    /// `fsm::ArmState`.
    pub arm_state: u8,
    /// `fsm::GripperStatus`.
    pub gripper: u8,
    /// `failsafe::FailsafeState`.
    pub failsafe: u8,
    /// Bit set of `failsafe::FaultBit` active this cycle.
    pub faults: u16,
    /// [`PwmMode`] of the command sent.
    pub pwm_mode: u8,
    /// [`TuneResult`] of the newest tune command.
    pub tune_result: u8,
    pub _pad: [u8; 6],
    /// `request_id` of the newest tune command.
    pub tune_request_id: u64,
    /// Position estimate of the quad (calibrated centre), world frame.
    pub position_m: [f64; 3],
    /// Velocity estimate, world frame.
    pub velocity_mps: [f64; 3],
    pub yaw_rad: f64,
    /// Position set point, world frame.
    pub setpoint_m: [f64; 3],
    /// Desired velocity from the ramp (plus feed-forward), world frame.
    pub desired_velocity_mps: [f64; 3],
    /// Set point minus position, world frame.
    pub position_error_m: [f64; 3],
    /// End-effector goal in the arm base frame.
    pub effector_goal_m: [f64; 3],
    /// Gains in force, indexed by [`PidAxis`].
    pub gains: [PidGains; 4],
    /// Samples dropped per [`Rejection`] reason since start.
    pub rejected: [u64; REJECTION_COUNT],
    /// Samples accepted since start: pose, rc, servo.
    pub accepted: [u64; 3],
    /// Blocks the arm reported picked and released since start.
    pub picks: u32,
    pub releases: u32,
}

/// What the flight-controller output stage sent.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum FcSource {
    /// Control's PWM samples, fresh.
    #[default]
    Control = 0,
    /// Control's PWM is older than the watchdog: the pilot's RC passed through.
    RcPassthrough = 1,
    /// Neither PWM nor RC is fresh: neutral sticks, S.BUS failsafe flag set.
    Neutral = 2,
}

impl FcSource {
    pub fn from_u8(v: u8) -> Option<Self> {
        [Self::Control, Self::RcPassthrough, Self::Neutral].get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            FcSource::Control => "control",
            FcSource::RcPassthrough => "rc_passthrough",
            FcSource::Neutral => "neutral",
        }
    }
}

/// `fc/output`: one S.BUS frame as sent to the flight controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub struct FcOutput {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Seq of the PWM sample forwarded (0 when not from control).
    pub pwm_seq: u64,
    /// Age of the newest PWM sample when the frame was sent (u64::MAX: none yet).
    pub pwm_age_ns: u64,
    pub thrust_us: u16,
    pub roll_us: u16,
    pub pitch_us: u16,
    pub yaw_us: u16,
    /// [`FcSource`].
    pub source: u8,
    pub _pad: [u8; 7],
}

/// `sim/truth`: the simulated world's true state, for tests and tools (not for control).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
pub struct SimTruth {
    pub stamp_ns: u64,
    pub seq: u64,
    pub position_m: [f64; 3],
    pub velocity_mps: [f64; 3],
    pub yaw_rad: f64,
    pub effector_world_m: [f64; 3],
    pub bucket_m: [f64; 3],
    pub blocks_delivered: u32,
    pub grasp_attempts: u32,
    pub grasps: u32,
    pub pole_base: u32,
    pub miss: u32,
    pub slip: u32,
    pub knocked_off: u32,
    pub drops_missed: u32,
    pub blocks_remaining: u32,
    /// Sticks the flight controller acts on: thrust, roll, pitch, yaw.
    pub sticks_us: [u16; 4],
    pub holding_block: u8,
    pub landed: u8,
    /// Non-zero once the vehicle left the geofence or exceeded the vertical speed limit.
    pub flyaway: u8,
    pub _pad: [u8; 1],
}

/// Faults the simulated devices can be told to show (`sim/fault`).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DeviceFault {
    /// No motion-capture frames.
    MocapDropout = 0,
    /// The quad's rigid body reported untracked.
    MocapUntracked = 1,
    /// One servo id stops answering.
    ServoUnplug = 2,
    /// Garbage bytes on the servo bus.
    BusNoise = 3,
    /// No RC frames.
    RcLoss = 4,
    /// The held block slips out of the gripper.
    BlockSlip = 5,
}

impl DeviceFault {
    pub const ALL: [DeviceFault; 6] = [
        DeviceFault::MocapDropout,
        DeviceFault::MocapUntracked,
        DeviceFault::ServoUnplug,
        DeviceFault::BusNoise,
        DeviceFault::RcLoss,
        DeviceFault::BlockSlip,
    ];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            DeviceFault::MocapDropout => "mocap-dropout",
            DeviceFault::MocapUntracked => "mocap-untracked",
            DeviceFault::ServoUnplug => "servo-unplug",
            DeviceFault::BusNoise => "bus-noise",
            DeviceFault::RcLoss => "rc-loss",
            DeviceFault::BlockSlip => "block-slip",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }
}

/// `sim/fault`: switch a device fault on or off.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
pub struct FaultCommand {
    pub stamp_ns: u64,
    pub seq: u64,
    /// [`DeviceFault`].
    pub fault: u8,
    /// Non-zero: on.
    pub active: u8,
    pub _pad: [u8; 2],
    /// Fault parameter: the servo index for `servo-unplug`.
    pub param: u32,
}

/// Samples that carry a publisher stamp and sequence number.
pub trait Stamped {
    fn stamp_ns(&self) -> u64;
    fn seq(&self) -> u64;
}

macro_rules! stamped {
    ($($t:ty),*) => {$(
        impl Stamped for $t {
            fn stamp_ns(&self) -> u64 { self.stamp_ns }
            fn seq(&self) -> u64 { self.seq }
        }
    )*};
}

stamped!(
    PoseSample,
    RcSample,
    ServoStatus,
    PwmCommand,
    ServoGoal,
    TuneCommand,
    TuneAnswer,
    Telemetry,
    FcOutput,
    SimTruth,
    FaultCommand
);
