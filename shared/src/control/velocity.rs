//! Velocity from motion-capture positions: a finite difference over sample stamps, low-pass
//! filtered.

use nalgebra::Vector3;

/// First-order low-pass filter on a 3-vector with a cut-off in Hz; the step is given per update.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LowPass3 {
    cutoff_hz: f64,
    value: Option<Vector3<f64>>,
}

impl LowPass3 {
    pub fn new(cutoff_hz: f64) -> Self {
        Self { cutoff_hz, value: None }
    }

    pub fn reset(&mut self) {
        self.value = None;
    }

    pub fn value(&self) -> Vector3<f64> {
        self.value.unwrap_or_else(Vector3::zeros)
    }

    pub fn update(&mut self, x: Vector3<f64>, dt: f64) -> Vector3<f64> {
        let alpha = 1.0 - (-std::f64::consts::TAU * self.cutoff_hz * dt).exp();
        let next = match self.value {
            Some(v) => v + (x - v) * alpha,
            None => x,
        };
        self.value = Some(next);
        next
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VelocityEstimator {
    filter: LowPass3,
    last: Option<(u64, Vector3<f64>)>,
    /// Samples further apart than this restart the estimate.
    max_gap_s: f64,
}

impl VelocityEstimator {
    pub fn new(cutoff_hz: f64, max_gap_s: f64) -> Self {
        Self { filter: LowPass3::new(cutoff_hz), last: None, max_gap_s }
    }

    pub fn reset(&mut self) {
        self.filter.reset();
        self.last = None;
    }

    pub fn velocity(&self) -> Vector3<f64> {
        self.filter.value()
    }

    /// Feeds one accepted position; returns the time since the previous one (for the PIDs'
    /// derivative) when the estimate continued, `None` when it restarted.
    pub fn update(&mut self, stamp_ns: u64, position: Vector3<f64>) -> Option<f64> {
        let result = match self.last {
            Some((prev_stamp, prev_pos)) if stamp_ns > prev_stamp => {
                let dt = crate::seconds_between(prev_stamp, stamp_ns);
                if dt <= self.max_gap_s {
                    self.filter.update((position - prev_pos) / dt, dt);
                    Some(dt)
                } else {
                    self.filter.reset();
                    None
                }
            }
            _ => None,
        };
        self.last = Some((stamp_ns, position));
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_velocity_is_recovered() {
        let mut est = VelocityEstimator::new(8.0, 0.1);
        let dt_ns = 8_333_333u64;
        for i in 0..200u64 {
            let t = i as f64 * dt_ns as f64 * 1e-9;
            est.update(1_000_000_000 + i * dt_ns, Vector3::new(0.5 * t, -0.2 * t, 0.0));
        }
        assert!((est.velocity() - Vector3::new(0.5, -0.2, 0.0)).norm() < 1e-6);
    }

    #[test]
    fn a_gap_restarts_the_estimate() {
        let mut est = VelocityEstimator::new(8.0, 0.1);
        assert_eq!(est.update(1_000_000_000, Vector3::zeros()), None);
        assert!(est.update(1_010_000_000, Vector3::new(0.01, 0.0, 0.0)).is_some());
        assert_eq!(est.update(2_000_000_000, Vector3::new(5.0, 0.0, 0.0)), None);
        assert_eq!(est.velocity(), Vector3::zeros());
        // an old or repeated stamp does not divide by zero
        assert_eq!(est.update(2_000_000_000, Vector3::new(5.0, 0.0, 0.0)), None);
    }
}
