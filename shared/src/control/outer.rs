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

    pub fn update(&mut self, i: &OuterLoopInput) -> OuterLoopOutput {
        let error = i.setpoint - i.position;
        let mut desired = self.ramp.desired_velocity(error);
        if i.feedforward_velocity.iter().all(|v| v.is_finite()) {
            desired += i.feedforward_velocity;
        }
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
