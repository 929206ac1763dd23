//! The outer loop of SPEC §5 for all four sticks: ramp → velocity PIDs in the yaw-aligned body
//! frame, and heading hold.

use super::frame::{rotate_world_to_yaw_frame, wrap_angle};
use super::pid::{Pid, PidInput};
use super::ramp::Ramp;
use crate::config::ProfileConfig;
use crate::msg::{PidAxis, PWM_NEUTRAL_US};
use nalgebra::Vector3;

/// Stick values for the flight controller, µs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sticks {
    pub thrust_us: f64,
    pub roll_us: f64,
    pub pitch_us: f64,
    pub yaw_us: f64,
}

impl Sticks {
    pub const NEUTRAL: Sticks = {
        let us = PWM_NEUTRAL_US as f64;
        Sticks { thrust_us: us, roll_us: us, pitch_us: us, yaw_us: us }
    };
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OuterLoopInput {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub yaw: f64,
    pub setpoint: Vector3<f64>,
    /// Added to the ramp's velocity (the target's velocity when chasing), world frame.
    pub feedforward_velocity: Vector3<f64>,
    /// Heading to hold, rad.
    pub heading: f64,
    /// Bounds on the desired climb rate, m/s (`(-land_speed, ..)` while landing).
    pub climb_limits: (f64, f64),
    /// Time since the previous pose sample when a new one arrived this cycle.
    pub new_measurement_dt: Option<f64>,
    pub dt: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OuterLoopOutput {
    pub sticks: Sticks,
    /// Ramp plus feed-forward, world frame.
    pub desired_velocity: Vector3<f64>,
    pub position_error: Vector3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OuterLoop {
    ramp: Ramp,
    /// Indexed by [`PidAxis`].
    pids: [Pid; 4],
}

/// Effort sign per axis: pitch above 1500 accelerates along +x_body, thrust above 1500 climbs,
/// roll above 1500 accelerates along −y_body and yaw above 1500 turns clockwise (−ψ̇).
const SIGNS: [f64; 4] = [1.0, 1.0, -1.0, -1.0];

impl OuterLoop {
    pub fn new(profile: &ProfileConfig) -> Self {
        let pid = |axis: PidAxis| Pid::new(profile.pid.get(axis), SIGNS[axis as usize]);
        Self {
            ramp: Ramp::from_config(&profile.ramp),
            pids: [pid(PidAxis::Thrust), pid(PidAxis::Pitch), pid(PidAxis::Roll), pid(PidAxis::Yaw)],
        }
    }

    pub fn reset(&mut self) {
        for pid in &mut self.pids {
            pid.reset();
        }
    }

    pub fn pid(&self, axis: PidAxis) -> &Pid {
        &self.pids[axis as usize]
    }

    pub fn pid_mut(&mut self, axis: PidAxis) -> &mut Pid {
        &mut self.pids[axis as usize]
    }

    /// A velocity to feed forward (a target's), bounded to the fastest the ramp flies: its
    /// horizontal speed to the ramp's horizontal maximum (direction kept), its climb rate to the
    /// vertical one. Not finite: zero. So a target's velocity, however wrong one frame makes
    /// it, asks for no more than a far set point does.
    pub fn bounded_feedforward(&self, v: Vector3<f64>) -> Vector3<f64> {
        if !v.iter().all(|c| c.is_finite()) {
            return Vector3::zeros();
        }
        let (max_xy, max_z) = match self.ramp {
            Ramp::Paper { max_mps, .. } => (max_mps, max_mps),
            Ramp::Continuous { max_xy_mps, max_z_mps, .. } => (max_xy_mps, max_z_mps),
        };
        let speed_xy = v.x.hypot(v.y);
        let scale = if speed_xy > max_xy { max_xy / speed_xy } else { 1.0 };
        let scale = if scale.is_finite() { scale.max(0.0) } else { 0.0 };
        Vector3::new(v.x * scale, v.y * scale, super::clamp_within(v.z, -max_z, max_z))
    }

    pub fn update(&mut self, i: &OuterLoopInput) -> OuterLoopOutput {
        let error = i.setpoint - i.position;
        let mut desired = self.ramp.desired_velocity(error);
        desired += self.bounded_feedforward(i.feedforward_velocity);
        desired.z = super::clamp_within(desired.z, i.climb_limits.0, i.climb_limits.1);
        let yaw = if i.yaw.is_finite() { i.yaw } else { 0.0 };
        let desired_body = rotate_world_to_yaw_frame(desired, yaw);
        let measured_body = rotate_world_to_yaw_frame(i.velocity, yaw);
        let velocity_input = |k: usize| PidInput {
            error: desired_body[k] - measured_body[k],
            feedforward: desired_body[k],
            measurement: measured_body[k],
            new_measurement_dt: i.new_measurement_dt,
            dt: i.dt,
        };
        let thrust_us = self.pids[PidAxis::Thrust as usize].update(&velocity_input(2));
        let pitch_us = self.pids[PidAxis::Pitch as usize].update(&velocity_input(0));
        let roll_us = self.pids[PidAxis::Roll as usize].update(&velocity_input(1));
        let heading_error = wrap_angle(i.heading - yaw);
        let yaw_us = self.pids[PidAxis::Yaw as usize].update(&PidInput {
            error: heading_error,
            feedforward: 0.0,
            measurement: -heading_error,
            new_measurement_dt: i.new_measurement_dt,
            dt: i.dt,
        });
        OuterLoopOutput {
            sticks: Sticks { thrust_us, roll_us, pitch_us, yaw_us },
            desired_velocity: desired,
            position_error: error,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn input(feedforward_velocity: Vector3<f64>) -> OuterLoopInput {
        let at = Vector3::new(0.0, 0.0, 1.0);
        OuterLoopInput {
            position: at,
            velocity: Vector3::zeros(),
            yaw: 0.0,
            setpoint: at,
            feedforward_velocity,
            heading: 0.0,
            climb_limits: (-1.5, 1.5),
            new_measurement_dt: Some(0.008),
            dt: 0.001,
        }
    }

    #[test]
    fn a_target_velocity_fed_forward_is_bounded_to_the_ramps_speeds() {
        let profile = Config::load_default().expect("default config").profile;
        let Ramp::Continuous { max_xy_mps, max_z_mps, .. } = Ramp::from_config(&profile.ramp) else {
            panic!("the default profile has the continuous ramp");
        };
        let mut outer = OuterLoop::new(&profile);
        // One glitching frame of the bucket: a 10 m jump in 8 ms, through the 2 Hz filter.
        let out = outer.update(&input(Vector3::new(125.0, -40.0, 30.0)));
        let d = out.desired_velocity;
        assert!((d.x.hypot(d.y) - max_xy_mps).abs() < 1e-9, "{d:?}");
        assert!(d.x > 0.0 && d.y < 0.0 && (d.y / d.x + 0.32).abs() < 1e-9, "direction kept: {d:?}");
        assert_eq!(d.z, max_z_mps);
        // A bucket's own pace passes unchanged; a non-finite one not at all.
        let pace = Vector3::new(0.6, 0.0, 0.0);
        assert_eq!(outer.update(&input(pace)).desired_velocity, pace);
        let nan = Vector3::new(f64::NAN, 0.4, 0.0);
        assert_eq!(outer.update(&input(nan)).desired_velocity, Vector3::zeros());
        assert_eq!(outer.bounded_feedforward(Vector3::new(f64::MAX, f64::MAX, -f64::MAX)).z, -max_z_mps);
    }
}
