//! The four XL-320s (three arm joints and the gripper): each tracks its goal at a bounded speed
//! while its torque is on, and reads back quantised.
//!
//! Positions are kept continuous, in counts. Angles come from the system's servo calibration
//! ([`ServoMap`]); its map is affine in counts, so it is sampled once at construction and the
//! tick evaluates `a0 + k·counts` for fractional positions.

use quadpipe_shared::config::ServoModel;
use quadpipe_shared::kinematics::ServoMap;
use quadpipe_shared::msg::{GRIPPER, SERVO_COUNT};
use rand_chacha::ChaCha8Rng;

use super::noise::normal;
use super::ServoReadback;

/// XL-320 present-speed unit, rpm per count (control table, "Present Speed").
const XL320_RPM_PER_UNIT: f64 = 0.111;
/// XL-320 present speed and load span ±1023 units.
const XL320_MAX_UNITS: f64 = 1023.0;
/// A servo whose position is within this of its goal has arrived, counts.
const AT_GOAL_COUNTS: f64 = 1e-6;

/// θ(counts) = a0 + k·counts, sampled from the calibration.
#[derive(Debug, Clone, Copy)]
struct AngleMap {
    a0: f64,
    k: f64,
}

impl AngleMap {
    fn sample(map: &ServoMap, servo: usize, max_count: u16) -> Self {
        let a0 = map.angle_rad(servo, 0);
        let k = (map.angle_rad(servo, max_count) - a0) / f64::from(max_count.max(1));
        Self { a0, k }
    }

    fn angle(&self, counts: f64) -> f64 {
        self.a0 + self.k * counts
    }

    fn counts(&self, angle: f64) -> Option<f64> {
        (self.k != 0.0).then(|| (angle - self.a0) / self.k)
    }
}

#[derive(Debug, Clone, Copy)]
struct Servo {
    position: f64,
    previous: f64,
    goal: u16,
    torque: bool,
}

#[derive(Debug, Clone)]
pub struct ServoBank {
    servos: [Servo; SERVO_COUNT],
    angle: [AngleMap; SERVO_COUNT],
    max_count: u16,
    max_step: f64,
    deg_per_count: f64,
    dt: f64,
    load_sigma: f64,
    stall_load: f64,
    /// The load sensor's noise, redrawn at the status rate so the draws do not depend on how
    /// often the servos are read.
    load_noise: [f64; SERVO_COUNT],
    noise_period_ns: u64,
    next_noise_ns: u64,
    gripper_stalled: bool,
}

impl ServoBank {
    /// `start` is each servo's initial position in counts; goals start there, torque on.
    pub fn new(model: &ServoModel, map: &ServoMap, start: [u16; SERVO_COUNT], dt: f64, now_ns: u64) -> Self {
        let max_count = (model.counts - 1.0).clamp(1.0, f64::from(u16::MAX)) as u16;
        let servos = start.map(|c| {
            let c = c.min(max_count);
            Servo { position: f64::from(c), previous: f64::from(c), goal: c, torque: true }
        });
        let counts_per_deg = model.counts / model.range_deg;
        let noise_period_ns = (1e9 / model.status_rate_hz).round().max(1.0) as u64;
        Self {
            servos,
            angle: std::array::from_fn(|i| AngleMap::sample(map, i, max_count)),
            max_count,
            max_step: model.max_speed_dps * counts_per_deg * dt,
            deg_per_count: model.range_deg / model.counts,
            dt,
            load_sigma: model.load_noise,
            stall_load: model.stall_load,
            load_noise: [0.0; SERVO_COUNT],
            noise_period_ns,
            next_noise_ns: now_ns,
            gripper_stalled: false,
        }
    }

    pub fn set_goal(&mut self, servo: usize, counts: u16) {
        let max = self.max_count;
        if let Some(s) = self.servos.get_mut(servo) {
            s.goal = counts.min(max);
        }
    }

    pub fn set_torque(&mut self, servo: usize, on: bool) {
        if let Some(s) = self.servos.get_mut(servo) {
            s.torque = on;
        }
    }

    /// Moves every powered servo towards its goal; an unplugged one stays where it is.
    pub fn step(&mut self, unplugged: &[bool; SERVO_COUNT]) {
        for (s, &unplugged) in self.servos.iter_mut().zip(unplugged) {
            s.previous = s.position;
            if !s.torque || unplugged {
                continue;
            }
            let delta = f64::from(s.goal) - s.position;
            s.position += delta.clamp(-self.max_step, self.max_step);
        }
    }

    /// Redraws the load noise when a status period has passed (four draws).
    pub fn refresh_noise(&mut self, now_ns: u64, rng: &mut ChaCha8Rng) {
        if now_ns < self.next_noise_ns {
            return;
        }
        self.next_noise_ns = now_ns.saturating_add(self.noise_period_ns);
        for n in &mut self.load_noise {
            *n = self.load_sigma * normal(rng);
        }
    }

    pub fn angle_rad(&self, servo: usize) -> f64 {
        match (self.servos.get(servo), self.angle.get(servo)) {
            (Some(s), Some(m)) => m.angle(s.position),
            _ => 0.0,
        }
    }

    pub fn joint_angles(&self) -> [f64; 3] {
        [self.angle_rad(0), self.angle_rad(1), self.angle_rad(2)]
    }

    pub fn gripper_deg(&self) -> f64 {
        self.angle_rad(GRIPPER).to_degrees()
    }

    pub fn gripper_goal_deg(&self) -> f64 {
        let m = &self.angle[GRIPPER];
        m.angle(f64::from(self.servos[GRIPPER].goal)).to_degrees()
    }

    pub fn gripper_previous_deg(&self) -> f64 {
        self.angle[GRIPPER].angle(self.servos[GRIPPER].previous).to_degrees()
    }

    /// Keeps the jaws from closing past `max_deg` (they are blocked by an object).
    pub fn limit_gripper(&mut self, max_deg: f64) {
        let m = self.angle[GRIPPER];
        let s = &mut self.servos[GRIPPER];
        if m.angle(s.position).to_degrees() <= max_deg {
            return;
        }
        if let Some(c) = m.counts(max_deg.to_radians()) {
            s.position = c;
        }
    }

    /// The gripper is pushing against an object: its load reads the stall load.
    pub fn set_gripper_stalled(&mut self, stalled: bool) {
        self.gripper_stalled = stalled;
    }

    pub fn read(&self, servo: usize, hardware_error: u8) -> Option<ServoReadback> {
        let s = self.servos.get(servo)?;
        let position = s.position.round().clamp(0.0, f64::from(self.max_count)) as u16;
        let dps = (s.position - s.previous) / self.dt * self.deg_per_count;
        let speed = dps / 6.0 / XL320_RPM_PER_UNIT;
        let mut load = self.load_noise[servo];
        if servo == GRIPPER && self.gripper_stalled && s.torque {
            load += self.stall_load * self.angle[GRIPPER].k.signum();
        }
        Some(ServoReadback {
            position,
            speed: to_units(speed),
            load: to_units(load),
            moving: s.torque && (f64::from(s.goal) - s.position).abs() > AT_GOAL_COUNTS,
            hardware_error,
        })
    }
}

fn to_units(v: f64) -> i16 {
    if v.is_finite() {
        v.round().clamp(-XL320_MAX_UNITS, XL320_MAX_UNITS) as i16
    } else {
        0
    }
}
