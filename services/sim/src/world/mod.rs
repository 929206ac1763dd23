//! The standard simulated world (SPEC §7): the quad under its stabilising flight controller,
//! gusts, the motion-capture system, the four XL-320s of the delta arm and gripper, the blocks
//! on their holder, the bucket and the pilot's scripted transmitter.
//!
//! The world is stepped in lockstep with the flight core at `physics_rate_hz`. Every number
//! comes from [`WorldConfig`]; every random draw comes from one ChaCha8 generator seeded from
//! `WorldSetup::seed`, in a fixed order each tick (gust x, y, z; bucket reversal when due; servo
//! load noise ×4 at the status rate; mocap ×12 at each capture), so a seed fixes the run bit for
//! bit. Nothing allocates after [`World::new`].

mod arm;
mod attitude;
mod bucket;
mod fall;
mod gripper;
mod gust;
mod mocap;
mod noise;
mod quad;
mod rc;
mod servo;
mod types;

pub use types::{MocapBody, MocapFrame, ServoReadback, Sticks, Truth, WorldFaults, WorldStats};

use nalgebra::Vector3;
use quadpipe_shared::config::{ArmConfig, RcConfig, ServoConfig, WorldConfig};
use quadpipe_shared::kinematics::{DeltaGeometry, ServoMap, MAX_COUNT};
use quadpipe_shared::msg::{Event, GRIPPER, RC_CHANNELS, SERVO_COUNT};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use arm::Arm;
use bucket::Bucket;
use fall::Falling;
use gripper::Gripper;
use gust::Gust;
use mocap::Mocap;
use quad::{DelayLine, Quad};
use rc::RcScript;
use servo::ServoBank;

/// The world clock at construction: stamps are never 0.
pub const START_NS: u64 = 1_000_000_000;
/// Bounds the actuation delay line for configs that bypassed validation (10 s at 100 kHz).
const MAX_DELAY_TICKS: f64 = 1e6;

/// What the world is built from.
#[derive(Debug, Clone, Copy)]
pub struct WorldSetup<'a> {
    pub world: &'a WorldConfig,
    pub arm: &'a ArmConfig,
    /// The servo calibration: the truth the world turns counts into angles with.
    pub servo: &'a ServoConfig,
    pub rc: &'a RcConfig,
    /// Rigid-body ids: quad, pickup, dropoff.
    pub mocap_ids: [u32; 3],
    pub mission: Event,
    pub seed: u64,
}

pub struct World {
    now_ns: u64,
    tick_ns: u64,
    dt: f64,
    rng: ChaCha8Rng,
    delay: DelayLine,
    latest_sticks: Sticks,
    sticks_in_effect: Sticks,
    quad: Quad,
    gust: Gust,
    bucket: Bucket,
    servos: ServoBank,
    arm: Arm,
    gripper: Gripper,
    falling: Falling,
    mocap: Mocap,
    rc: RcScript,
    stats: WorldStats,
    faults: WorldFaults,
    effector: Vector3<f64>,
    effector_velocity: Vector3<f64>,
}

impl World {
    /// The quad hovers at `places.quad_start_m`, level, at rest, yaw 0; the arm rests at
    /// `arm.home_m` with the jaws at `servo.gripper_open_deg`, torque on, goals where they are.
    pub fn new(setup: &WorldSetup) -> World {
        let w = setup.world;
        let tick_ns = (1e9 / w.physics_rate_hz).round().max(1.0) as u64;
        let dt = tick_ns as f64 * 1e-9;
        let mut rng = ChaCha8Rng::seed_from_u64(setup.seed);
        let delay_ticks = (w.flight_controller.actuation_delay_s / dt).round().clamp(0.0, MAX_DELAY_TICKS) as usize;
        let start = Vector3::from(w.places.quad_start_m);
        let quad = Quad::new(&w.flight_controller, w.gravity_mps2, dt, start);
        let gust = Gust::new(&w.gust, dt, &mut rng);
        let chase = setup.mission == Event::Chase;
        let bucket = Bucket::new(&w.bucket, w.places.dropoff_m, chase, dt, START_NS, &mut rng);
        let servo_map = ServoMap::from_config(setup.servo);
        let start_counts = rest_counts(setup.arm, setup.servo, &servo_map);
        let servos = ServoBank::new(&w.servo, &servo_map, start_counts, dt, START_NS);
        let arm = Arm::new(setup.arm, w.arm_base_offset_m, servos.joint_angles());
        let effector = arm.effector_world(&quad.position, &quad.attitude);
        let mut gripper = Gripper::new(&w.gripper, &w.block, w.places.pickup_block_top_m);
        gripper.reset_reference(&effector);
        let mocap = Mocap::new(
            &w.mocap,
            setup.mocap_ids,
            w.places.pickup_block_top_m,
            START_NS,
            &quad.position,
            &quad.attitude,
        );
        let auto_at_ns = START_NS.saturating_add(quadpipe_shared::s_to_ns(w.rc_script.auto_after_s));
        World {
            now_ns: START_NS,
            tick_ns,
            dt,
            rng,
            delay: DelayLine::new(delay_ticks),
            latest_sticks: Sticks::NEUTRAL,
            sticks_in_effect: Sticks::NEUTRAL,
            quad,
            gust,
            bucket,
            servos,
            arm,
            gripper,
            falling: Falling::new(&w.block, &w.bucket, w.gravity_mps2, dt),
            mocap,
            rc: RcScript::new(setup.rc, setup.mission, auto_at_ns),
            stats: WorldStats { blocks_remaining: w.block.count, ..WorldStats::default() },
            faults: WorldFaults::default(),
            effector,
            effector_velocity: Vector3::zeros(),
        }
    }

    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    pub fn tick_ns(&self) -> u64 {
        self.tick_ns
    }

    /// Advances one physics tick; the state afterwards is the state at the new `now_ns()`.
    pub fn tick(&mut self) {
        self.now_ns = self.now_ns.saturating_add(self.tick_ns);
        self.sticks_in_effect = self.delay.shift(self.latest_sticks);
        let gust = self.gust.step(&mut self.rng);
        self.quad.step(self.sticks_in_effect, &gust);
        self.bucket.step(self.now_ns, &mut self.rng);
        self.step_arm();
        self.step_blocks();
        self.servos.refresh_noise(self.now_ns, &mut self.rng);
        if self.mocap.capture_due(self.now_ns) {
            self.mocap.capture(
                self.now_ns,
                &self.quad.position,
                &self.quad.attitude,
                &self.bucket.position(),
                !self.faults.mocap_untracked,
                &mut self.rng,
            );
        }
    }

    fn step_arm(&mut self) {
        self.servos.step(&self.faults.servo_unplugged);
        self.arm.update(self.servos.joint_angles());
        let effector = self.arm.effector_world(&self.quad.position, &self.quad.attitude);
        self.effector_velocity = (effector - self.effector) / self.dt;
        self.effector = effector;
    }

    /// Blocks already in the air fall first, so one released now starts at the release point.
    fn step_blocks(&mut self) {
        self.falling.step(&self.bucket.position(), &mut self.stats);
        if std::mem::take(&mut self.faults.block_slip) {
            if let Some(at) = self.gripper.slip(&self.effector) {
                self.stats.slip += 1;
                self.falling.release(at, self.effector_velocity, &mut self.stats);
            }
        }
        let released =
            self.gripper.update(self.now_ns, &self.effector, &self.quad.attitude, &mut self.servos, &mut self.stats);
        if let Some(at) = released {
            self.falling.release(at, self.effector_velocity, &mut self.stats);
        }
    }

    /// What the flight controller receives from now on; it acts on it after the actuation
    /// delay.
    pub fn set_sticks(&mut self, sticks: Sticks) {
        self.latest_sticks = sticks;
    }

    /// The pilot's transmitter now, per the RC channel map.
    pub fn rc_channels(&self) -> [u16; RC_CHANNELS] {
        self.rc.channels(self.now_ns)
    }

    /// Servo 0..3 (3 = gripper); ignored for a bad index or an unplugged servo.
    pub fn set_servo_goal(&mut self, servo: usize, counts: u16) {
        if !self.faults.is_unplugged(servo) {
            self.servos.set_goal(servo, counts);
        }
    }

    pub fn set_servo_torque(&mut self, servo: usize, on: bool) {
        if !self.faults.is_unplugged(servo) {
            self.servos.set_torque(servo, on);
        }
    }

    /// `None` when the servo does not answer (unplugged, or no such servo).
    pub fn read_servo(&mut self, servo: usize) -> Option<ServoReadback> {
        if servo >= SERVO_COUNT || self.faults.is_unplugged(servo) {
            return None;
        }
        let error = match self.faults.servo_hardware_error {
            Some((s, bits)) if s == servo => bits,
            _ => 0,
        };
        self.servos.read(servo, error)
    }

    /// Call every tick: the next frame whose delivery time has come, if any.
    pub fn poll_mocap(&mut self) -> Option<MocapFrame> {
        if self.faults.mocap_dropout {
            while self.mocap.poll(self.now_ns).is_some() {}
            return None;
        }
        self.mocap.poll(self.now_ns)
    }

    pub fn stats(&self) -> &WorldStats {
        &self.stats
    }

    pub fn faults_mut(&mut self) -> &mut WorldFaults {
        &mut self.faults
    }

    pub fn truth(&self) -> Truth {
        let phi = self.servos.gripper_deg();
        Truth {
            time_ns: self.now_ns,
            position_m: self.quad.position,
            velocity_mps: self.quad.velocity,
            roll: self.quad.attitude.roll(),
            pitch: self.quad.attitude.pitch(),
            yaw: self.quad.attitude.yaw(),
            landed: self.quad.landed,
            sticks_in_effect: self.sticks_in_effect,
            gust_mps2: self.gust.accel(),
            joint_rad: self.arm.theta(),
            effector_base_m: self.arm.effector_base(),
            effector_world_m: self.effector,
            effector_velocity_mps: self.effector_velocity,
            gripper_deg: phi,
            gripper_opening_m: self.gripper.opening_m(phi),
            holding_block: self.gripper.holding(),
            held_block_m: self.gripper.held_block(&self.effector),
            falling_block_m: self.falling.first(),
            block_on_holder: self.gripper.block_on_holder(),
            bucket_m: self.bucket.position(),
            bucket_velocity_mps: self.bucket.velocity(),
        }
    }

    /// The arm's geometry, as the world uses it.
    pub fn arm_geometry(&self) -> &DeltaGeometry {
        self.arm.geometry()
    }

    /// For tests and tools: puts the quad at `position` with `velocity` and heading `yaw`
    /// (tilt kept, not landed). The arm and a held block move with it.
    pub fn set_quad_state(&mut self, position: Vector3<f64>, velocity: Vector3<f64>, yaw: f64) {
        self.quad.set_state(position, velocity, yaw);
        self.effector = self.arm.effector_world(&self.quad.position, &self.quad.attitude);
        self.effector_velocity = self.quad.velocity;
        self.gripper.reset_reference(&self.effector);
    }

    /// For tests and tools: moves the bucket base centre (a chasing bucket carries on from
    /// there).
    pub fn set_bucket_position(&mut self, position: Vector3<f64>) {
        self.bucket.set_position(position);
    }
}

/// Servo counts that put the effector at home and the jaws at their open angle; the servo
/// calibration's zero where that has no answer.
fn rest_counts(arm: &ArmConfig, servo: &ServoConfig, map: &ServoMap) -> [u16; SERVO_COUNT] {
    let zero = |i: usize| servo.zero_counts[i].round().clamp(0.0, f64::from(MAX_COUNT)) as u16;
    let mut counts: [u16; SERVO_COUNT] = std::array::from_fn(zero);
    if let Ok(theta) = DeltaGeometry::from_config(arm).ik(Vector3::from(arm.home_m)) {
        for (i, t) in theta.into_iter().enumerate() {
            if let Some(c) = map.counts(i, t) {
                counts[i] = c;
            }
        }
    }
    if let Some(c) = map.counts(GRIPPER, servo.gripper_open_deg.to_radians()) {
        counts[GRIPPER] = c;
    }
    counts
}
