//! The arm FSM (paper Fig. 10, two layers): IDLE → PICKING {REACH, GRASP, RETRACT} →
//! PICK_SUCCESS → DROPPING → RESET → IDLE. An unreachable goal, a lost block, a bad grasp or a
//! servo fault → RESET, which puts the effector home and opens the gripper.

use super::gripper::{GripperDetector, GripperStatus};
use crate::config::{ArmConfig, GripperConfig, PickConfig, ServoConfig};
use crate::kinematics::{DeltaGeometry, KinError};
use crate::s_to_ns;
use nalgebra::Vector3;
use std::cell::Cell;

#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum ArmState {
    #[default]
    Idle = 0,
    /// PICKING / REACH: over the block, then down to it.
    Reach = 1,
    /// PICKING / GRASP: closing the jaws.
    Grasp = 2,
    /// PICKING / RETRACT: lifting the block home.
    Retract = 3,
    PickSuccess = 4,
    Dropping = 5,
    Reset = 6,
}

impl ArmState {
    pub const ALL: [ArmState; 7] = [
        ArmState::Idle,
        ArmState::Reach,
        ArmState::Grasp,
        ArmState::Retract,
        ArmState::PickSuccess,
        ArmState::Dropping,
        ArmState::Reset,
    ];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            ArmState::Idle => "idle",
            ArmState::Reach => "picking/reach",
            ArmState::Grasp => "picking/grasp",
            ArmState::Retract => "picking/retract",
            ArmState::PickSuccess => "pick_success",
            ArmState::Dropping => "dropping",
            ArmState::Reset => "reset",
        }
    }

    pub fn is_picking(self) -> bool {
        matches!(self, ArmState::Reach | ArmState::Grasp | ArmState::Retract)
    }
}

/// What the quad FSM asks of the arm this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmCommand {
    /// Stay (or go) home, gripper open.
    Idle,
    /// Pick the block at this grasp point (arm base frame), updated every cycle.
    Pick { target: Vector3<f64> },
    /// Hold the block; put the effector at `aim` (arm base frame) when given and reachable.
    Carry { aim: Option<Vector3<f64>> },
    /// Open the gripper.
    Drop,
    /// Abort whatever is going on.
    Reset,
}

/// What happened this cycle, for the quad FSM and the counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ArmEvent {
    #[default]
    None,
    Picked,
    Released,
    LostBlock,
    PoleBase,
    Miss,
    Unreachable,
    Timeout,
    ServoFault,
}

/// Servo read-back turned into angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmFeedback {
    /// Joint angles from the servos; `None` when the servo status is missing or a joint servo
    /// is unhealthy.
    pub joints_rad: Option<[f64; 3]>,
    /// Gripper jaw angle; NaN when the gripper servo is missing or unhealthy.
    pub gripper_deg: f64,
    pub gripper_load: f64,
    /// Where the joints put the effector (forward kinematics of `joints_rad`, taken once a
    /// cycle for everything that needs it); `None` with no joints or no solution.
    pub effector_m: Option<Vector3<f64>>,
}

impl ArmFeedback {
    pub fn new(geometry: &DeltaGeometry, joints_rad: Option<[f64; 3]>, gripper_deg: f64, gripper_load: f64) -> Self {
        let effector_m = joints_rad.and_then(|j| geometry.fk(j).ok());
        Self { joints_rad, gripper_deg, gripper_load, effector_m }
    }

    /// No joints to read.
    pub const fn without_joints(gripper_deg: f64, gripper_load: f64) -> Self {
        Self { joints_rad: None, gripper_deg, gripper_load, effector_m: None }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmOutput {
    pub state: ArmState,
    pub event: ArmEvent,
    pub gripper: GripperStatus,
    /// Effector goal, arm base frame.
    pub effector_goal: Vector3<f64>,
    /// Joint goals solving `effector_goal` (the last reachable goal if it is not).
    pub joints_rad: [f64; 3],
    pub gripper_deg: f64,
    /// The goal asked for this cycle was unreachable.
    pub unreachable: bool,
    /// Effector from the servo read-back (forward kinematics), arm base frame.
    pub effector_measured: Option<Vector3<f64>>,
}

/// Effector within this of home counts as home.
const HOME_TOLERANCE_M: f64 = 0.01;
/// RESET gives up waiting for the arm to get home after this.
const RESET_TIMEOUT_S: f64 = 2.0;
/// How long a carried block is held while a joint is faulty (its gripper working) before the arm
/// resets as SPEC §8 asks: a glitch passes without dropping the block anywhere, a servo that
/// stays faulty does not keep the vehicle waiting with it.
const JOINT_FAULT_HOLD_S: f64 = 1.0;
/// The approach point above the block counts as reached within this multiple of the reach
/// tolerance: it only needs to clear the block, not to be precise.
const APPROACH_TOLERANCE_FACTOR: f64 = 3.0;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ArmFsm {
    geometry: DeltaGeometry,
    home: Vector3<f64>,
    home_joints: [f64; 3],
    /// Whether `home_joints` is inverse kinematics' answer for `home` (else \[0; 3\]).
    home_reachable: bool,
    approach_above_m: f64,
    reach_tolerance_m: f64,
    reach_timeout_ns: u64,
    grasp_timeout_ns: u64,
    reset_timeout_ns: u64,
    joint_fault_hold_ns: u64,
    open_deg: f64,
    close_deg: f64,
    detector: GripperDetector,
    state: ArmState,
    since: u64,
    descending: bool,
    joints: [f64; 3],
    goal: Vector3<f64>,
    /// When the joints stopped answering while a block was held (None: they answer).
    joint_fault_since: Option<u64>,
}

/// Inverse kinematics' answer: the joint angles, or why there are none.
type IkAnswer = Result<[f64; 3], KinError>;
/// A point inverse kinematics was asked for, and its answer.
type Solution = (Vector3<f64>, IkAnswer);

/// Inverse kinematics solved during one cycle: the last points asked for and their answers.
#[derive(Default)]
struct Solved {
    answers: Cell<[Option<Solution>; 2]>,
    next: Cell<usize>,
}

impl Solved {
    fn get_or_solve(&self, p: Vector3<f64>, solve: impl FnOnce() -> IkAnswer) -> IkAnswer {
        let mut answers = self.answers.get();
        if let Some((_, answer)) = answers.iter().flatten().find(|(q, _)| same_point(*q, p)) {
            return *answer;
        }
        let answer = solve();
        let slot = self.next.get();
        answers[slot] = Some((p, answer));
        self.answers.set(answers);
        self.next.set((slot + 1) % answers.len());
        answer
    }
}

/// Bit for bit: a point another answer is kept for must give the same answer (so -0.0 is not 0.0).
fn same_point(a: Vector3<f64>, b: Vector3<f64>) -> bool {
    a.iter().zip(b.iter()).all(|(x, y)| x.to_bits() == y.to_bits())
}

impl ArmFsm {
    pub fn new(arm: &ArmConfig, servo: &ServoConfig, pick: &PickConfig, gripper: &GripperConfig) -> Self {
        let geometry = DeltaGeometry::from_config(arm);
        let home = Vector3::from(arm.home_m);
        let home_ik = geometry.ik(home);
        let home_joints = home_ik.unwrap_or([0.0; 3]);
        Self {
            geometry,
            home,
            home_joints,
            home_reachable: home_ik.is_ok(),
            approach_above_m: pick.approach_above_m,
            reach_tolerance_m: pick.reach_tolerance_m,
            reach_timeout_ns: s_to_ns(pick.reach_timeout_s),
            grasp_timeout_ns: s_to_ns(pick.grasp_timeout_s),
            reset_timeout_ns: s_to_ns(RESET_TIMEOUT_S),
            joint_fault_hold_ns: s_to_ns(JOINT_FAULT_HOLD_S),
            open_deg: servo.gripper_open_deg,
            close_deg: servo.gripper_close_deg,
            detector: GripperDetector::new(gripper),
            state: ArmState::Idle,
            since: 0,
            descending: false,
            joints: home_joints,
            goal: home,
            joint_fault_since: None,
        }
    }

    pub fn state(&self) -> ArmState {
        self.state
    }

    pub fn geometry(&self) -> &DeltaGeometry {
        &self.geometry
    }

    pub fn home(&self) -> Vector3<f64> {
        self.home
    }

    fn enter(&mut self, state: ArmState, now: u64) {
        self.state = state;
        self.since = now;
        self.descending = false;
        self.detector.reset();
    }

    fn elapsed(&self, now: u64) -> u64 {
        now.saturating_sub(self.since)
    }

    /// Inverse kinematics of `p`: home's known answer, or one `solved` earlier this cycle
    /// (a target is checked, then made the goal), or solved now.
    fn ik(&self, p: Vector3<f64>, solved: &Solved) -> IkAnswer {
        if self.home_reachable && same_point(p, self.home) {
            return Ok(self.home_joints);
        }
        solved.get_or_solve(p, || self.geometry.ik(p))
    }

    /// One cycle: the command from the quad FSM and the servo read-back in, goals out.
    pub fn step(&mut self, now: u64, cmd: &ArmCommand, fb: &ArmFeedback) -> ArmOutput {
        let solved = Solved::default();
        let (event, goal, gripper_deg, status) = self.decide(now, cmd, fb, &solved);
        let unreachable = match self.ik(goal, &solved) {
            Ok(joints) => {
                self.joints = joints;
                self.goal = goal;
                false
            }
            Err(_) => true,
        };
        ArmOutput {
            state: self.state,
            event,
            gripper: status,
            effector_goal: self.goal,
            joints_rad: self.joints,
            gripper_deg,
            unreachable,
            effector_measured: fb.effector_m,
        }
    }

    fn decide(
        &mut self,
        now: u64,
        cmd: &ArmCommand,
        fb: &ArmFeedback,
        solved: &Solved,
    ) -> (ArmEvent, Vector3<f64>, f64, GripperStatus) {
        let near = |p: Vector3<f64>, tol: f64| fb.effector_m.is_some_and(|m| (m - p).norm() < tol);
        let commanded_gripper = match self.state {
            ArmState::Grasp | ArmState::Retract | ArmState::PickSuccess => self.close_deg,
            _ => self.open_deg,
        };
        let status = self.detector.update(now, commanded_gripper, fb.gripper_deg, fb.gripper_load);
        if let Some(overridden) = self.faults_and_reset(now, cmd, fb, status) {
            return overridden;
        }

        match self.state {
            ArmState::Idle => {
                if let ArmCommand::Pick { target } = cmd {
                    if self.ik(*target, solved).is_err() {
                        return (ArmEvent::Unreachable, self.home, self.open_deg, status);
                    }
                    self.enter(ArmState::Reach, now);
                    return (ArmEvent::None, self.approach_point(*target, solved), self.open_deg, status);
                }
                (ArmEvent::None, self.home, self.open_deg, status)
            }
            ArmState::Reach => {
                let ArmCommand::Pick { target } = *cmd else {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::None, self.home, self.open_deg, status);
                };
                if self.ik(target, solved).is_err() {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::Unreachable, self.home, self.open_deg, status);
                }
                if self.elapsed(now) > self.reach_timeout_ns {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::Timeout, self.home, self.open_deg, status);
                }
                let approach = self.approach_point(target, solved);
                if !self.descending && near(approach, self.reach_tolerance_m * APPROACH_TOLERANCE_FACTOR) {
                    self.descending = true;
                }
                if self.descending && near(target, self.reach_tolerance_m) {
                    self.enter(ArmState::Grasp, now);
                    return (ArmEvent::None, target, self.close_deg, status);
                }
                let goal = if self.descending { target } else { approach };
                (ArmEvent::None, goal, self.open_deg, status)
            }
            ArmState::Grasp => {
                let target = match *cmd {
                    ArmCommand::Pick { target } => target,
                    _ => self.goal,
                };
                let failure = match status {
                    GripperStatus::BlockGrabbed => {
                        self.enter(ArmState::Retract, now);
                        return (ArmEvent::None, self.home, self.close_deg, status);
                    }
                    GripperStatus::PoleBase => Some(ArmEvent::PoleBase),
                    GripperStatus::NoBlock => Some(ArmEvent::Miss),
                    GripperStatus::InMotion if self.elapsed(now) > self.grasp_timeout_ns => Some(ArmEvent::Timeout),
                    GripperStatus::InMotion => None,
                };
                if let Some(event) = failure {
                    self.enter(ArmState::Reset, now);
                    return (event, self.home, self.open_deg, status);
                }
                // A new target out of reach: RESET, as in REACH (SPEC §6), rather than closing
                // the jaws on where the old one was.
                if self.ik(target, solved).is_err() {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::Unreachable, self.home, self.open_deg, status);
                }
                (ArmEvent::None, target, self.close_deg, status)
            }
            ArmState::Retract => {
                if status == GripperStatus::NoBlock {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::LostBlock, self.home, self.open_deg, status);
                }
                if self.elapsed(now) > self.reach_timeout_ns {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::Timeout, self.home, self.open_deg, status);
                }
                if near(self.home, HOME_TOLERANCE_M) {
                    self.enter(ArmState::PickSuccess, now);
                    return (ArmEvent::Picked, self.home, self.close_deg, status);
                }
                (ArmEvent::None, self.home, self.close_deg, status)
            }
            ArmState::PickSuccess => {
                if status == GripperStatus::NoBlock {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::LostBlock, self.home, self.open_deg, status);
                }
                match *cmd {
                    ArmCommand::Drop => {
                        self.enter(ArmState::Dropping, now);
                        (ArmEvent::None, self.goal, self.open_deg, status)
                    }
                    ArmCommand::Carry { aim: Some(aim) } if self.ik(aim, solved).is_ok() => {
                        (ArmEvent::None, aim, self.close_deg, status)
                    }
                    _ => (ArmEvent::None, self.home, self.close_deg, status),
                }
            }
            ArmState::Dropping => {
                if status == GripperStatus::NoBlock {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::Released, self.home, self.open_deg, status);
                }
                if self.elapsed(now) > self.grasp_timeout_ns {
                    self.enter(ArmState::Reset, now);
                    return (ArmEvent::Timeout, self.home, self.open_deg, status);
                }
                (ArmEvent::None, self.goal, self.open_deg, status)
            }
            ArmState::Reset => {
                let home = near(self.home, HOME_TOLERANCE_M) && status == GripperStatus::NoBlock;
                let servos_back = fb.joints_rad.is_some();
                if servos_back && (home || self.elapsed(now) > self.reset_timeout_ns) {
                    self.enter(ArmState::Idle, now);
                }
                (ArmEvent::None, self.home, self.open_deg, status)
            }
        }
    }

    /// What overrides the state's own step: a faulty gripper or joint, or a reset asked for.
    /// `None` lets the state decide.
    fn faults_and_reset(
        &mut self,
        now: u64,
        cmd: &ArmCommand,
        fb: &ArmFeedback,
        status: GripperStatus,
    ) -> Option<(ArmEvent, Vector3<f64>, f64, GripperStatus)> {
        // The gripper itself faulty: nothing it reports can be trusted, so abort whatever needs
        // it (SPEC §8: a servo error resets the arm).
        let gripper_needed =
            matches!(self.state, ArmState::Reach | ArmState::Grasp | ArmState::Retract | ArmState::Dropping);
        if !fb.gripper_deg.is_finite() && gripper_needed {
            self.enter(ArmState::Reset, now);
            return Some((ArmEvent::ServoFault, self.home, self.open_deg, status));
        }
        if fb.joints_rad.is_none() {
            // Carrying with a faulty joint but a working gripper: keep the block and keep the
            // arm where it is, for up to JOINT_FAULT_HOLD_S; letting go would drop the block
            // wherever the vehicle is. That holds for a drop asked for meanwhile too: it was
            // judged with an effector the joints can no longer place, so it waits until they
            // answer again. A block the gripper no longer feels is lost all the same.
            let gripper_works = fb.gripper_deg.is_finite();
            let holding = self.state == ArmState::PickSuccess
                && gripper_works
                && status != GripperStatus::NoBlock
                && !matches!(cmd, ArmCommand::Reset);
            if holding {
                let since = *self.joint_fault_since.get_or_insert(now);
                if now.saturating_sub(since) <= self.joint_fault_hold_ns {
                    return Some((ArmEvent::None, self.goal, self.close_deg, status));
                }
            }
        }
        if fb.joints_rad.is_some() {
            self.joint_fault_since = None;
        }
        if fb.joints_rad.is_none() && !matches!(self.state, ArmState::Reset | ArmState::Dropping) {
            self.enter(ArmState::Reset, now);
            return Some((ArmEvent::ServoFault, self.home, self.open_deg, status));
        }
        if matches!(cmd, ArmCommand::Reset) && !matches!(self.state, ArmState::Reset | ArmState::Idle) {
            self.enter(ArmState::Reset, now);
            return Some((ArmEvent::None, self.home, self.open_deg, status));
        }

        None
    }

    fn approach_point(&self, target: Vector3<f64>, solved: &Solved) -> Vector3<f64> {
        let above = target + Vector3::new(0.0, 0.0, self.approach_above_m);
        if self.ik(above, solved).is_ok() {
            above
        } else {
            target
        }
    }

    /// Joint angles at home, for the initial servo goals.
    pub fn home_joints(&self) -> [f64; 3] {
        self.home_joints
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    const MS: u64 = 1_000_000;

    fn arm() -> ArmFsm {
        let cfg = Config::load_default().expect("default config");
        ArmFsm::new(&cfg.arm, &cfg.servo, &cfg.profile.pick, &cfg.profile.gripper)
    }

    #[test]
    fn inverse_kinematics_asked_again_in_a_cycle_is_not_solved_again_and_answers_as_the_geometry() {
        let fsm = arm();
        let geometry = *fsm.geometry();
        let solved = Solved::default();
        let solves = Cell::new(0);
        let counted = |p: Vector3<f64>| {
            solved.get_or_solve(p, || {
                solves.set(solves.get() + 1);
                geometry.ik(p)
            })
        };
        let (a, b, out_of_reach) = (fsm.home() + Vector3::new(0.01, 0.0, 0.0), fsm.home(), Vector3::new(0.0, 0.0, 5.0));
        for p in [a, b, a, b, out_of_reach, out_of_reach] {
            assert_eq!(counted(p), geometry.ik(p), "{p:?}");
        }
        assert_eq!(solves.get(), 3, "each of three points solved once");
        // -0.0 is another point: its answer is not taken for 0.0's.
        let zero = Vector3::new(0.0, 0.0, -0.12);
        let negative_zero = Vector3::new(-0.0, 0.0, -0.12);
        let _ = counted(zero);
        let _ = counted(negative_zero);
        assert_eq!(solves.get(), 5);
        // Home is answered from what the arm was built with.
        assert_eq!(fsm.ik(fsm.home(), &Solved::default()), geometry.ik(fsm.home()));
        assert!(fsm.home_reachable);
    }

    /// A perfect arm: the joints are where they were commanded last cycle.
    struct Bench {
        fsm: ArmFsm,
        joints: [f64; 3],
    }

    impl Bench {
        fn new() -> Self {
            let fsm = arm();
            let joints = fsm.home_joints();
            Self { fsm, joints }
        }

        fn step(&mut self, t_ms: u64, cmd: ArmCommand, gripper_deg: f64, load: f64) -> ArmOutput {
            let fb = ArmFeedback::new(self.fsm.geometry(), Some(self.joints), gripper_deg, load);
            let out = self.fsm.step(t_ms * MS, &cmd, &fb);
            self.joints = out.joints_rad;
            out
        }
    }

    #[test]
    fn pick_carry_drop_table() {
        let target = Vector3::new(0.0, 0.0, -0.2);
        let pick = ArmCommand::Pick { target };
        let carry = ArmCommand::Carry { aim: None };
        let mut b = Bench::new();
        use ArmEvent as E;
        use ArmState as S;
        // (ms, command, gripper deg, load) -> (state, event)
        let table: &[(u64, ArmCommand, f64, f64, S, E)] = &[
            (0, ArmCommand::Idle, 0.0, 0.0, S::Idle, E::None),
            (10, pick, 0.0, 0.0, S::Reach, E::None),
            (20, pick, 0.0, 0.0, S::Reach, E::None), // at the approach point: descend
            (30, pick, 0.0, 0.0, S::Grasp, E::None), // at the block
            (50, pick, 20.0, 10.0, S::Grasp, E::None),
            (60, pick, 37.5, 600.0, S::Grasp, E::None), // stalled in the window: dwell
            (140, pick, 37.5, 600.0, S::Retract, E::None),
            (150, carry, 37.5, 600.0, S::PickSuccess, E::Picked),
            (170, carry, 37.5, 600.0, S::PickSuccess, E::None),
            (180, ArmCommand::Drop, 37.5, 600.0, S::Dropping, E::None),
            (190, ArmCommand::Drop, 10.0, 10.0, S::Dropping, E::None),
            (200, ArmCommand::Idle, 0.5, 10.0, S::Reset, E::Released),
            (210, ArmCommand::Idle, 0.0, 0.0, S::Idle, E::None),
        ];
        for (t, cmd, deg, load, state, event) in table {
            let out = b.step(*t, *cmd, *deg, *load);
            assert_eq!((out.state, out.event), (*state, *event), "at {t} ms");
        }
    }

    fn grasp(b: &mut Bench) {
        let pick = ArmCommand::Pick { target: Vector3::new(0.0, 0.0, -0.2) };
        for t in 0..3 {
            b.step(t * 10, pick, 0.0, 0.0);
        }
        assert_eq!(b.fsm.state(), ArmState::Grasp);
    }

    /// Read-back with a joint faulty while the gripper holds the block (stalled in its window).
    const JOINT_FAULT_BLOCK_HELD: ArmFeedback = ArmFeedback::without_joints(37.5, 600.0);

    /// A bench whose arm has grasped a block (load on jaws stalled in the block window) and
    /// carries it.
    fn carrying_a_block() -> Bench {
        let mut b = Bench::new();
        grasp(&mut b);
        let pick = ArmCommand::Pick { target: Vector3::new(0.0, 0.0, -0.2) };
        b.step(100, pick, 37.5, 600.0);
        b.step(200, pick, 37.5, 600.0);
        b.step(210, ArmCommand::Carry { aim: None }, 37.5, 600.0);
        assert_eq!(b.fsm.state(), ArmState::PickSuccess);
        b
    }

    #[test]
    fn pole_base_opens_and_resets() {
        let mut b = Bench::new();
        grasp(&mut b);
        let pick = ArmCommand::Pick { target: Vector3::new(0.0, 0.0, -0.2) };
        b.step(100, pick, 22.5, 600.0);
        let out = b.step(200, pick, 22.5, 600.0);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::PoleBase));
        assert_eq!(out.gripper_deg, 0.0, "opens the gripper");
    }

    #[test]
    fn closing_on_nothing_is_a_miss() {
        let mut b = Bench::new();
        grasp(&mut b);
        let out = b.step(100, ArmCommand::Pick { target: Vector3::new(0.0, 0.0, -0.2) }, 54.0, 5.0);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::Miss));
    }

    #[test]
    fn block_lost_while_carried_resets() {
        let mut b = Bench::new();
        grasp(&mut b);
        let pick = ArmCommand::Pick { target: Vector3::new(0.0, 0.0, -0.2) };
        b.step(100, pick, 37.5, 600.0);
        b.step(200, pick, 37.5, 600.0);
        b.step(210, pick, 37.5, 600.0);
        b.step(220, ArmCommand::Carry { aim: None }, 37.5, 600.0);
        assert_eq!(b.fsm.state(), ArmState::PickSuccess);
        let out = b.step(300, ArmCommand::Carry { aim: None }, 54.5, 5.0);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::LostBlock));
    }

    #[test]
    fn a_faulty_gripper_servo_while_dropping_resets_instead_of_waiting_for_ever() {
        let mut b = carrying_a_block();
        b.step(220, ArmCommand::Drop, 37.5, 600.0);
        assert_eq!(b.fsm.state(), ArmState::Dropping);
        let out = b.step(230, ArmCommand::Drop, f64::NAN, 0.0);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::ServoFault));
    }

    #[test]
    fn a_joint_fault_while_carrying_keeps_the_block() {
        let mut b = carrying_a_block();
        assert_eq!(b.fsm.state(), ArmState::PickSuccess);
        let fb = JOINT_FAULT_BLOCK_HELD;
        let out = b.fsm.step(300 * MS, &ArmCommand::Carry { aim: None }, &fb);
        assert_eq!(out.state, ArmState::PickSuccess);
        assert_eq!(out.gripper_deg, 55.0, "the jaws stay closed");
    }

    #[test]
    fn a_drop_asked_for_while_a_joint_is_faulty_waits_for_the_joints_to_answer() {
        let mut b = carrying_a_block();
        let fb = JOINT_FAULT_BLOCK_HELD;
        for t in [300, 400, 500] {
            let out = b.fsm.step(t * MS, &ArmCommand::Drop, &fb);
            assert_eq!((out.state, out.event), (ArmState::PickSuccess, ArmEvent::None), "at {t} ms");
            assert_eq!(out.gripper_deg, 55.0, "the jaws stay closed at {t} ms");
        }
        let out = b.step(600, ArmCommand::Drop, 37.5, 600.0);
        assert_eq!(out.state, ArmState::Dropping);
        assert_eq!(out.gripper_deg, 0.0, "opens once the joints answer");
    }

    #[test]
    fn a_joint_that_stays_faulty_resets_the_arm_after_the_hold() {
        let mut b = carrying_a_block();
        let fb = JOINT_FAULT_BLOCK_HELD;
        let at = |b: &mut Bench, ms: u64| b.fsm.step(ms * MS, &ArmCommand::Drop, &fb);
        assert_eq!(at(&mut b, 300).state, ArmState::PickSuccess);
        assert_eq!(at(&mut b, 1300).state, ArmState::PickSuccess, "held for the whole second");
        let out = at(&mut b, 1301);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::ServoFault));
        assert_eq!(out.gripper_deg, 0.0);
    }

    #[test]
    fn a_block_lost_while_a_joint_is_faulty_is_not_held() {
        let mut b = carrying_a_block();
        // The jaws closed all the way, no load: nothing between them.
        let fb = ArmFeedback::without_joints(55.0, 0.0);
        let out = b.fsm.step(300 * MS, &ArmCommand::Carry { aim: None }, &fb);
        assert_eq!(out.state, ArmState::Reset, "{out:?}");
    }

    #[test]
    fn a_target_out_of_reach_while_grasping_resets_the_arm() {
        let mut b = Bench::new();
        grasp(&mut b);
        // The jaws still closing (in motion) when the target moves out of reach.
        let out = b.step(40, ArmCommand::Pick { target: Vector3::new(0.5, 0.0, -0.2) }, 20.0, 10.0);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::Unreachable));
        assert_eq!(out.gripper_deg, 0.0, "opens the gripper");
        assert!(!out.unreachable, "the goal is home, which is reachable");
    }

    #[test]
    fn unreachable_target_and_servo_fault() {
        let mut b = Bench::new();
        let far = ArmCommand::Pick { target: Vector3::new(0.5, 0.0, -0.2) };
        let out = b.step(0, far, 0.0, 0.0);
        assert_eq!((out.state, out.event), (ArmState::Idle, ArmEvent::Unreachable));
        grasp(&mut b);
        let fb = ArmFeedback::without_joints(f64::NAN, 0.0);
        let out = b.fsm.step(500 * MS, &ArmCommand::Pick { target: Vector3::new(0.0, 0.0, -0.2) }, &fb);
        assert_eq!((out.state, out.event), (ArmState::Reset, ArmEvent::ServoFault));
        // stays in RESET until the servos answer again
        let out = b.fsm.step(5000 * MS, &ArmCommand::Idle, &fb);
        assert_eq!(out.state, ArmState::Reset);
        let out = b.step(5010, ArmCommand::Idle, 0.0, 0.0);
        assert_eq!(out.state, ArmState::Idle);
    }
}
