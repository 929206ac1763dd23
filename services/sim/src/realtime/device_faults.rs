//! The device faults the realtime simulator shows, and who holds them. Each on command is a hold
//! of its sender's that the same sender's off ends, so that two injections of one fault (or of
//! two servos) that overlap do not end each other; a fault stays in force for at least one sample
//! of the device it silences, so that on and off back to back (`--for 0`) still show; and the
//! holds of a sender that is gone (killed, so that no off comes) end with it.

use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;
use quadpipe_shared::ipc::{self, Bus, Svc};
use quadpipe_shared::msg::{DeviceFault, FaultCommand, SERVO_COUNT};
use std::collections::HashMap;

/// A publisher on `sim/fault`: `UniquePublisherId::value` of the sample's origin.
pub type Sender = u128;

/// A device fault that lasts until it is switched off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Lasting {
    MocapDropout,
    MocapUntracked,
    /// This servo index.
    ServoUnplug(usize),
    BusNoise,
    RcLoss,
}

const SLOTS: usize = 4 + SERVO_COUNT;

impl Lasting {
    fn slot(self) -> usize {
        match self {
            Lasting::MocapDropout => 0,
            Lasting::MocapUntracked => 1,
            Lasting::BusNoise => 2,
            Lasting::RcLoss => 3,
            Lasting::ServoUnplug(servo) => 4 + servo,
        }
    }

    fn fault(self) -> DeviceFault {
        match self {
            Lasting::MocapDropout => DeviceFault::MocapDropout,
            Lasting::MocapUntracked => DeviceFault::MocapUntracked,
            Lasting::ServoUnplug(_) => DeviceFault::ServoUnplug,
            Lasting::BusNoise => DeviceFault::BusNoise,
            Lasting::RcLoss => DeviceFault::RcLoss,
        }
    }
}

impl std::fmt::Display for Lasting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Lasting::ServoUnplug(servo) => write!(f, "{} {servo}", self.fault().name()),
            other => f.write_str(other.fault().name()),
        }
    }
}

/// What one command did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// A hold taken; the fault now has this many, from every sender.
    On(Lasting, u32),
    /// A hold of the sender's ended; this many remain, from every sender.
    Off(Lasting, u32),
    /// An off from a sender that holds no such fault (its on was lost, or it was found gone).
    Unheld(Lasting),
    /// `block-slip`, which is one shot: the world shows it now, an off does nothing.
    Slip {
        on: bool,
    },
    UnknownKind(u8),
    /// A `servo-unplug` of no servo there is.
    NoSuchServo(u32),
}

impl std::fmt::Display for Applied {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Applied::On(fault, holds) => write!(f, "fault {fault} on ({holds} holding)"),
            Applied::Off(fault, 0) => write!(f, "fault {fault} off"),
            Applied::Off(fault, holds) => write!(f, "fault {fault} released, still on ({holds} holding)"),
            Applied::Unheld(fault) => write!(f, "ignoring fault {fault} off from a sender that holds none"),
            Applied::Slip { on: true } => write!(f, "fault {} now", DeviceFault::BlockSlip.name()),
            Applied::Slip { on: false } => {
                write!(f, "ignoring fault {} off: it is one shot", DeviceFault::BlockSlip.name())
            }
            Applied::UnknownKind(kind) => write!(f, "ignoring fault command with unknown kind {kind}"),
            Applied::NoSuchServo(servo) => {
                write!(
                    f,
                    "ignoring fault {} of servo {servo}: servos are 0 to {}",
                    DeviceFault::ServoUnplug.name(),
                    SERVO_COUNT - 1
                )
            }
        }
    }
}

/// The shortest time each fault is in force: one sample period of the device stream it silences.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SamplePeriods {
    pub mocap_ns: u64,
    /// The servo driver's polls of the bus.
    pub servo_ns: u64,
    pub rc_ns: u64,
}

impl SamplePeriods {
    fn of(&self, fault: Lasting) -> u64 {
        match fault {
            Lasting::MocapDropout | Lasting::MocapUntracked => self.mocap_ns,
            Lasting::ServoUnplug(_) | Lasting::BusNoise => self.servo_ns,
            Lasting::RcLoss => self.rc_ns,
        }
    }
}

/// The lasting faults in force.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InForce {
    pub mocap_dropout: bool,
    pub mocap_untracked: bool,
    pub servo_unplugged: [bool; SERVO_COUNT],
    pub bus_noise: bool,
    pub rc_loss: bool,
}

impl InForce {
    fn set(&mut self, fault: Lasting) {
        match fault {
            Lasting::MocapDropout => self.mocap_dropout = true,
            Lasting::MocapUntracked => self.mocap_untracked = true,
            Lasting::ServoUnplug(servo) => self.servo_unplugged[servo] = true,
            Lasting::BusNoise => self.bus_noise = true,
            Lasting::RcLoss => self.rc_loss = true,
        }
    }
}

/// Every hold of every sender, and how long each fault stays in force whatever its holds do.
#[derive(Debug, Default)]
pub struct HeldFaults {
    holds: HashMap<(Sender, Lasting), u32>,
    in_force_until_ns: [u64; SLOTS],
    periods: SamplePeriods,
}

impl HeldFaults {
    pub fn new(periods: SamplePeriods) -> Self {
        Self { periods, ..Self::default() }
    }

    /// Takes or ends a hold of `sender`'s, received at `now_ns`.
    pub fn apply(&mut self, sender: Sender, cmd: &FaultCommand, now_ns: u64) -> Applied {
        let on = cmd.active != 0;
        let fault = match DeviceFault::from_u8(cmd.fault) {
            None => return Applied::UnknownKind(cmd.fault),
            Some(DeviceFault::BlockSlip) => return Applied::Slip { on },
            Some(DeviceFault::ServoUnplug) => match usize::try_from(cmd.param) {
                Ok(servo) if servo < SERVO_COUNT => Lasting::ServoUnplug(servo),
                _ => return Applied::NoSuchServo(cmd.param),
            },
            Some(DeviceFault::MocapDropout) => Lasting::MocapDropout,
            Some(DeviceFault::MocapUntracked) => Lasting::MocapUntracked,
            Some(DeviceFault::BusNoise) => Lasting::BusNoise,
            Some(DeviceFault::RcLoss) => Lasting::RcLoss,
        };
        if on {
            let until = &mut self.in_force_until_ns[fault.slot()];
            *until = (*until).max(now_ns.saturating_add(self.periods.of(fault)));
            let holds = self.holds.entry((sender, fault)).or_insert(0);
            *holds = holds.saturating_add(1);
            return Applied::On(fault, self.holds_of(fault));
        }
        match self.holds.get_mut(&(sender, fault)) {
            None => Applied::Unheld(fault),
            Some(holds) => {
                *holds -= 1;
                if *holds == 0 {
                    self.holds.remove(&(sender, fault));
                }
                Applied::Off(fault, self.holds_of(fault))
            }
        }
    }

    /// Holds of `fault`, from every sender.
    pub fn holds_of(&self, fault: Lasting) -> u32 {
        self.holds.iter().filter(|((_, f), _)| *f == fault).map(|(_, n)| *n).sum()
    }

    pub fn in_force(&self, now_ns: u64) -> InForce {
        let mut in_force = InForce::default();
        for (_, fault) in self.holds.keys() {
            in_force.set(*fault);
        }
        for fault in [Lasting::MocapDropout, Lasting::MocapUntracked, Lasting::BusNoise, Lasting::RcLoss]
            .into_iter()
            .chain((0..SERVO_COUNT).map(Lasting::ServoUnplug))
        {
            if now_ns < self.in_force_until_ns[fault.slot()] {
                in_force.set(fault);
            }
        }
        in_force
    }

    pub fn holds_any(&self) -> bool {
        !self.holds.is_empty()
    }

    /// Ends every hold of the senders not in `live`; returns what each released hold was of.
    pub fn release_all_but(&mut self, live: &[Sender]) -> Vec<Lasting> {
        let mut released = Vec::new();
        self.holds.retain(|(sender, fault), _| {
            let keep = live.contains(sender);
            if !keep {
                released.push(*fault);
            }
            keep
        });
        released
    }
}

/// Which senders on `sim/fault` are still there: their publisher is on the service and the
/// process it lives in is alive. A process killed with SIGKILL leaves its publisher on the
/// service until someone cleans up after its node, but iceoryx2 sees at once that the node died.
pub struct SenderCensus {
    service: PubSubService<Svc, FaultCommand, ()>,
    config: iceoryx2::config::Config,
}

impl SenderCensus {
    /// Opens `sim/fault`, which the caller's subscriber has made.
    pub fn open(bus: &Bus) -> Result<Self, String> {
        let name = ServiceName::new(ipc::SIM_FAULT.name).map_err(|e| format!("service name: {e:?}"))?;
        let service = bus
            .node
            .service_builder(&name)
            .publish_subscribe::<FaultCommand>()
            .open()
            .map_err(|e| format!("opening service {}: {e:?}", ipc::SIM_FAULT.name))?;
        Ok(Self { service, config: bus.config.clone() })
    }

    /// The senders alive now. A node iceoryx2 cannot tell dead (another user's, or one being
    /// made) counts as alive: a hold is only ended on proof that its sender is gone.
    pub fn live(&self) -> Result<Vec<Sender>, String> {
        let mut publishers = Vec::new();
        self.service.dynamic_config().list_publishers(|details| {
            publishers.push((details.publisher_id.value(), details.node_id));
            CallbackProgression::Continue
        });
        let mut alive_nodes = Vec::new();
        Node::<Svc>::list(&self.config, |state| {
            if !matches!(state, NodeState::Dead(_)) {
                alive_nodes.push(*state.node_id());
            }
            CallbackProgression::Continue
        })
        .map_err(|e| format!("listing nodes: {e:?}"))?;
        Ok(publishers.into_iter().filter(|(_, node)| alive_nodes.contains(node)).map(|(sender, _)| sender).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const PERIODS: SamplePeriods = SamplePeriods { mocap_ns: 8 * MS, servo_ns: 10 * MS, rc_ns: 20 * MS };
    const A: Sender = 1;
    const B: Sender = 2;

    fn cmd(fault: DeviceFault, on: bool, param: u32) -> FaultCommand {
        FaultCommand { fault: fault as u8, active: u8::from(on), param, ..FaultCommand::default() }
    }

    #[test]
    fn overlapping_injections_of_one_fault_keep_it_on_until_the_last_off() {
        let mut held = HeldFaults::new(PERIODS);
        let t = 1_000 * MS;
        assert_eq!(held.apply(A, &cmd(DeviceFault::RcLoss, true, 1), t), Applied::On(Lasting::RcLoss, 1));
        assert_eq!(held.apply(B, &cmd(DeviceFault::RcLoss, true, 1), t + 100 * MS), Applied::On(Lasting::RcLoss, 2));
        assert_eq!(held.apply(A, &cmd(DeviceFault::RcLoss, false, 1), t + 200 * MS), Applied::Off(Lasting::RcLoss, 1));
        assert!(held.in_force(t + 200 * MS).rc_loss, "B still holds it");
        assert_eq!(held.apply(B, &cmd(DeviceFault::RcLoss, false, 1), t + 300 * MS), Applied::Off(Lasting::RcLoss, 0));
        assert_eq!(held.in_force(t + 300 * MS), InForce::default());
        assert!(!held.holds_any());
    }

    #[test]
    fn two_servos_are_unplugged_at_once_and_plugged_back_one_by_one() {
        let mut held = HeldFaults::new(PERIODS);
        let t = 1_000 * MS;
        held.apply(A, &cmd(DeviceFault::ServoUnplug, true, 1), t);
        held.apply(B, &cmd(DeviceFault::ServoUnplug, true, 2), t);
        assert_eq!(held.in_force(t + 100 * MS).servo_unplugged, [false, true, true, false]);
        assert_eq!(
            held.apply(A, &cmd(DeviceFault::ServoUnplug, false, 1), t + 100 * MS),
            Applied::Off(Lasting::ServoUnplug(1), 0)
        );
        assert_eq!(held.in_force(t + 100 * MS).servo_unplugged, [false, false, true, false]);
        assert_eq!(held.apply(A, &cmd(DeviceFault::ServoUnplug, true, 4), t), Applied::NoSuchServo(4));
    }

    #[test]
    fn an_off_from_a_sender_that_holds_nothing_ends_no_one_elses_hold() {
        let mut held = HeldFaults::new(PERIODS);
        held.apply(A, &cmd(DeviceFault::MocapDropout, true, 1), 0);
        assert_eq!(
            held.apply(B, &cmd(DeviceFault::MocapDropout, false, 1), MS),
            Applied::Unheld(Lasting::MocapDropout)
        );
        assert!(held.in_force(100 * MS).mocap_dropout);
    }

    #[test]
    fn on_and_off_at_once_keep_the_fault_for_one_sample_of_its_device() {
        let mut held = HeldFaults::new(PERIODS);
        let t = 1_000 * MS;
        for (fault, period) in [
            (DeviceFault::MocapDropout, PERIODS.mocap_ns),
            (DeviceFault::MocapUntracked, PERIODS.mocap_ns),
            (DeviceFault::ServoUnplug, PERIODS.servo_ns),
            (DeviceFault::BusNoise, PERIODS.servo_ns),
            (DeviceFault::RcLoss, PERIODS.rc_ns),
        ] {
            held.apply(A, &cmd(fault, true, 0), t);
            held.apply(A, &cmd(fault, false, 0), t);
            let shown = |now| held.in_force(now) != InForce::default();
            assert!(shown(t) && shown(t + period - 1), "{}", fault.name());
            assert!(!shown(t + period), "{}", fault.name());
        }
    }

    #[test]
    fn the_holds_of_a_sender_that_is_gone_are_released() {
        let mut held = HeldFaults::new(PERIODS);
        held.apply(A, &cmd(DeviceFault::BusNoise, true, 1), 0);
        held.apply(A, &cmd(DeviceFault::ServoUnplug, true, 3), 0);
        held.apply(B, &cmd(DeviceFault::BusNoise, true, 1), 0);
        assert_eq!(held.release_all_but(&[A, B]), []);
        let mut released = held.release_all_but(&[B]);
        released.sort_by_key(|f| f.slot());
        assert_eq!(released, [Lasting::BusNoise, Lasting::ServoUnplug(3)]);
        let in_force = held.in_force(100 * MS);
        assert!(in_force.bus_noise && in_force.servo_unplugged == [false; SERVO_COUNT]);
        held.release_all_but(&[]);
        assert_eq!(held.in_force(100 * MS), InForce::default());
    }

    #[test]
    fn block_slip_and_unknown_kinds_hold_nothing() {
        let mut held = HeldFaults::new(PERIODS);
        assert_eq!(held.apply(A, &cmd(DeviceFault::BlockSlip, true, 1), 0), Applied::Slip { on: true });
        let bad = FaultCommand { fault: 99, active: 1, ..FaultCommand::default() };
        assert_eq!(held.apply(A, &bad, 0), Applied::UnknownKind(99));
        assert!(!held.holds_any());
        assert_eq!(held.in_force(0), InForce::default());
    }
}
