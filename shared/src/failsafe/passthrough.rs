//! Who commands the flight controller: the output stage's failsafe (SPEC §8, "control process
//! dead"). Pure: time is an argument; the flight-controller service feeds it samples and sends
//! what it selects.
//!
//! - Control, while the newest `control/pwm` sample is younger than `pwm_watchdog_s`;
//! - else RC passthrough (the pilot's sticks, as the paper's Blocks board did), while the
//!   newest `rc/input` sample is younger than `rc_timeout_s`, its receiver is not in failsafe
//!   and its stick channels are plausible (the RC gate's [`RC_VALID_US`]);
//! - else Neutral: 1500 µs everywhere and the S.BUS failsafe flag.
//!
//! Ages are measured from each sample's `stamp_ns` on the one monotonic clock. A sample
//! stamped in the future, or older than the one already held, is not taken (a buggy or
//! hostile publisher cannot hold the watchdog open with a future stamp, nor trip it with an
//! old one). Stick values are clamped to 1000..2000 µs before they go out.

use super::gate::RC_VALID_US;
use crate::config::RcConfig;
use crate::msg::{FcSource, PwmCommand, RcSample, PWM_MAX_US, PWM_MIN_US, PWM_NEUTRAL_US};

/// Thrust, roll, pitch, yaw, µs, as sent to the flight controller.
pub type SticksUs = [u16; 4];
pub const NEUTRAL_STICKS_US: SticksUs = [PWM_NEUTRAL_US; 4];

/// What to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Selection {
    pub source: FcSource,
    pub sticks: SticksUs,
    /// Seq of the PWM sample forwarded (0 when not from control).
    pub pwm_seq: u64,
    /// Age of the newest PWM sample (u64::MAX: none yet).
    pub pwm_age_ns: u64,
    /// Age of the newest RC sample (u64::MAX: none yet).
    pub rc_age_ns: u64,
}

/// RC channel indices of thrust, roll, pitch, yaw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RcMap(pub [usize; 4]);

impl RcMap {
    pub fn from_config(rc: &RcConfig) -> Self {
        RcMap([rc.thrust_channel, rc.roll_channel, rc.pitch_channel, rc.yaw_channel])
    }
}

/// The newest usable samples and the rule that picks between them.
#[derive(Debug, Clone)]
pub struct Watchdog {
    pwm_timeout_ns: u64,
    rc_timeout_ns: u64,
    rc_map: RcMap,
    pwm: Option<PwmCommand>,
    rc: Option<RcSample>,
    ignored: u64,
}

impl Watchdog {
    pub fn new(pwm_timeout_ns: u64, rc_timeout_ns: u64, rc_map: RcMap) -> Self {
        Watchdog { pwm_timeout_ns, rc_timeout_ns, rc_map, pwm: None, rc: None, ignored: 0 }
    }

    /// Takes a `control/pwm` sample received at `now_ns`.
    pub fn take_pwm(&mut self, now_ns: u64, pwm: &PwmCommand) {
        let held = self.pwm.map(|p| p.stamp_ns);
        if acceptable(now_ns, pwm.stamp_ns, held) {
            self.pwm = Some(*pwm);
        } else {
            self.ignored += 1;
        }
    }

    /// Takes an `rc/input` sample received at `now_ns`.
    pub fn take_rc(&mut self, now_ns: u64, rc: &RcSample) {
        let held = self.rc.map(|r| r.stamp_ns);
        if acceptable(now_ns, rc.stamp_ns, held) {
            self.rc = Some(*rc);
        } else {
            self.ignored += 1;
        }
    }

    /// Samples not taken (stamped in the future or out of order).
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    pub fn select(&self, now_ns: u64) -> Selection {
        let pwm_age_ns = self.pwm.map_or(u64::MAX, |p| now_ns.saturating_sub(p.stamp_ns));
        let rc_age_ns = self.rc.map_or(u64::MAX, |r| now_ns.saturating_sub(r.stamp_ns));
        let base =
            Selection { source: FcSource::Neutral, sticks: NEUTRAL_STICKS_US, pwm_seq: 0, pwm_age_ns, rc_age_ns };
        if let Some(pwm) = self.pwm.filter(|_| pwm_age_ns < self.pwm_timeout_ns) {
            return Selection {
                source: FcSource::Control,
                sticks: [pwm.thrust_us, pwm.roll_us, pwm.pitch_us, pwm.yaw_us].map(clamp),
                pwm_seq: pwm.seq,
                ..base
            };
        }
        let passthrough = self.rc.filter(|_| rc_age_ns < self.rc_timeout_ns).and_then(|rc| self.rc_sticks(&rc));
        match passthrough {
            Some(sticks) => Selection { source: FcSource::RcPassthrough, sticks, ..base },
            None => base,
        }
    }

    fn rc_sticks(&self, rc: &RcSample) -> Option<SticksUs> {
        if rc.receiver_failsafe != 0 {
            return None;
        }
        let mut sticks = NEUTRAL_STICKS_US;
        for (stick, &channel) in sticks.iter_mut().zip(self.rc_map.0.iter()) {
            let us = *rc.channels_us.get(channel)?;
            if !RC_VALID_US.contains(&us) {
                return None;
            }
            *stick = clamp(us);
        }
        Some(sticks)
    }
}

fn acceptable(now_ns: u64, stamp_ns: u64, held_stamp_ns: Option<u64>) -> bool {
    stamp_ns <= now_ns && held_stamp_ns.is_none_or(|held| stamp_ns >= held)
}

fn clamp(us: u16) -> u16 {
    us.clamp(PWM_MIN_US, PWM_MAX_US)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const T0: u64 = 1_000 * MS;

    fn watchdog() -> Watchdog {
        Watchdog::new(50 * MS, 100 * MS, RcMap([0, 1, 2, 3]))
    }

    fn pwm(stamp_ns: u64, seq: u64, thrust_us: u16) -> PwmCommand {
        PwmCommand { stamp_ns, seq, thrust_us, ..PwmCommand::neutral() }
    }

    fn rc(stamp_ns: u64, thrust_us: u16) -> RcSample {
        let mut channels_us = [1500; 8];
        channels_us[0] = thrust_us;
        channels_us[1] = 1600;
        RcSample { stamp_ns, seq: 1, channels_us, ..RcSample::default() }
    }

    #[test]
    fn nothing_received_is_neutral() {
        let s = watchdog().select(T0);
        assert_eq!(s.source, FcSource::Neutral);
        assert_eq!(s.sticks, NEUTRAL_STICKS_US);
        assert_eq!(s.pwm_age_ns, u64::MAX);
    }

    #[test]
    fn fresh_pwm_wins_then_rc_then_neutral() {
        let mut w = watchdog();
        w.take_pwm(T0, &pwm(T0, 7, 1600));
        w.take_rc(T0, &rc(T0, 1400));
        let s = w.select(T0 + 49 * MS);
        assert_eq!((s.source, s.sticks[0], s.pwm_seq), (FcSource::Control, 1600, 7));
        let s = w.select(T0 + 50 * MS);
        assert_eq!(s.source, FcSource::RcPassthrough);
        assert_eq!(s.sticks, [1400, 1600, 1500, 1500]);
        assert_eq!((s.pwm_seq, s.pwm_age_ns), (0, 50 * MS));
        assert_eq!(w.select(T0 + 100 * MS).source, FcSource::Neutral);
    }

    #[test]
    fn passthrough_follows_the_rc_channel_map() {
        let mut w = Watchdog::new(50 * MS, 100 * MS, RcMap([2, 3, 0, 1]));
        w.take_rc(T0, &rc(T0, 1400));
        assert_eq!(w.select(T0).sticks, [1500, 1500, 1400, 1600]);
    }

    #[test]
    fn future_and_out_of_order_stamps_are_not_taken() {
        let mut w = watchdog();
        w.take_pwm(T0, &pwm(T0 + 10 * MS, 1, 1600));
        assert_eq!(w.select(T0).source, FcSource::Neutral);
        w.take_pwm(T0, &pwm(T0, 2, 1600));
        w.take_pwm(T0 + MS, &pwm(T0 - 60 * MS, 3, 1700));
        let s = w.select(T0 + MS);
        assert_eq!((s.source, s.pwm_seq), (FcSource::Control, 2));
        assert_eq!(w.ignored(), 2);
    }

    #[test]
    fn implausible_or_failsafe_rc_is_not_passed_through() {
        let mut w = watchdog();
        w.take_rc(T0, &rc(T0, 0));
        assert_eq!(w.select(T0).source, FcSource::Neutral);
        let mut failsafe = rc(T0 + MS, 1500);
        failsafe.receiver_failsafe = 1;
        w.take_rc(T0 + MS, &failsafe);
        assert_eq!(w.select(T0 + MS).source, FcSource::Neutral);
    }

    #[test]
    fn rc_is_passed_through_within_the_rc_gates_band_only() {
        for (us, passed) in [(799, false), (800, true), (2200, true), (2201, false)] {
            let mut w = watchdog();
            w.take_rc(T0, &rc(T0, us));
            assert_eq!(w.select(T0).source == FcSource::RcPassthrough, passed, "{us} µs");
            assert_eq!(RC_VALID_US.contains(&us), passed, "{us} µs: the same band as the RC gate");
        }
    }

    #[test]
    fn sticks_are_clamped_to_the_pwm_range() {
        let mut w = watchdog();
        w.take_pwm(T0, &pwm(T0, 1, 2500));
        assert_eq!(w.select(T0).sticks[0], 2000);
        w.take_rc(T0, &rc(T0, 903));
        assert_eq!(w.select(T0 + 60 * MS).sticks[0], 1000);
    }
}
