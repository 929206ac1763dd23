//! Aligning the fixed-rate loop's phase to the pose stream.
//!
//! A pose waits for the next cycle, so its age when used is the distance from its arrival to
//! the next cycle start. When poses arrive at a fixed phase of the loop's period (the simulated
//! world emits its 120 Hz frames on its 1 kHz tick), that wait is the same for every pose and
//! may be almost a whole period. The aligner estimates where in the period poses arrive (a
//! circular mean of their ages) and, while that estimate is concentrated, shifts the schedule a
//! little at a time so that poses arrive `lead` before a cycle starts. When arrivals are spread
//! over the period (a camera clock unrelated to ours) there is no phase to lock to: the
//! concentration stays low and the schedule is left alone.
//!
//! Pure: fed the scheduled start of a cycle and the stamp of the pose it used; no clock reads.

use std::f64::consts::TAU;

/// Weight of each new pose in the running mean (about the last 30 poses count).
const SMOOTHING: f64 = 1.0 / 32.0;
/// Mean resultant length above which the arrival phase counts as concentrated.
const LOCKABLE: f64 = 0.5;
/// Poses seen before the first shift.
const MIN_POSES: u32 = 16;

#[derive(Debug, Clone, Copy)]
pub struct PhaseAligner {
    period_ns: u64,
    lead_ns: u64,
    max_shift_ns: u64,
    /// Running mean of the unit vectors of the ages' phases.
    mean: (f64, f64),
    poses: u32,
    /// Total shift applied so far (positive: cycles earlier), for the summary.
    pub shifted_ns: i64,
    pub shifts: u64,
}

impl PhaseAligner {
    /// `lead_ns` must be below the period; `max_shift_ns` bounds each step (slew rate).
    pub fn new(period_ns: u64, lead_ns: u64, max_shift_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            lead_ns: lead_ns.min(period_ns.saturating_sub(1)),
            max_shift_ns,
            mean: (0.0, 0.0),
            poses: 0,
            shifted_ns: 0,
            shifts: 0,
        }
    }

    /// How concentrated the arrival phase is: 1 for a fixed phase, near 0 for uniform.
    pub fn concentration(&self) -> f64 {
        self.mean.0.hypot(self.mean.1)
    }

    pub fn locked(&self) -> bool {
        self.poses >= MIN_POSES && self.concentration() >= LOCKABLE
    }

    /// The mean age of a pose when its cycle starts, from the running estimate, ns.
    pub fn mean_age_ns(&self) -> u64 {
        let angle = self.mean.1.atan2(self.mean.0).rem_euclid(TAU);
        (angle / TAU * self.period_ns as f64) as u64 % self.period_ns
    }

    /// Notes a new pose first used by the cycle scheduled at `scheduled_ns`; returns how much
    /// earlier (positive) or later (negative) the following cycles should start, ns.
    pub fn observe(&mut self, scheduled_ns: u64, pose_stamp_ns: u64) -> i64 {
        if pose_stamp_ns == 0 || pose_stamp_ns > scheduled_ns {
            return 0;
        }
        let age = (scheduled_ns - pose_stamp_ns) % self.period_ns;
        let angle = age as f64 / self.period_ns as f64 * TAU;
        self.mean.0 += SMOOTHING * (angle.cos() - self.mean.0);
        self.mean.1 += SMOOTHING * (angle.sin() - self.mean.1);
        self.poses = self.poses.saturating_add(1);
        if !self.locked() {
            return 0;
        }
        // Error within (−period/2, period/2]: start earlier when poses wait longer than the lead.
        let period = self.period_ns as i64;
        let mut error = self.mean_age_ns() as i64 - self.lead_ns as i64;
        if error > period / 2 {
            error -= period;
        } else if error <= -period / 2 {
            error += period;
        }
        let limit = self.max_shift_ns as i64;
        let shift = error.clamp(-limit, limit);
        if shift != 0 {
            self.rotate(-shift);
            self.shifted_ns += shift;
            self.shifts += 1;
        }
        shift
    }

    /// Moves the running estimate as the ages move when the schedule shifts by `delta_ns`.
    fn rotate(&mut self, delta_ns: i64) {
        let angle = delta_ns as f64 / self.period_ns as f64 * TAU;
        let (s, c) = angle.sin_cos();
        let (x, y) = self.mean;
        self.mean = (x * c - y * s, x * s + y * c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: u64 = 1_000_000;

    /// Runs the loop for `cycles` against poses stamped `stamp(k)` (increasing in k); each
    /// cycle uses the newest pose stamped before it. Returns the aligner and the last 100 ages.
    fn fly(mut aligner: PhaseAligner, cycles: u64, stamp: impl Fn(u64) -> u64) -> (PhaseAligner, Vec<u64>) {
        let mut next = 10 * PERIOD + 623_456; // the loop's start phase: poses would wait 0.6 ms
        let mut pose_k = 0u64;
        let mut ages = Vec::new();
        for _ in 0..cycles {
            let mut newest = None;
            while stamp(pose_k + 1) <= next {
                pose_k += 1;
                newest = Some(stamp(pose_k));
            }
            if let Some(stamp) = newest {
                ages.push(next - stamp);
                let shift = aligner.observe(next, stamp);
                next = next.wrapping_add_signed(-shift);
            }
            next += PERIOD;
        }
        let tail = ages.split_off(ages.len() - 100);
        (aligner, tail)
    }

    /// 0–30 µs of repeatable jitter.
    fn jitter(k: u64) -> u64 {
        (k * 7919 % 31) * 1_000
    }

    #[test]
    fn poses_on_a_millisecond_grid_end_up_arriving_the_lead_before_a_cycle() {
        // The simulated world: 120 Hz frames sent on its 1 kHz tick (8 or 9 ms apart).
        let aligner = PhaseAligner::new(PERIOD, 100_000, 10_000);
        let (a, ages) = fly(aligner, 5_000, |k| (k * 1_000 / 120 + 1) * PERIOD + jitter(k));
        assert!(a.locked(), "concentration {}", a.concentration());
        assert!(a.shifts > 0);
        for age in ages {
            assert!((60_000..=140_000).contains(&age), "age {age} ns, lead 100 µs");
        }
    }

    #[test]
    fn arrivals_spread_over_the_period_leave_the_schedule_alone() {
        // A camera clock unrelated to the loop's: every 8.3331 ms, so the phase sweeps the period.
        let aligner = PhaseAligner::new(PERIOD, 100_000, 10_000);
        let (a, _) = fly(aligner, 20_000, |k| k * 8_333_100);
        assert!(!a.locked(), "concentration {}", a.concentration());
        assert!(a.shifted_ns.unsigned_abs() < 2 * PERIOD, "wandered {} ns", a.shifted_ns);
    }

    #[test]
    fn a_jump_of_the_source_phase_is_followed() {
        let aligner = PhaseAligner::new(PERIOD, 100_000, 10_000);
        // The source re-phases by 0.6 ms halfway (a simulator that overran and resynchronised).
        let (a, ages) = fly(aligner, 8_000, |k| k * 8 * PERIOD + if k > 500 { 600_000 } else { 0 } + jitter(k));
        assert!(a.locked());
        for age in ages {
            assert!((60_000..=140_000).contains(&age), "age {age} ns after the jump");
        }
    }

    #[test]
    fn each_shift_is_bounded_and_bad_stamps_are_ignored() {
        let mut a = PhaseAligner::new(PERIOD, 100_000, 10_000);
        for k in 0..100u64 {
            let scheduled = 50 * PERIOD + k * 8 * PERIOD;
            let shift = a.observe(scheduled, scheduled - 900_000);
            assert!(shift.unsigned_abs() <= 10_000);
        }
        let before = a;
        assert_eq!(a.observe(5 * PERIOD, 0), 0);
        assert_eq!(a.observe(5 * PERIOD, 6 * PERIOD), 0, "a stamp from the future");
        assert_eq!(a.mean_age_ns(), before.mean_age_ns());
    }
}
