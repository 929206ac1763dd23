//! Gripper block detection: paper Algorithm 1 with its fix (SPEC §6). A stall counts as the
//! block only inside the block's jaw-angle window and after a dwell; a stall at a wider jaw
//! opening (smaller angle) is the pole base.

use crate::config::GripperConfig;
use crate::s_to_ns;

#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum GripperStatus {
    #[default]
    InMotion = 0,
    /// The jaws reached their commanded angle: nothing between them.
    NoBlock = 1,
    BlockGrabbed = 2,
    /// Stalled wider than the block window: the jaws are on the pole base.
    PoleBase = 3,
}

impl GripperStatus {
    pub fn from_u8(v: u8) -> Option<Self> {
        [Self::InMotion, Self::NoBlock, Self::BlockGrabbed, Self::PoleBase].get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            GripperStatus::InMotion => "in_motion",
            GripperStatus::NoBlock => "no_block",
            GripperStatus::BlockGrabbed => "block_grabbed",
            GripperStatus::PoleBase => "pole_base",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GripperDetector {
    cfg: GripperConfig,
    dwell_ns: u64,
    /// Since when the jaws have been stalled, and whether inside the block window.
    stall: Option<(u64, bool)>,
}

impl GripperDetector {
    pub fn new(cfg: &GripperConfig) -> Self {
        Self { cfg: *cfg, dwell_ns: s_to_ns(cfg.dwell_s), stall: None }
    }

    pub fn reset(&mut self) {
        self.stall = None;
    }

    /// One cycle. Angles in degrees of jaw closing, load in XL-320 units (sign ignored).
    /// Non-finite readings count as motion.
    pub fn update(&mut self, now: u64, commanded_deg: f64, present_deg: f64, load: f64) -> GripperStatus {
        if !(commanded_deg.is_finite() && present_deg.is_finite() && load.is_finite()) {
            self.stall = None;
            return GripperStatus::InMotion;
        }
        if (commanded_deg - present_deg).abs() < self.cfg.reached_tolerance_deg {
            self.stall = None;
            return GripperStatus::NoBlock;
        }
        if load.abs() < self.cfg.load_threshold {
            self.stall = None;
            return GripperStatus::InMotion;
        }
        let [lo, hi] = self.cfg.block_window_deg;
        let in_window = present_deg >= lo && present_deg <= hi;
        let since = match self.stall {
            Some((since, w)) if w == in_window => since,
            _ => {
                self.stall = Some((now, in_window));
                now
            }
        };
        if now.saturating_sub(since) < self.dwell_ns {
            return GripperStatus::InMotion;
        }
        match (in_window, present_deg < lo) {
            (true, _) => GripperStatus::BlockGrabbed,
            (false, true) => GripperStatus::PoleBase,
            (false, false) => GripperStatus::InMotion,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn fixed() -> GripperDetector {
        GripperDetector::new(&GripperConfig {
            reached_tolerance_deg: 3.0,
            load_threshold: 300.0,
            block_window_deg: [31.0, 44.0],
            dwell_s: 0.08,
        })
    }

    fn paper() -> GripperDetector {
        GripperDetector::new(&GripperConfig {
            reached_tolerance_deg: 3.0,
            load_threshold: 300.0,
            block_window_deg: [0.0, 360.0],
            dwell_s: 0.0,
        })
    }

    #[test]
    fn block_is_grabbed_after_the_dwell() {
        let mut d = fixed();
        assert_eq!(d.update(0, 55.0, 20.0, 10.0), GripperStatus::InMotion);
        assert_eq!(d.update(10 * MS, 55.0, 37.5, 610.0), GripperStatus::InMotion);
        assert_eq!(d.update(89 * MS, 55.0, 37.5, 590.0), GripperStatus::InMotion);
        assert_eq!(d.update(90 * MS, 55.0, 37.5, 600.0), GripperStatus::BlockGrabbed);
    }

    #[test]
    fn pole_base_is_a_wider_stall() {
        let mut d = fixed();
        assert_eq!(d.update(0, 55.0, 22.5, 600.0), GripperStatus::InMotion);
        assert_eq!(d.update(80 * MS, 55.0, 22.5, 600.0), GripperStatus::PoleBase);
        // the paper's test passes the pole base as a grasp
        assert_eq!(paper().update(0, 55.0, 22.5, 600.0), GripperStatus::BlockGrabbed);
    }

    #[test]
    fn nothing_between_the_jaws_reaches_the_commanded_angle() {
        let mut d = fixed();
        assert_eq!(d.update(0, 55.0, 54.0, 15.0), GripperStatus::NoBlock);
    }

    #[test]
    fn a_block_slipping_while_carried_shows_as_no_block() {
        let mut d = fixed();
        d.update(0, 55.0, 37.5, 600.0);
        assert_eq!(d.update(100 * MS, 55.0, 37.5, 600.0), GripperStatus::BlockGrabbed);
        // load drops as the block slides out, jaws close on
        assert_eq!(d.update(110 * MS, 55.0, 45.0, 40.0), GripperStatus::InMotion);
        assert_eq!(d.update(130 * MS, 55.0, 54.5, 10.0), GripperStatus::NoBlock);
    }

    #[test]
    fn a_load_spike_shorter_than_the_dwell_is_not_a_grasp() {
        let mut d = fixed();
        assert_eq!(d.update(0, 55.0, 37.0, 600.0), GripperStatus::InMotion);
        assert_eq!(d.update(20 * MS, 55.0, 40.0, 100.0), GripperStatus::InMotion);
        assert_eq!(d.update(40 * MS, 55.0, 40.0, 600.0), GripperStatus::InMotion);
        assert_eq!(d.update(100 * MS, 55.0, 40.0, 600.0), GripperStatus::InMotion);
        assert_eq!(d.update(120 * MS, 55.0, 40.0, 600.0), GripperStatus::BlockGrabbed);
    }

    #[test]
    fn nan_reading_is_motion() {
        assert_eq!(fixed().update(0, 55.0, f64::NAN, 600.0), GripperStatus::InMotion);
    }
}
