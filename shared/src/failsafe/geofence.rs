//! The geofence: the box around the mission's places grown by a margin (SPEC §8).

use nalgebra::Vector3;

/// The floor's height in the world frame (z up, SPEC §2).
pub const FLOOR_Z_M: f64 = 0.0;
/// How far below the floor a landed vehicle's measured height may read (mocap noise, a marker
/// set a little off its centre).
const FLOOR_NOISE_M: f64 = 0.05;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Geofence {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Geofence {
    /// The smallest box holding every finite point, grown by `margin`. Never inverted: with
    /// no finite point it is the empty box at the origin grown by the margin.
    pub fn around(points: &[Vector3<f64>], margin: f64) -> Self {
        let mut min = Vector3::repeat(f64::INFINITY);
        let mut max = Vector3::repeat(f64::NEG_INFINITY);
        for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
            min = min.inf(p);
            max = max.sup(p);
        }
        if min.x > max.x {
            min = Vector3::zeros();
            max = Vector3::zeros();
        }
        let m = Vector3::repeat(margin);
        Self { min: min - m, max: max + m }
    }

    /// Whether `p` is inside. The box reaches down to the floor, and a little below it: a
    /// failsafe's landing does not leave it, and a vehicle landed where a hover's box ends (at
    /// the floor) is inside whatever the noise on its measured height. Set points keep to the
    /// box itself (`clamp`).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        let bottom = self.min.z.min(FLOOR_Z_M - FLOOR_NOISE_M);
        let min = Vector3::new(self.min.x, self.min.y, bottom);
        (0..3).all(|k| p[k] >= min[k] && p[k] <= self.max[k])
    }

    /// `p` moved inside the box shrunk by `inset` (a set point the controller may fly to).
    pub fn clamp(&self, p: Vector3<f64>, inset: f64) -> Vector3<f64> {
        Vector3::from_fn(|k, _| {
            let lo = self.min[k] + inset;
            let hi = (self.max[k] - inset).max(lo);
            if p[k].is_finite() {
                crate::control::clamp_within(p[k], lo, hi)
            } else {
                0.5 * (lo + hi)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_grows_by_margin_and_ignores_nan() {
        let g = Geofence::around(
            &[Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.5, 0.0, 0.75), Vector3::new(f64::NAN, 0.0, 0.0)],
            1.0,
        );
        assert_eq!(g.min, Vector3::new(-1.0, -1.0, -0.25));
        assert_eq!(g.max, Vector3::new(2.5, 1.0, 2.0));
        assert!(g.contains(&Vector3::new(2.4, 0.9, 1.9)));
        assert!(!g.contains(&Vector3::new(2.6, 0.0, 1.0)));
        let c = g.clamp(Vector3::new(10.0, f64::NAN, -5.0), 0.2);
        assert!((c - Vector3::new(2.3, 0.0, -0.05)).norm() < 1e-12);
    }

    #[test]
    fn a_vehicle_landed_below_a_box_that_ends_at_the_floor_is_inside_but_not_one_below_the_floor() {
        // A hover's box: 1 m around the hold point at 1 m ends at the floor.
        let hover = Geofence::around(&[Vector3::new(0.0, 0.0, 1.0)], 1.0);
        assert_eq!(hover.min.z, 0.0);
        assert!(hover.contains(&Vector3::new(0.3, -0.2, -0.004)), "landed, with mocap's noise");
        assert!(!hover.contains(&Vector3::new(0.0, 0.0, -0.2)), "through the floor");
        assert!(!hover.contains(&Vector3::new(1.2, 0.0, -0.004)), "landed, but outside the sides");
        // A box above the floor reaches down to it too: a failsafe's landing does not leave it.
        let high = Geofence::around(&[Vector3::new(0.0, 0.0, 3.0)], 1.0);
        assert!(high.contains(&Vector3::new(0.0, 0.0, 0.0)), "landed");
        assert!(!high.contains(&Vector3::new(0.0, 0.0, 4.1)));
    }
}
