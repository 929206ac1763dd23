//! The standard simulated world (SPEC §7) against its specification. Deterministic: fixed seeds,
//! and gusts and noise set to zero where a test needs exact physics.

use nalgebra::Vector3;
use proptest::prelude::*;
use quadpipe_shared::config::WorldConfig;
use quadpipe_shared::kinematics::{DeltaGeometry, ServoMap};
use quadpipe_shared::msg::{Event, GRIPPER};
use quadpipe_shared::Config;
use quadpipe_sim::world::{MocapFrame, Sticks, World, WorldSetup, START_NS};

use quadpipe_shared::alloc_count;

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;

const SEED: u64 = 7;
const TICK_S: f64 = 1e-3;

fn config() -> Config {
    Config::load_default().expect("the shipped config loads")
}

fn standard_world(cfg: &Config) -> WorldConfig {
    cfg.load_world().expect("the standard world loads")
}

/// No gusts, no sensor noise.
fn quiet_world(cfg: &Config) -> WorldConfig {
    let mut w = standard_world(cfg);
    w.gust.sigma_xy_mps2 = 0.0;
    w.gust.sigma_z_mps2 = 0.0;
    w.mocap.position_noise_m = 0.0;
    w.mocap.attitude_noise_deg = 0.0;
    w.servo.load_noise = 0.0;
    w
}

fn build(cfg: &Config, w: &WorldConfig, mission: Event, seed: u64) -> World {
    World::new(&WorldSetup {
        world: w,
        arm: &cfg.arm,
        servo: &cfg.servo,
        rc: &cfg.rc,
        mocap_ids: [cfg.mocap.quad_id, cfg.mocap.pickup_id, cfg.mocap.dropoff_id],
        mission,
        seed,
    })
}

fn run(world: &mut World, ticks: usize) {
    for _ in 0..ticks {
        world.tick();
        world.poll_mocap();
    }
}

/// Ticks until `done` holds (checked before each tick), at most `max_ticks` ticks; returns how
/// many it took. Panics naming `what` did not happen.
fn tick_until(world: &mut World, max_ticks: u64, what: &str, done: impl Fn(&World) -> bool) -> u64 {
    for ticks in 0..=max_ticks {
        if done(world) {
            return ticks;
        }
        if ticks < max_ticks {
            world.tick();
        }
    }
    panic!("{what}: not within {max_ticks} ticks ({} s simulated)", max_ticks as f64 * TICK_S);
}

fn sticks(thrust: u16, roll: u16, pitch: u16, yaw: u16) -> Sticks {
    Sticks { thrust_us: thrust, roll_us: roll, pitch_us: pitch, yaw_us: yaw }
}

fn pitch_stick(us: u16) -> Sticks {
    sticks(1500, 1500, us, 1500)
}

// ---------------------------------------------------------------- flight controller

#[test]
fn starts_hovering_at_the_start_place() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    assert_eq!(world.now_ns(), START_NS);
    assert_eq!(world.tick_ns(), 1_000_000);
    let t0 = world.truth();
    assert_eq!(t0.position_m, Vector3::from(w.places.quad_start_m));
    assert!(!t0.landed);
    run(&mut world, 2000);
    let t = world.truth();
    assert_eq!(world.now_ns(), START_NS + 2_000_000_000);
    assert!((t.position_m - t0.position_m).norm() < 1e-12, "{:?}", t.position_m);
    assert_eq!((t.roll, t.pitch, t.yaw), (0.0, 0.0, 0.0));
}

#[test]
fn full_pitch_accelerates_forward_at_g_tan_max_tilt() {
    let cfg = config();
    let mut w = quiet_world(&cfg);
    w.flight_controller.drag_per_s = 0.0;
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.set_sticks(pitch_stick(2000));
    run(&mut world, 1000); // tilt settled: 6.5 time constants after the delay
    let v0 = world.truth().velocity_mps;
    run(&mut world, 200);
    let t = world.truth();
    let accel = (t.velocity_mps.x - v0.x) / 0.2;
    let expected = w.gravity_mps2 * w.flight_controller.max_tilt_deg.to_radians().tan();
    assert!((accel - expected).abs() < 0.005 * expected, "{accel} vs {expected}");
    assert!(t.pitch > 0.0 && (t.pitch.to_degrees() - 35.0).abs() < 0.02);
    assert!(t.velocity_mps.y.abs() < 1e-12 && t.velocity_mps.z.abs() < 1e-12);
}

#[test]
fn full_pitch_reaches_the_drag_terminal_speed() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.set_sticks(pitch_stick(2000));
    run(&mut world, 40_000);
    let fc = &w.flight_controller;
    let terminal = w.gravity_mps2 * fc.max_tilt_deg.to_radians().tan() / fc.drag_per_s;
    let v = world.truth().velocity_mps.x;
    assert!((v - terminal).abs() < 0.002 * terminal, "{v} vs {terminal}");
}

#[test]
fn roll_above_neutral_accelerates_to_the_right_and_backward_pitch_backward() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.set_sticks(sticks(1500, 1700, 1300, 1500));
    run(&mut world, 500);
    let t = world.truth();
    assert!(t.velocity_mps.y < -0.1, "roll right goes −y: {:?}", t.velocity_mps);
    assert!(t.velocity_mps.x < -0.1, "pitch back goes −x: {:?}", t.velocity_mps);
    assert!(t.roll > 0.0 && t.pitch < 0.0);
}

#[test]
fn pitch_follows_the_heading() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let start = world.truth().position_m;
    world.set_quad_state(start, Vector3::zeros(), std::f64::consts::FRAC_PI_2);
    world.set_sticks(pitch_stick(1800));
    run(&mut world, 500);
    let v = world.truth().velocity_mps;
    assert!(v.y > 0.1 && v.x.abs() < 1e-9, "facing +y, forward is +y: {v:?}");
}

#[test]
fn thrust_stick_commands_the_climb_rate() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let fc = &w.flight_controller;
    let live = |d: f64| (d - fc.stick_deadband_us) / (fc.stick_range_us - fc.stick_deadband_us);
    let cases = [
        (2000, fc.max_climb_mps),
        (1750, live(250.0) * fc.max_climb_mps),
        (1526, live(26.0) * fc.max_climb_mps),
        (1525, 0.0),
        (1475, 0.0),
        (1300, -live(200.0) * fc.max_climb_mps),
        (1000, -fc.max_climb_mps),
    ];
    for (us, expected) in cases {
        let mut world = build(&cfg, &w, Event::Hover, SEED);
        world.set_quad_state(Vector3::new(0.0, 0.0, 20.0), Vector3::zeros(), 0.0);
        world.set_sticks(sticks(us, 1500, 1500, 1500));
        run(&mut world, 4000);
        let vz = world.truth().velocity_mps.z;
        assert!((vz - expected).abs() < 1e-3, "{us} µs: {vz} vs {expected}");
    }
}

#[test]
fn descends_lands_and_takes_off_again() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.set_sticks(sticks(1000, 1500, 1700, 1500));
    run(&mut world, 3000);
    let t = world.truth();
    assert!(t.landed);
    assert_eq!(t.position_m.z, 0.0);
    assert_eq!(t.velocity_mps, Vector3::zeros());
    let parked = t.position_m;
    world.set_sticks(sticks(1500, 1500, 1700, 1500));
    run(&mut world, 500);
    assert_eq!(world.truth().position_m, parked, "neutral thrust stays on the ground");
    world.set_sticks(sticks(1800, 1500, 1500, 1500));
    run(&mut world, 500);
    let t = world.truth();
    assert!(!t.landed && t.position_m.z > 0.1);
}

#[test]
fn sticks_act_only_after_the_actuation_delay() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let delay_ticks = (w.flight_controller.actuation_delay_s / TICK_S).round() as usize;
    assert_eq!(delay_ticks, 20);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    run(&mut world, 10);
    world.set_sticks(sticks(2000, 2000, 2000, 2000));
    let before = world.truth();
    run(&mut world, delay_ticks);
    let t = world.truth();
    assert_eq!(t.velocity_mps, before.velocity_mps);
    assert_eq!((t.roll, t.pitch, t.yaw), (0.0, 0.0, 0.0));
    run(&mut world, 1);
    let t = world.truth();
    assert!(t.pitch > 0.0 && t.roll > 0.0 && t.yaw < 0.0 && t.velocity_mps.z > 0.0);
}

#[test]
fn yaw_above_neutral_turns_clockwise_at_the_max_rate() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.set_sticks(sticks(1500, 1500, 1500, 2000));
    run(&mut world, 520);
    let yaw = world.truth().yaw.to_degrees();
    assert!((yaw + 150.0 * 0.5).abs() < 1e-6, "{yaw}");
    world.set_sticks(sticks(1500, 1500, 1500, 1250));
    run(&mut world, 1020);
    // 20 more ticks at −150°/s while the new stick is in flight, then 1 s at +75°/s.
    let yaw = world.truth().yaw.to_degrees();
    assert!((yaw - (-75.0 - 3.0 + 75.0)).abs() < 1e-6, "half stick back: {yaw}");
}

// ---------------------------------------------------------------- gusts

#[test]
fn gusts_have_the_configured_spread() {
    let cfg = config();
    let w = standard_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let (mut sum2, mut n) = (Vector3::zeros(), 0.0);
    for _ in 0..200_000 {
        world.tick();
        let g = world.truth().gust_mps2;
        sum2 += g.component_mul(&g);
        n += 1.0;
    }
    let sd = (sum2 / n).map(f64::sqrt);
    // 200 s is 100 correlation times: a few tens of per cent of sampling spread.
    assert!((sd.x / w.gust.sigma_xy_mps2 - 1.0).abs() < 0.4, "{sd:?}");
    assert!((sd.y / w.gust.sigma_xy_mps2 - 1.0).abs() < 0.4, "{sd:?}");
    assert!((sd.z / w.gust.sigma_z_mps2 - 1.0).abs() < 0.4, "{sd:?}");
}

#[test]
fn gusts_push_the_quad() {
    let cfg = config();
    let mut w = standard_world(&cfg);
    w.flight_controller.drag_per_s = 0.0;
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    // No drag, no tilt: the horizontal velocity is the integral of the gust.
    let (mut integral, mut err2, mut ref2) = (Vector3::zeros(), 0.0, 0.0);
    let tau = w.flight_controller.climb_tau_s;
    for i in 0..20_000 {
        world.tick();
        let t = world.truth();
        integral += t.gust_mps2 * TICK_S;
        // Vertically the climb-rate hold leaves v_z ≈ τ_climb·gust_z (the gust is slower).
        if i > 2000 {
            err2 += (t.velocity_mps.z - tau * t.gust_mps2.z).powi(2);
            ref2 += (tau * t.gust_mps2.z).powi(2);
        }
    }
    let v = world.truth().velocity_mps;
    assert!((v.x - integral.x).abs() < 1e-9 && (v.y - integral.y).abs() < 1e-9);
    assert!(v.x.abs() > 0.01 && v.y.abs() > 0.01, "{v:?}");
    assert!(err2 < 0.3 * ref2, "{err2} vs {ref2}");
}

// ---------------------------------------------------------------- motion capture

#[test]
fn mocap_frames_arrive_at_120_hz_8_ms_late_with_the_marker_offset() {
    let cfg = config();
    let mut w = quiet_world(&cfg);
    w.flight_controller.drag_per_s = 0.0;
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let start = Vector3::new(0.0, 0.0, 1.0);
    let velocity = Vector3::new(1.0, 0.0, 0.0);
    world.set_quad_state(start, velocity, std::f64::consts::FRAC_PI_2);
    let mut frames: Vec<(u64, MocapFrame)> = Vec::new();
    for _ in 0..1008 {
        world.tick();
        if let Some(f) = world.poll_mocap() {
            frames.push((world.now_ns(), f));
        }
    }
    assert_eq!(frames.len(), 120);
    // Yawed 90°: the body offset (0.02, −0.015, 0) points (0.015, 0.02, 0) in the world.
    let offset = Vector3::new(0.015, 0.02, 0.0);
    for (k, (delivered, f)) in frames.iter().enumerate() {
        assert_eq!(f.frame_number, k as u64 + 1);
        assert_eq!(delivered - f.capture_ns, 8_000_000);
        let nominal = START_NS + ((k as f64 + 1.0) * 1e9 / 120.0).round() as u64;
        assert!(f.capture_ns >= nominal && f.capture_ns < nominal + 1_000_000);
        let t = (f.capture_ns - START_NS) as f64 * 1e-9;
        let truth = start + velocity * t;
        let quad = &f.bodies[0];
        assert_eq!(quad.id, cfg.mocap.quad_id);
        assert!(quad.tracked);
        assert!((Vector3::from(quad.position_m) - truth - offset).norm() < 1e-9);
        let q = quad.orientation_xyzw;
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q[2].abs() - h).abs() < 1e-12 && (q[3].abs() - h).abs() < 1e-12);
        assert_eq!(f.bodies[1].position_m, w.places.pickup_block_top_m);
        assert_eq!(f.bodies[2].position_m, w.places.dropoff_m);
        assert_eq!(f.bodies[1].id, cfg.mocap.pickup_id);
        assert_eq!(f.bodies[2].id, cfg.mocap.dropoff_id);
    }
}

#[test]
fn mocap_noise_has_the_configured_spread() {
    let cfg = config();
    let mut w = standard_world(&cfg);
    w.gust.sigma_xy_mps2 = 0.0;
    w.gust.sigma_z_mps2 = 0.0;
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let centre = Vector3::from(w.places.quad_start_m) + Vector3::from(w.mocap.marker_offset_m);
    let (mut sum2, mut n) = (0.0, 0.0);
    for _ in 0..30_000 {
        world.tick();
        if let Some(f) = world.poll_mocap() {
            sum2 += (Vector3::from(f.bodies[0].position_m) - centre).norm_squared();
            n += 3.0;
        }
    }
    let sd = (sum2 / n).sqrt();
    assert!((sd / w.mocap.position_noise_m - 1.0).abs() < 0.05, "{sd}");
}

#[test]
fn mocap_faults_drop_frames_or_flag_the_quad_untracked() {
    let cfg = config();
    let mut w = quiet_world(&cfg);
    w.flight_controller.drag_per_s = 0.0;
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.set_quad_state(Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.5, 0.0, 0.0), 0.0);
    world.faults_mut().mocap_dropout = true;
    for _ in 0..200 {
        world.tick();
        assert!(world.poll_mocap().is_none());
    }
    world.faults_mut().mocap_dropout = false;
    world.faults_mut().mocap_untracked = true;
    let mut untracked = Vec::new();
    for _ in 0..200 {
        world.tick();
        if let Some(f) = world.poll_mocap() {
            untracked.push(f);
        }
    }
    assert!(untracked.len() >= 23);
    // Frames captured before the fault are still tracked; the rest repeat the last pose.
    let first_untracked = untracked.iter().position(|f| !f.bodies[0].tracked).unwrap();
    let held = untracked[first_untracked].bodies[0].position_m;
    for f in &untracked[first_untracked..] {
        assert!(!f.bodies[0].tracked);
        assert_eq!(f.bodies[0].position_m, held);
        assert!(f.bodies[1].tracked && f.bodies[2].tracked);
    }
    world.faults_mut().mocap_untracked = false;
    run(&mut world, 20);
    // Frames come at the mocap rate (120 Hz): one within a second is far from tight.
    let f = (0..1000)
        .find_map(|_| {
            world.tick();
            world.poll_mocap()
        })
        .expect("no mocap frame within 1000 ticks (1 s simulated) after the untracked fault was cleared");
    assert!(f.bodies[0].tracked && f.bodies[0].position_m != held);
}

// ---------------------------------------------------------------- servos and arm

#[test]
fn servos_track_their_goal_at_the_speed_limit() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let start = world.read_servo(0).unwrap().position;
    let goal = start + 200;
    world.set_servo_goal(0, goal);
    // 200 counts = 58.6° at 400°/s: 146.5 ms.
    run(&mut world, 100);
    let r = world.read_servo(0).unwrap();
    assert!(r.moving && r.speed > 0);
    let expected_rpm = 400.0 / 6.0;
    assert!((f64::from(r.speed) * 0.111 - expected_rpm).abs() < 0.5, "{}", r.speed);
    let moved = f64::from(r.position - start);
    assert!((moved - 100.0 * 1024.0 / 300.0 * 0.4).abs() <= 1.0, "{moved}");
    run(&mut world, 50);
    let r = world.read_servo(0).unwrap();
    assert_eq!(r.position, goal);
    assert!(!r.moving);
    assert_eq!(r.speed, 0);
}

#[test]
fn torque_off_servos_stay_and_bad_indices_are_ignored() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let start = world.read_servo(1).unwrap().position;
    world.set_servo_torque(1, false);
    world.set_servo_goal(1, start + 100);
    run(&mut world, 200);
    assert_eq!(world.read_servo(1).unwrap().position, start);
    world.set_servo_goal(4, 600);
    world.set_servo_goal(usize::MAX, 600);
    world.set_servo_torque(17, true);
    assert!(world.read_servo(4).is_none());
    world.set_servo_goal(2, u16::MAX);
    run(&mut world, 2000);
    assert_eq!(world.read_servo(2).unwrap().position, 1023);
    assert!(world.truth().effector_world_m.iter().all(|v| v.is_finite()));
}

#[test]
fn an_unplugged_servo_does_not_answer() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    world.faults_mut().unplug_only(Some(2));
    assert!(world.read_servo(2).is_none());
    assert!(world.read_servo(1).is_some());
    world.faults_mut().servo_hardware_error = Some((1, 0x04));
    assert_eq!(world.read_servo(1).unwrap().hardware_error, 0x04);
    assert_eq!(world.read_servo(0).unwrap().hardware_error, 0);
    world.faults_mut().unplug_only(None);
    assert!(world.read_servo(2).is_some());
    // Two at once (two injections of servo-unplug).
    world.faults_mut().servo_unplugged = [false, true, true, false];
    assert!(world.read_servo(1).is_none() && world.read_servo(2).is_none());
    assert!(world.read_servo(0).is_some() && world.read_servo(3).is_some());
}

#[test]
fn the_arm_rests_at_home_and_tilts_with_the_quad() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Hover, SEED);
    let t = world.truth();
    let home = Vector3::from(cfg.arm.home_m);
    assert!((t.effector_base_m - home).norm() < 2e-3, "{:?}", t.effector_base_m);
    let below = Vector3::from(w.arm_base_offset_m) + t.effector_base_m;
    assert!((t.effector_world_m - t.position_m - below).norm() < 1e-12);
    world.set_sticks(pitch_stick(2000));
    run(&mut world, 1000);
    let t = world.truth();
    let hang = t.effector_world_m - t.position_m;
    // Nose down 35°: the arm below the centre swings backwards.
    let expected_x = below.z * t.pitch.sin() + below.x * t.pitch.cos();
    assert!((hang.x - expected_x).abs() < 1e-9 && hang.x < -0.05, "{hang:?}");
}

// ---------------------------------------------------------------- gripper

/// A quiet PICK_PLACE world with a helper to aim the effector at a world point.
struct Bench {
    world: World,
    w: WorldConfig,
    geometry: DeltaGeometry,
    map: ServoMap,
    close_deg: f64,
}

impl Bench {
    fn new() -> Self {
        let cfg = config();
        let w = quiet_world(&cfg);
        Self {
            world: build(&cfg, &w, Event::PickPlace, SEED),
            w,
            geometry: DeltaGeometry::from_config(&cfg.arm),
            map: ServoMap::from_config(&cfg.servo),
            close_deg: cfg.servo.gripper_close_deg,
        }
    }

    fn block_top(&self) -> Vector3<f64> {
        Vector3::from(self.w.places.pickup_block_top_m)
    }

    /// Hovers the quad above `effector` with the arm at `depth` below its base, arm at home.
    fn hover_over(&mut self, effector: Vector3<f64>, depth: f64) {
        let base = Vector3::from(self.w.arm_base_offset_m);
        let quad = effector - base + Vector3::new(0.0, 0.0, depth);
        self.world.set_quad_state(quad, Vector3::zeros(), 0.0);
    }

    /// Drives the joints to put the effector at a world point (quad level, yaw 0) and waits.
    fn reach(&mut self, effector: Vector3<f64>) {
        let t = self.world.truth();
        let p = effector - t.position_m - Vector3::from(self.w.arm_base_offset_m);
        let theta = self.geometry.ik(p).expect("reachable");
        for (i, th) in theta.into_iter().enumerate() {
            let c = self.map.counts(i, th).expect("in servo range");
            self.world.set_servo_goal(i, c);
        }
        run(&mut self.world, 600);
        let got = self.world.truth().effector_world_m;
        assert!((got - effector).norm() < 2e-3, "{got:?} vs {effector:?}");
    }

    fn jaws(&mut self, deg: f64) {
        let c = self.map.counts(GRIPPER, deg.to_radians()).unwrap();
        self.world.set_servo_goal(GRIPPER, c);
    }

    fn close(&mut self) {
        self.jaws(self.close_deg);
        run(&mut self.world, 500);
    }

    /// Takes the block at the grasp point: the quad over the pickup, the arm 0.2 m down.
    fn take_block(&mut self) {
        let grasp = self.block_top() + Vector3::new(0.0, 0.0, 0.01);
        self.hover_over(grasp, 0.2);
        self.reach(grasp);
        self.close();
        assert!(self.world.truth().holding_block);
    }
}

#[test]
fn jaws_covering_the_block_take_it() {
    let mut b = Bench::new();
    b.take_block();
    let t = b.world.truth();
    let grip = t.held_block_m.unwrap() - t.effector_world_m;
    let centre_below_grasp = 0.01 + 0.5 * b.w.block.size_m;
    assert!((grip - Vector3::new(0.0, 0.0, -centre_below_grasp)).norm() < 2e-3, "{grip:?}");
    let s = *b.world.stats();
    assert_eq!((s.grasp_attempts, s.grasps, s.pole_base, s.miss), (1, 1, 0, 0));
    assert_eq!(s.knocked_off, 0);
    assert!((t.gripper_deg - 37.5).abs() < 1e-6, "{}", t.gripper_deg);
    assert!(!t.block_on_holder);
    assert_eq!(s.blocks_remaining, b.w.block.count - 1);
    let r = b.world.read_servo(GRIPPER).unwrap();
    assert_eq!(r.load, b.w.servo.stall_load as i16);
    assert!(r.moving);
    assert_eq!(r.position, 512 + 128);
    // The block goes where the effector goes.
    b.reach(b.block_top() + Vector3::new(0.0, 0.0, 0.1));
    let t = b.world.truth();
    assert!((t.held_block_m.unwrap() - t.effector_world_m - grip).norm() < 1e-12);
    assert!(t.holding_block);
}

#[test]
fn a_new_block_appears_respawn_s_after_one_is_taken() {
    let mut b = Bench::new();
    let grasp = b.block_top() + Vector3::new(0.0, 0.0, 0.01);
    b.hover_over(grasp, 0.2);
    b.reach(grasp);
    b.jaws(b.close_deg);
    tick_until(&mut b.world, 5_000, "the closing jaws took the block", |w| w.truth().holding_block);
    let taken_at = b.world.now_ns();
    let respawn = (b.w.block.respawn_s * 1e9) as u64;
    assert!(!b.world.truth().block_on_holder);
    let respawn_ticks = respawn / b.world.tick_ns();
    tick_until(&mut b.world, 2 * respawn_ticks + 1_000, "a new block appeared on the holder", |w| {
        w.truth().block_on_holder
    });
    assert_eq!(b.world.now_ns() - taken_at, respawn);
}

#[test]
fn jaws_low_on_the_holder_stall_wider_and_leave_the_block() {
    let mut b = Bench::new();
    let low = b.block_top() - Vector3::new(0.0, 0.0, 0.01);
    b.hover_over(low, 0.2);
    b.reach(low);
    b.close();
    let t = b.world.truth();
    let s = *b.world.stats();
    assert_eq!((s.grasp_attempts, s.grasps, s.pole_base, s.miss), (1, 0, 1, 0));
    assert!((t.gripper_deg - 22.5).abs() < 1e-6, "{}", t.gripper_deg);
    assert!(t.block_on_holder && !t.holding_block);
    let r = b.world.read_servo(GRIPPER).unwrap();
    assert_eq!(r.load, b.w.servo.stall_load as i16);
    assert_eq!(r.position, 589);
    // Lifting off the holder lets the jaws close on: the rule applies again and takes it.
    b.reach(b.block_top() + Vector3::new(0.0, 0.0, 0.012));
    let s = *b.world.stats();
    assert_eq!((s.grasp_attempts, s.grasps, s.pole_base, s.miss), (2, 1, 1, 0));
    assert!(b.world.truth().holding_block);
}

#[test]
fn jaws_beside_the_block_close_on_nothing() {
    let mut b = Bench::new();
    let beside = b.block_top() + Vector3::new(0.0, 0.06, 0.01);
    b.hover_over(beside, 0.2);
    b.reach(beside);
    b.close();
    let t = b.world.truth();
    let s = *b.world.stats();
    assert_eq!((s.grasp_attempts, s.grasps, s.pole_base, s.miss), (1, 0, 0, 1));
    assert_eq!(s.knocked_off, 0);
    let goal = b.map.counts(GRIPPER, b.close_deg.to_radians()).unwrap();
    let r = b.world.read_servo(GRIPPER).unwrap();
    assert_eq!(r.position, goal);
    assert!(!r.moving && r.load == 0);
    assert!((t.gripper_deg - b.close_deg).abs() < 0.3);
    assert!(t.block_on_holder && !t.holding_block);
}

#[test]
fn jaws_covering_too_little_of_the_block_close_on_nothing() {
    let mut b = Bench::new();
    // The jaw bottom 5 mm below the block top: less than min_cover_m (10 mm).
    let above = b.block_top() + Vector3::new(0.0, 0.0, b.w.gripper.face_height_m - 0.005);
    b.hover_over(above, 0.2);
    b.reach(above);
    b.close();
    let s = *b.world.stats();
    assert_eq!((s.grasp_attempts, s.grasps, s.pole_base, s.miss), (1, 0, 0, 1));
    assert!(b.world.truth().block_on_holder);
}

#[test]
fn jaws_coming_down_on_the_block_off_centre_knock_it_off() {
    let mut b = Bench::new();
    let off = b.block_top() + Vector3::new(-0.035, 0.0, 0.01);
    b.hover_over(off, 0.2);
    let s = *b.world.stats();
    assert_eq!(s.knocked_off, 0);
    b.reach(off);
    let s = *b.world.stats();
    assert_eq!(s.knocked_off, 1);
    assert_eq!(s.blocks_remaining, b.w.block.count - 1);
    assert!(!b.world.truth().block_on_holder);
    run(&mut b.world, 2000);
    assert!(b.world.truth().block_on_holder, "respawned");
}

#[test]
fn jaws_coming_down_centred_do_not_knock_it_off() {
    let mut b = Bench::new();
    let on = b.block_top() + Vector3::new(0.02, 0.01, 0.01);
    b.hover_over(on, 0.2);
    b.reach(on);
    assert_eq!(b.world.stats().knocked_off, 0);
    b.close();
    assert_eq!(b.world.stats().grasps, 1);
}

#[test]
fn every_block_counts_down_to_none_left() {
    let mut b = Bench::new();
    for left in (0..b.w.block.count).rev() {
        b.take_block();
        assert_eq!(b.world.stats().blocks_remaining, left);
        b.jaws(0.0);
        run(&mut b.world, 2100);
    }
    assert!(!b.world.truth().block_on_holder);
    run(&mut b.world, 5000);
    assert!(!b.world.truth().block_on_holder);
    let s = *b.world.stats();
    assert_eq!(s.grasps, b.w.block.count);
    assert_eq!(s.drops_missed, b.w.block.count);
}

// ---------------------------------------------------------------- release and bucket

/// Takes a block, flies over `at` with `velocity` and opens the jaws.
fn release_over(b: &mut Bench, at: Vector3<f64>, velocity: Vector3<f64>) {
    b.take_block();
    b.world.set_quad_state(at, velocity, 0.0);
    b.jaws(0.0);
}

#[test]
fn a_released_block_falls_freely() {
    let mut b = Bench::new();
    release_over(&mut b, Vector3::new(3.0, -2.0, 2.0), Vector3::zeros());
    b.world.tick();
    let t = b.world.truth();
    assert!(!t.holding_block);
    let p0 = t.falling_block_m.unwrap();
    let z0 = p0.z;
    let released_ns = b.world.now_ns();
    let g = b.w.gravity_mps2;
    let mut last = z0;
    // From 2 m it lands in about 0.64 s; 10 s simulated is far beyond any fall here.
    for _ in 0..10_000 {
        let Some(p) = b.world.truth().falling_block_m else { break };
        let t = (b.world.now_ns() - released_ns) as f64 * 1e-9;
        assert!((p.z - (z0 - 0.5 * g * t * t)).abs() < 1e-9);
        assert!((p.x - p0.x).abs() < 1e-12 && (p.y - p0.y).abs() < 1e-12);
        last = p.z;
        b.world.tick();
    }
    assert!(
        b.world.truth().falling_block_m.is_none(),
        "the block was still falling after 10 000 ticks (10 s simulated)"
    );
    let fell_s = (b.world.now_ns() - released_ns) as f64 * 1e-9;
    let h = z0 - 0.5 * b.w.block.size_m;
    let expected = (2.0 * h / g).sqrt();
    assert!((fell_s - expected).abs() <= 1.5e-3, "{fell_s} vs {expected}");
    assert!(last > 0.0);
    // Counted missed where it crossed the rim height outside the bucket, then on to the ground.
    assert_eq!(b.world.stats().drops_missed, 1);
    assert_eq!(b.world.stats().blocks_delivered, 0);
}

#[test]
fn a_block_released_over_the_bucket_is_delivered() {
    let mut b = Bench::new();
    let bucket = Vector3::from(b.w.places.dropoff_m);
    release_over(&mut b, bucket + Vector3::new(0.05, -0.05, 1.0), Vector3::zeros());
    run(&mut b.world, 1000);
    let s = *b.world.stats();
    assert_eq!((s.blocks_delivered, s.drops_missed), (1, 0));
}

#[test]
fn a_block_released_beside_the_bucket_misses() {
    let mut b = Bench::new();
    let bucket = Vector3::from(b.w.places.dropoff_m);
    // Inside the inner radius but not by the margin.
    let r = b.w.bucket.inner_radius_m - 0.5 * b.w.bucket.inside_margin_m;
    release_over(&mut b, bucket + Vector3::new(0.0, r, 1.0), Vector3::zeros());
    run(&mut b.world, 1000);
    let s = *b.world.stats();
    assert_eq!((s.blocks_delivered, s.drops_missed), (0, 1));
}

#[test]
fn a_block_released_on_the_move_keeps_the_velocity_and_misses() {
    let mut b = Bench::new();
    let bucket = Vector3::from(b.w.places.dropoff_m);
    release_over(&mut b, bucket + Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.0, 0.0, 0.0));
    b.world.tick();
    let p0 = b.world.truth().falling_block_m.unwrap();
    run(&mut b.world, 100);
    let p1 = b.world.truth().falling_block_m.unwrap();
    let vx = (p1.x - p0.x) / 0.1;
    assert!((vx - 1.0).abs() < 0.01, "{vx}");
    run(&mut b.world, 1000);
    let s = *b.world.stats();
    assert_eq!((s.blocks_delivered, s.drops_missed), (0, 1));
}

#[test]
fn a_slipping_block_falls_where_it_is() {
    let mut b = Bench::new();
    b.take_block();
    b.world.set_quad_state(Vector3::new(1.0, 1.0, 2.0), Vector3::zeros(), 0.0);
    b.world.faults_mut().block_slip = true;
    b.world.tick();
    assert!(!b.world.faults_mut().block_slip, "one-shot");
    let t = b.world.truth();
    assert!(!t.holding_block && t.falling_block_m.is_some());
    run(&mut b.world, 1000);
    let s = *b.world.stats();
    assert_eq!((s.slip, s.drops_missed, s.grasp_attempts), (1, 1, 1));
}

#[test]
fn the_bucket_stays_put_unless_chasing() {
    let cfg = config();
    let w = standard_world(&cfg);
    let mut world = build(&cfg, &w, Event::PickPlace, SEED);
    run(&mut world, 10_000);
    let t = world.truth();
    assert_eq!(t.bucket_m, Vector3::from(w.places.dropoff_m));
    assert_eq!(t.bucket_velocity_mps, Vector3::zeros());
}

#[test]
fn the_chasing_bucket_stays_in_range_and_reverses() {
    let cfg = config();
    let w = standard_world(&cfg);
    let k = &w.bucket;
    let place = Vector3::from(w.places.dropoff_m);
    let mut speeds = Vec::new();
    let mut ends = 0;
    for seed in 0..4 {
        let mut world = build(&cfg, &w, Event::Chase, seed);
        let (mut reversals, mut inside_reversals) = (0, 0);
        let mut v_prev = world.truth().bucket_velocity_mps.x;
        let mut x_prev = world.truth().bucket_m.x;
        let (mut stuck, mut outward) = (0, 0);
        let speed = v_prev.abs();
        assert!((k.chase_speed_min_mps..=k.chase_speed_max_mps).contains(&speed));
        speeds.push(speed);
        for _ in 0..120_000 {
            world.tick();
            let t = world.truth();
            let off = t.bucket_m - place;
            assert!(off.x.abs() <= k.chase_half_range_m + 1e-12, "{off:?}");
            assert_eq!((off.y, off.z), (0.0, 0.0));
            let v = t.bucket_velocity_mps.x;
            assert_eq!(v.abs(), speed);
            // Rounding may show the bucket at an end one tick before it reaches it, no more.
            stuck = if t.bucket_m.x == x_prev { stuck + 1 } else { 0 };
            assert!(stuck <= 1, "the bucket never stops");
            x_prev = t.bucket_m.x;
            let at_end = off.x.abs() >= k.chase_half_range_m - 1e-9;
            outward = if at_end && v * off.x > 0.0 { outward + 1 } else { 0 };
            assert!(outward <= 1, "at an end it heads back");
            if at_end && outward == 0 {
                ends += 1;
            }
            if v != v_prev {
                reversals += 1;
                if off.x.abs() < k.chase_half_range_m - 0.01 {
                    inside_reversals += 1;
                }
            }
            v_prev = v;
        }
        // 120 s with a reversal every 4 s on average, plus the ends.
        assert!(reversals >= 15, "seed {seed}: {reversals}");
        assert!(inside_reversals >= 10, "seed {seed}: {inside_reversals}");
    }
    assert!(speeds.windows(2).any(|s| s[0] != s[1]), "speed drawn per trial");
    assert!(ends >= 2, "it reaches the ends: {ends}");
}

#[test]
fn the_dropoff_body_tracks_the_chasing_bucket() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let mut world = build(&cfg, &w, Event::Chase, SEED);
    let mut frames = 0;
    for _ in 0..2000 {
        let before = world.truth().bucket_m;
        world.tick();
        if let Some(f) = world.poll_mocap() {
            frames += 1;
            let p = Vector3::from(f.bodies[2].position_m);
            // Delivered 8 ms after capture: the bucket has moved on since.
            assert!((p - before).norm() < 0.6 * 0.009 + 1e-9);
            assert!(p != before);
        }
    }
    assert!(frames > 200);
}

// ---------------------------------------------------------------- RC script

#[test]
fn the_transmitter_switches_to_auto_with_the_mission_selected() {
    let cfg = config();
    let w = quiet_world(&cfg);
    let rc = &cfg.rc;
    for (mission, event_us) in
        [(Event::Hover, 1125), (Event::Transit, 1375), (Event::PickPlace, 1625), (Event::Chase, 1875)]
    {
        let mut world = build(&cfg, &w, mission, SEED);
        let ch = world.rc_channels();
        assert_eq!(ch[rc.mode_channel], 1000);
        assert_eq!(ch[rc.event_channel], event_us);
        for i in [rc.thrust_channel, rc.roll_channel, rc.pitch_channel, rc.yaw_channel] {
            assert_eq!(ch[i], 1500);
        }
        run(&mut world, 999);
        assert_eq!(world.rc_channels()[rc.mode_channel], 1000);
        run(&mut world, 1);
        let ch = world.rc_channels();
        assert_eq!(ch[rc.mode_channel], 2000);
        assert_eq!(ch[rc.event_channel], event_us);
        assert!(ch[rc.mode_channel] > rc.auto_above_us);
    }
}

// ---------------------------------------------------------------- determinism

fn scripted_run(seed: u64) -> (Vec<MocapFrame>, World) {
    let cfg = config();
    let w = standard_world(&cfg);
    let mut world = build(&cfg, &w, Event::Chase, seed);
    let mut frames = Vec::new();
    for i in 0..5000u32 {
        let wobble = 1500 + ((i / 37) % 9) as u16 * 10;
        world.set_sticks(sticks(wobble, 3000 - wobble, wobble, 1500));
        world.set_servo_goal(GRIPPER, 512 + ((i / 100) % 3) as u16 * 60);
        world.tick();
        if let Some(f) = world.poll_mocap() {
            frames.push(f);
        }
        let _ = world.read_servo((i % 4) as usize);
    }
    (frames, world)
}

#[test]
fn the_same_seed_gives_the_same_run_bit_for_bit() {
    let (fa, mut a) = scripted_run(42);
    let (fb, mut b) = scripted_run(42);
    assert_eq!(a.truth(), b.truth());
    assert_eq!(a.stats(), b.stats());
    assert_eq!(fa, fb);
    assert_eq!(a.read_servo(GRIPPER), b.read_servo(GRIPPER));
    let (fc, c) = scripted_run(43);
    assert_ne!(a.truth().position_m, c.truth().position_m);
    assert_ne!(a.truth().bucket_m, c.truth().bucket_m);
    assert_ne!(fa, fc);
}

#[test]
fn ticking_and_every_call_allocate_nothing() {
    let cfg = config();
    let w = standard_world(&cfg);
    let mut world = build(&cfg, &w, Event::Chase, SEED);
    let mut bench = Bench::new();
    bench.take_block();
    let before = alloc_count::allocations();
    for i in 0..20_000u32 {
        let wobble = 1400 + (i % 200) as u16;
        world.set_sticks(sticks(wobble, wobble, 3000 - wobble, wobble));
        world.set_servo_goal((i % 5) as usize, 400 + (i % 300) as u16);
        world.set_servo_torque((i % 5) as usize, i % 7 != 0);
        world.tick();
        let _ = world.poll_mocap();
        let _ = world.read_servo((i % 5) as usize);
        let _ = world.truth();
        let _ = world.rc_channels();
        let faults = world.faults_mut();
        faults.mocap_dropout = i % 1000 < 100;
        faults.mocap_untracked = i % 1500 < 200;
        faults.unplug_only((i % 900 < 50).then_some(1));
        // Grasp, hold, release and fall in the other world.
        if i == 100 {
            bench.world.set_quad_state(Vector3::new(-0.5, 1.0, 1.0), Vector3::zeros(), 0.0);
            bench.jaws(0.0);
        }
        bench.world.tick();
        let _ = bench.world.poll_mocap();
    }
    assert_eq!(alloc_count::allocations(), before);
    assert!(world.stats().drops_missed + world.stats().blocks_delivered == 0);
    assert_eq!(bench.world.stats().blocks_delivered, 1);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Whatever is commanded, the state stays finite and the quad above the ground.
    #[test]
    fn any_commands_keep_the_world_finite(
        script in prop::collection::vec(
            (any::<u16>(), any::<u16>(), any::<u16>(), any::<u16>(), any::<usize>(), any::<u16>()),
            1..40,
        ),
        seed in any::<u64>(),
    ) {
        let cfg = config();
        let w = standard_world(&cfg);
        let mut world = build(&cfg, &w, Event::Chase, seed);
        for (t, r, p, y, servo, goal) in script {
            world.set_sticks(sticks(t, r, p, y));
            world.set_servo_goal(servo % 6, goal);
            world.set_servo_torque(servo % 5, goal % 3 != 0);
            for _ in 0..50 {
                world.tick();
                world.poll_mocap();
            }
            let truth = world.truth();
            prop_assert!(truth.position_m.iter().all(|v| v.is_finite()));
            prop_assert!(truth.position_m.z >= 0.0);
            prop_assert!(truth.effector_world_m.iter().all(|v| v.is_finite()));
            prop_assert!(truth.gripper_deg.is_finite());
            let s = world.stats();
            prop_assert_eq!(s.grasp_attempts, s.grasps + s.pole_base + s.miss);
        }
    }
}
