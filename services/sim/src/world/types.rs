//! The values the world exchanges with its driver.

use nalgebra::Vector3;
use quadpipe_shared::msg::{PWM_NEUTRAL_US, SERVO_COUNT};

/// Stick commands as the flight controller receives them, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sticks {
    pub thrust_us: u16,
    pub roll_us: u16,
    pub pitch_us: u16,
    pub yaw_us: u16,
}

impl Sticks {
    pub const NEUTRAL: Sticks =
        Sticks { thrust_us: PWM_NEUTRAL_US, roll_us: PWM_NEUTRAL_US, pitch_us: PWM_NEUTRAL_US, yaw_us: PWM_NEUTRAL_US };
}

impl Default for Sticks {
    fn default() -> Self {
        Self::NEUTRAL
    }
}

/// One servo's status as read on the bus (XL-320 units).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoReadback {
    /// Present position, counts (quantised).
    pub position: u16,
    /// Present speed, signed, 0.111 rpm per unit; positive towards higher counts.
    pub speed: i16,
    /// Present load, signed, ±1023; positive towards higher counts.
    pub load: i16,
    /// True while torque is on and the servo is not at its goal (also while stalled).
    pub moving: bool,
    pub hardware_error: u8,
}

/// One tracked rigid body, world frame (z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapBody {
    pub id: u32,
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub tracked: bool,
    pub mean_error_m: f32,
}

/// One motion-capture frame: bodies are [quad, pickup, dropoff].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapFrame {
    /// 1 for the first frame, then +1 per capture (also while frames are dropped).
    pub frame_number: u64,
    /// When the reported state was true, world clock.
    pub capture_ns: u64,
    pub bodies: [MocapBody; 3],
}

/// What happened to the blocks since the start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WorldStats {
    /// Released blocks that fell into the bucket.
    pub blocks_delivered: u32,
    /// Closings of the jaws near the pickup: `grasps + pole_base + miss`.
    pub grasp_attempts: u32,
    /// The jaws took the block.
    pub grasps: u32,
    /// The jaws stalled on the holder (pole base); the block stayed.
    pub pole_base: u32,
    /// The jaws closed on nothing.
    pub miss: u32,
    /// A held block slipped out (fault).
    pub slip: u32,
    /// The jaws came down on the block and pushed it off the holder.
    pub knocked_off: u32,
    /// Released blocks that did not land in the bucket.
    pub drops_missed: u32,
    /// Blocks still at the pickup (on the holder or waiting to be placed).
    pub blocks_remaining: u32,
}

/// The world's true state, a snapshot. Angles in radians; see `attitude.rs` for their signs:
/// `roll` positive = right side down, `pitch` positive = nose down, `yaw` counter-clockwise
/// from world x seen from above, body → world R = Rz(yaw)·Ry(pitch)·Rx(roll).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub time_ns: u64,
    /// True centre of the quad, world frame.
    pub position_m: Vector3<f64>,
    pub velocity_mps: Vector3<f64>,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub landed: bool,
    /// Sticks the flight controller is acting on (after the actuation delay).
    pub sticks_in_effect: Sticks,
    pub gust_mps2: Vector3<f64>,
    /// Joint angles from the continuous servo positions.
    pub joint_rad: [f64; 3],
    /// Effector in the arm base frame.
    pub effector_base_m: Vector3<f64>,
    pub effector_world_m: Vector3<f64>,
    /// Finite difference of the effector's world position over the last tick.
    pub effector_velocity_mps: Vector3<f64>,
    pub gripper_deg: f64,
    pub gripper_opening_m: f64,
    pub holding_block: bool,
    /// Centre of the held block, if one is held.
    pub held_block_m: Option<Vector3<f64>>,
    /// Centre of a released block still in the air.
    pub falling_block_m: Option<Vector3<f64>>,
    pub block_on_holder: bool,
    /// Bucket base centre.
    pub bucket_m: Vector3<f64>,
    pub bucket_velocity_mps: Vector3<f64>,
}

/// Faults the world can be told to show.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WorldFaults {
    /// No mocap frames are delivered (those due are lost).
    pub mocap_dropout: bool,
    /// The quad body is reported untracked, repeating its last tracked pose.
    pub mocap_untracked: bool,
    /// These servos (by index, 0..3) do not answer, ignore goals and stay where they are.
    pub servo_unplugged: [bool; SERVO_COUNT],
    /// This servo reports these hardware error bits.
    pub servo_hardware_error: Option<(usize, u8)>,
    /// The held block slips out now; one-shot, cleared by the world on the next tick.
    pub block_slip: bool,
}

impl WorldFaults {
    /// Whether servo `servo` is unplugged (false for an index no servo has).
    pub fn is_unplugged(&self, servo: usize) -> bool {
        self.servo_unplugged.get(servo).copied().unwrap_or(false)
    }

    /// Unplugs `servo` alone (an index no servo has unplugs none), or none.
    pub fn unplug_only(&mut self, servo: Option<usize>) {
        self.servo_unplugged = std::array::from_fn(|s| servo == Some(s));
    }
}
