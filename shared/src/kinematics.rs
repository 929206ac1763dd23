//! Delta-arm kinematics (SPEC §4: Williams' formulation with the paper's typos corrected) and
//! the XL-320 servo count ↔ joint angle mapping.
//!
//! Frames and units: the arm base frame has its origin at the centre of the base triangle,
//! z up, so the end effector works at z < 0. Lengths are in whatever unit the geometry is given
//! in (metres in the config); angles are radians. θ_i = 0 is the upper arm horizontal and
//! pointing outward, positive θ swings it down.
//!
//! Everything here is pure: no allocation, no panics, and never a NaN out. Any input that has
//! no answer (not finite, out of reach, outside the joint limits, degenerate) is an error.

use nalgebra::Vector3;

use crate::config::{ArmConfig, ServoConfig};

const SQRT_3: f64 = 1.732_050_807_568_877_2;
/// How far past a joint limit an IK angle may fall by rounding alone.
const JOINT_LIMIT_SLACK_RAD: f64 = 1e-12;
/// FK's smallest usable triangle of sphere centres: twice its area, as a fraction of l².
const MIN_CENTRE_TRIANGLE: f64 = 1e-9;

/// Why a kinematics query has no answer. `leg` is 1-based (legs 1..=3, as B1..B3 in SPEC §4).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum KinError {
    /// A coordinate or angle is NaN or infinite.
    #[error("kinematics input is not finite")]
    NotFinite,
    /// The leg cannot reach the point, or (leg 1) the point is above the plane of the elbows'
    /// sphere centres, where `fk` would not report it.
    #[error("unreachable: leg {leg} cannot reach the point")]
    Unreachable { leg: u8 },
    /// The leg's knee-out angle for the point is outside the joint limits.
    #[error(
        "unreachable: leg {leg} would need {theta_rad:.4} rad ({:.2}°), outside its joint limits",
        .theta_rad.to_degrees()
    )]
    OutsideJointLimits { leg: u8, theta_rad: f64 },
    /// No unique answer: a leg closes at every angle (IK), or the three sphere centres are
    /// (nearly) collinear or the spheres do not meet (FK).
    #[error("unreachable: degenerate configuration, no unique solution")]
    Degenerate,
}

/// Delta-arm geometry (paper Table I) and joint limits.
///
/// Every derived constant (w_B, u_P, a, b, c, …) is recomputed from the public fields on each
/// call — a few multiplications — so editing a field can never leave a stale cache behind.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DeltaGeometry {
    /// s_B: side of the base triangle through the three shoulder joints.
    pub base_side_m: f64,
    /// s_P: side of the end-effector triangle through the three lower-link joints.
    pub platform_side_m: f64,
    /// L: upper arm length.
    pub upper_arm_m: f64,
    /// l: lower link (parallelogram) length.
    pub lower_link_m: f64,
    pub joint_min_rad: f64,
    pub joint_max_rad: f64,
}

/// The in-plane offsets of SPEC §4 that both IK and FK are written in.
#[derive(Debug, Clone, Copy)]
struct Offsets {
    /// a = w_B − u_P
    a: f64,
    /// b = s_P/2 − √3/2·w_B
    b: f64,
    /// c = w_P − w_B/2
    c: f64,
}

impl DeltaGeometry {
    pub fn new(
        base_side_m: f64,
        platform_side_m: f64,
        upper_arm_m: f64,
        lower_link_m: f64,
        joint_min_rad: f64,
        joint_max_rad: f64,
    ) -> Self {
        Self { base_side_m, platform_side_m, upper_arm_m, lower_link_m, joint_min_rad, joint_max_rad }
    }

    /// The arm of `[arm]` in the config; its joint limits are given there in degrees.
    pub fn from_config(arm: &ArmConfig) -> Self {
        Self::new(
            arm.base_side_m,
            arm.platform_side_m,
            arm.upper_arm_m,
            arm.lower_link_m,
            arm.joint_min_deg.to_radians(),
            arm.joint_max_deg.to_radians(),
        )
    }

    /// The paper's arm (Table I), metres, joint limits −40°..85°.
    pub fn paper() -> Self {
        Self::new(0.220, 0.066, 0.120, 0.193, (-40.0_f64).to_radians(), 85.0_f64.to_radians())
    }

    /// Joint angles (radians) that put the end effector at `p`, knee-out on every leg.
    ///
    /// Fails with `Unreachable` when a leg cannot reach `p` at all, or when `p` is the upper of
    /// the two points the arm could be assembled at for those angles (the effector works below
    /// its elbows, and `fk` reports the lower point; SPEC §4). Fails with `OutsideJointLimits`
    /// when the knee-out angle of a leg is outside `[joint_min_rad, joint_max_rad]`.
    pub fn ik(&self, p: Vector3<f64>) -> Result<[f64; 3], KinError> {
        if !all_finite(p.as_slice()) {
            return Err(KinError::NotFinite);
        }
        let mut theta = [0.0; 3];
        let mut cos_sin = [(0.0, 0.0); 3];
        for (i, (e, f, g)) in self.leg_equations(p).into_iter().enumerate() {
            let leg = i as u8 + 1;
            let (cos, sin) = knee_out_root(leg, e, f, g)?;
            theta[i] = self.within_joint_limits(leg, sin.atan2(cos))?;
            cos_sin[i] = (cos, sin);
        }
        if !self.is_lower_assembly(p, cos_sin) {
            // Not attributable to one leg; leg 1 is as good as any.
            return Err(KinError::Unreachable { leg: 1 });
        }
        Ok(theta)
    }

    /// End-effector position for joint angles `theta_rad`: the lower-z intersection of the three
    /// spheres of radius l around B_i + L_i(θ_i) − P_i.
    ///
    /// The joint limits are not enforced here, so measured angles slightly past a limit still
    /// give a position. Fails with `Degenerate` when the spheres do not meet or their centres
    /// are (nearly) collinear.
    pub fn fk(&self, theta_rad: [f64; 3]) -> Result<Vector3<f64>, KinError> {
        if !all_finite(&theta_rad) {
            return Err(KinError::NotFinite);
        }
        let [a1, a2, a3] = self.sphere_centres(theta_rad.map(|t| (t.cos(), t.sin())));
        lower_sphere_intersection(a1, a2, a3, self.lower_link_m)
    }

    /// Whether `ik(p)` succeeds.
    pub fn is_reachable(&self, p: Vector3<f64>) -> bool {
        self.ik(p).is_ok()
    }

    /// `theta` if it is inside the joint limits. A point `fk` computed at a limit can come back
    /// a rounding error outside it, so a hair of slack is allowed and clamped away.
    fn within_joint_limits(&self, leg: u8, theta: f64) -> Result<f64, KinError> {
        let (min, max) = (self.joint_min_rad, self.joint_max_rad);
        if (min - JOINT_LIMIT_SLACK_RAD..=max + JOINT_LIMIT_SLACK_RAD).contains(&theta) {
            // Not `clamp`, which panics on NaN or inverted limits.
            Ok(theta.max(min).min(max))
        } else {
            Err(KinError::OutsideJointLimits { leg, theta_rad: theta })
        }
    }

    fn offsets(&self) -> Offsets {
        let w_b = SQRT_3 / 6.0 * self.base_side_m;
        let u_p = SQRT_3 / 3.0 * self.platform_side_m;
        let w_p = SQRT_3 / 6.0 * self.platform_side_m;
        Offsets { a: w_b - u_p, b: self.platform_side_m / 2.0 - SQRT_3 / 2.0 * w_b, c: w_p - w_b / 2.0 }
    }

    /// (E_i, F_i, G_i) of SPEC §4: leg i closes when E_i cosθ_i + F_i sinθ_i + G_i = 0.
    fn leg_equations(&self, p: Vector3<f64>) -> [(f64, f64, f64); 3] {
        let Offsets { a, b, c } = self.offsets();
        let (x, y, z) = (p.x, p.y, p.z);
        let big_l = self.upper_arm_m;
        let f = 2.0 * z * big_l;
        let common = x * x + y * y + z * z + big_l * big_l - self.lower_link_m * self.lower_link_m;
        [
            (2.0 * big_l * (y + a), f, common + a * a + 2.0 * y * a),
            (-big_l * (SQRT_3 * (x + b) + y + c), f, common + b * b + c * c + 2.0 * (x * b + y * c)),
            (big_l * (SQRT_3 * (x - b) - y - c), f, common + b * b + c * c + 2.0 * (-x * b + y * c)),
        ]
    }

    /// Sphere centres B_i + L_i(θ_i) − P_i, from each leg's (cosθ_i, sinθ_i).
    fn sphere_centres(&self, cos_sin: [(f64, f64); 3]) -> [Vector3<f64>; 3] {
        let Offsets { a, b, c } = self.offsets();
        let big_l = self.upper_arm_m;
        let [(c1, s1), (c2, s2), (c3, s3)] = cos_sin;
        [
            Vector3::new(0.0, -a - big_l * c1, -big_l * s1),
            Vector3::new(-b + SQRT_3 / 2.0 * big_l * c2, -c + 0.5 * big_l * c2, -big_l * s2),
            Vector3::new(b - SQRT_3 / 2.0 * big_l * c3, -c + 0.5 * big_l * c3, -big_l * s3),
        ]
    }

    /// Whether `p` is the intersection `fk` would report for these joint angles rather than its
    /// mirror image above the plane of the sphere centres. Both close every leg equation, so
    /// without this check `fk(ik(p))` could jump to the other point.
    fn is_lower_assembly(&self, p: Vector3<f64>, cos_sin: [(f64, f64); 3]) -> bool {
        let [a1, a2, a3] = self.sphere_centres(cos_sin);
        let up = upward((a2 - a1).cross(&(a3 - a1)));
        let norm = up.norm();
        // Within a hair of the plane both intersections are the same point to rounding.
        let tolerance = 1e-12 * self.lower_link_m.abs() * norm;
        (p - a1).dot(&up) <= tolerance
    }
}

/// The knee-out solution (cosθ, sinθ) of leg `leg`'s E cosθ + F sinθ + G = 0 (SPEC §4).
fn knee_out_root(leg: u8, e: f64, f: f64, g: f64) -> Result<(f64, f64), KinError> {
    let r2 = e * e + f * f;
    let d = r2 - g * g;
    // A NaN comes from an input so large its squares overflow: unreachable too.
    if d.is_nan() || d < 0.0 {
        return Err(KinError::Unreachable { leg });
    }
    if r2 == 0.0 {
        // E = F = G = 0: the leg closes at every angle, so none is the answer.
        return Err(KinError::Degenerate);
    }
    let sqrt_d = d.sqrt();
    let (cos, sin) = ((-e * g - f * sqrt_d) / r2, (-f * g + e * sqrt_d) / r2);
    if !(cos.is_finite() && sin.is_finite()) {
        // Only a geometry with overflowing lengths gets here.
        return Err(KinError::Unreachable { leg });
    }
    Ok((cos, sin))
}

/// `n` or `−n`, whichever has a z that is not negative.
fn upward(n: Vector3<f64>) -> Vector3<f64> {
    if n.z < 0.0 {
        -n
    } else {
        n
    }
}

/// The lower-z point at distance `radius` from all three centres.
fn lower_sphere_intersection(
    a1: Vector3<f64>,
    a2: Vector3<f64>,
    a3: Vector3<f64>,
    radius: f64,
) -> Result<Vector3<f64>, KinError> {
    let (u, v) = (a2 - a1, a3 - a1);
    let n = u.cross(&v);
    let (uu, vv, nn) = (u.norm_squared(), v.norm_squared(), n.norm_squared());
    // |n| is twice the area of the centres' triangle. Coincident or collinear centres leave the
    // direction of n to rounding noise; flat but large triangles fail the h² test below.
    let min_n = MIN_CENTRE_TRIANGLE * radius * radius;
    if nn.is_nan() || nn <= min_n * min_n {
        return Err(KinError::Degenerate);
    }
    // Circumcentre of the three centres relative to a1: the point of their plane equidistant
    // from all three; it solves x·u = |u|²/2, x·v = |v|²/2, x·n = 0.
    let to_circumcentre = (v.cross(&n) * uu + n.cross(&u) * vv) / (2.0 * nn);
    let h2 = radius * radius - to_circumcentre.norm_squared();
    if h2.is_nan() || h2 < 0.0 {
        return Err(KinError::Degenerate);
    }
    let p = a1 + to_circumcentre - upward(n) * (h2 / nn).sqrt();
    // Only a geometry with overflowing lengths gets here with a non-finite point.
    if all_finite(p.as_slice()) {
        Ok(p)
    } else {
        Err(KinError::Degenerate)
    }
}

fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

pub use crate::msg::SERVO_COUNT;
/// Highest XL-320 position count, under the name the kinematics' callers know it by.
pub use crate::proto::xl320::POSITION_MAX as MAX_COUNT;
/// One XL-320 position count: 300°/1024, in radians.
pub const RAD_PER_COUNT: f64 = crate::proto::xl320::POSITION_RANGE_DEG
    / (crate::proto::xl320::POSITION_MAX as f64 + 1.0)
    * (std::f64::consts::PI / 180.0);

/// Servo position counts ↔ joint angles: θ = (pos − zero)·(300°/1024)·dir (SPEC §4). Servo
/// index 0..3 is joint 1, joint 2, joint 3, gripper.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServoMap {
    zero_counts: [f64; SERVO_COUNT],
    direction: [f64; SERVO_COUNT],
}

impl ServoMap {
    /// `zero_counts`: the count at which each angle is zero; `direction`: +1 or −1 each.
    pub fn new(zero_counts: [f64; SERVO_COUNT], direction: [f64; SERVO_COUNT]) -> Self {
        Self { zero_counts, direction }
    }

    pub fn from_config(servo: &ServoConfig) -> Self {
        Self::new(servo.zero_counts, servo.direction)
    }

    /// Angle (radians) of `servo` at position `counts`.
    ///
    /// Returns 0.0 when `servo` ≥ 4 or its calibration is unusable (not finite, or direction 0),
    /// as this signature has no way to say "no answer"; `checked_angle_rad` can. `counts` above
    /// 1023 are taken at face value: read-back from the bus goes through `checked_angle_rad`.
    pub fn angle_rad(&self, servo: usize, counts: u16) -> f64 {
        self.angle_at_any_count(servo, counts).unwrap_or(0.0)
    }

    /// Angle (radians) of `servo` at `counts`, or `None` if `servo` ≥ 4, `counts` > 1023 (not
    /// an XL-320 position) or its calibration is unusable (not finite, or direction 0).
    pub fn checked_angle_rad(&self, servo: usize, counts: u16) -> Option<f64> {
        if counts > MAX_COUNT {
            return None;
        }
        self.angle_at_any_count(servo, counts)
    }

    /// Position count that puts `servo` at `angle_rad`, rounded to the nearest count; `None` if
    /// `servo` ≥ 4, its calibration is unusable, the angle is not finite, or the count is
    /// outside 0..=1023.
    pub fn counts(&self, servo: usize, angle_rad: f64) -> Option<u16> {
        let (zero, dir) = self.calibration(servo)?;
        let counts = (zero + angle_rad / (RAD_PER_COUNT * dir)).round();
        // NaN fails `contains` too.
        (0.0..=f64::from(MAX_COUNT)).contains(&counts).then_some(counts as u16)
    }

    fn angle_at_any_count(&self, servo: usize, counts: u16) -> Option<f64> {
        let (zero, dir) = self.calibration(servo)?;
        let angle = (f64::from(counts) - zero) * RAD_PER_COUNT * dir;
        angle.is_finite().then_some(angle)
    }

    /// (zero, direction) of `servo`, if it exists and its calibration is usable.
    fn calibration(&self, servo: usize) -> Option<(f64, f64)> {
        let (zero, dir) = (*self.zero_counts.get(servo)?, *self.direction.get(servo)?);
        (zero.is_finite() && dir.is_finite() && dir != 0.0).then_some((zero, dir))
    }
}
