//! `Pipeline::step(now, &inputs) -> &outputs`: one control cycle, composing the input checks,
//! the failsafes, the mode logic, the mission and arm state machines, the outer loop and the
//! arm kinematics. No clock reads, no I/O, no heap allocation, no panics on bad input.

use crate::config::{Config, FailsafeConfig, RcConfig, TuneBounds};
use crate::control::frame::{attitude_from_xyzw, yaw_of};
use crate::control::{OuterLoop, OuterLoopInput, Sticks, VelocityEstimator};
use crate::failsafe::{FailsafeMonitor, FailsafeState, FaultBit, Geofence, Observations, PoseGate, RcGate, ServoGate};
use crate::fsm::transit::TransitState;
use crate::fsm::{
    ArmCommand, ArmEvent, ArmFeedback, ArmFsm, ArmOutput, ArmState, MissionContext, ModeChange, ModeLogic,
    PickPlaceFsm, QuadState, TransitFsm,
};
use crate::kinematics::ServoMap;
use crate::msg::{
    Body, Event, PidAxis, PoseSample, PwmCommand, PwmMode, RcSample, Rejection, ServoGoal, ServoStatus, Telemetry,
    TuneAnswer, TuneBound, TuneCommand, TuneResult, GRIPPER, PWM_MAX_US, PWM_MIN_US, PWM_NEUTRAL_US, REJECTION_COUNT,
    SERVO_COUNT,
};
use crate::proto::xl320::POSITION_CENTER;
use crate::{s_to_ns, seconds_between};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The most samples of one input the control loop takes per cycle; the service drains the
/// rest and reports them as overflow. Given more, `step` takes the newest and counts the rest
/// as overflow too.
pub const MAX_SAMPLES_PER_CYCLE: usize = 32;
/// The most tuning commands the control loop takes per cycle.
pub const MAX_TUNES_PER_CYCLE: usize = 8;

/// Set points never go below this height (except when landing).
const MIN_SETPOINT_HEIGHT_M: f64 = 0.3;
/// Set points stay this far inside the geofence.
const GEOFENCE_INSET_M: f64 = 0.5;
/// Cut-off of the filter on the dropoff's velocity (the moving bucket), Hz.
const TARGET_VELOCITY_FILTER_HZ: f64 = 2.0;
/// Climb limit while landing under a failsafe with a position fix, m/s.
const LANDING_MAX_CLIMB_MPS: f64 = 0.3;
/// Thrust stick once landed: motors at idle.
const LANDED_THRUST_US: f64 = PWM_MIN_US as f64;

/// The samples that arrived since the previous cycle, oldest first.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs<'a> {
    pub poses: &'a [PoseSample],
    pub rc: &'a [RcSample],
    pub servo: &'a [ServoStatus],
    pub tune: &'a [TuneCommand],
    /// Samples the service received but could not pass this cycle (more than
    /// [`MAX_SAMPLES_PER_CYCLE`]).
    pub overflowed: u64,
}

/// Everything a cycle sends. `stamp_ns` fields hold the cycle time; the service overwrites
/// them with the send time.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Outputs {
    #[serde(with = "crate::keyframe::pod")]
    pub pwm: PwmCommand,
    #[serde(with = "crate::keyframe::pod")]
    pub servo_goal: ServoGoal,
    #[serde(with = "crate::keyframe::pod")]
    pub telemetry: Telemetry,
}

/// Control's answers to the tune commands of the last cycle, one per command in the order
/// applied. A cycle given more than [`MAX_TUNES_PER_CYCLE`] (control never passes more)
/// applies them all but answers only the first ones, and counts the rest.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TuneAnswers {
    answers: [TuneAnswer; MAX_TUNES_PER_CYCLE],
    len: usize,
    unanswered: u64,
}

impl TuneAnswers {
    pub fn as_slice(&self) -> &[TuneAnswer] {
        &self.answers[..self.len]
    }

    /// Commands of the cycle applied without an answer (beyond [`MAX_TUNES_PER_CYCLE`]).
    pub fn unanswered(&self) -> u64 {
        self.unanswered
    }

    fn clear(&mut self) {
        self.len = 0;
        self.unanswered = 0;
    }

    fn push(&mut self, answer: TuneAnswer) {
        match self.answers.get_mut(self.len) {
            Some(slot) => {
                *slot = answer;
                self.len += 1;
            }
            None => self.unanswered += 1,
        }
    }
}

/// Why a tune command was rejected: the result, the field, its value and the bound it broke.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TuneVerdict {
    result: TuneResult,
    field: u8,
    value: f64,
    bound_kind: TuneBound,
    bound: f64,
}

impl TuneVerdict {
    fn plain(result: TuneResult) -> Self {
        Self { result, field: 0, value: 0.0, bound_kind: TuneBound::None, bound: 0.0 }
    }

    fn broke(result: TuneResult, field: u8, value: f64, bound_kind: TuneBound, bound: f64) -> Self {
        Self { result, field, value, bound_kind, bound }
    }
}

/// The mission's state as telemetry reports it, for a run's summary: the quad, arm and failsafe
/// states by name (null for a value no state has) and the blocks picked and released.
pub fn mission_state_json(tel: &Telemetry) -> serde_json::Value {
    serde_json::json!({
        "quad": QuadState::from_u8(tel.quad_state).map(|q| q.name()),
        "arm": ArmState::from_u8(tel.arm_state).map(|a| a.name()),
        "failsafe": FailsafeState::from_u8(tel.failsafe).map(|f| f.name()),
        "picks": tel.picks,
        "releases": tel.releases,
    })
}

/// The newest accepted pose, turned into what the controller needs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct PoseEstimate {
    stamp_ns: u64,
    /// Quad centre (the marker offset calibrated out), world frame.
    position: Vector3<f64>,
    attitude: UnitQuaternion<f64>,
    yaw: f64,
}

/// What one cycle decided to fly.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Decision {
    sticks: Sticks,
    mode: PwmMode,
    arm: ArmCommand,
    /// Position set point and desired velocity, when the outer loop flew.
    flown: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// The mission flown in AUTO, once it has a hold point.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct ActiveMission {
    event: Event,
    hold_point: Vector3<f64>,
    heading: f64,
    geofence: Geofence,
    /// The geofence holds the pickup / the dropoff (a place not tracked yet when the mission
    /// started is added when it is first seen).
    fenced: [bool; 2],
}

#[derive(Clone, Serialize, Deserialize)]
pub struct Pipeline {
    period_s: f64,
    failsafe_cfg: FailsafeConfig,
    rc_cfg: RcConfig,
    tune_bounds: TuneBounds,
    marker_offset: Vector3<f64>,
    transit_target: Vector3<f64>,
    chase_half_range_m: f64,
    servo_map: ServoMap,
    gripper_open_deg: f64,

    pose_gate: PoseGate,
    rc_gate: RcGate,
    servo_gate: ServoGate,
    monitor: FailsafeMonitor,
    mode: ModeLogic,
    transit: TransitFsm,
    pick_place: PickPlaceFsm,
    arm: ArmFsm,
    outer: OuterLoop,
    velocity: VelocityEstimator,
    dropoff_velocity: VelocityEstimator,

    pose: Option<PoseEstimate>,
    pickup: Option<Vector3<f64>>,
    dropoff: Option<Vector3<f64>>,
    /// Where the dropoff was first seen: its place, which a chased bucket moves about (SPEC §7:
    /// within the chase range of it), so the centre of CHASE's geofence.
    dropoff_place: Option<Vector3<f64>>,
    /// When the pickup / the dropoff was last taken from a pose, for the jump check.
    place_stamps: [Option<u64>; 2],
    /// Place positions dropped for a jump over `pose_max_jump_m` in one frame (SPEC §8's check,
    /// applied to each place as the pose gate applies it to the quad).
    place_jumps: u64,
    #[serde(with = "crate::keyframe::pod::option")]
    rc: Option<RcSample>,
    #[serde(with = "crate::keyframe::pod::option")]
    servo: Option<ServoStatus>,
    mission: Option<ActiveMission>,
    /// AUTO was selected (or the event changed) and the mission waits for a good pose.
    mission_pending: bool,
    /// Where the vehicle holds or lands during an RC-loss failsafe.
    failsafe_hold: Option<Vector3<f64>>,
    /// Open-loop braking after the position was lost: sticks and until when.
    brake: Option<(Sticks, u64)>,
    /// The wind trim held while the position is lost.
    trim: Sticks,
    was_position_lost: bool,
    /// The outer loop flew this cycle / the previous cycle (it restarts clean after a gap).
    outer_active: bool,
    outer_was_active: bool,
    last_now: Option<u64>,
    last_servo_counts: [u16; SERVO_COUNT],

    cycle: u64,
    rejected: [u64; REJECTION_COUNT],
    accepted: [u64; 3],
    picks: u32,
    releases: u32,
    tune_result: TuneResult,
    tune_request_id: u64,
    /// Per cycle, so not part of the state a keyframe holds.
    #[serde(skip)]
    tune_answers: TuneAnswers,
    out: Outputs,
}

impl Pipeline {
    pub fn new(cfg: &Config) -> Self {
        let fs = cfg.failsafe;
        let period_s = 1.0 / cfg.control_loop.rate_hz;
        let arm = ArmFsm::new(&cfg.arm, &cfg.servo, &cfg.profile.pick, &cfg.profile.gripper);
        let servo_map = ServoMap::from_config(&cfg.servo);
        let home_counts = home_servo_counts(&servo_map, &arm, cfg.servo.gripper_open_deg);
        let mission = &cfg.mission;
        // TRANSIT judges arrival at the points it flies: at least the lowest set point.
        let transit_target = lifted(Vector3::from(mission.transit_target_m));
        let mut pipeline = Self {
            period_s,
            failsafe_cfg: fs,
            rc_cfg: cfg.rc.clone(),
            tune_bounds: cfg.tune,
            marker_offset: Vector3::from(cfg.vehicle.marker_offset_m),
            transit_target,
            chase_half_range_m: mission.chase_half_range_m,
            servo_map,
            gripper_open_deg: cfg.servo.gripper_open_deg,
            pose_gate: PoseGate::new(&fs),
            rc_gate: RcGate::new(&fs),
            servo_gate: ServoGate::new(&fs),
            monitor: FailsafeMonitor::new(&fs),
            mode: ModeLogic::new(s_to_ns(fs.rc_mode_debounce_s)),
            transit: TransitFsm::new(
                transit_target,
                s_to_ns(mission.stay_s),
                mission.reached_distance_m,
                mission.reached_speed_mps,
            ),
            pick_place: PickPlaceFsm::new(
                &cfg.profile.pick,
                &cfg.profile.release,
                Vector3::from(cfg.vehicle.arm_base_offset_m),
                Vector3::from(cfg.arm.home_m),
            ),
            arm,
            outer: OuterLoop::new(&cfg.profile),
            velocity: VelocityEstimator::new(cfg.profile.velocity_filter_hz, 2.0 * fs.pose_timeout_s),
            dropoff_velocity: VelocityEstimator::new(TARGET_VELOCITY_FILTER_HZ, 2.0 * fs.pose_timeout_s),
            pose: None,
            pickup: None,
            dropoff: None,
            dropoff_place: None,
            place_stamps: [None; 2],
            place_jumps: 0,
            rc: None,
            servo: None,
            mission: None,
            mission_pending: false,
            failsafe_hold: None,
            brake: None,
            trim: Sticks::NEUTRAL,
            was_position_lost: false,
            outer_active: false,
            outer_was_active: false,
            last_now: None,
            last_servo_counts: home_counts,
            cycle: 0,
            rejected: [0; REJECTION_COUNT],
            accepted: [0; 3],
            picks: 0,
            releases: 0,
            tune_result: TuneResult::None,
            tune_request_id: 0,
            tune_answers: TuneAnswers::default(),
            out: Outputs::default(),
        };
        pipeline.out.pwm = PwmCommand::neutral();
        pipeline.out.servo_goal.goal = home_counts;
        pipeline.out.servo_goal.torque_enable = [1; SERVO_COUNT];
        pipeline
    }

    /// The outputs of the last cycle.
    pub fn outputs(&self) -> &Outputs {
        &self.out
    }

    /// The answers to the last cycle's tune commands (their `seq` is the service's to set).
    pub fn tune_answers(&self) -> &TuneAnswers {
        &self.tune_answers
    }

    pub fn failsafe_state(&self) -> FailsafeState {
        self.monitor.state()
    }

    pub fn quad_state(&self) -> QuadState {
        self.mission_state()
    }

    pub fn arm_state(&self) -> ArmState {
        self.arm.state()
    }

    pub fn transit_legs(&self) -> u32 {
        self.transit.legs()
    }

    /// Samples rejected per reason since start.
    pub fn rejected(&self) -> &[u64; REJECTION_COUNT] {
        &self.rejected
    }

    /// Samples that passed their input checks so far: pose, rc, servo.
    pub fn accepted(&self) -> &[u64; 3] {
        &self.accepted
    }

    /// One control cycle at monotonic time `now` (ns).
    pub fn step(&mut self, now: u64, inputs: &Inputs) -> &Outputs {
        // Time never runs backwards inside the core, whatever the caller passes.
        let now = self.last_now.map_or(now, |last| now.max(last));
        let dt = match self.last_now {
            Some(prev) => seconds_between(prev, now).clamp(0.0, 0.1),
            None => self.period_s,
        };
        self.last_now = Some(now);
        self.cycle += 1;
        let mut faults = 0u16;
        // Samples beyond what a cycle takes are dropped (the oldest: see `newest`) and counted
        // with those the service could not pass.
        let dropped = [inputs.poses.len(), inputs.rc.len(), inputs.servo.len()]
            .iter()
            .fold(inputs.overflowed, |n, len| n.saturating_add(len.saturating_sub(MAX_SAMPLES_PER_CYCLE) as u64));
        if dropped > 0 {
            let overflow = &mut self.rejected[Rejection::InputOverflow as usize];
            *overflow = overflow.saturating_add(dropped);
            faults |= FaultBit::InputOverflow.mask();
        }

        self.tune_answers.clear();
        for t in inputs.tune {
            self.apply_tune(now, t);
        }
        let mode_change = self.take_rc(now, inputs.rc);
        self.take_servo(now, inputs.servo);
        let new_pose_dt = self.take_poses(now, inputs.poses);
        self.fence_new_places();

        let pose_fresh = !self.pose_gate.tracking_lost()
            && self.pose.is_some_and(|p| self.age_s(now, p.stamp_ns) <= self.failsafe_cfg.pose_timeout_s);
        let rc_fresh = self.rc.is_some_and(|r| self.age_s(now, r.stamp_ns) <= self.failsafe_cfg.rc_timeout_s);
        let servo_fresh = self.servo.is_some_and(|s| self.age_s(now, s.stamp_ns) <= self.failsafe_cfg.servo_timeout_s);

        match mode_change {
            ModeChange::EnteredAuto | ModeChange::EventChanged => {
                self.stop_mission();
                self.mission_pending = true;
            }
            ModeChange::LeftAuto => {
                self.stop_mission();
                self.mission_pending = false;
            }
            ModeChange::None => {}
        }
        let height = if pose_fresh { self.pose.map(|p| p.position.z) } else { None };
        let failsafe = self
            .monitor
            .update(now, &Observations { auto: self.mode.is_auto(), pose_fresh, rc_fresh, height_m: height });
        if self.mission_pending && self.mode.is_auto() && failsafe == FailsafeState::Nominal {
            self.start_mission();
        }

        faults |= self.input_faults(pose_fresh, rc_fresh, servo_fresh);
        let feedback = self.arm_feedback(servo_fresh);
        // The mission judges the effector by the last read-back, fresh or not.
        let effector = if servo_fresh { feedback.effector_m } else { self.arm_feedback_effector() };

        let decision = self.decide(now, dt, failsafe, new_pose_dt, effector);
        if let Some(m) = &self.mission {
            if let Some(p) = &self.pose {
                if !m.geofence.contains(&p.position) {
                    faults |= FaultBit::OutsideGeofence.mask();
                }
            }
        }
        let arm_out = self.arm.step(now, &decision.arm, &feedback);
        if arm_out.unreachable {
            faults |= FaultBit::ArmUnreachable.mask();
        }
        match arm_out.event {
            ArmEvent::Picked => self.picks += 1,
            ArmEvent::Released => self.releases += 1,
            _ => {}
        }
        self.write_outputs(now, &decision, &arm_out, failsafe, faults);
        &self.out
    }

    fn age_s(&self, now: u64, stamp: u64) -> f64 {
        seconds_between(stamp, now)
    }

    fn count(&mut self, r: Result<(), Rejection>, input: usize) -> bool {
        match r {
            Ok(()) => {
                self.accepted[input] += 1;
                true
            }
            Err(reason) => {
                self.rejected[reason as usize] += 1;
                false
            }
        }
    }

    /// Checks every RC sample and feeds each accepted one to the mode logic in order (so a
    /// switch flickering between two samples of one cycle is seen as a flicker); returns the
    /// mode change that resulted, if any.
    fn take_rc(&mut self, now: u64, samples: &[RcSample]) -> ModeChange {
        let mut change = ModeChange::None;
        for s in newest(samples) {
            let r = self.rc_gate.check(now, s);
            if self.count(r, 1) {
                self.rc = Some(*s);
                match self.mode.update(now, Some(s)) {
                    ModeChange::None => {}
                    c => change = c,
                }
            }
        }
        change
    }

    fn take_servo(&mut self, now: u64, samples: &[ServoStatus]) {
        for s in newest(samples) {
            let r = self.servo_gate.check(now, s);
            if self.count(r, 2) {
                self.servo = Some(*s);
            }
        }
    }

    /// Feeds every accepted pose to the estimators; when one arrived this cycle, returns the
    /// time from the previous cycle's newest pose to this cycle's (the sum over a backlog of
    /// several, as the controller's derivative spans them all).
    fn take_poses(&mut self, now: u64, samples: &[PoseSample]) -> Option<f64> {
        let mut new_dt: Option<f64> = None;
        for s in newest(samples) {
            let r = self.pose_gate.check(now, s);
            if self.count(r, 0) {
                if let Some(dt) = self.absorb_pose(s) {
                    new_dt = Some(new_dt.unwrap_or(0.0) + dt);
                }
            }
        }
        new_dt
    }

    fn absorb_pose(&mut self, s: &PoseSample) -> Option<f64> {
        let quad = s.body(Body::Quad);
        // The gate checked the attitude already.
        let attitude = attitude_from_xyzw(quad.orientation_xyzw)?;
        let position = Vector3::from(quad.position_m) - attitude * self.marker_offset;
        let dt = self.velocity.update(s.stamp_ns, position);
        self.pose = Some(PoseEstimate { stamp_ns: s.stamp_ns, position, attitude, yaw: yaw_of(&attitude) });
        if let Some(p) = self.place_from(s, Body::Pickup, 0, self.pickup) {
            self.pickup = Some(p);
        }
        if let Some(d) = self.place_from(s, Body::Dropoff, 1, self.dropoff) {
            self.dropoff_velocity.update(s.stamp_ns, d);
            self.dropoff = Some(d);
            self.dropoff_place.get_or_insert(d);
        }
        dt
    }

    /// A place's position in pose `s` (already through the pose gate, so fresh and advancing):
    /// when tracked, finite, and not further than `pose_max_jump_m` from the last one taken
    /// within the pose timeout (after a longer gap it may have been moved: taken again).
    fn place_from(&mut self, s: &PoseSample, body: Body, i: usize, last: Option<Vector3<f64>>) -> Option<Vector3<f64>> {
        let b = s.body(body);
        if !b.is_tracked() || !b.position_m.iter().all(|v| v.is_finite()) {
            return None;
        }
        let position = Vector3::from(b.position_m);
        let recent = self.place_stamps[i]
            .is_some_and(|stamp| seconds_between(stamp, s.stamp_ns) <= self.failsafe_cfg.pose_timeout_s);
        if recent && last.is_some_and(|l| (position - l).norm() > self.failsafe_cfg.pose_max_jump_m) {
            self.place_jumps += 1;
            return None;
        }
        self.place_stamps[i] = Some(s.stamp_ns);
        Some(position)
    }

    /// Place positions dropped so far for jumping (see `place_from`).
    pub fn place_jumps(&self) -> u64 {
        self.place_jumps
    }

    /// The dropoff's velocity for the mission: zero once the dropoff has not been seen for the
    /// pose timeout (its last velocity would carry the vehicle on after a bucket no one sees),
    /// and never faster than the outer loop flies (one glitching frame must not saturate the
    /// tilt through the feed-forward).
    fn dropoff_velocity_now(&self, now: u64) -> Vector3<f64> {
        let timeout_s = self.failsafe_cfg.pose_timeout_s;
        match self.dropoff_velocity.last_stamp() {
            Some(stamp) if self.age_s(now, stamp) <= timeout_s => {
                self.outer.bounded_feedforward(self.dropoff_velocity.velocity())
            }
            _ => Vector3::zeros(),
        }
    }

    fn input_faults(&self, pose_fresh: bool, rc_fresh: bool, servo_fresh: bool) -> u16 {
        let mut f = 0;
        if !pose_fresh {
            f |= FaultBit::PoseMissing.mask();
        }
        if self.monitor.pose_resuming() {
            f |= FaultBit::PoseResuming.mask();
        }
        if !rc_fresh {
            f |= FaultBit::RcMissing.mask();
        }
        if !servo_fresh {
            f |= FaultBit::ServoMissing.mask();
        }
        if let Some(s) = &self.servo {
            if s.servos.iter().any(|v| v.hardware_error != 0) {
                f |= FaultBit::ServoHardwareError.mask();
            }
            if s.servos.iter().any(|v| v.responding == 0) {
                f |= FaultBit::ServoNotResponding.mask();
            }
            if s.servos.iter().any(|v| !v.position_in_range()) {
                f |= FaultBit::ServoPositionInvalid.mask();
            }
        }
        f
    }

    /// Servo read-back as angles. The joints count only when all three are healthy; the
    /// gripper is judged on its own (a faulty joint must not make the arm let go).
    fn arm_feedback(&self, servo_fresh: bool) -> ArmFeedback {
        let Some(s) = self.servo.filter(|_| servo_fresh) else {
            return ArmFeedback::without_joints(f64::NAN, 0.0);
        };
        let gripper = self.servo_angle(&s, GRIPPER);
        ArmFeedback::new(
            self.arm.geometry(),
            self.joint_angles(&s),
            gripper.map_or(f64::NAN, f64::to_degrees),
            if gripper.is_some() { f64::from(s.servos[GRIPPER].load) } else { 0.0 },
        )
    }

    /// Angle of servo `i`, or `None` when its read-back cannot be used: not answering, a
    /// hardware error, or a position no XL-320 reports (the fault bits say which).
    fn servo_angle(&self, s: &ServoStatus, i: usize) -> Option<f64> {
        let servo = s.servos.get(i).filter(|v| v.is_healthy())?;
        self.servo_map.checked_angle_rad(i, servo.position)
    }

    fn joint_angles(&self, s: &ServoStatus) -> Option<[f64; 3]> {
        Some([self.servo_angle(s, 0)?, self.servo_angle(s, 1)?, self.servo_angle(s, 2)?])
    }

    fn start_mission(&mut self) {
        let Some(pose) = self.pose else { return };
        let event = self.mode.event();
        // The hold point is flown (HOVER, TRANSIT), so it is a point the set points may take.
        let hold = lifted(pose.position);
        let (geofence, fenced) = self.mission_geofence(event, hold);
        self.mission = Some(ActiveMission { event, hold_point: hold, heading: pose.yaw, geofence, fenced });
        self.mission_pending = false;
        match event {
            Event::Transit => self.transit.start(hold),
            Event::PickPlace | Event::Chase => self.pick_place.start(),
            Event::Hover => {}
        }
    }

    /// The geofence of SPEC §8, a box `geofence_margin_m` outside the mission's places: the
    /// hold point; TRANSIT's target; PICK_PLACE's pickup and dropoff; CHASE's pickup and the
    /// dropoff's travel (the chase range either way along x of its place, and where it is).
    /// Also says which of pickup and dropoff it holds (one not seen yet is not).
    fn mission_geofence(&self, event: Event, hold: Vector3<f64>) -> (Geofence, [bool; 2]) {
        let mut places = [hold; 5];
        let mut fenced = [false; 2];
        match event {
            Event::Hover => {}
            Event::Transit => places[1] = self.transit_target,
            Event::PickPlace | Event::Chase => {
                if let Some(p) = self.pickup {
                    places[1] = p;
                    fenced[0] = true;
                }
                if let Some(d) = self.dropoff {
                    places[2] = d;
                    fenced[1] = true;
                }
                if let (Event::Chase, Some(place)) = (event, self.dropoff_place) {
                    let reach = Vector3::new(self.chase_half_range_m, 0.0, 0.0);
                    places[3] = place - reach;
                    places[4] = place + reach;
                }
            }
        }
        (Geofence::around(&places, self.failsafe_cfg.geofence_margin_m), fenced)
    }

    /// Grows the mission's geofence to hold a place seen for the first time since the mission
    /// started (else its set points would stay clamped inside the box of the places it had).
    fn fence_new_places(&mut self) {
        let Some(m) = &self.mission else { return };
        let seen = [self.pickup.is_some(), self.dropoff.is_some()];
        if !matches!(m.event, Event::PickPlace | Event::Chase) || (0..2).all(|i| m.fenced[i] || !seen[i]) {
            return;
        }
        let (fence, fenced) = self.mission_geofence(m.event, m.hold_point);
        if let Some(m) = &mut self.mission {
            m.geofence = Geofence { min: m.geofence.min.inf(&fence.min), max: m.geofence.max.sup(&fence.max) };
            m.fenced = fenced;
        }
    }

    fn stop_mission(&mut self) {
        self.mission = None;
        self.transit.stop();
        self.pick_place.stop();
        self.failsafe_hold = None;
    }

    fn mission_state(&self) -> QuadState {
        match self.mission.map(|m| m.event) {
            None => QuadState::Idle,
            Some(Event::Hover) => QuadState::Hover,
            Some(Event::Transit) => match self.transit.state() {
                TransitState::Idle => QuadState::Idle,
                TransitState::Update => QuadState::TransitUpdate,
                TransitState::Stay => QuadState::TransitStay,
                TransitState::Transit => QuadState::Transit,
            },
            Some(Event::PickPlace | Event::Chase) => self.pick_place.state(),
        }
    }

    /// `effector`: where the last servo read-back puts the effector.
    fn decide(
        &mut self,
        now: u64,
        dt: f64,
        failsafe: FailsafeState,
        new_pose_dt: Option<f64>,
        effector: Option<Vector3<f64>>,
    ) -> Decision {
        self.outer_was_active = self.outer_active;
        self.outer_active = false;
        if !matches!(failsafe, FailsafeState::RcLostHold | FailsafeState::RcLostLand) {
            self.failsafe_hold = None;
        }
        let lost = failsafe.is_position_lost();
        if lost && !self.was_position_lost {
            self.trim = if self.outer_was_active { self.wind_trim() } else { Sticks::NEUTRAL };
            self.brake = self.brake_plan(now);
        }
        self.was_position_lost = lost;
        let carry_or_reset =
            if self.arm.state() == ArmState::PickSuccess { ArmCommand::Carry { aim: None } } else { ArmCommand::Reset };
        let hold_still =
            |sticks: Sticks, arm: ArmCommand| Decision { sticks, mode: PwmMode::Failsafe, arm, flown: None };
        let level = Sticks::NEUTRAL;
        match failsafe {
            FailsafeState::Nominal if !self.mode.is_auto() => {
                Decision { sticks: self.manual_sticks(), mode: PwmMode::Manual, arm: ArmCommand::Reset, flown: None }
            }
            FailsafeState::Nominal => match (self.mission, self.pose) {
                (Some(mission), Some(pose)) => {
                    let (sp, ff, arm) = self.mission_step(now, &mission, &pose, effector);
                    let sp = self.safe_setpoint(&mission, sp);
                    let (sticks, desired) = self.fly(&pose, sp, ff, mission.heading, None, new_pose_dt, dt);
                    Decision { sticks, mode: PwmMode::Auto, arm, flown: Some((sp, desired)) }
                }
                _ => hold_still(level, carry_or_reset),
            },
            FailsafeState::RcLostManual => hold_still(level, ArmCommand::Reset),
            FailsafeState::PositionLostHold => {
                let trimmed = Sticks { pitch_us: self.trim.pitch_us, roll_us: self.trim.roll_us, ..level };
                hold_still(self.braked(now, trimmed), carry_or_reset)
            }
            FailsafeState::PositionLostDescend => {
                let descend = Sticks {
                    thrust_us: self.failsafe_cfg.land_thrust_us,
                    pitch_us: self.trim.pitch_us,
                    roll_us: self.trim.roll_us,
                    ..level
                };
                hold_still(self.braked(now, descend), carry_or_reset)
            }
            FailsafeState::RcLostHold | FailsafeState::RcLostLand => match self.pose {
                Some(pose) => {
                    let hold = *self.failsafe_hold.get_or_insert(pose.position);
                    let heading = self.mission.map_or(pose.yaw, |m| m.heading);
                    let (sp, climb) = if failsafe == FailsafeState::RcLostLand {
                        let limits = (-self.failsafe_cfg.land_speed_mps, LANDING_MAX_CLIMB_MPS);
                        (Vector3::new(hold.x, hold.y, 0.0), Some(limits))
                    } else {
                        (hold, None)
                    };
                    let (sticks, desired) = self.fly(&pose, sp, Vector3::zeros(), heading, climb, new_pose_dt, dt);
                    Decision { sticks, mode: PwmMode::Failsafe, arm: carry_or_reset, flown: Some((sp, desired)) }
                }
                None => hold_still(level, carry_or_reset),
            },
            FailsafeState::Landed => hold_still(Sticks { thrust_us: LANDED_THRUST_US, ..level }, ArmCommand::Reset),
        }
    }

    /// Sticks that decelerate the last measured horizontal velocity, and until when: the flight
    /// controller holds attitude, so without a position fix this is the only brake.
    fn brake_plan(&self, now: u64) -> Option<(Sticks, u64)> {
        let (stick, decel) = (self.failsafe_cfg.brake_stick_us, self.failsafe_cfg.brake_decel_mps2);
        let yaw = self.pose.map_or(0.0, |p| p.yaw);
        let v = crate::control::rotate_world_to_yaw_frame(self.velocity.velocity(), yaw);
        let speed = v.xy().norm();
        if stick <= 0.0 || !speed.is_finite() || speed < 0.05 {
            return None;
        }
        // Pitch above 1500 accelerates along +x_body; roll above 1500 along -y_body.
        let trim = self.trim;
        let sticks = Sticks {
            pitch_us: trim.pitch_us - stick * v.x / speed,
            roll_us: trim.roll_us + stick * v.y / speed,
            ..Sticks::NEUTRAL
        };
        let brake_s = (speed / decel).min(self.failsafe_cfg.position_lost_hold_s);
        Some((sticks, now.saturating_add(s_to_ns(brake_s))))
    }

    /// The pitch and roll sticks that held the vehicle still against the wind when the
    /// position was last known: the velocity loops' integral terms. "Level" in a failsafe
    /// means this trim (1500 in still air), so that a steady wind does not carry the vehicle
    /// off while it has no position.
    fn wind_trim(&self) -> Sticks {
        let trim = |axis: PidAxis, sign: f64| {
            let pid = self.outer.pid(axis);
            pid.config().base_us + sign * pid.integral_us()
        };
        Sticks { pitch_us: trim(PidAxis::Pitch, 1.0), roll_us: trim(PidAxis::Roll, -1.0), ..Sticks::NEUTRAL }
    }

    fn braked(&mut self, now: u64, base: Sticks) -> Sticks {
        match self.brake {
            Some((b, until)) if now < until => Sticks { pitch_us: b.pitch_us, roll_us: b.roll_us, ..base },
            _ => {
                self.brake = None;
                base
            }
        }
    }

    fn mission_step(
        &mut self,
        now: u64,
        mission: &ActiveMission,
        pose: &PoseEstimate,
        effector: Option<Vector3<f64>>,
    ) -> (Vector3<f64>, Vector3<f64>, ArmCommand) {
        let velocity = self.velocity.velocity();
        match mission.event {
            Event::Hover => (mission.hold_point, Vector3::zeros(), ArmCommand::Idle),
            Event::Transit => {
                (self.transit.step(now, pose.position, velocity.norm()), Vector3::zeros(), ArmCommand::Idle)
            }
            Event::PickPlace | Event::Chase => match (self.pickup, self.dropoff) {
                (Some(pickup), Some(dropoff)) => {
                    let out = self.pick_place.step(&MissionContext {
                        now,
                        position: pose.position,
                        velocity,
                        attitude: pose.attitude,
                        pickup,
                        dropoff,
                        dropoff_velocity: self.dropoff_velocity_now(now),
                        arm: self.arm.state(),
                        effector_measured: effector,
                        chasing: mission.event == Event::Chase,
                    });
                    (out.setpoint, out.feedforward_velocity, out.arm)
                }
                // The places are not tracked yet: hold.
                _ => (mission.hold_point, Vector3::zeros(), ArmCommand::Idle),
            },
        }
    }

    fn arm_feedback_effector(&self) -> Option<Vector3<f64>> {
        let joints = self.joint_angles(self.servo.as_ref()?)?;
        self.arm.geometry().fk(joints).ok()
    }

    fn safe_setpoint(&self, mission: &ActiveMission, sp: Vector3<f64>) -> Vector3<f64> {
        lifted(mission.geofence.clamp(sp, GEOFENCE_INSET_M))
    }

    #[allow(clippy::too_many_arguments)]
    fn fly(
        &mut self,
        pose: &PoseEstimate,
        setpoint: Vector3<f64>,
        feedforward: Vector3<f64>,
        heading: f64,
        climb_limits: Option<(f64, f64)>,
        new_pose_dt: Option<f64>,
        dt: f64,
    ) -> (Sticks, Vector3<f64>) {
        if !self.outer_was_active {
            self.outer.reset();
        }
        self.outer_active = true;
        let max = self.failsafe_cfg.max_vertical_speed_mps;
        let out = self.outer.update(&OuterLoopInput {
            position: pose.position,
            velocity: self.velocity.velocity(),
            yaw: pose.yaw,
            setpoint,
            feedforward_velocity: feedforward,
            heading,
            climb_limits: climb_limits.unwrap_or((-max, max)),
            new_measurement_dt: new_pose_dt,
            dt,
        });
        (out.sticks, out.desired_velocity)
    }

    fn manual_sticks(&self) -> Sticks {
        let Some(rc) = &self.rc else {
            return Sticks::NEUTRAL;
        };
        let ch = |i: usize| f64::from(rc.channels_us.get(i).copied().unwrap_or(PWM_NEUTRAL_US));
        Sticks {
            thrust_us: ch(self.rc_cfg.thrust_channel),
            roll_us: ch(self.rc_cfg.roll_channel),
            pitch_us: ch(self.rc_cfg.pitch_channel),
            yaw_us: ch(self.rc_cfg.yaw_channel),
        }
    }

    fn apply_tune(&mut self, now: u64, t: &TuneCommand) {
        let verdict = self.validate_and_apply_tune(t);
        self.tune_request_id = t.request_id;
        self.tune_result = verdict.result;
        if verdict.result != TuneResult::Applied {
            self.rejected[Rejection::TuneInvalid as usize] += 1;
        }
        let gains = PidAxis::from_u8(t.axis).map(|axis| self.outer.pid(axis).gains()).unwrap_or_default();
        self.tune_answers.push(TuneAnswer {
            stamp_ns: now,
            request_id: t.request_id,
            axis: t.axis,
            result: verdict.result as u8,
            field: verdict.field,
            bound_kind: verdict.bound_kind as u8,
            value: verdict.value,
            bound: verdict.bound,
            gains,
            ..TuneAnswer::default()
        });
    }

    fn validate_and_apply_tune(&mut self, t: &TuneCommand) -> TuneVerdict {
        let Some(axis) = PidAxis::from_u8(t.axis) else {
            return TuneVerdict::plain(TuneResult::RejectedAxis);
        };
        let b = self.tune_bounds;
        let current = *self.outer.pid(axis).config();
        let pick = |bit: u8, new: f64, old: f64| if t.fields & bit != 0 { new } else { old };
        let kp = pick(TuneCommand::KP, t.kp, current.kp);
        let ki = pick(TuneCommand::KI, t.ki, current.ki);
        let kd = pick(TuneCommand::KD, t.kd, current.kd);
        let min = pick(TuneCommand::MIN, t.min_us, current.min_us);
        let max = pick(TuneCommand::MAX, t.max_us, current.max_us);
        let fields = [(TuneCommand::KP, kp), (TuneCommand::KI, ki), (TuneCommand::KD, kd)];
        let limits = [(TuneCommand::MIN, min), (TuneCommand::MAX, max)];
        if let Some(&(field, value)) = fields.iter().chain(&limits).find(|(_, v)| !v.is_finite()) {
            return TuneVerdict::broke(TuneResult::RejectedNotFinite, field, value, TuneBound::None, 0.0);
        }
        let gain_max = [(TuneBound::KpMax, b.kp_max), (TuneBound::KiMax, b.ki_max), (TuneBound::KdMax, b.kd_max)];
        for (&(field, value), (bound_kind, bound)) in fields.iter().zip(gain_max) {
            if value < 0.0 {
                return TuneVerdict::broke(TuneResult::RejectedOutOfBounds, field, value, TuneBound::Zero, 0.0);
            }
            if value > bound {
                return TuneVerdict::broke(TuneResult::RejectedOutOfBounds, field, value, bound_kind, bound);
            }
        }
        // Before the checks against the base, which an inverted range always fails one of.
        if min > max {
            return TuneVerdict::broke(TuneResult::RejectedMinAboveMax, TuneCommand::MIN, min, TuneBound::MaxUs, max);
        }
        for (field, value) in limits {
            if value < b.output_min_us {
                let bound = (TuneBound::OutputMinUs, b.output_min_us);
                return TuneVerdict::broke(TuneResult::RejectedOutOfBounds, field, value, bound.0, bound.1);
            }
            if value > b.output_max_us {
                let bound = (TuneBound::OutputMaxUs, b.output_max_us);
                return TuneVerdict::broke(TuneResult::RejectedOutOfBounds, field, value, bound.0, bound.1);
            }
        }
        let excludes_base = TuneResult::RejectedRangeExcludesBase;
        if min > current.base_us {
            return TuneVerdict::broke(excludes_base, TuneCommand::MIN, min, TuneBound::BaseUs, current.base_us);
        }
        if max < current.base_us {
            return TuneVerdict::broke(excludes_base, TuneCommand::MAX, max, TuneBound::BaseUs, current.base_us);
        }
        self.outer.pid_mut(axis).set_gains(kp, ki, kd, min, max);
        TuneVerdict::plain(TuneResult::Applied)
    }

    fn write_outputs(&mut self, now: u64, d: &Decision, arm: &ArmOutput, failsafe: FailsafeState, faults: u16) {
        let sticks = d.sticks;
        let us = |v: f64| {
            if v.is_finite() {
                v.round().clamp(f64::from(PWM_MIN_US), f64::from(PWM_MAX_US)) as u16
            } else {
                PWM_NEUTRAL_US
            }
        };
        self.out.pwm = PwmCommand {
            stamp_ns: now,
            seq: self.cycle,
            source_stamp_ns: self.pose.map_or(0, |p| p.stamp_ns),
            thrust_us: us(sticks.thrust_us),
            pitch_us: us(sticks.pitch_us),
            roll_us: us(sticks.roll_us),
            yaw_us: us(sticks.yaw_us),
            mode: d.mode as u8,
            _pad: [0; 7],
        };

        let gripper_deg = if arm.gripper_deg.is_finite() { arm.gripper_deg } else { self.gripper_open_deg };
        let angles = [arm.joints_rad[0], arm.joints_rad[1], arm.joints_rad[2], gripper_deg.to_radians()];
        for (i, angle) in angles.iter().enumerate() {
            if let Some(c) = self.servo_map.counts(i, *angle) {
                self.last_servo_counts[i] = c;
            }
        }
        self.out.servo_goal = ServoGoal {
            stamp_ns: now,
            seq: self.cycle,
            goal: self.last_servo_counts,
            torque_enable: [1; SERVO_COUNT],
            _pad: [0; 4],
        };

        let velocity = self.velocity.velocity();
        let quad_state = self.mission_state();
        let t = &mut self.out.telemetry;
        t.stamp_ns = now;
        t.seq = self.cycle;
        t.cycle = self.cycle;
        t.mode = self.mode.mode() as u8;
        t.event = self.mode.event() as u8;
        t.quad_state = quad_state as u8;
        t.arm_state = arm.state as u8;
        t.gripper = arm.gripper as u8;
        t.failsafe = failsafe as u8;
        t.faults = faults;
        t.pwm_mode = d.mode as u8;
        t.tune_result = self.tune_result as u8;
        t.tune_request_id = self.tune_request_id;
        if let Some(p) = &self.pose {
            t.position_m = p.position.into();
            t.yaw_rad = p.yaw;
        }
        t.velocity_mps = velocity.into();
        match d.flown {
            Some((sp, desired)) => {
                t.setpoint_m = sp.into();
                t.desired_velocity_mps = desired.into();
                t.position_error_m = (sp - Vector3::from(t.position_m)).into();
            }
            None => {
                t.setpoint_m = t.position_m;
                t.desired_velocity_mps = [0.0; 3];
                t.position_error_m = [0.0; 3];
            }
        }
        t.effector_goal_m = arm.effector_goal.into();
        for axis in PidAxis::ALL {
            t.gains[axis as usize] = self.outer.pid(axis).gains();
        }
        self.rejected[Rejection::RcModeFlicker as usize] = self.mode.flickers();
        t.rejected = self.rejected;
        t.accepted = self.accepted;
        t.picks = self.picks;
        t.releases = self.releases;
    }
}

/// `p` raised to the lowest set point.
fn lifted(mut p: Vector3<f64>) -> Vector3<f64> {
    p.z = p.z.max(MIN_SETPOINT_HEIGHT_M);
    p
}

/// The newest [`MAX_SAMPLES_PER_CYCLE`] of `samples` (which come oldest first).
fn newest<T>(samples: &[T]) -> &[T] {
    &samples[samples.len().saturating_sub(MAX_SAMPLES_PER_CYCLE)..]
}

/// Servo counts of the arm at home with the gripper open.
fn home_servo_counts(map: &ServoMap, arm: &ArmFsm, gripper_open_deg: f64) -> [u16; SERVO_COUNT] {
    let j = arm.home_joints();
    let angles = [j[0], j[1], j[2], gripper_open_deg.to_radians()];
    let mut counts = [POSITION_CENTER; SERVO_COUNT];
    for (i, a) in angles.iter().enumerate() {
        if let Some(c) = map.counts(i, *a) {
            counts[i] = c;
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::ServoState;
    use crate::proto::xl320::POSITION_MAX;

    const MS: u64 = 1_000_000;
    const GRIPPER_LOAD: i16 = 300;

    fn pipeline() -> Pipeline {
        Pipeline::new(&Config::load_default().expect("default config"))
    }

    /// Every servo answering, without error, where the pipeline last sent it (home).
    fn status_at_home(p: &Pipeline, stamp_ns: u64) -> ServoStatus {
        let mut servos = [ServoState { responding: 1, ..ServoState::default() }; SERVO_COUNT];
        for (servo, &goal) in servos.iter_mut().zip(p.outputs().servo_goal.goal.iter()) {
            servo.position = goal;
        }
        servos[GRIPPER].load = GRIPPER_LOAD;
        ServoStatus { stamp_ns, seq: 1, servos }
    }

    fn faults_after(p: &mut Pipeline, status: ServoStatus) -> u16 {
        p.step(status.stamp_ns, &Inputs { servo: &[status], ..Inputs::default() }).telemetry.faults
    }

    fn reports_invalid_position(faults: u16) -> bool {
        faults & FaultBit::ServoPositionInvalid.mask() != 0
    }

    #[test]
    fn servo_positions_in_range_feed_the_arm() {
        let mut p = pipeline();
        let status = status_at_home(&p, 100 * MS);
        assert!(!reports_invalid_position(faults_after(&mut p, status)));
        let fb = p.arm_feedback(true);
        assert!(fb.joints_rad.is_some());
        assert!(fb.gripper_deg.is_finite());
        assert_eq!(fb.gripper_load, f64::from(GRIPPER_LOAD));
        assert!(p.arm_feedback_effector().is_some());
    }

    #[test]
    fn a_joint_position_above_the_servo_range_is_reported_and_not_used() {
        for bad in [POSITION_MAX + 1, u16::MAX] {
            let mut p = pipeline();
            let mut status = status_at_home(&p, 100 * MS);
            status.servos[1].position = bad;
            assert!(reports_invalid_position(faults_after(&mut p, status)), "position {bad}");
            let fb = p.arm_feedback(true);
            assert_eq!(fb.joints_rad, None, "position {bad} reached the joints");
            assert_eq!(p.arm_feedback_effector(), None, "position {bad} reached forward kinematics");
            assert!(fb.gripper_deg.is_finite(), "a faulty joint leaves the gripper's read-back alone");
            assert_eq!(p.arm_state(), ArmState::Reset, "SPEC §8: a servo fault resets the arm");
        }
    }

    #[test]
    fn the_input_overflow_count_stops_at_its_maximum() {
        let mut p = pipeline();
        for now in [100 * MS, 101 * MS] {
            p.step(now, &Inputs { overflowed: u64::MAX, ..Inputs::default() });
        }
        assert_eq!(p.rejected()[Rejection::InputOverflow as usize], u64::MAX);
    }

    #[test]
    fn a_gripper_position_above_the_servo_range_is_reported_and_not_used() {
        for bad in [POSITION_MAX + 1, u16::MAX] {
            let mut p = pipeline();
            let mut status = status_at_home(&p, 100 * MS);
            status.servos[GRIPPER].position = bad;
            assert!(reports_invalid_position(faults_after(&mut p, status)), "position {bad}");
            let fb = p.arm_feedback(true);
            assert!(fb.gripper_deg.is_nan(), "position {bad} reached gripper detection");
            assert_eq!(fb.gripper_load, 0.0);
            assert!(fb.joints_rad.is_some(), "a faulty gripper leaves the joints' read-back alone");
        }
    }

    const CYCLE_NS: u64 = 10 * MS;

    /// A flight in a test: every 10 ms one pose (the quad where it is put, each place where it
    /// is or untracked) and one RC frame (its switches as set).
    struct Flight {
        p: Pipeline,
        now: u64,
        seq: u64,
        quad: Vector3<f64>,
        pickup: Option<Vector3<f64>>,
        dropoff: Option<Vector3<f64>>,
        auto: bool,
        event: Event,
    }

    impl Flight {
        fn new(quad: Vector3<f64>, event: Event) -> Self {
            Self { p: pipeline(), now: 1_000 * MS, seq: 0, quad, pickup: None, dropoff: None, auto: false, event }
        }

        fn pose(&self) -> PoseSample {
            let body = |at: Option<Vector3<f64>>| crate::msg::RigidBody {
                tracking_valid: u8::from(at.is_some()),
                position_m: at.unwrap_or_else(Vector3::zeros).into(),
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
                ..Default::default()
            };
            let mut pose =
                PoseSample { stamp_ns: self.now, seq: self.seq, frame_number: self.seq, ..Default::default() };
            // The marker set sits off the centre the pipeline estimates.
            *pose.body_mut(Body::Quad) = body(Some(self.quad + self.p.marker_offset));
            *pose.body_mut(Body::Pickup) = body(self.pickup);
            *pose.body_mut(Body::Dropoff) = body(self.dropoff);
            pose
        }

        fn cycle(&mut self) -> Outputs {
            self.now += CYCLE_NS;
            self.seq += 1;
            let rc = RcSample {
                stamp_ns: self.now,
                seq: self.seq,
                channels_us: [PWM_NEUTRAL_US; crate::msg::RC_CHANNELS],
                mode: if self.auto { crate::msg::RcMode::Auto } else { crate::msg::RcMode::Manual } as u8,
                event: self.event as u8,
                ..Default::default()
            };
            let pose = self.pose();
            *self.p.step(self.now, &Inputs { poses: &[pose], rc: &[rc], ..Inputs::default() })
        }

        fn cycles(&mut self, n: usize) -> Outputs {
            for _ in 1..n {
                self.cycle();
            }
            self.cycle()
        }

        fn engage(&mut self) {
            self.auto = true;
            self.cycles(20);
            assert!(self.p.mission.is_some(), "the mission started");
        }

        fn mission(&self) -> ActiveMission {
            self.p.mission.expect("a mission")
        }
    }

    const PICKUP: Vector3<f64> = Vector3::new(1.5, 0.0, 0.75);
    const DROPOFF: Vector3<f64> = Vector3::new(-0.5, 1.0, 0.0);

    fn near(a: Vector3<f64>, b: Vector3<f64>) -> bool {
        (a - b).norm() < 1e-9
    }

    #[test]
    fn places_first_seen_after_the_mission_started_join_its_geofence() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 1.0), Event::PickPlace);
        f.engage();
        assert_eq!(f.mission().fenced, [false, false]);
        f.pickup = Some(PICKUP);
        f.dropoff = Some(DROPOFF);
        let out = f.cycle();
        let m = f.mission();
        assert_eq!(m.fenced, [true, true]);
        assert!(m.geofence.contains(&PICKUP) && m.geofence.contains(&DROPOFF), "{:?}", m.geofence);
        // Flown unclamped to the block, not held inside the hold point's box.
        let pick = f.p.pick_place.pick_setpoint(PICKUP);
        assert!(near(Vector3::from(out.telemetry.setpoint_m), pick), "{:?} for {pick:?}", out.telemetry.setpoint_m);
        // Later cycles leave the box as it is.
        f.cycles(5);
        assert_eq!(f.mission().geofence, m.geofence);
    }

    #[test]
    fn a_pick_place_geofence_is_the_box_around_its_places_only() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 1.0), Event::PickPlace);
        f.pickup = Some(PICKUP);
        f.dropoff = Some(DROPOFF);
        // TRANSIT's target is not one of PICK_PLACE's places.
        f.p.transit_target = Vector3::new(5.0, 5.0, 5.0);
        f.engage();
        let fence = f.mission().geofence;
        assert!(near(fence.min, Vector3::new(-1.5, -1.0, -1.0)), "{fence:?}");
        assert!(near(fence.max, Vector3::new(2.5, 2.0, 2.0)), "{fence:?}");
    }

    #[test]
    fn chases_geofence_is_centred_on_the_buckets_place_not_where_it_is_at_the_start() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 1.0), Event::Chase);
        f.pickup = Some(PICKUP);
        f.dropoff = Some(DROPOFF);
        f.cycles(10);
        // The bucket has moved 0.8 m along x when the pilot selects AUTO.
        f.dropoff = Some(DROPOFF + Vector3::new(0.8, 0.0, 0.0));
        f.cycles(10);
        f.engage();
        let fence = f.mission().geofence;
        let range = f.p.chase_half_range_m;
        let margin = f.p.failsafe_cfg.geofence_margin_m;
        assert!((fence.min.x - (DROPOFF.x - range - margin)).abs() < 1e-9, "{fence:?}");
        assert!(fence.max.x >= DROPOFF.x + 0.8 + margin, "{fence:?}");
    }

    #[test]
    fn transit_from_a_hold_point_below_the_lowest_set_point_still_completes_its_legs() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 0.2), Event::Transit);
        f.engage();
        assert_eq!(f.mission().hold_point.z, MIN_SETPOINT_HEIGHT_M);
        // The quad flies where it is told, at up to 2 m/s.
        for _ in 0..2_000 {
            let out = f.cycle();
            let step = Vector3::from(out.telemetry.setpoint_m) - f.quad;
            f.quad += step * (0.02 / step.norm()).min(1.0);
            if f.p.transit_legs() >= 2 {
                return;
            }
        }
        panic!("{} legs flown, stuck at {:?}", f.p.transit_legs(), f.quad);
    }

    #[test]
    fn the_dropoffs_velocity_is_bounded_and_forgotten_once_the_dropoff_is_not_seen() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 1.0), Event::Chase);
        for i in 0..100 {
            f.dropoff = Some(DROPOFF + Vector3::new(0.005 * f64::from(i), 0.0, 0.0));
            f.cycle();
        }
        let v = f.p.dropoff_velocity_now(f.now);
        assert!((v - Vector3::new(0.5, 0.0, 0.0)).norm() < 0.01, "{v:?}");
        // One frame 0.25 m off (under the jump check's 0.3 m): 25 m/s raw.
        f.dropoff = f.dropoff.map(|d| d + Vector3::new(0.25, 0.0, 0.0));
        f.cycle();
        let v = f.p.dropoff_velocity_now(f.now);
        assert!(v.norm() <= 1.5 + 1e-9 && v.x > 1.0, "{v:?}");
        // Not seen for the pose timeout: no velocity to follow.
        f.dropoff = None;
        f.cycles(4);
        assert!(f.p.dropoff_velocity_now(f.now).norm() > 1.0, "within the timeout");
        f.cycles(2);
        assert_eq!(f.p.dropoff_velocity_now(f.now), Vector3::zeros());
    }

    #[test]
    fn a_place_that_jumps_in_one_frame_is_not_taken_until_the_jump_has_lasted_the_pose_timeout() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 1.0), Event::PickPlace);
        f.pickup = Some(PICKUP);
        f.dropoff = Some(DROPOFF);
        f.cycles(5);
        let moved = DROPOFF + Vector3::new(0.0, 1.0, 0.0);
        // A glitch of one frame, 1 m off: dropped, counted; the next frame is where it was.
        f.dropoff = Some(moved);
        f.cycle();
        assert_eq!((f.p.dropoff, f.p.place_jumps()), (Some(DROPOFF), 1));
        f.dropoff = Some(DROPOFF);
        f.cycle();
        assert_eq!(f.p.dropoff, Some(DROPOFF));
        // Moved for good (put down elsewhere): taken once nothing nearer has come for the timeout.
        f.dropoff = Some(moved);
        let timeout_cycles = (f.p.failsafe_cfg.pose_timeout_s * 1e9 / CYCLE_NS as f64).ceil() as usize;
        f.cycles(timeout_cycles);
        assert_eq!(f.p.dropoff, Some(DROPOFF), "still held within the timeout");
        f.cycles(2);
        assert_eq!(f.p.dropoff, Some(moved));
        assert_eq!(f.p.pickup, Some(PICKUP), "the other place unaffected");
        assert_eq!(f.p.place_jumps(), 1 + timeout_cycles as u64);
    }

    #[test]
    fn more_samples_than_a_cycle_takes_keep_the_newest_and_count_the_rest() {
        let mut f = Flight::new(Vector3::new(0.0, 0.0, 1.0), Event::Hover);
        f.cycle();
        let extra = 8;
        let poses: Vec<PoseSample> = (0..MAX_SAMPLES_PER_CYCLE + extra)
            .map(|_| {
                f.seq += 1;
                f.now += MS;
                f.quad.x += 0.001;
                f.pose()
            })
            .collect();
        let out = *f.p.step(f.now, &Inputs { poses: &poses, overflowed: 3, ..Inputs::default() });
        assert_eq!(f.p.pose.map(|p| p.stamp_ns), Some(f.now), "the newest pose is the one used");
        assert_eq!(f.p.rejected()[Rejection::InputOverflow as usize], extra as u64 + 3);
        assert_ne!(out.telemetry.faults & FaultBit::InputOverflow.mask(), 0);
    }

    fn tune(axis: PidAxis, fields: u8, values: TuneCommand) -> TuneCommand {
        TuneCommand { axis: axis as u8, fields, request_id: 7, ..values }
    }

    fn answer_to(p: &mut Pipeline, command: TuneCommand) -> TuneAnswer {
        p.step(100 * MS, &Inputs { tune: &[command], ..Inputs::default() });
        assert_eq!(p.tune_answers().as_slice().len(), 1);
        p.tune_answers().as_slice()[0]
    }

    #[test]
    fn an_output_range_that_leaves_out_the_base_is_rejected_as_such_naming_the_base() {
        let mut p = pipeline();
        let base = p.outer.pid(PidAxis::Thrust).config().base_us;
        let bounds = p.tune_bounds;
        let min = base + 100.0;
        assert!(min < bounds.output_max_us, "inside [tune]'s band");
        let a = answer_to(
            &mut p,
            tune(PidAxis::Thrust, TuneCommand::MIN, TuneCommand { min_us: min, ..Default::default() }),
        );
        assert_eq!(TuneResult::from_u8(a.result), Some(TuneResult::RejectedRangeExcludesBase));
        assert_eq!(
            (a.field, a.value, TuneBound::from_u8(a.bound_kind), a.bound),
            (TuneCommand::MIN, min, Some(TuneBound::BaseUs), base)
        );
        assert!(
            a.describe().contains(&format!("min_us {min} is above the thrust PID's base {base} us")),
            "{}",
            a.describe()
        );
        assert_eq!(p.outputs().telemetry.tune_result, TuneResult::RejectedRangeExcludesBase as u8);
        let max = base - 100.0;
        let a = answer_to(
            &mut p,
            tune(PidAxis::Thrust, TuneCommand::MAX, TuneCommand { max_us: max, ..Default::default() }),
        );
        assert_eq!(TuneResult::from_u8(a.result), Some(TuneResult::RejectedRangeExcludesBase));
        assert!(
            a.describe().contains(&format!("max_us {max} is below the thrust PID's base {base} us")),
            "{}",
            a.describe()
        );
    }

    #[test]
    fn an_inverted_output_range_is_rejected_as_min_above_max() {
        let mut p = pipeline();
        let inverted = TuneCommand { min_us: 1900.0, max_us: 1100.0, ..Default::default() };
        let a = answer_to(&mut p, tune(PidAxis::Thrust, TuneCommand::MIN | TuneCommand::MAX, inverted));
        assert_eq!(TuneResult::from_u8(a.result), Some(TuneResult::RejectedMinAboveMax));
        assert_eq!(a.describe(), "rejected: min_us 1900 is above max_us 1100");
        // Out of [tune]'s band: the field and the bound named.
        let high = TuneCommand { max_us: 2500.0, ..Default::default() };
        let a = answer_to(&mut p, tune(PidAxis::Thrust, TuneCommand::MAX, high));
        assert_eq!(TuneResult::from_u8(a.result), Some(TuneResult::RejectedOutOfBounds));
        assert!(a.describe().contains("max_us 2500 is above config [tune] output_max_us"), "{}", a.describe());
        let huge = TuneCommand { kp: 1e9, ..Default::default() };
        let a = answer_to(&mut p, tune(PidAxis::Roll, TuneCommand::KP, huge));
        assert!(a.describe().contains("kp 1000000000 is above config [tune] kp_max"), "{}", a.describe());
    }

    #[test]
    fn every_tune_command_of_a_cycle_is_answered_in_order() {
        let mut p = pipeline();
        let good = tune(PidAxis::Pitch, TuneCommand::KP, TuneCommand { kp: 600.0, ..Default::default() });
        let bad = TuneCommand { request_id: 8, axis: PidAxis::Roll as u8, kp: f64::NAN, ..good };
        p.step(100 * MS, &Inputs { tune: &[good, bad], ..Inputs::default() });
        let answers: Vec<(u64, u8, f64)> =
            p.tune_answers().as_slice().iter().map(|a| (a.request_id, a.result, a.gains.kp)).collect();
        let roll_kp = p.outer.pid(PidAxis::Roll).gains().kp;
        assert_eq!(answers, [(7, TuneResult::Applied as u8, 600.0), (8, TuneResult::RejectedNotFinite as u8, roll_kp)]);
        // More than a cycle answers: all applied, the rest counted.
        let many = [good; MAX_TUNES_PER_CYCLE + 2];
        p.step(110 * MS, &Inputs { tune: &many, ..Inputs::default() });
        assert_eq!((p.tune_answers().as_slice().len(), p.tune_answers().unanswered()), (MAX_TUNES_PER_CYCLE, 2));
        p.step(120 * MS, &Inputs::default());
        assert!(p.tune_answers().as_slice().is_empty(), "answers are the last cycle's");
    }

    #[test]
    fn the_fault_clears_once_the_positions_are_back_in_range() {
        let mut p = pipeline();
        let mut status = status_at_home(&p, 100 * MS);
        status.servos[0].position = u16::MAX;
        assert!(reports_invalid_position(faults_after(&mut p, status)));
        let status = ServoStatus { seq: 2, ..status_at_home(&p, 110 * MS) };
        assert!(!reports_invalid_position(faults_after(&mut p, status)));
        assert!(p.arm_feedback(true).joints_rad.is_some());
    }
}
