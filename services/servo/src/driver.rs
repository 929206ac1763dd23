//! One cycle of the servo driver, without the IPC around it: write the goals, read the
//! servos back, keep track of which answer.
//!
//! Per cycle, on the bus:
//! 1. one SYNC_WRITE of the goal positions (30, 2 bytes), once goals have arrived, and a
//!    SYNC_WRITE of torque enable (24) when the commanded torque differs from what was written;
//! 2. one SYNC_READ of present position / speed / load (37, 6 bytes) from every servo not
//!    known to be lost;
//! 3. the servos that sync read missed, read singly with the retry budget. A silent servo
//!    silences every servo listed after it on a real bus (see the emulator), so the ones after
//!    the first missing servo are read first: they will answer quickly, and the first missing
//!    one, the likely culprit, spends whatever time is left;
//! 4. one READ (single try) of a servo already lost, round robin, to notice it coming back;
//! 5. when due, a SYNC_READ of moving / hardware error (49, 2 bytes).
//!
//! The flags are read every [`FLAGS_EVERY`] cycles rather than every cycle because the alert
//! bit of every status packet already says "hardware error" at once: a servo whose reading
//! comes back with the alert set has its flags read in the same cycle. What the periodic read
//! adds is `moving` and the error clearing, for which 50 ms (at 100 Hz) is soon enough, and it
//! keeps a second round trip (four more status packets, about 1 ms at 1 Mbps with the
//! XL-320's default return delay) out of most cycles. When that read does not fit in the
//! cycle, the alert alone is published, as [`ALERT_DETAIL_UNKNOWN`], and the read is tried
//! again in every cycle until it fits.
//!
//! Apart from the sync read of step 2, which always runs (after a late wake-up an overrun is
//! better than publishing every servo as not responding), no step may start a try whose
//! timeout would end after the cycle's deadline, so a dead servo costs the cycle its spare
//! time, never the next cycle. A servo is declared lost after
//! `1 + retries` failed tries in a row (counted across cycles when a cycle ran out of time; any
//! good answer, to the sync read too, starts the count again); its fields then keep their last
//! values with `responding = 0`. When no single read of the first servo the sync read missed
//! fits in the cycle, that sync read counts as its one failed try: otherwise a reply timeout
//! near the period would keep a dead servo in the sync read, costing a timeout every cycle.

use crate::bus::{Budget, ServoBus};
use crate::error::{BusError, Op};
use crate::port::Port;
use quadpipe_shared::config::ServoConfig;
use quadpipe_shared::msg::{ServoGoal, ServoState, SERVO_COUNT};
use quadpipe_shared::proto::dynamixel::{PingInfo, StatusError};
use quadpipe_shared::proto::xl320::{
    ServoFlags, ServoReading, FLAGS_ADDRESS, FLAGS_LEN, POSITION_MAX, READING_ADDRESS, READING_LEN,
};

/// The servos by index, for messages.
pub const SERVO_NAMES: [&str; SERVO_COUNT] = ["joint 1", "joint 2", "joint 3", "gripper"];
/// Cycles between reads of the moving / hardware-error flags when no alert asks sooner.
pub const FLAGS_EVERY: u32 = 5;
/// Published as a servo's `hardware_error` while its status packets carry the hardware alert
/// but its hardware error status (address 50) has not been read since, e.g. because that read
/// never fits in the cycle. Any non-zero `hardware_error` is a fault to the core (SPEC §8).
/// The XL-320 names bits 0..=2 only; bit 7 is the alert's own bit in the status packet.
pub const ALERT_DETAIL_UNKNOWN: u8 = 0x80;

const ALL: u8 = (1 << SERVO_COUNT) - 1;

/// A state change worth a log line.
#[derive(Debug)]
pub enum DriverEvent<'a> {
    /// Answered the start-up PING.
    Found {
        servo: usize,
        id: u8,
        info: PingInfo,
    },
    /// Stopped answering (or never did) after `tries` failed tries in a row; `error` is the
    /// last failure (for a timeout, with `tries` counting them all).
    Lost {
        servo: usize,
        id: u8,
        tries: u32,
        error: &'a BusError,
    },
    /// Answers again.
    Back {
        servo: usize,
        id: u8,
    },
    /// Its hardware error status changed (0 = cleared).
    HardwareError {
        servo: usize,
        id: u8,
        bits: u8,
    },
    /// The serial line failed; every servo counts as not responding until it works again.
    PortFailed {
        error: &'a BusError,
    },
    PortBack,
    /// A goal sample was refused (a goal above 1023); the last goals are kept. Reported once
    /// until a good sample arrives.
    GoalRejected {
        servo: usize,
        goal: u16,
    },
}

/// Counters for the periodic log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriverCounters {
    pub cycles: u64,
    pub goals_taken: u64,
    pub goals_rejected: u64,
    /// Single reads after a sync read missed a servo.
    pub fallback_reads: u64,
    /// Reads not tried because the cycle had no time left.
    pub skipped_reads: u64,
    pub lost: u64,
    pub back: u64,
    pub port_errors: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Health {
    Answering,
    Lost,
}

#[derive(Debug, Clone, Copy)]
struct Servo {
    id: u8,
    health: Health,
    /// Failed tries in a row.
    misses: u32,
    /// The hardware error status as last read (address 50).
    hardware_error: u8,
    /// What torque enable was last sent; `None` forces a write.
    torque_written: Option<bool>,
}

/// The servo driver's state between cycles.
pub struct Driver {
    ids: [u8; SERVO_COUNT],
    servos: [Servo; SERVO_COUNT],
    tries: u32,
    states: [ServoState; SERVO_COUNT],
    goals: Option<[u16; SERVO_COUNT]>,
    last_goal_stamp_ns: u64,
    rejecting_goals: bool,
    torque: [bool; SERVO_COUNT],
    flags_pending: u8,
    /// Servos whose last answer carried the alert, with no flags read since.
    alert_unread: u8,
    cycles_to_flags: u32,
    probe_next: usize,
    port_ok: bool,
    counters: DriverCounters,
}

/// What one cycle learnt, per servo bit.
#[derive(Default)]
struct Fresh {
    read: u8,
    alerts: u8,
    lost_now: u8,
    back_now: u8,
}

impl Driver {
    pub fn new(cfg: &ServoConfig) -> Self {
        Self {
            ids: cfg.ids,
            servos: cfg.ids.map(|id| Servo {
                id,
                health: Health::Answering,
                misses: 0,
                hardware_error: 0,
                torque_written: None,
            }),
            tries: cfg.retries.saturating_add(1),
            states: [ServoState::default(); SERVO_COUNT],
            goals: None,
            last_goal_stamp_ns: 0,
            rejecting_goals: false,
            torque: [true; SERVO_COUNT],
            flags_pending: ALL,
            alert_unread: 0,
            cycles_to_flags: 0,
            probe_next: 0,
            port_ok: true,
            counters: DriverCounters::default(),
        }
    }

    pub fn counters(&self) -> DriverCounters {
        self.counters
    }

    /// The states as last read (`responding` as of the last cycle).
    pub fn states(&self) -> &[ServoState; SERVO_COUNT] {
        &self.states
    }

    /// False from a cycle whose line failed until one on which it works again.
    pub fn line_up(&self) -> bool {
        self.port_ok
    }

    /// The line was replaced by a reopened one: torque enable is written again on the next
    /// cycle (servos powered down meanwhile come back limp), goals as usual.
    pub fn line_reopened(&mut self) {
        for servo in &mut self.servos {
            servo.torque_written = None;
        }
    }

    /// Pings every servo (reporting what answers), then enables torque on all of them. A
    /// servo that does not answer is lost from the start; the others are served.
    pub fn start<P: Port>(
        &mut self,
        bus: &mut ServoBus<P>,
        events: &mut dyn FnMut(DriverEvent<'_>),
    ) -> Result<(), BusError> {
        for i in 0..SERVO_COUNT {
            let id = self.ids[i];
            match bus.ping(id) {
                Ok(info) => events(DriverEvent::Found { servo: i, id, info }),
                Err(e) if is_line_failure(&e) => return Err(e),
                Err(error) => {
                    self.servos[i].health = Health::Lost;
                    self.servos[i].misses = self.tries;
                    self.counters.lost += 1;
                    events(DriverEvent::Lost { servo: i, id, tries: self.tries, error: &error });
                }
            }
        }
        self.write_torque(bus)
    }

    /// One cycle; returns the states to publish. `goal` is the newest goal sample, if any
    /// arrived; `deadline_ns` (CLOCK_MONOTONIC) is when the cycle's bus time ends.
    pub fn cycle<P: Port>(
        &mut self,
        bus: &mut ServoBus<P>,
        goal: Option<&ServoGoal>,
        deadline_ns: u64,
        events: &mut dyn FnMut(DriverEvent<'_>),
    ) -> [ServoState; SERVO_COUNT] {
        self.counters.cycles += 1;
        if let Some(goal) = goal {
            self.take_goal(goal, events);
        }
        let mut fresh = Fresh::default();
        let result = self
            .write_outputs(bus)
            .and_then(|()| self.read_readings(bus, deadline_ns, &mut fresh, events))
            .and_then(|()| self.probe_lost(bus, deadline_ns, &mut fresh, events))
            .and_then(|()| self.read_flags(bus, deadline_ns, &fresh));
        self.note_port(result, events);
        for i in 0..SERVO_COUNT {
            self.states[i].responding = u8::from(fresh.read & bit(i) != 0);
            self.publish_hardware_error(i, events);
        }
        self.states
    }

    fn take_goal(&mut self, goal: &ServoGoal, events: &mut dyn FnMut(DriverEvent<'_>)) {
        if goal.stamp_ns <= self.last_goal_stamp_ns {
            return;
        }
        self.last_goal_stamp_ns = goal.stamp_ns;
        if let Some(servo) = goal.goal.iter().position(|&g| g > POSITION_MAX) {
            self.counters.goals_rejected += 1;
            if !self.rejecting_goals {
                self.rejecting_goals = true;
                events(DriverEvent::GoalRejected { servo, goal: goal.goal[servo] });
            }
            return;
        }
        self.rejecting_goals = false;
        self.goals = Some(goal.goal);
        self.torque = goal.torque_enable.map(|t| t != 0);
        self.counters.goals_taken += 1;
    }

    /// Goals first, so that a servo whose torque comes on heads for the new goal.
    fn write_outputs<P: Port>(&mut self, bus: &mut ServoBus<P>) -> Result<(), BusError> {
        if let Some(goals) = self.goals {
            keep_line_failures(bus.sync_write_goals(&self.ids, &goals))?;
        }
        let stale = self.servos.iter().zip(self.torque).any(|(s, on)| s.torque_written != Some(on));
        if stale {
            self.write_torque(bus)?;
        }
        Ok(())
    }

    fn write_torque<P: Port>(&mut self, bus: &mut ServoBus<P>) -> Result<(), BusError> {
        keep_line_failures(bus.sync_write_torque(&self.ids, &self.torque))?;
        for (servo, on) in self.servos.iter_mut().zip(self.torque) {
            servo.torque_written = Some(on);
        }
        Ok(())
    }

    fn read_readings<P: Port>(
        &mut self,
        bus: &mut ServoBus<P>,
        deadline_ns: u64,
        fresh: &mut Fresh,
        events: &mut dyn FnMut(DriverEvent<'_>),
    ) -> Result<(), BusError> {
        let mut list = [0u8; SERVO_COUNT];
        let mut slots = [0usize; SERVO_COUNT];
        let mut len = 0;
        for (i, servo) in self.servos.iter().enumerate() {
            if servo.health == Health::Answering {
                list[len] = servo.id;
                slots[len] = i;
                len += 1;
            }
        }
        let list = list.get(..len).unwrap_or_default();
        let slots = slots.get(..len).unwrap_or_default();
        let states = &mut self.states;
        let mut refusals = [None::<StatusError>; SERVO_COUNT];
        // Not bound by the deadline: after a late wake-up an overrun of the cycle is better
        // than publishing every servo as not responding.
        let result = bus.sync_read(READING_ADDRESS, READING_LEN, list, u64::MAX, |slot, result, data| {
            let Some(&i) = slots.get(slot) else {
                return;
            };
            let answer = match result {
                Ok(answer) => answer,
                Err(error) => {
                    if let Some(refusal) = refusals.get_mut(i) {
                        *refusal = Some(error);
                    }
                    return;
                }
            };
            if let (Some(reading), Some(state)) = (ServoReading::from_params(data), states.get_mut(i)) {
                apply_reading(state, &reading);
                fresh.read |= bit(i);
                if answer.alert {
                    fresh.alerts |= bit(i);
                }
            }
        });
        match result {
            Ok(_) | Err(BusError::OutOfTime { .. }) => {}
            Err(e) => keep_line_failures(Err(e))?,
        }
        for &i in slots {
            if fresh.read & bit(i) != 0 {
                self.servos[i].misses = 0;
            }
        }
        // The servos after the first missing one first: see the module documentation.
        let missing = |k: &usize| fresh.read & bit(*k) == 0;
        let first = slots.iter().copied().find(|k| missing(k));
        let victims = slots.iter().copied().filter(|k| missing(k) && Some(*k) != first);
        let mut order = [usize::MAX; SERVO_COUNT];
        for (slot, i) in order.iter_mut().zip(victims.chain(first)) {
            *slot = i;
        }
        let budget = Budget::tries(self.tries).until(deadline_ns).late_ok();
        for i in order.into_iter().filter(|&i| i < SERVO_COUNT) {
            self.counters.fallback_reads += 1;
            let tried = self.read_one(bus, i, budget, fresh, events)?;
            if !tried && Some(i) == first {
                let id = self.ids[i];
                let op = Op::SyncRead { address: READING_ADDRESS, length: READING_LEN };
                let error = match refusals[i] {
                    Some(error) => BusError::Refused { id, op, error },
                    None => BusError::NoReply { id, op, timeout_ns: bus.timing().reply_timeout_ns, tries: 1 },
                };
                self.missed(i, error, fresh, events);
            }
        }
        Ok(())
    }

    /// One READ of the next lost servo that fits in the cycle, to notice it answering again.
    fn probe_lost<P: Port>(
        &mut self,
        bus: &mut ServoBus<P>,
        deadline_ns: u64,
        fresh: &mut Fresh,
        events: &mut dyn FnMut(DriverEvent<'_>),
    ) -> Result<(), BusError> {
        for k in 0..SERVO_COUNT {
            let i = (self.probe_next + k) % SERVO_COUNT;
            if self.servos[i].health != Health::Lost || fresh.lost_now & bit(i) != 0 {
                continue;
            }
            self.probe_next = (i + 1) % SERVO_COUNT;
            let budget = Budget::tries(1).until(deadline_ns);
            self.read_one(bus, i, budget, fresh, events)?;
            return Ok(());
        }
        Ok(())
    }

    /// A single READ of servo `i`'s reading; the servo's health follows the outcome. False when
    /// no try fitted in the cycle.
    fn read_one<P: Port>(
        &mut self,
        bus: &mut ServoBus<P>,
        i: usize,
        budget: Budget,
        fresh: &mut Fresh,
        events: &mut dyn FnMut(DriverEvent<'_>),
    ) -> Result<bool, BusError> {
        let id = self.ids[i];
        match bus.read_reading(id, budget) {
            Ok((reading, answer)) => {
                apply_reading(&mut self.states[i], &reading);
                fresh.read |= bit(i);
                if answer.alert {
                    fresh.alerts |= bit(i);
                }
                let servo = &mut self.servos[i];
                servo.misses = 0;
                if servo.health == Health::Lost {
                    servo.health = Health::Answering;
                    // A servo that was power-cycled comes back with torque off.
                    servo.torque_written = None;
                    fresh.back_now |= bit(i);
                    self.counters.back += 1;
                    events(DriverEvent::Back { servo: i, id });
                }
                Ok(true)
            }
            Err(e) if is_line_failure(&e) => Err(e),
            Err(BusError::OutOfTime { .. }) => {
                self.counters.skipped_reads += 1;
                Ok(false)
            }
            Err(error) => {
                self.missed(i, error, fresh, events);
                Ok(true)
            }
        }
    }

    /// Servo `i` failed `error` (a timeout counting each of its tries); lost once the misses
    /// in a row reach the tries allowed.
    fn missed(&mut self, i: usize, error: BusError, fresh: &mut Fresh, events: &mut dyn FnMut(DriverEvent<'_>)) {
        let tries = match error {
            BusError::NoReply { tries, .. } => tries,
            _ => 1,
        };
        let servo = &mut self.servos[i];
        servo.misses = servo.misses.saturating_add(tries);
        if servo.health == Health::Answering && servo.misses >= self.tries {
            servo.health = Health::Lost;
            fresh.lost_now |= bit(i);
            self.counters.lost += 1;
            let tries = servo.misses;
            // The tries may have been spread over cycles; say how many there were.
            let error = match error {
                BusError::NoReply { id, op, timeout_ns, .. } => BusError::NoReply { id, op, timeout_ns, tries },
                other => other,
            };
            events(DriverEvent::Lost { servo: i, id: self.ids[i], tries, error: &error });
        }
    }

    fn read_flags<P: Port>(&mut self, bus: &mut ServoBus<P>, deadline_ns: u64, fresh: &Fresh) -> Result<(), BusError> {
        if self.cycles_to_flags == 0 {
            self.flags_pending = ALL;
            self.cycles_to_flags = FLAGS_EVERY;
        }
        self.cycles_to_flags -= 1;
        self.flags_pending |= fresh.alerts | fresh.back_now;
        // An answer without the alert says the servo reports no hardware error (any more).
        self.alert_unread = (self.alert_unread & !fresh.read) | fresh.alerts;
        let want = self.flags_pending & fresh.read;
        if want == 0 {
            return Ok(());
        }
        let mut list = [0u8; SERVO_COUNT];
        let mut slots = [0usize; SERVO_COUNT];
        let mut len = 0;
        for i in (0..SERVO_COUNT).filter(|&i| want & bit(i) != 0) {
            list[len] = self.ids[i];
            slots[len] = i;
            len += 1;
        }
        let list = list.get(..len).unwrap_or_default();
        let slots = slots.get(..len).unwrap_or_default();
        let mut got = [None::<ServoFlags>; SERVO_COUNT];
        let result = bus.sync_read(FLAGS_ADDRESS, FLAGS_LEN, list, deadline_ns, |slot, result, data| {
            if let (Some(&i), Ok(_), Some(flags)) = (slots.get(slot), result, ServoFlags::from_params(data)) {
                if let Some(g) = got.get_mut(i) {
                    *g = Some(flags);
                }
            }
        });
        match result {
            Ok(_) | Err(BusError::OutOfTime { .. }) => {}
            Err(e) => keep_line_failures(Err(e))?,
        }
        for &i in slots {
            if got[i].is_none() {
                let budget = Budget::tries(1).until(deadline_ns).late_ok();
                match bus.read_flags(self.ids[i], budget) {
                    Ok(flags) => got[i] = Some(flags),
                    Err(e) if is_line_failure(&e) => return Err(e),
                    // Stays pending; the reading decides whether the servo is answering.
                    Err(_) => {}
                }
            }
        }
        for (i, flags) in got.iter().enumerate() {
            if let Some(flags) = flags {
                self.apply_flags(i, flags);
            }
        }
        Ok(())
    }

    fn apply_flags(&mut self, i: usize, flags: &ServoFlags) {
        self.flags_pending &= !bit(i);
        self.alert_unread &= !bit(i);
        self.states[i].moving = u8::from(flags.moving);
        self.servos[i].hardware_error = flags.hardware_error.0;
    }

    /// The hardware error status as read or, while an alert has not been read out,
    /// [`ALERT_DETAIL_UNKNOWN`].
    fn publish_hardware_error(&mut self, i: usize, events: &mut dyn FnMut(DriverEvent<'_>)) {
        let read = self.servos[i].hardware_error;
        let bits = if read == 0 && self.alert_unread & bit(i) != 0 { ALERT_DETAIL_UNKNOWN } else { read };
        let state = &mut self.states[i];
        if state.hardware_error != bits {
            state.hardware_error = bits;
            events(DriverEvent::HardwareError { servo: i, id: self.ids[i], bits });
        }
    }

    fn note_port(&mut self, result: Result<(), BusError>, events: &mut dyn FnMut(DriverEvent<'_>)) {
        match result {
            Ok(()) => {
                if !self.port_ok {
                    self.port_ok = true;
                    events(DriverEvent::PortBack);
                }
            }
            Err(error) => {
                self.counters.port_errors += 1;
                if self.port_ok {
                    self.port_ok = false;
                    events(DriverEvent::PortFailed { error: &error });
                }
            }
        }
    }
}

fn bit(i: usize) -> u8 {
    1 << i
}

fn apply_reading(state: &mut ServoState, reading: &ServoReading) {
    state.position = reading.position;
    state.speed = reading.speed;
    state.load = reading.load;
}

/// The line itself failed (as opposed to a servo not answering).
fn is_line_failure(e: &BusError) -> bool {
    matches!(e, BusError::Io { .. } | BusError::Encode { .. })
}

/// Passes line failures on; anything else about one exchange is not the cycle's failure.
fn keep_line_failures(result: Result<(), BusError>) -> Result<(), BusError> {
    match result {
        Err(e) if is_line_failure(&e) => Err(e),
        _ => Ok(()),
    }
}
