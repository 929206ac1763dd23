//! What `up` watches on the bus while flying: the simulator's truth, control's telemetry and
//! the flight controller's frames.

use super::note;
use crate::cli::supervise::Log;
use quadpipe_shared::ipc::{self, Bus, TopicSubscriber};
use quadpipe_shared::msg::{FcOutput, FcSource, SimTruth, Telemetry};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most failsafe transitions `up` keeps for its summary.
const MAX_EVENTS: usize = 256;

/// What `up` watches on the bus while flying.
#[derive(Default)]
pub(super) struct Watch {
    /// Changes of the failsafe state and fault bits in control's telemetry: (seconds since
    /// start, failsafe state, fault names).
    pub(super) events: Vec<(f64, &'static str, Vec<&'static str>)>,
    pub(super) last_failsafe: Option<(u8, u16)>,
    pub(super) truth: Option<SimTruth>,
    pub(super) last_control_fc: Option<FcOutput>,
    pub(super) first_passthrough: Option<FcOutput>,
    /// The first passthrough frame since the flight controller last sent control's PWM.
    pub(super) passthrough_since_control: Option<FcOutput>,
    pub(super) fc_frames: u64,
    /// When `up` last took a telemetry sample off the bus (after a drain, so a stall of `up`
    /// itself does not look like control's), and that sample's stamp.
    pub(super) telemetry_heard: Option<(Instant, u64)>,
}

impl Watch {
    fn note_telemetry(&mut self, t: &quadpipe_shared::msg::Telemetry, at_s: f64) {
        use quadpipe_shared::failsafe::{FailsafeState, FaultBit};
        let key = (t.failsafe, t.faults);
        if self.last_failsafe == Some(key) || self.events.len() >= MAX_EVENTS {
            return;
        }
        self.last_failsafe = Some(key);
        let state = FailsafeState::from_u8(t.failsafe).map_or("unknown", |f| f.name());
        let faults = FaultBit::ALL.iter().filter(|b| t.faults & b.mask() != 0).map(|b| b.name()).collect();
        self.events.push((at_s, state, faults));
    }
}

/// `up`'s own subscriptions to the flight: the simulator's truth, control's telemetry and the
/// flight controller's frames. Each is optional: a flight runs without them.
pub(super) struct Taps {
    pub(super) truth: Option<TopicSubscriber<SimTruth>>,
    pub(super) telemetry: Option<TopicSubscriber<Telemetry>>,
    pub(super) fc: Option<TopicSubscriber<FcOutput>>,
    pub(super) truth_buf: [SimTruth; 16],
    pub(super) telemetry_buf: [Telemetry; 64],
    pub(super) fc_buf: [FcOutput; 64],
    // Declared after the subscribers: it drops after them.
    pub(super) _bus: Option<Bus>,
}

impl Taps {
    pub(super) fn open(instance: &str) -> Self {
        let bus = Bus::open(instance, "quadpipe-up").ok();
        Taps {
            truth: bus.as_ref().and_then(|b| b.subscriber(&ipc::SIM_TRUTH).ok()),
            telemetry: bus.as_ref().and_then(|b| b.subscriber(&ipc::TELEMETRY).ok()),
            fc: bus.as_ref().and_then(|b| b.subscriber(&ipc::FC_OUTPUT).ok()),
            truth_buf: [SimTruth::default(); 16],
            telemetry_buf: [Telemetry::default(); 64],
            fc_buf: [FcOutput::default(); 64],
            _bus: bus,
        }
    }

    /// Takes what arrived into `watch`; once control is dead, the first passthrough frame is
    /// logged as it comes.
    pub(super) fn take_into(&mut self, watch: &mut Watch, started: Instant, control_dead: bool, log: &Arc<Mutex<Log>>) {
        if let Some(sub) = &self.truth {
            let (n, _) = ipc::drain(sub, &mut self.truth_buf, 64);
            if n > 0 {
                watch.truth = Some(self.truth_buf[n - 1]);
            }
        }
        if let Some(sub) = &self.telemetry {
            let (n, _) = ipc::drain(sub, &mut self.telemetry_buf, 256);
            for t in &self.telemetry_buf[..n] {
                watch.note_telemetry(t, started.elapsed().as_secs_f64());
            }
            if n > 0 {
                watch.telemetry_heard = Some((Instant::now(), self.telemetry_buf[n - 1].stamp_ns));
            }
        }
        if let Some(sub) = &self.fc {
            let (n, _) = ipc::drain(sub, &mut self.fc_buf, 128);
            for f in &self.fc_buf[..n] {
                watch.fc_frames += 1;
                match FcSource::from_u8(f.source) {
                    Some(FcSource::Control) => {
                        watch.last_control_fc = Some(*f);
                        watch.passthrough_since_control = None;
                    }
                    Some(FcSource::RcPassthrough) => {
                        watch.passthrough_since_control.get_or_insert(*f);
                        if control_dead && watch.first_passthrough.is_none() {
                            watch.first_passthrough = Some(*f);
                            let age_ms = f.pwm_age_ns as f64 / 1e6;
                            note(
                                log,
                                &format!("flight controller switched to RC passthrough (PWM {age_ms:.1} ms old)"),
                            );
                        }
                    }
                    _ => {}
                }
            }
        }
    }

    /// After everything stopped: a passthrough frame that came after the loop's last look.
    pub(super) fn take_passthrough(&mut self, watch: &mut Watch) {
        let Some(sub) = &self.fc else { return };
        let (n, _) = ipc::drain(sub, &mut self.fc_buf, 128);
        if watch.first_passthrough.is_none() {
            watch.first_passthrough =
                self.fc_buf[..n].iter().find(|f| f.source == FcSource::RcPassthrough as u8).copied();
        }
    }
}

/// The once-a-second line of where the quad is and what it delivered.
pub(super) fn status_line(elapsed: Duration, t: &SimTruth) -> String {
    format!(
        "t={:.0}s pos=({:.2},{:.2},{:.2}) blocks delivered {} attempts {}{}",
        elapsed.as_secs_f64(),
        t.position_m[0],
        t.position_m[1],
        t.position_m[2],
        t.blocks_delivered,
        t.grasp_attempts,
        if t.flyaway != 0 { " FLYAWAY" } else { "" }
    )
}
