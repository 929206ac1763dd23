//! The quad FSM of PICK_PLACE and CHASE (paper Fig. 9): IDLE → MOVE_WITHOUT_BLOCK →
//! PICK_UP_BLOCK → MOVE_WITH_BLOCK → DROP_OFF_BLOCK → MOVE_WITHOUT_BLOCK. It sets the position
//! set point and drives the arm FSM with a command every cycle.

use super::arm::{ArmCommand, ArmState};
use crate::config::{PickConfig, ReleaseConfig};
use crate::s_to_ns;
use nalgebra::{UnitQuaternion, Vector3};

/// Every state of the mission layer, as reported in telemetry (`quad_state`).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum QuadState {
    #[default]
    Idle = 0,
    Hover = 1,
    TransitUpdate = 2,
    TransitStay = 3,
    Transit = 4,
    MoveWithoutBlock = 5,
    PickUpBlock = 6,
    MoveWithBlock = 7,
    DropOffBlock = 8,
}

impl QuadState {
    pub const ALL: [QuadState; 9] = [
        QuadState::Idle,
        QuadState::Hover,
        QuadState::TransitUpdate,
        QuadState::TransitStay,
        QuadState::Transit,
        QuadState::MoveWithoutBlock,
        QuadState::PickUpBlock,
        QuadState::MoveWithBlock,
        QuadState::DropOffBlock,
    ];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            QuadState::Idle => "idle",
            QuadState::Hover => "hover",
            QuadState::TransitUpdate => "transit/update",
            QuadState::TransitStay => "transit/stay",
            QuadState::Transit => "transit/transit",
            QuadState::MoveWithoutBlock => "move_without_block",
            QuadState::PickUpBlock => "pick_up_block",
            QuadState::MoveWithBlock => "move_with_block",
            QuadState::DropOffBlock => "drop_off_block",
        }
    }
}

/// What the quad FSM sees each cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionContext {
    pub now: u64,
    /// Quad centre (calibrated), world frame.
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    /// Pickup marker (top of the block on its holder).
    pub pickup: Vector3<f64>,
    /// Dropoff marker (bucket base centre) and its measured velocity.
    pub dropoff: Vector3<f64>,
    pub dropoff_velocity: Vector3<f64>,
    pub arm: ArmState,
    /// Effector from the servo read-back, arm base frame.
    pub effector_measured: Option<Vector3<f64>>,
    /// CHASE: the dropoff moves.
    pub chasing: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionOutput {
    pub state: QuadState,
    pub setpoint: Vector3<f64>,
    pub feedforward_velocity: Vector3<f64>,
    pub arm: ArmCommand,
}

/// MOVE_WITH_BLOCK hands over to DROP_OFF_BLOCK this close (horizontally) to the drop point.
const DROP_APPROACH_RADIUS_M: f64 = 0.3;
/// Max height error to start a pick, metres.
const PICK_HEIGHT_TOLERANCE_M: f64 = 0.05;
/// How far the arm may reach sideways (and up or down) from home to aim the release.
const AIM_MAX_OFFSET_M: f64 = 0.05;
const GRAVITY_MPS2: f64 = 9.81;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PickPlaceFsm {
    pick: PickConfig,
    release: ReleaseConfig,
    release_dwell_ns: u64,
    arm_base_offset: Vector3<f64>,
    arm_home: Vector3<f64>,
    state: QuadState,
    release_since: Option<u64>,
    /// The arm's aim taken when the predicted landing point came inside the release radius, held
    /// until the drop (or until the prediction leaves the radius): a block leaves with the
    /// effector's velocity, and an arm still chasing a moving aim adds to it what the prediction,
    /// made from the vehicle's velocity, does not see.
    dwell_aim: Option<Vector3<f64>>,
    /// The arm has started a pick (so that its reset is a failed pick).
    picking: bool,
    /// Picks failed in a row since the last success (or the start).
    failed_picks: u32,
    /// No new pick before this (the backoff after repeated failures).
    retry_not_before_ns: u64,
}

impl PickPlaceFsm {
    pub fn new(
        pick: &PickConfig,
        release: &ReleaseConfig,
        arm_base_offset: Vector3<f64>,
        arm_home: Vector3<f64>,
    ) -> Self {
        Self {
            pick: *pick,
            release: *release,
            release_dwell_ns: s_to_ns(release.dwell_s),
            arm_base_offset,
            arm_home,
            state: QuadState::Idle,
            release_since: None,
            dwell_aim: None,
            picking: false,
            failed_picks: 0,
            retry_not_before_ns: 0,
        }
    }

    pub fn state(&self) -> QuadState {
        self.state
    }

    pub fn start(&mut self) {
        self.state = QuadState::MoveWithoutBlock;
        self.release_since = None;
        self.dwell_aim = None;
        self.picking = false;
        self.failed_picks = 0;
        self.retry_not_before_ns = 0;
    }

    /// Picks failed in a row since the last success.
    pub fn failed_picks(&self) -> u32 {
        self.failed_picks
    }

    /// A pick ended without the block: after `failures_before_backoff` of them in a row the next
    /// waits `retry_backoff_s`, doubled for each further one, at most `retry_backoff_max_s`.
    fn pick_failed(&mut self, now: u64) {
        self.picking = false;
        self.failed_picks = self.failed_picks.saturating_add(1);
        let Some(beyond) = self.failed_picks.checked_sub(self.pick.failures_before_backoff) else {
            return;
        };
        let backoff_s =
            (self.pick.retry_backoff_s * 2f64.powi(beyond.min(30) as i32)).min(self.pick.retry_backoff_max_s);
        self.retry_not_before_ns = now.saturating_add(s_to_ns(backoff_s));
    }

    fn picked(&mut self) {
        self.picking = false;
        self.failed_picks = 0;
        self.retry_not_before_ns = 0;
    }

    pub fn stop(&mut self) {
        self.state = QuadState::Idle;
    }

    /// Where the jaws close: just above the pickup marker.
    fn grasp_point(&self, pickup: Vector3<f64>) -> Vector3<f64> {
        pickup + Vector3::new(0.0, 0.0, self.pick.grasp_above_marker_m)
    }

    /// Quad position that puts the grasp point `grasp_depth` below the arm base.
    pub fn pick_setpoint(&self, pickup: Vector3<f64>) -> Vector3<f64> {
        self.grasp_point(pickup) - Vector3::new(0.0, 0.0, self.pick.grasp_depth_m) - self.arm_base_offset
    }

    /// Quad position that puts the effector (at home) above the bucket rim.
    pub fn drop_setpoint(&self, dropoff: Vector3<f64>) -> Vector3<f64> {
        self.release_point(dropoff) - self.arm_home - self.arm_base_offset
    }

    fn release_point(&self, dropoff: Vector3<f64>) -> Vector3<f64> {
        dropoff + Vector3::new(0.0, 0.0, self.release.rim_height_m + self.release.above_rim_m)
    }

    fn arm_base_world(&self, ctx: &MissionContext) -> Vector3<f64> {
        ctx.position + ctx.attitude * self.arm_base_offset
    }

    fn arm_frame_point(&self, ctx: &MissionContext, world: Vector3<f64>) -> Vector3<f64> {
        ctx.attitude.inverse() * (world - self.arm_base_world(ctx))
    }

    fn effector_world(&self, ctx: &MissionContext) -> Vector3<f64> {
        let in_arm = ctx.effector_measured.unwrap_or(self.arm_home);
        self.arm_base_world(ctx) + ctx.attitude * in_arm
    }

    pub fn step(&mut self, ctx: &MissionContext) -> MissionOutput {
        let pick_sp = self.pick_setpoint(ctx.pickup);
        let drop_sp = self.drop_setpoint(ctx.dropoff);
        let target_velocity =
            if ctx.chasing && self.release.track_target_velocity { ctx.dropoff_velocity } else { Vector3::zeros() };
        let (setpoint, feedforward_velocity, arm) = match self.state {
            QuadState::MoveWithoutBlock => {
                if ctx.arm == ArmState::PickSuccess {
                    self.picked();
                    self.state = QuadState::MoveWithBlock;
                    (drop_sp, target_velocity, ArmCommand::Carry { aim: None })
                } else {
                    if ctx.arm == ArmState::Idle && self.ready_to_pick(ctx, pick_sp) {
                        self.state = QuadState::PickUpBlock;
                    }
                    (pick_sp, Vector3::zeros(), ArmCommand::Idle)
                }
            }
            QuadState::PickUpBlock => {
                let arm = match ctx.arm {
                    ArmState::PickSuccess => {
                        self.picked();
                        self.state = QuadState::MoveWithBlock;
                        ArmCommand::Carry { aim: None }
                    }
                    ArmState::Idle if ctx.now >= self.retry_not_before_ns && self.ready_to_pick(ctx, pick_sp) => {
                        self.pick_command(ctx)
                    }
                    // Counted from here: a pick the arm refused (out of reach) never left Idle.
                    ArmState::Reach | ArmState::Grasp | ArmState::Retract => {
                        self.picking = true;
                        self.pick_command(ctx)
                    }
                    _ => {
                        if self.picking {
                            self.pick_failed(ctx.now);
                        }
                        ArmCommand::Idle
                    }
                };
                (pick_sp, Vector3::zeros(), arm)
            }
            QuadState::MoveWithBlock => {
                if ctx.arm != ArmState::PickSuccess {
                    self.state = QuadState::MoveWithoutBlock;
                    (pick_sp, Vector3::zeros(), ArmCommand::Idle)
                } else {
                    if horizontal(drop_sp - ctx.position).norm() < DROP_APPROACH_RADIUS_M {
                        self.state = QuadState::DropOffBlock;
                        self.release_since = None;
                        self.dwell_aim = None;
                    }
                    (drop_sp, target_velocity, ArmCommand::Carry { aim: None })
                }
            }
            QuadState::DropOffBlock => {
                let arm = match ctx.arm {
                    ArmState::PickSuccess => self.release_command(ctx),
                    ArmState::Dropping => ArmCommand::Drop,
                    _ => {
                        self.state = QuadState::MoveWithoutBlock;
                        ArmCommand::Idle
                    }
                };
                (drop_sp, target_velocity, arm)
            }
            _ => (ctx.position, Vector3::zeros(), ArmCommand::Idle),
        };
        MissionOutput { state: self.state, setpoint, feedforward_velocity, arm }
    }

    fn ready_to_pick(&self, ctx: &MissionContext, pick_sp: Vector3<f64>) -> bool {
        let error = pick_sp - ctx.position;
        horizontal(error).norm() < self.pick.start_radius_m
            && error.z.abs() < PICK_HEIGHT_TOLERANCE_M
            && ctx.velocity.norm() < self.pick.start_speed_mps
    }

    fn pick_command(&self, ctx: &MissionContext) -> ArmCommand {
        let target = if self.pick.track_target {
            self.arm_frame_point(ctx, self.grasp_point(ctx.pickup))
        } else {
            Vector3::new(0.0, 0.0, self.pick.grasp_depth_m)
        };
        ArmCommand::Pick { target }
    }

    /// Carry with the arm aimed at the bucket, or drop once the predicted landing point has
    /// stayed inside the release radius for the dwell time. Through the dwell the aim is held
    /// where it was when the landing point came inside, so that the arm is still at the drop.
    fn release_command(&mut self, ctx: &MissionContext) -> ArmCommand {
        let effector = self.effector_world(ctx);
        let rim_z = ctx.dropoff.z + self.release.rim_height_m;
        let fall_s = if self.release.predict_fall { fall_time(effector.z - rim_z, ctx.velocity.z) } else { 0.0 };
        let landing = horizontal(effector + ctx.velocity * fall_s);
        let bucket_velocity = if ctx.chasing { ctx.dropoff_velocity } else { Vector3::zeros() };
        let bucket = horizontal(ctx.dropoff + bucket_velocity * fall_s);
        let inside = (landing - bucket).norm() < self.release.radius_m;
        self.release_since = if inside { self.release_since.or(Some(ctx.now)) } else { None };
        if self.release_since.is_some_and(|since| ctx.now.saturating_sub(since) >= self.release_dwell_ns) {
            self.dwell_aim = None;
            return ArmCommand::Drop;
        }
        if !inside {
            self.dwell_aim = None;
        }
        if !self.pick.track_target {
            return ArmCommand::Carry { aim: None };
        }
        let fresh = self.aim_for_landing(ctx, bucket, fall_s);
        let aim = if inside { *self.dwell_aim.get_or_insert(fresh) } else { fresh };
        ArmCommand::Carry { aim: Some(aim) }
    }

    /// The effector position (arm frame) from which a block let go now lands on `bucket`,
    /// within the arm's reach for aiming.
    fn aim_for_landing(&self, ctx: &MissionContext, bucket: Vector3<f64>, fall_s: f64) -> Vector3<f64> {
        let wanted =
            bucket - horizontal(ctx.velocity) * fall_s + Vector3::new(0.0, 0.0, self.release_point(ctx.dropoff).z);
        let offset = self.arm_frame_point(ctx, wanted) - self.arm_home;
        self.arm_home + clamp_norm(offset, AIM_MAX_OFFSET_M)
    }
}

fn horizontal(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, v.y, 0.0)
}

fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max && n.is_finite() {
        v * (max / n)
    } else if n.is_finite() {
        v
    } else {
        Vector3::zeros()
    }
}

/// Time for a body at `height` above a plane, climbing at `climb_mps`, to fall to it.
fn fall_time(height: f64, climb_mps: f64) -> f64 {
    if height.is_nan() || height <= 0.0 {
        return 0.0;
    }
    (climb_mps + (climb_mps * climb_mps + 2.0 * GRAVITY_MPS2 * height).sqrt()) / GRAVITY_MPS2
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fsm(track: bool, dwell_s: f64) -> PickPlaceFsm {
        let pick = PickConfig {
            grasp_depth_m: -0.2,
            grasp_above_marker_m: 0.01,
            approach_above_m: 0.03,
            start_radius_m: 0.06,
            start_speed_mps: 0.15,
            reach_tolerance_m: 0.006,
            track_target: track,
            reach_timeout_s: 2.0,
            grasp_timeout_s: 1.0,
            failures_before_backoff: 2,
            retry_backoff_s: 2.0,
            retry_backoff_max_s: 8.0,
        };
        let release = ReleaseConfig {
            above_rim_m: 0.1,
            rim_height_m: 0.3,
            radius_m: 0.06,
            dwell_s,
            track_target_velocity: true,
            predict_fall: true,
        };
        PickPlaceFsm::new(&pick, &release, Vector3::new(0.0, 0.0, -0.05), Vector3::new(0.0, 0.0, -0.1))
    }

    fn ctx(now_ms: u64, position: Vector3<f64>, arm: ArmState) -> MissionContext {
        MissionContext {
            now: now_ms * 1_000_000,
            position,
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            pickup: Vector3::new(1.5, 0.0, 0.75),
            dropoff: Vector3::new(-0.5, 1.0, 0.0),
            dropoff_velocity: Vector3::zeros(),
            arm,
            effector_measured: None,
            chasing: false,
        }
    }

    #[test]
    fn set_points_put_the_arm_at_the_block_and_over_the_bucket() {
        let f = fsm(true, 0.0);
        let pick = f.pick_setpoint(Vector3::new(1.5, 0.0, 0.75));
        assert!((pick - Vector3::new(1.5, 0.0, 1.01)).norm() < 1e-12);
        let drop = f.drop_setpoint(Vector3::new(-0.5, 1.0, 0.0));
        assert!((drop - Vector3::new(-0.5, 1.0, 0.55)).norm() < 1e-12);
    }

    #[test]
    fn transitions_table() {
        use ArmState as A;
        use QuadState as Q;
        let mut f = fsm(true, 0.1);
        f.start();
        let far = Vector3::new(0.0, 0.0, 1.0);
        let at_pick = Vector3::new(1.5, 0.0, 1.01);
        let near_drop = Vector3::new(-0.4, 1.0, 0.55);
        let over_bucket = Vector3::new(-0.5, 1.0, 0.55);
        // (ms, position, arm state) -> (quad state, arm command kind)
        let table: &[(u64, Vector3<f64>, ArmState, QuadState, &str)] = &[
            (0, far, A::Idle, Q::MoveWithoutBlock, "idle"),
            (10, at_pick, A::Idle, Q::PickUpBlock, "idle"),
            (20, at_pick, A::Idle, Q::PickUpBlock, "pick"),
            (30, at_pick, A::Reach, Q::PickUpBlock, "pick"),
            // a failed grasp resets the arm; the quad stays and picks again
            (40, at_pick, A::Reset, Q::PickUpBlock, "idle"),
            (50, at_pick, A::Idle, Q::PickUpBlock, "pick"),
            (60, at_pick, A::PickSuccess, Q::MoveWithBlock, "carry"),
            (70, far, A::PickSuccess, Q::MoveWithBlock, "carry"),
            // block lost on the way: back for another
            (80, far, A::Reset, Q::MoveWithoutBlock, "idle"),
            (90, far, A::PickSuccess, Q::MoveWithBlock, "carry"),
            (100, near_drop, A::PickSuccess, Q::DropOffBlock, "carry"),
            // over the bucket: dwell before the drop
            (110, over_bucket, A::PickSuccess, Q::DropOffBlock, "carry"),
            (209, over_bucket, A::PickSuccess, Q::DropOffBlock, "carry"),
            (210, over_bucket, A::PickSuccess, Q::DropOffBlock, "drop"),
            (220, over_bucket, A::Dropping, Q::DropOffBlock, "drop"),
            (230, over_bucket, A::Reset, Q::MoveWithoutBlock, "idle"),
        ];
        for (t, pos, arm, state, kind) in table {
            let out = f.step(&ctx(*t, *pos, *arm));
            let got = match out.arm {
                ArmCommand::Idle => "idle",
                ArmCommand::Pick { .. } => "pick",
                ArmCommand::Carry { .. } => "carry",
                ArmCommand::Drop => "drop",
                ArmCommand::Reset => "reset",
            };
            assert_eq!((out.state, got), (*state, *kind), "at {t} ms");
        }
    }

    /// One pick at `ms` that fails: commanded from Idle, the arm reaching, then reset.
    fn failed_pick(f: &mut PickPlaceFsm, ms: u64, at_pick: Vector3<f64>) {
        assert!(matches!(f.step(&ctx(ms, at_pick, ArmState::Idle)).arm, ArmCommand::Pick { .. }), "no pick at {ms} ms");
        assert!(matches!(f.step(&ctx(ms + 1, at_pick, ArmState::Grasp)).arm, ArmCommand::Pick { .. }));
        assert_eq!(f.step(&ctx(ms + 2, at_pick, ArmState::Reset)).arm, ArmCommand::Idle);
    }

    fn picks_at(f: &mut PickPlaceFsm, ms: u64, at_pick: Vector3<f64>) -> bool {
        matches!(f.step(&ctx(ms, at_pick, ArmState::Idle)).arm, ArmCommand::Pick { .. })
    }

    #[test]
    fn repeated_failed_picks_wait_longer_and_longer_and_a_success_ends_the_wait() {
        let mut f = fsm(true, 0.0);
        f.start();
        let at_pick = Vector3::new(1.5, 0.0, 1.01);
        assert_eq!(f.step(&ctx(0, at_pick, ArmState::Idle)).state, QuadState::PickUpBlock);
        // Two failures in a row are retried at once.
        failed_pick(&mut f, 10, at_pick);
        failed_pick(&mut f, 20, at_pick);
        assert_eq!(f.failed_picks(), 2);
        // The second one's reset (at 22 ms) starts a 2 s wait, then 4 s, then at most 8 s.
        let mut failed_at = 22;
        for wait_ms in [2_000, 4_000, 8_000, 8_000] {
            assert!(!picks_at(&mut f, failed_at + wait_ms - 1, at_pick), "picked before {wait_ms} ms had passed");
            failed_pick(&mut f, failed_at + wait_ms, at_pick);
            failed_at += wait_ms + 2;
        }
        assert_eq!(f.failed_picks(), 6);
        // A block put back is taken after the wait, and that ends the backoff: the next pick
        // that fails is retried at once.
        assert!(picks_at(&mut f, failed_at + 8_000, at_pick));
        assert_eq!(f.step(&ctx(failed_at + 8_001, at_pick, ArmState::PickSuccess)).state, QuadState::MoveWithBlock);
        assert_eq!(f.failed_picks(), 0);
        f.state = QuadState::PickUpBlock;
        failed_pick(&mut f, failed_at + 8_100, at_pick);
        assert!(picks_at(&mut f, failed_at + 8_110, at_pick));
    }

    #[test]
    fn a_failure_counts_once_however_long_the_reset_and_a_refused_pick_not_at_all() {
        let mut f = fsm(true, 0.0);
        f.start();
        let at_pick = Vector3::new(1.5, 0.0, 1.01);
        f.step(&ctx(0, at_pick, ArmState::Idle));
        failed_pick(&mut f, 10, at_pick);
        for ms in 13..40 {
            f.step(&ctx(ms, at_pick, ArmState::Reset));
        }
        assert_eq!(f.failed_picks(), 1);
        // Out of reach, the arm stays Idle: picks are commanded, none is counted, none waits.
        for ms in 40..100 {
            assert!(picks_at(&mut f, ms, at_pick), "at {ms} ms");
        }
        assert_eq!(f.failed_picks(), 1);
    }

    #[test]
    fn a_mission_started_again_forgets_the_failures_and_the_wait() {
        let mut f = fsm(true, 0.0);
        f.start();
        let at_pick = Vector3::new(1.5, 0.0, 1.01);
        f.step(&ctx(0, at_pick, ArmState::Idle));
        failed_pick(&mut f, 10, at_pick);
        failed_pick(&mut f, 20, at_pick);
        assert!(!picks_at(&mut f, 30, at_pick), "in the backoff");
        f.stop();
        f.start();
        assert_eq!(f.failed_picks(), 0);
        assert_eq!(f.step(&ctx(40, at_pick, ArmState::Idle)).state, QuadState::PickUpBlock);
        assert!(picks_at(&mut f, 41, at_pick));
    }

    #[test]
    fn a_profile_without_backoff_retries_at_once_however_often_it_fails() {
        let mut f = fsm(false, 0.0);
        f.pick.failures_before_backoff = 1;
        f.pick.retry_backoff_s = 0.0;
        f.pick.retry_backoff_max_s = 0.0;
        f.start();
        let at_pick = Vector3::new(1.5, 0.0, 1.01);
        f.step(&ctx(0, at_pick, ArmState::Idle));
        for i in 0..50 {
            failed_pick(&mut f, 10 + i * 10, at_pick);
        }
        assert_eq!(f.failed_picks(), 50);
    }

    #[test]
    fn release_waits_for_the_predicted_landing_point() {
        let mut f = fsm(true, 0.0);
        f.start();
        f.state = QuadState::DropOffBlock;
        let mut c = ctx(0, Vector3::new(-0.5, 1.0, 0.55), ArmState::PickSuccess);
        // moving at 1 m/s: the block would land ~0.14 m downrange: no release
        c.velocity = Vector3::new(1.0, 0.0, 0.0);
        assert!(matches!(f.step(&c).arm, ArmCommand::Carry { .. }));
        // the bucket moves with us: the landing point is inside it
        c.chasing = true;
        c.dropoff_velocity = Vector3::new(1.0, 0.0, 0.0);
        assert_eq!(f.step(&c).arm, ArmCommand::Drop);
        assert_eq!(f.step(&c).feedforward_velocity, Vector3::new(1.0, 0.0, 0.0));
    }

    #[test]
    fn the_aim_is_held_through_the_release_dwell_and_follows_again_outside_the_radius() {
        let mut f = fsm(true, 0.1);
        f.start();
        f.state = QuadState::DropOffBlock;
        let aim_at = |f: &mut PickPlaceFsm, ms: u64, position: Vector3<f64>, vx: f64, vy: f64| {
            let mut c = ctx(ms, position, ArmState::PickSuccess);
            c.velocity = Vector3::new(vx, vy, 0.0);
            match f.step(&c).arm {
                ArmCommand::Carry { aim: Some(aim) } => aim,
                other => panic!("at {ms} ms expected a carry with an aim, got {other:?}"),
            }
        };
        let over_bucket = Vector3::new(-0.5, 1.0, 0.55);
        // Outside the radius (1 m/s: lands ~0.14 m downrange) the aim leans back against the motion.
        let against_x = aim_at(&mut f, 0, over_bucket, 1.0, 0.0);
        let against_y = aim_at(&mut f, 10, over_bucket, 0.0, 1.0);
        assert!(against_x.x < -0.04 && against_y.y < -0.04, "{against_x:?} {against_y:?}");
        // Inside: the aim taken at 20 ms is held while the velocity changes, until the drop.
        let held = aim_at(&mut f, 20, over_bucket, 0.2, 0.0);
        assert_eq!(aim_at(&mut f, 60, over_bucket, 0.0, 0.0), held);
        assert_eq!(aim_at(&mut f, 110, over_bucket, -0.2, 0.1), held);
        // Out again: the aim follows once more, and a new dwell holds a new one.
        assert_eq!(aim_at(&mut f, 115, over_bucket, 0.0, 1.0), against_y);
        let second = aim_at(&mut f, 120, over_bucket, 0.0, 0.0);
        assert_ne!(second, held);
        assert_eq!(aim_at(&mut f, 200, over_bucket, 0.2, 0.0), second);
        let mut c = ctx(220, over_bucket, ArmState::PickSuccess);
        c.velocity = Vector3::new(0.1, 0.0, 0.0);
        assert_eq!(f.step(&c).arm, ArmCommand::Drop);
    }

    #[test]
    fn fixed_arm_target_without_tracking() {
        let mut f = fsm(false, 0.0);
        f.start();
        let at_pick = Vector3::new(1.52, 0.0, 1.0);
        f.step(&ctx(0, at_pick, ArmState::Idle));
        match f.step(&ctx(1, at_pick, ArmState::Idle)).arm {
            ArmCommand::Pick { target } => assert_eq!(target, Vector3::new(0.0, 0.0, -0.2)),
            other => panic!("expected a pick, got {other:?}"),
        }
    }

    #[test]
    fn fall_time_from_rest() {
        assert!((fall_time(0.2, 0.0) - (0.4f64 / 9.81).sqrt()).abs() < 1e-12);
        assert_eq!(fall_time(-1.0, 0.0), 0.0);
        assert_eq!(fall_time(f64::NAN, 0.0), 0.0);
    }
}
