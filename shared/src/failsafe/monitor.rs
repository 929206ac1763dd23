//! The flight failsafe state (SPEC §8): what the vehicle does when pose or RC go missing.

use crate::config::FailsafeConfig;
use crate::s_to_ns;

/// The failsafe reaction in force.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
pub enum FailsafeState {
    /// No reaction: the mode (MANUAL or AUTO) decides.
    #[default]
    Nominal = 0,
    /// AUTO without a pose: level, hold altitude.
    PositionLostHold = 1,
    /// AUTO without a pose for longer than the hold time: level, descend slowly (until a pose
    /// that is back puts it below the landed height: then `Landed`).
    PositionLostDescend = 2,
    /// AUTO without RC: hold position.
    RcLostHold = 3,
    /// AUTO without RC for longer than the hold time: land where it is.
    RcLostLand = 4,
    /// Landed by a failsafe: thrust cut until the pilot switches to MANUAL.
    Landed = 5,
    /// MANUAL without RC: neutral sticks, the flight controller holds altitude.
    RcLostManual = 6,
}

impl FailsafeState {
    pub const ALL: [FailsafeState; 7] = [
        FailsafeState::Nominal,
        FailsafeState::PositionLostHold,
        FailsafeState::PositionLostDescend,
        FailsafeState::RcLostHold,
        FailsafeState::RcLostLand,
        FailsafeState::Landed,
        FailsafeState::RcLostManual,
    ];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            FailsafeState::Nominal => "nominal",
            FailsafeState::PositionLostHold => "position_lost_hold",
            FailsafeState::PositionLostDescend => "position_lost_descend",
            FailsafeState::RcLostHold => "rc_lost_hold",
            FailsafeState::RcLostLand => "rc_lost_land",
            FailsafeState::Landed => "landed",
            FailsafeState::RcLostManual => "rc_lost_manual",
        }
    }

    pub fn is_position_lost(self) -> bool {
        matches!(self, FailsafeState::PositionLostHold | FailsafeState::PositionLostDescend)
    }
}

/// Faults active in a cycle, as bits of `Telemetry::faults`.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FaultBit {
    /// No accepted pose within the timeout.
    PoseMissing = 0,
    /// Pose is back but has not yet been good for the resume time.
    PoseResuming = 1,
    RcMissing = 2,
    ServoMissing = 3,
    ServoHardwareError = 4,
    ServoNotResponding = 5,
    /// The position estimate is outside the geofence.
    OutsideGeofence = 6,
    /// The arm could not reach its goal (IK).
    ArmUnreachable = 7,
    /// More input samples arrived in one cycle than the control loop takes.
    InputOverflow = 8,
    /// A servo reported a position no XL-320 can have (above 1023): that servo's read-back is
    /// not used.
    ServoPositionInvalid = 9,
}

impl FaultBit {
    pub const ALL: [FaultBit; 10] = [
        FaultBit::PoseMissing,
        FaultBit::PoseResuming,
        FaultBit::RcMissing,
        FaultBit::ServoMissing,
        FaultBit::ServoHardwareError,
        FaultBit::ServoNotResponding,
        FaultBit::OutsideGeofence,
        FaultBit::ArmUnreachable,
        FaultBit::InputOverflow,
        FaultBit::ServoPositionInvalid,
    ];

    pub fn mask(self) -> u16 {
        1 << self as u16
    }

    pub fn name(self) -> &'static str {
        match self {
            FaultBit::PoseMissing => "pose_missing",
            FaultBit::PoseResuming => "pose_resuming",
            FaultBit::RcMissing => "rc_missing",
            FaultBit::ServoMissing => "servo_missing",
            FaultBit::ServoHardwareError => "servo_hardware_error",
            FaultBit::ServoNotResponding => "servo_not_responding",
            FaultBit::OutsideGeofence => "outside_geofence",
            FaultBit::ArmUnreachable => "arm_unreachable",
            FaultBit::InputOverflow => "input_overflow",
            FaultBit::ServoPositionInvalid => "servo_position_invalid",
        }
    }
}

/// What the monitor sees in one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observations {
    pub auto: bool,
    /// An accepted pose is younger than the pose timeout.
    pub pose_fresh: bool,
    /// An accepted RC sample is younger than the RC timeout.
    pub rc_fresh: bool,
    /// Height above the ground when the pose is fresh.
    pub height_m: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FailsafeMonitor {
    resume_ns: u64,
    position_lost_hold_ns: u64,
    rc_lost_hold_ns: u64,
    landed_height_m: f64,
    pose_lost_since: Option<u64>,
    pose_good_since: Option<u64>,
    rc_lost_since: Option<u64>,
    auto_since: Option<u64>,
    landing: bool,
    landed: bool,
    state: FailsafeState,
}

impl FailsafeMonitor {
    pub fn new(cfg: &FailsafeConfig) -> Self {
        Self {
            resume_ns: s_to_ns(cfg.pose_resume_s),
            position_lost_hold_ns: s_to_ns(cfg.position_lost_hold_s),
            rc_lost_hold_ns: s_to_ns(cfg.rc_lost_hold_s),
            landed_height_m: cfg.landed_height_m,
            pose_lost_since: None,
            pose_good_since: None,
            rc_lost_since: None,
            auto_since: None,
            landing: false,
            landed: false,
            state: FailsafeState::Nominal,
        }
    }

    pub fn state(&self) -> FailsafeState {
        self.state
    }

    /// True while the pose is missing or has not yet been good for the resume time.
    pub fn position_lost(&self) -> bool {
        self.pose_lost_since.is_some()
    }

    /// True while pose is back but still proving itself.
    pub fn pose_resuming(&self) -> bool {
        self.pose_lost_since.is_some() && self.pose_good_since.is_some()
    }

    pub fn rc_lost(&self) -> bool {
        self.rc_lost_since.is_some()
    }

    pub fn update(&mut self, now: u64, obs: &Observations) -> FailsafeState {
        self.track_pose(now, obs.pose_fresh);
        self.rc_lost_since = if obs.rc_fresh { None } else { self.rc_lost_since.or(Some(now)) };
        self.state = self.decide(now, obs);
        self.state
    }

    fn track_pose(&mut self, now: u64, fresh: bool) {
        if !fresh {
            self.pose_lost_since = self.pose_lost_since.or(Some(now));
            self.pose_good_since = None;
            return;
        }
        if self.pose_lost_since.is_some() {
            let good_since = *self.pose_good_since.get_or_insert(now);
            if now.saturating_sub(good_since) >= self.resume_ns {
                self.pose_lost_since = None;
                self.pose_good_since = None;
            }
        }
    }

    fn decide(&mut self, now: u64, obs: &Observations) -> FailsafeState {
        if !obs.auto {
            self.auto_since = None;
            self.landing = false;
            self.landed = false;
            return if self.rc_lost() { FailsafeState::RcLostManual } else { FailsafeState::Nominal };
        }
        let auto_since = *self.auto_since.get_or_insert(now);
        // Landed wins over everything: the thrust stays cut until the pilot takes MANUAL (a
        // vehicle on the ground may well lose its markers; that must not spin it up again).
        if self.landed {
            return FailsafeState::Landed;
        }
        if let Some(lost) = self.pose_lost_since {
            let since = lost.max(auto_since);
            if now.saturating_sub(since) < self.position_lost_hold_ns {
                return FailsafeState::PositionLostHold;
            }
            // SPEC §8: "descend slowly and land". Without a pose the height is unknown; once a
            // pose is back (still proving itself) and below the landed height, it has landed.
            if obs.height_m.is_some_and(|h| h < self.landed_height_m) {
                self.landed = true;
                return FailsafeState::Landed;
            }
            return FailsafeState::PositionLostDescend;
        }
        if let Some(rc_lost) = self.rc_lost_since {
            if !self.landing && now.saturating_sub(rc_lost.max(auto_since)) < self.rc_lost_hold_ns {
                return FailsafeState::RcLostHold;
            }
            self.landing = true;
        }
        if self.landing {
            if obs.height_m.is_some_and(|h| h < self.landed_height_m) {
                self.landed = true;
            }
            return if self.landed { FailsafeState::Landed } else { FailsafeState::RcLostLand };
        }
        FailsafeState::Nominal
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    const MS: u64 = 1_000_000;

    fn monitor() -> FailsafeMonitor {
        FailsafeMonitor::new(&Config::load_default().expect("default config").failsafe)
    }

    fn obs(auto: bool, pose: bool, rc: bool) -> Observations {
        Observations { auto, pose_fresh: pose, rc_fresh: rc, height_m: pose.then_some(1.0) }
    }

    /// (time ms, observations) → expected state, applied in order.
    fn run(table: &[(u64, Observations, FailsafeState)]) {
        let mut m = monitor();
        for (t, o, want) in table {
            assert_eq!(m.update(t * MS, o), *want, "at {t} ms with {o:?}");
        }
    }

    #[test]
    fn position_lost_holds_then_descends_then_resumes_after_good_pose() {
        use FailsafeState::*;
        run(&[
            (0, obs(true, true, true), Nominal),
            (100, obs(true, false, true), PositionLostHold),
            (1099, obs(true, false, true), PositionLostHold),
            (1100, obs(true, false, true), PositionLostDescend),
            (1200, obs(true, true, true), PositionLostDescend),
            (1699, obs(true, true, true), PositionLostDescend),
            (1700, obs(true, true, true), Nominal),
        ]);
    }

    #[test]
    fn a_pose_flicker_restarts_the_resume_time() {
        use FailsafeState::*;
        run(&[
            (0, obs(true, false, true), PositionLostHold),
            (100, obs(true, true, true), PositionLostHold),
            (400, obs(true, false, true), PositionLostHold),
            (500, obs(true, true, true), PositionLostHold),
            (999, obs(true, true, true), PositionLostHold),
            (1000, obs(true, true, true), Nominal),
        ]);
    }

    #[test]
    fn rc_lost_in_auto_holds_then_lands_and_stays_landed() {
        use FailsafeState::*;
        let mut low = obs(true, true, false);
        low.height_m = Some(0.05);
        run(&[
            (0, obs(true, true, true), Nominal),
            (10, obs(true, true, false), RcLostHold),
            (2009, obs(true, true, false), RcLostHold),
            (2010, obs(true, true, false), RcLostLand),
            // RC back while landing: keep landing until the pilot takes MANUAL
            (2500, obs(true, true, true), RcLostLand),
            (3000, low, Landed),
            (3100, obs(true, true, true), Landed),
            (3200, obs(false, true, true), Nominal),
        ]);
    }

    #[test]
    fn rc_back_during_hold_resumes() {
        use FailsafeState::*;
        run(&[(0, obs(true, true, false), RcLostHold), (500, obs(true, true, true), Nominal)]);
    }

    #[test]
    fn rc_lost_in_manual_is_neutral_sticks() {
        use FailsafeState::*;
        run(&[(0, obs(false, true, true), Nominal), (10, obs(false, true, false), RcLostManual)]);
    }

    #[test]
    fn position_lost_hold_time_counts_from_entering_auto() {
        use FailsafeState::*;
        run(&[
            (0, obs(false, false, true), Nominal),
            (5000, obs(true, false, true), PositionLostHold),
            (5999, obs(true, false, true), PositionLostHold),
            (6000, obs(true, false, true), PositionLostDescend),
        ]);
    }

    #[test]
    fn time_going_backwards_neither_panics_nor_skips_the_hold() {
        use FailsafeState::*;
        let mut m = monitor();
        m.update(5000 * MS, &obs(true, false, true));
        assert_eq!(m.update(4000 * MS, &obs(true, false, true)), PositionLostHold);
    }

    fn at_height(auto: bool, pose: bool, rc: bool, height_m: f64) -> Observations {
        Observations { height_m: pose.then_some(height_m), ..obs(auto, pose, rc) }
    }

    #[test]
    fn landed_stays_landed_when_the_pose_drops_out_on_the_ground() {
        use FailsafeState::*;
        run(&[
            (0, obs(true, true, true), Nominal),
            (10, obs(true, true, false), RcLostHold),
            (2010, obs(true, true, false), RcLostLand),
            (3000, at_height(true, true, false, 0.05), Landed),
            // Markers hidden on the ground: the thrust stays cut.
            (3100, obs(true, false, false), Landed),
            (5000, obs(true, false, true), Landed),
            (6000, at_height(true, true, true, 0.05), Landed),
            (6100, obs(false, false, true), Nominal),
        ]);
    }

    #[test]
    fn a_descent_without_position_ends_landed_once_a_pose_shows_it_on_the_ground() {
        use FailsafeState::*;
        run(&[
            (0, obs(true, true, true), Nominal),
            (100, obs(true, false, true), PositionLostHold),
            (1100, obs(true, false, true), PositionLostDescend),
            (3000, obs(true, false, true), PositionLostDescend),
            // The pose is back, still proving itself, above the landed height: descending.
            (3010, at_height(true, true, true, 0.5), PositionLostDescend),
            (3020, at_height(true, true, true, 0.05), Landed),
            // The 0.5 s of good pose do not take it off again, nor does the pose going.
            (4000, at_height(true, true, true, 0.05), Landed),
            (4100, obs(true, false, true), Landed),
            (4200, obs(false, true, true), Nominal),
        ]);
    }

    #[test]
    fn a_pose_back_low_while_still_holding_is_not_landed() {
        use FailsafeState::*;
        run(&[
            (0, obs(true, false, true), PositionLostHold),
            (500, at_height(true, true, true, 0.05), PositionLostHold),
            (1000, at_height(true, true, true, 0.05), Nominal),
        ]);
    }

    #[test]
    fn position_lost_wins_over_rc_lost() {
        use FailsafeState::*;
        run(&[(0, obs(true, true, true), Nominal), (10, obs(true, false, false), PositionLostHold)]);
    }
}
