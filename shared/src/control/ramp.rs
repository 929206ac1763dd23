//! Position error → desired velocity.

use crate::config::RampConfig;
use nalgebra::Vector3;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Ramp {
    /// The paper's ramp, per axis: `sign(e)·min(v_max, s_o + s_l·|e|)` outside the deadband.
    Paper { deadband_m: f64, start_mps: f64, slope_per_s: f64, max_mps: f64 },
    /// Continuous and acceleration-limited: `min(k·|e|, sqrt(2·a·|e|), v_max)` along the
    /// horizontal error (a straight path) and separately along z.
    Continuous { gain_per_s: f64, accel_mps2: f64, max_xy_mps: f64, max_z_mps: f64 },
}

impl Ramp {
    pub fn from_config(c: &RampConfig) -> Self {
        match *c {
            RampConfig::Paper { deadband_m, start_mps, slope_per_s, max_mps } => {
                Ramp::Paper { deadband_m, start_mps, slope_per_s, max_mps }
            }
            RampConfig::Continuous { gain_per_s, accel_mps2, max_xy_mps, max_z_mps } => {
                Ramp::Continuous { gain_per_s, accel_mps2, max_xy_mps, max_z_mps }
            }
        }
    }

    /// Desired velocity (world frame) for a position error `setpoint − position`.
    /// Non-finite errors give zero velocity.
    pub fn desired_velocity(&self, error: Vector3<f64>) -> Vector3<f64> {
        if !error.iter().all(|e| e.is_finite()) {
            return Vector3::zeros();
        }
        match *self {
            Ramp::Paper { deadband_m, start_mps, slope_per_s, max_mps } => error.map(|e| {
                if e.abs() <= deadband_m {
                    0.0
                } else {
                    e.signum() * max_mps.min(start_mps + slope_per_s * e.abs())
                }
            }),
            Ramp::Continuous { gain_per_s, accel_mps2, max_xy_mps, max_z_mps } => {
                let speed = |dist: f64, max: f64| (gain_per_s * dist).min((2.0 * accel_mps2 * dist).sqrt()).min(max);
                let horizontal = Vector3::new(error.x, error.y, 0.0);
                let dist_xy = horizontal.norm();
                let v_xy = if dist_xy > 1e-12 {
                    horizontal * (speed(dist_xy, max_xy_mps) / dist_xy)
                } else {
                    Vector3::zeros()
                };
                let v_z = error.z.signum() * speed(error.z.abs(), max_z_mps);
                Vector3::new(v_xy.x, v_xy.y, v_z)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Ramp {
        Ramp::Paper { deadband_m: 0.02, start_mps: 0.2, slope_per_s: 0.8, max_mps: 0.5 }
    }

    #[test]
    fn paper_ramp_has_deadband_offset_slope_and_saturation() {
        let r = paper();
        let v = |e: f64| r.desired_velocity(Vector3::new(e, 0.0, 0.0)).x;
        assert_eq!(v(0.01), 0.0);
        assert!((v(0.1) - 0.28).abs() < 1e-12);
        assert!((v(-0.1) + 0.28).abs() < 1e-12);
        assert!((v(2.0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn continuous_ramp_is_continuous_at_zero_and_limited() {
        let r = Ramp::Continuous { gain_per_s: 2.5, accel_mps2: 2.0, max_xy_mps: 1.5, max_z_mps: 0.8 };
        let v = r.desired_velocity(Vector3::new(0.001, 0.0, -0.001));
        assert!((v.x - 0.0025).abs() < 1e-12);
        assert!((v.z + 0.0025).abs() < 1e-12);
        let far = r.desired_velocity(Vector3::new(3.0, 4.0, 10.0));
        assert!((Vector3::new(far.x, far.y, 0.0).norm() - 1.5).abs() < 1e-12);
        assert!((far.z - 0.8).abs() < 1e-12);
        // sqrt(2·a·d) limits the approach: 0.2 m → sqrt(0.8) < 2.5·0.2? no: 0.894 > 0.5, gain wins
        let mid = r.desired_velocity(Vector3::new(0.2, 0.0, 0.0));
        assert!((mid.x - 0.5).abs() < 1e-12);
        let nan = r.desired_velocity(Vector3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(nan, Vector3::zeros());
    }
}
