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

    /// Filters in `x` over `dt` and returns the new value. An input that is not finite (an
    /// overflowing difference), or a step that would make the value so, is dropped rather than
    /// kept in the filter, where it would stay for good: the value stays as it was.
    pub fn update(&mut self, x: Vector3<f64>, dt: f64) -> Vector3<f64> {
        let alpha = 1.0 - (-std::f64::consts::TAU * self.cutoff_hz * dt).exp();
        let next = match self.value {
            Some(v) => v + (x - v) * alpha,
            None => x,
        };
        if x.iter().chain(next.iter()).all(|c| c.is_finite()) {
            self.value = Some(next);
        }
        self.value()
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

    /// Stamp of the newest position fed in.
    pub fn last_stamp(&self) -> Option<u64> {
        self.last.map(|(stamp, _)| stamp)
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

    #[test]
    fn a_non_finite_input_is_dropped_and_the_filter_carries_on() {
        let mut f = LowPass3::new(8.0);
        for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            assert_eq!(f.update(Vector3::new(bad, 0.0, 0.0), 0.01), Vector3::zeros(), "{bad} as the first input");
        }
        let first = f.update(Vector3::new(1.0, 2.0, 3.0), 0.01);
        assert_eq!(first, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(f.update(Vector3::new(f64::NAN, 0.0, 0.0), 0.01), first);
        assert_eq!(f.update(Vector3::new(1.0, 2.0, 3.0), f64::NAN), first, "a step that is not finite");
        // Finite, but the step overflows.
        let mut big = LowPass3::new(8.0);
        big.update(Vector3::repeat(-f64::MAX), 0.01);
        assert_eq!(big.update(Vector3::repeat(f64::MAX), 1.0), Vector3::repeat(-f64::MAX));
        assert!(f.update(Vector3::new(2.0, 2.0, 3.0), 0.01).x > 1.0, "still filtering");
    }

    #[test]
    fn an_overflowing_difference_does_not_stick_in_the_estimate() {
        // Two positions far apart (after a re-acquired track): their difference overflows.
        let mut est = VelocityEstimator::new(8.0, 0.1);
        est.update(1_000_000_000, Vector3::new(f64::MAX, 0.0, 0.0));
        est.update(1_010_000_000, Vector3::new(-f64::MAX, 0.0, 0.0));
        assert!(est.velocity().iter().all(|v| v.is_finite()), "{:?}", est.velocity());
        for i in 0..100u64 {
            est.update(1_020_000_000 + i * 10_000_000, Vector3::new(0.005 * i as f64, 0.0, 0.0));
        }
        assert!((est.velocity().x - 0.5).abs() < 1e-3, "{:?}", est.velocity());
        assert_eq!(est.last_stamp(), Some(1_020_000_000 + 99 * 10_000_000));
    }
}
