//! Per-sample checks: a sample that fails one is dropped and counted, never used.

use crate::config::FailsafeConfig;
use crate::control::frame::attitude_from_xyzw;
use crate::msg::{Body, PoseSample, RcSample, Rejection, ServoStatus};
use crate::{s_to_ns, seconds_between};
use nalgebra::Vector3;

/// A stamp further ahead of `now` than this is not from our clock.
const MAX_FUTURE_NS: u64 = 5_000_000;

/// Shared freshness test: not from the future, not older than `timeout_ns`, and strictly newer
/// (in stamp and different in sequence) than the last accepted sample.
fn freshness(now: u64, stamp: u64, seq: u64, timeout_ns: u64, last: Option<(u64, u64)>) -> Freshness {
    if stamp > now.saturating_add(MAX_FUTURE_NS) || now.saturating_sub(stamp) > timeout_ns {
        return Freshness::Stale;
    }
    match last {
        Some((last_stamp, last_seq)) if stamp <= last_stamp || seq == last_seq => Freshness::Frozen,
        _ => Freshness::Fresh,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Freshness {
    Fresh,
    Stale,
    Frozen,
}

/// Motion-capture samples: finite, tracked, fresh, advancing, and no jump.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseGate {
    timeout_ns: u64,
    max_jump_m: f64,
    /// Stamp, seq and raw quad position of the last accepted sample.
    last: Option<(u64, u64, Vector3<f64>)>,
    /// The newest sample said the quad is not tracked (the motion-capture system's own
    /// verdict: no need to wait for the timeout).
    tracking_lost: bool,
}

impl PoseGate {
    pub fn new(cfg: &FailsafeConfig) -> Self {
        Self {
            timeout_ns: s_to_ns(cfg.pose_timeout_s),
            max_jump_m: cfg.pose_max_jump_m,
            last: None,
            tracking_lost: false,
        }
    }

    /// True when the newest quad sample was reported untracked.
    pub fn tracking_lost(&self) -> bool {
        self.tracking_lost
    }

    /// Stamp of the last accepted sample.
    pub fn last_stamp(&self) -> Option<u64> {
        self.last.map(|(stamp, _, _)| stamp)
    }

    pub fn check(&mut self, now: u64, s: &PoseSample) -> Result<(), Rejection> {
        let quad = s.body(Body::Quad);
        if !quad.is_finite() || attitude_from_xyzw(quad.orientation_xyzw).is_none() {
            return Err(Rejection::PoseNotFinite);
        }
        if !quad.is_tracked() {
            if self.last.is_none_or(|(stamp, _, _)| s.stamp_ns > stamp) {
                self.tracking_lost = true;
            }
            return Err(Rejection::PoseUntracked);
        }
        match freshness(now, s.stamp_ns, s.seq, self.timeout_ns, self.last.map(|(t, q, _)| (t, q))) {
            Freshness::Stale => return Err(Rejection::PoseStale),
            Freshness::Frozen => return Err(Rejection::PoseFrozen),
            Freshness::Fresh => {}
        }
        let position = Vector3::from(quad.position_m);
        if let Some((last_stamp, _, last_pos)) = self.last {
            // After a gap longer than the timeout the vehicle may have moved: re-acquire, and
            // let the failsafe's resume time prove the new track.
            let recent = seconds_between(last_stamp, s.stamp_ns) <= self.timeout_ns as f64 * 1e-9;
            if recent && (position - last_pos).norm() > self.max_jump_m {
                return Err(Rejection::PoseJump);
            }
        }
        self.last = Some((s.stamp_ns, s.seq, position));
        self.tracking_lost = false;
        Ok(())
    }
}

/// RC samples: decodable, channels in range, fresh, advancing, receiver not in failsafe.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RcGate {
    timeout_ns: u64,
    last: Option<(u64, u64)>,
}

/// Channel values outside this band are not from a working receiver.
pub const RC_VALID_US: std::ops::RangeInclusive<u16> = 800..=2200;

impl RcGate {
    pub fn new(cfg: &FailsafeConfig) -> Self {
        Self { timeout_ns: s_to_ns(cfg.rc_timeout_s), last: None }
    }

    pub fn check(&mut self, now: u64, s: &RcSample) -> Result<(), Rejection> {
        let decodable = s.mode().is_some() && s.event().is_some();
        let in_range = s.channels_us.iter().all(|c| RC_VALID_US.contains(c));
        if !decodable || !in_range || s.receiver_failsafe != 0 {
            return Err(Rejection::RcInvalid);
        }
        match freshness(now, s.stamp_ns, s.seq, self.timeout_ns, self.last) {
            Freshness::Stale => Err(Rejection::RcStale),
            Freshness::Frozen => Err(Rejection::RcFrozen),
            Freshness::Fresh => {
                self.last = Some((s.stamp_ns, s.seq));
                Ok(())
            }
        }
    }
}

/// Servo status samples: fresh and advancing. Servo health (hardware error, not responding,
/// position out of range) is judged per servo downstream ([`ServoState::is_healthy`]): such a
/// sample is still the truth about the other servos on the bus.
///
/// [`ServoState::is_healthy`]: crate::msg::ServoState::is_healthy
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ServoGate {
    timeout_ns: u64,
    last: Option<(u64, u64)>,
}

impl ServoGate {
    pub fn new(cfg: &FailsafeConfig) -> Self {
        Self { timeout_ns: s_to_ns(cfg.servo_timeout_s), last: None }
    }

    pub fn check(&mut self, now: u64, s: &ServoStatus) -> Result<(), Rejection> {
        match freshness(now, s.stamp_ns, s.seq, self.timeout_ns, self.last) {
            Freshness::Stale => Err(Rejection::ServoStale),
            Freshness::Frozen => Err(Rejection::ServoFrozen),
            Freshness::Fresh => {
                self.last = Some((s.stamp_ns, s.seq));
                Ok(())
            }
        }
    }
}

/// True when every servo answered, reports no hardware error and a position in range.
pub fn servos_healthy(s: &ServoStatus) -> bool {
    s.servos.iter().all(|v| v.is_healthy())
}
