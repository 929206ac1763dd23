//! The outer-loop control law (SPEC §5): position error → velocity ramp → velocity PID per axis
//! → stick PWM, with the velocity estimated from motion-capture positions.

pub mod frame;
pub mod outer;
pub mod pid;
pub mod ramp;
pub mod velocity;

pub use frame::{body_to_world, rotate_world_to_yaw_frame, wrap_angle, yaw_of};
pub use outer::{OuterLoop, OuterLoopInput, Sticks};
pub use pid::Pid;
pub use ramp::Ramp;
pub use velocity::{LowPass3, VelocityEstimator};

/// `x.clamp(lo, hi)` for bounds the core keeps in its state, which does not panic when they are
/// the wrong way round or NaN (a state no configuration check passed, as a crafted keyframe
/// holds): then `x` is kept below `hi`, then above `lo`, a NaN bound ignored.
pub fn clamp_within(x: f64, lo: f64, hi: f64) -> f64 {
    if lo <= hi {
        x.clamp(lo, hi)
    } else {
        x.min(hi).max(lo)
    }
}

#[cfg(test)]
mod tests {
    use super::clamp_within;

    #[test]
    fn clamp_within_is_clamp_for_ordered_bounds_and_never_panics_otherwise() {
        for x in [-5.0, 0.5, 7.0, f64::NAN, f64::INFINITY] {
            assert_eq!(clamp_within(x, 0.0, 1.0).to_bits(), x.clamp(0.0, 1.0).to_bits(), "{x}");
        }
        assert_eq!(clamp_within(0.5, 2.0, 1.0), 2.0);
        assert_eq!(clamp_within(f64::NAN, 2.0, 1.0), 2.0);
        assert_eq!(clamp_within(5.0, f64::NAN, 1.0), 1.0);
        assert_eq!(clamp_within(-5.0, 0.0, f64::NAN), 0.0);
    }
}
