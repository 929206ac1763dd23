//! The pilot's transmitter, scripted: sticks neutral (the quad hovers in ATTI after a manual
//! take-off), mode MANUAL until `auto_after_s` then AUTO, the event selector at the middle of
//! the mission's band, every other channel neutral.

use quadpipe_shared::config::RcConfig;
use quadpipe_shared::msg::{Event, PWM_MAX_US, PWM_MIN_US, PWM_NEUTRAL_US, RC_CHANNELS};

#[derive(Debug, Clone)]
pub struct RcScript {
    manual: [u16; RC_CHANNELS],
    auto: [u16; RC_CHANNELS],
    auto_at_ns: u64,
}

impl RcScript {
    pub fn new(rc: &RcConfig, mission: Event, auto_at_ns: u64) -> Self {
        let event_us = quadpipe_shared::devices::rc_event_channel_us(mission, rc);
        let channels = |mode_us: u16| {
            let mut ch = [PWM_NEUTRAL_US; RC_CHANNELS];
            if let Some(c) = ch.get_mut(rc.mode_channel) {
                *c = mode_us;
            }
            if let Some(c) = ch.get_mut(rc.event_channel) {
                *c = event_us;
            }
            ch
        };
        Self { manual: channels(PWM_MIN_US), auto: channels(PWM_MAX_US), auto_at_ns }
    }

    pub fn channels(&self, now_ns: u64) -> [u16; RC_CHANNELS] {
        if now_ns >= self.auto_at_ns {
            self.auto
        } else {
            self.manual
        }
    }
}
