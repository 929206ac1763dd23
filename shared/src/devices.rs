//! Turning device readings into samples, one definition for the drivers and the lockstep
//! simulator: motion-capture rigid bodies → [`PoseSample`], RC channels → [`RcSample`].

use crate::config::{MocapConfig, RcConfig};
use crate::msg::{Body, Event, PoseSample, RcMode, RcSample, RigidBody, PWM_MAX_US, PWM_MIN_US, RC_CHANNELS};

/// One rigid body as the motion-capture system reports it, already in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyReading {
    pub id: u32,
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub tracked: bool,
    pub mean_error_m: f32,
}

/// The rigid-body id of each role.
pub fn role_ids(cfg: &MocapConfig) -> [u32; 3] {
    [cfg.quad_id, cfg.pickup_id, cfg.dropoff_id]
}

/// A pose sample from the bodies of one frame; a role whose id is not in the frame is reported
/// untracked.
pub fn pose_sample(frame_number: u64, stamp_ns: u64, seq: u64, bodies: &[BodyReading], ids: [u32; 3]) -> PoseSample {
    let mut sample = PoseSample { stamp_ns, seq, frame_number, ..PoseSample::default() };
    for role in Body::ALL {
        let id = ids[role as usize];
        let slot = sample.body_mut(role);
        slot.id = id;
        slot.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
        if let Some(b) = bodies.iter().find(|b| b.id == id) {
            *slot = RigidBody {
                id,
                tracking_valid: b.tracked as u8,
                mean_error_m: b.mean_error_m,
                position_m: b.position_m,
                orientation_xyzw: b.orientation_xyzw,
                ..RigidBody::default()
            };
        }
    }
    sample
}

/// The mode switch position.
pub fn rc_mode(channels: &[u16; RC_CHANNELS], cfg: &RcConfig) -> RcMode {
    match channels.get(cfg.mode_channel) {
        Some(v) if *v > cfg.auto_above_us => RcMode::Auto,
        _ => RcMode::Manual,
    }
}

/// The event selector position.
pub fn rc_event(channels: &[u16; RC_CHANNELS], cfg: &RcConfig) -> Event {
    let v = channels.get(cfg.event_channel).copied().unwrap_or(1000);
    let band = cfg.event_upper_us.iter().position(|upper| v <= *upper).unwrap_or(3);
    Event::ALL[band]
}

/// The event channel value in the middle of `event`'s band (what a transmitter script sends).
/// [`rc_event`] takes a band to run from above its lower bound up to its upper bound, so the
/// middle is rounded up: with bounds 1 µs apart it is the upper one, inside the band, where
/// rounding down would give the lower one, the band below's.
pub fn rc_event_channel_us(event: Event, cfg: &RcConfig) -> u16 {
    let bounds = [PWM_MIN_US, cfg.event_upper_us[0], cfg.event_upper_us[1], cfg.event_upper_us[2], PWM_MAX_US];
    let i = event as usize;
    (u32::from(bounds[i]) + u32::from(bounds[i + 1])).div_ceil(2) as u16
}

/// An RC sample from one receiver frame's channels.
pub fn rc_sample(
    channels: [u16; RC_CHANNELS],
    stamp_ns: u64,
    seq: u64,
    receiver_failsafe: bool,
    cfg: &RcConfig,
) -> RcSample {
    RcSample {
        stamp_ns,
        seq,
        channels_us: channels,
        mode: rc_mode(&channels, cfg) as u8,
        event: rc_event(&channels, cfg) as u8,
        receiver_failsafe: receiver_failsafe as u8,
        _pad: [0; 5],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn event_bands_round_trip() {
        let cfg = Config::load_default().unwrap();
        for e in Event::ALL {
            let mut ch = [1500u16; RC_CHANNELS];
            ch[cfg.rc.event_channel] = rc_event_channel_us(e, &cfg.rc);
            assert_eq!(rc_event(&ch, &cfg.rc), e);
        }
        let mut ch = [1500u16; RC_CHANNELS];
        ch[cfg.rc.mode_channel] = 2000;
        assert_eq!(rc_mode(&ch, &cfg.rc), RcMode::Auto);
        ch[cfg.rc.mode_channel] = 1000;
        assert_eq!(rc_mode(&ch, &cfg.rc), RcMode::Manual);
    }

    #[test]
    fn each_events_value_is_inside_its_band_even_with_bounds_1_us_apart() {
        let mut rc = Config::load_default().unwrap().system.rc;
        for upper in [[1000, 1001, 1002], [1250, 1251, 1252], [1997, 1998, 1999], [1001, 1500, 1999]] {
            rc.event_upper_us = upper;
            for e in Event::ALL {
                let mut ch = [1500u16; RC_CHANNELS];
                ch[rc.event_channel] = rc_event_channel_us(e, &rc);
                assert_eq!(rc_event(&ch, &rc), e, "{upper:?}: {} µs", ch[rc.event_channel]);
            }
        }
    }

    #[test]
    fn missing_body_is_untracked() {
        let cfg = Config::load_default().unwrap();
        let quad = BodyReading {
            id: cfg.mocap.quad_id,
            position_m: [1.0, 2.0, 3.0],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            tracked: true,
            mean_error_m: 0.001,
        };
        let s = pose_sample(7, 100, 1, &[quad], role_ids(&cfg.mocap));
        assert!(s.body(Body::Quad).is_tracked());
        assert_eq!(s.body(Body::Quad).position_m, [1.0, 2.0, 3.0]);
        assert!(!s.body(Body::Pickup).is_tracked());
        assert_eq!(s.body(Body::Pickup).id, cfg.mocap.pickup_id);
    }
}
