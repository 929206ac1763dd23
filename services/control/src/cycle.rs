//! One control cycle: drain every input (never block), run `Pipeline::step`, publish PWM,
//! servo goals, telemetry and an answer to each tune command, and time each stage. Nothing
//! here allocates.

use crate::latency::{Stage, StageHistograms};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use quadpipe_shared::config::Config;
use quadpipe_shared::ipc::{self, Bus, IpcError, Loan, NewestReceived, SeqTracker, Svc};
use quadpipe_shared::msg::{
    PidAxis, PidGains, PoseSample, PwmCommand, RcSample, ServoGoal, ServoStatus, Telemetry, TuneAnswer, TuneCommand,
    TuneResult,
};
use quadpipe_shared::pipeline::{MAX_SAMPLES_PER_CYCLE, MAX_TUNES_PER_CYCLE};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::{Inputs, Outputs, Pipeline};

/// Samples drained per input per drain at most: a whole subscriber buffer, so that a drain
/// always empties it (the cycle keeps the newest `MAX_SAMPLES_PER_CYCLE` of all its drains; the
/// rest count as overflow).
const DRAIN_LIMIT: usize = 256;
/// Time a warm-up stage must have left before the deadline to start: a stage took up to
/// ~10 µs here (p99 of draining the inputs, of loaning the outputs, of the rehearsal step,
/// each on cold caches, timed in an instrumented 20 s `bench loop` on 2026-12-16), so one
/// started later would run into the deadline and make the cycle late by its own work.
const WARM_UP_STAGE_RESERVE_NS: u64 = 10_000;
/// A warm-up stage (a few µs of work) that took longer than this stalled.
pub const WARM_UP_STALL_NS: u64 = 100_000;

/// The time a warm-up stage must have left before the deadline to start: half the rehearsal's
/// lead at most, so that a short lead still rehearses; the whole reserve without a rehearsal.
fn warm_up_reserve_ns(rehearse_lead_ns: u64) -> u64 {
    match rehearse_lead_ns / 2 {
        0 => WARM_UP_STAGE_RESERVE_NS,
        half_lead => WARM_UP_STAGE_RESERVE_NS.min(half_lead),
    }
}

pub struct Ports {
    pose: Subscriber<Svc, PoseSample, ()>,
    rc: Subscriber<Svc, RcSample, ()>,
    servo: Subscriber<Svc, ServoStatus, ()>,
    tune: Subscriber<Svc, TuneCommand, ()>,
    pwm: Publisher<Svc, PwmCommand, ()>,
    goal: Publisher<Svc, ServoGoal, ()>,
    telemetry: Publisher<Svc, Telemetry, ()>,
    tune_result: Publisher<Svc, TuneAnswer, ()>,
}

impl Ports {
    /// Takes in subscribers that joined since the last send now, ahead of the deadline, rather
    /// than inside the first send of the cycle.
    fn refresh_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.pwm.update_connections();
        let _ = self.goal.update_connections();
        let _ = self.telemetry.update_connections();
        let _ = self.tune_result.update_connections();
    }

    pub fn open(bus: &Bus) -> Result<Self, IpcError> {
        Ok(Self {
            pose: bus.subscriber(&ipc::POSE)?,
            rc: bus.subscriber(&ipc::RC)?,
            servo: bus.subscriber(&ipc::SERVO_STATUS)?,
            tune: bus.subscriber(&ipc::TUNE)?,
            pwm: bus.publisher(&ipc::PWM)?,
            goal: bus.publisher(&ipc::SERVO_GOAL)?,
            telemetry: bus.publisher(&ipc::TELEMETRY)?,
            tune_result: bus.publisher(&ipc::TUNE_RESULT)?,
        })
    }
}

/// Per-input accounting, in the order pose, rc, servo, tune.
#[derive(Debug, Clone, Copy, Default)]
pub struct Traffic {
    pub inputs: [SeqTracker; 4],
    /// Samples published: pwm, servo_goal, telemetry.
    pub published: [u64; 3],
    /// Answers to tune commands, one per command taken, each published on
    /// `control/tune_result` (one that fails counts in `publish_errors` too); those dropped as
    /// overflow are answered as such.
    pub tune_answers: u64,
    /// Tune commands dropped as overflow beyond what a cycle can answer as dropped
    /// ([`DROPPED_TUNES_ANSWERED`]): left without an answer.
    pub tune_unanswered: u64,
    pub publish_errors: u64,
}

pub const INPUT_NAMES: [&str; 4] = [ipc::POSE.name, ipc::RC.name, ipc::SERVO_STATUS.name, ipc::TUNE.name];
pub const OUTPUT_NAMES: [&str; 3] = [ipc::PWM.name, ipc::SERVO_GOAL.name, ipc::TELEMETRY.name];

pub struct ControlLoop {
    ports: Ports,
    pub pipeline: Pipeline,
    pub stages: StageHistograms,
    pub traffic: Traffic,
    pub cycles: u64,
    /// Cycles where any stage missed its deadline.
    pub cycles_missed: u64,
    /// Accepted poses that arrived in the same cycle as a newer one (a stalled publisher's
    /// backlog): the estimators take them all, but the cycle's PWM comes from the newest, so
    /// only it is counted by `pose_age` and `end_to_end`.
    pub poses_superseded: u64,
    poses_accepted_before: u64,
    /// Warm-ups run (a cycle whose timer woke too late for one skips it).
    pub warm_ups: u64,
    /// Warm-up stages not started because too little time was left (an interruption).
    pub warm_up_stages_cut: u64,
    /// Warm-up stages that took over `WARM_UP_STALL_NS`: [drain, loans, rehearsal, second round].
    pub warm_up_stalls: [u64; 4],
    warm_up_reserve_ns: u64,
    /// When the warm-up's second round runs: this long before the deadline.
    rehearse_lead_ns: u64,
    inputs: InputBuffers,
    /// Output samples loaned ahead of the deadline (shared memory already touched).
    loans: Loans,
    last_source_stamp: u64,
    /// The stamp of the pose the last cycle used first, if it used a new one.
    pub new_pose_stamp: Option<u64>,
    /// A scratch copy the cache warm-up steps, so the real state is untouched.
    rehearsal: Box<Pipeline>,
    /// The newest sample of each input so far, for the rehearsal.
    last: LastSamples,
    /// Sub-stages of `cycle`, for diagnosis: draining the inputs, and publishing the outputs.
    pub drain_hist: hdrhistogram::Histogram<u64>,
    pub publish_hist: hdrhistogram::Histogram<u64>,
    /// Each cycle's inputs and outputs published for a recorder, when asked to.
    pub recording: Option<crate::recording::Recording>,
}

impl ControlLoop {
    /// Cycles that ran without a warm-up.
    pub fn warm_ups_skipped(&self) -> u64 {
        self.cycles.saturating_sub(self.warm_ups)
    }

    /// `warm_up_stalls` by stage name, with the threshold.
    pub fn warm_up_stalls_json(&self) -> serde_json::Value {
        let [drain, loans, rehearsal, second_round] = self.warm_up_stalls;
        serde_json::json!({
            "over_ns": WARM_UP_STALL_NS,
            "drain": drain,
            "loans": loans,
            "rehearsal": rehearsal,
            "second_round": second_round,
        })
    }

    pub fn new(cfg: &Config, ports: Ports) -> Self {
        let rehearse_lead_ns = quadpipe_shared::s_to_ns(cfg.control_loop.rehearse_us * 1e-6);
        Self {
            ports,
            pipeline: Pipeline::new(cfg),
            stages: StageHistograms::new(&cfg.control_loop.deadlines),
            traffic: Traffic::default(),
            cycles: 0,
            cycles_missed: 0,
            poses_superseded: 0,
            poses_accepted_before: 0,
            warm_ups: 0,
            warm_up_stages_cut: 0,
            warm_up_stalls: [0; 4],
            warm_up_reserve_ns: warm_up_reserve_ns(rehearse_lead_ns),
            rehearse_lead_ns,
            inputs: InputBuffers::default(),
            loans: Loans::default(),
            last_source_stamp: 0,
            new_pose_stamp: None,
            rehearsal: Box::new(Pipeline::new(cfg)),
            last: LastSamples::default(),
            drain_hist: crate::latency::new_histogram(),
            publish_hist: crate::latency::new_histogram(),
            recording: None,
        }
    }

    /// Work done ahead of the deadline, while waiting for it, in two rounds. At `warm_up_us`
    /// before it, the first touch of what the cycle will touch: take the samples that have
    /// arrived so far, loan and prewrite the output samples, and run a step of a scratch copy of
    /// the flight core (no inputs, no effect). Then, at `rehearse_us` before it (spinning until
    /// then), touch it all again but the loans (held): drain, prewrite, refresh the connections,
    /// rehearse. A 1 ms sleep leaves the cycle's code and data cold (several microseconds per
    /// step here), and on this VM a stage of the first touch now and then stalls for over
    /// 100 µs, far more often per second of work than a spin is interrupted so
    /// (`warm_up_stalls`). Made early, that stall is absorbed by the lead; the second round
    /// stalls less, and refills the caches that the host's short interruptions of the spin
    /// polluted.
    /// Each stage starts only while enough time is left before `deadline_ns` (the rest is cut,
    /// and the cycle does it itself): an interruption during the warm-up must not make the
    /// cycle late by the remaining warm-up.
    pub fn warm_up(&mut self, deadline_ns: u64) {
        const STAGES: u64 = 4;
        self.warm_ups += 1;
        for stage in 0..STAGES {
            if stage == 3 {
                if self.rehearse_lead_ns == 0 {
                    return;
                }
                let rehearse_at = deadline_ns.saturating_sub(self.rehearse_lead_ns);
                while monotonic_ns() < rehearse_at {
                    std::hint::spin_loop();
                }
            }
            let start = monotonic_ns();
            if start.saturating_add(self.warm_up_reserve_ns) > deadline_ns {
                self.warm_up_stages_cut += STAGES - stage;
                return;
            }
            match stage {
                0 => self.drain_inputs(),
                1 => {
                    self.loans.take(&self.ports);
                    self.loans.prewrite(self.pipeline.outputs());
                    self.ports.refresh_connections();
                }
                2 => self.rehearse(deadline_ns),
                _ => {
                    self.drain_inputs();
                    self.loans.prewrite(self.pipeline.outputs());
                    self.ports.refresh_connections();
                    self.rehearse(deadline_ns);
                }
            }
            if monotonic_ns().saturating_sub(start) > WARM_UP_STALL_NS {
                self.warm_up_stalls[stage as usize] += 1;
            }
        }
    }

    fn rehearse(&mut self, now_ns: u64) {
        self.rehearsal.as_mut().clone_from(&self.pipeline);
        // Rehearse with the last cycle's samples, re-stamped, so the heavy paths (a new pose, the
        // arm's inverse kinematics) run too.
        let r = &self.last;
        let (pose, rc, servo) =
            (r.pose.map(|p| restamp(p, now_ns)), r.rc.map(|x| restamp(x, now_ns)), r.servo.map(|x| restamp(x, now_ns)));
        let inputs =
            Inputs { poses: pose.as_slice(), rc: rc.as_slice(), servo: servo.as_slice(), tune: &[], overflowed: 0 };
        std::hint::black_box(self.rehearsal.step(now_ns, &inputs));
    }

    fn drain_inputs(&mut self) {
        let (t, b, p) = (&mut self.traffic, &mut self.inputs, &self.ports);
        ipc::drain_tracked(&p.pose, &mut b.poses, DRAIN_LIMIT, &mut t.inputs[0], |_| {});
        ipc::drain_tracked(&p.rc, &mut b.rc, DRAIN_LIMIT, &mut t.inputs[1], |_| {});
        ipc::drain_tracked(&p.servo, &mut b.servo, DRAIN_LIMIT, &mut t.inputs[2], |_| {});
        // Every tune command gets an answer: those the cycle has no room for, as dropped.
        let dropped = &mut b.dropped_tunes;
        ipc::drain_tracked(&p.tune, &mut b.tune, DRAIN_LIMIT, &mut t.inputs[3], |command| dropped.push(command));
    }

    /// Runs one cycle that was scheduled to start at `scheduled_ns` and woke at `wake_ns`.
    pub fn run_cycle(&mut self, scheduled_ns: u64, wake_ns: u64) {
        let drain_start = monotonic_ns();
        self.drain_inputs();
        let b = &mut self.inputs;
        // Several publishers' samples come off the bus in no particular order: check them in
        // stamp order, as they were taken; tunes too, as the last applied wins (by `seq` within
        // a stamp).
        b.poses.sort_by_key(|p| p.stamp_ns);
        b.rc.sort_by_key(|r| r.stamp_ns);
        b.servo.sort_by_key(|s| s.stamp_ns);
        b.tune.sort_by_key(|t| (t.stamp_ns, t.seq));
        let inputs = b.as_inputs();

        self.last.remember(&inputs);
        let compute_start = monotonic_ns();
        self.drain_hist.saturating_record((compute_start - drain_start).max(1));
        let mut out = *self.pipeline.step(wake_ns, &inputs);
        let compute_end = monotonic_ns();

        self.loans.take(&self.ports);
        out.pwm.stamp_ns = monotonic_ns();
        let pwm_ok = send(self.loans.pwm.take(), &out.pwm);
        let pwm_sent = monotonic_ns();
        out.servo_goal.stamp_ns = pwm_sent;
        let goal_ok = send(self.loans.goal.take(), &out.servo_goal);
        out.telemetry.stamp_ns = monotonic_ns();
        let telemetry_ok = send(self.loans.telemetry.take(), &out.telemetry);
        let cycle_end = monotonic_ns();
        self.publish_hist.saturating_record((cycle_end - compute_end).max(1));
        // After the flight outputs, which must not wait for them.
        self.publish_tune_answers();

        let t = &mut self.traffic;
        for (i, ok) in [pwm_ok, goal_ok, telemetry_ok].into_iter().enumerate() {
            if ok {
                t.published[i] += 1;
            } else {
                t.publish_errors += 1;
            }
        }
        self.cycles += 1;
        let s = &mut self.stages;
        let mut missed = s.record(Stage::WakeLateness, wake_ns.saturating_sub(scheduled_ns));
        missed |= s.record(Stage::Compute, compute_end - compute_start);
        missed |= s.record(Stage::Cycle, cycle_end - wake_ns);
        let source = out.pwm.source_stamp_ns;
        self.new_pose_stamp = None;
        if source != 0 && source != self.last_source_stamp {
            self.last_source_stamp = source;
            self.new_pose_stamp = Some(source);
            missed |= s.record(Stage::PoseAge, wake_ns.saturating_sub(source));
            missed |= s.record(Stage::EndToEnd, pwm_sent.saturating_sub(source));
        }
        let poses_accepted = self.pipeline.accepted()[0];
        self.poses_superseded += poses_accepted.saturating_sub(self.poses_accepted_before).saturating_sub(1);
        self.poses_accepted_before = poses_accepted;
        if missed {
            self.cycles_missed += 1;
        }
        if let Some(recording) = self.recording.as_mut() {
            recording.publish(self.cycles - 1, wake_ns, &self.inputs.as_inputs(), &self.pipeline);
        }
        self.inputs.clear();
    }
}

impl ControlLoop {
    fn publish_tune_answers(&mut self) {
        let t = &mut self.traffic;
        let gains = &self.pipeline.outputs().telemetry.gains;
        let dropped = &mut self.inputs.dropped_tunes;
        let answers = self.pipeline.tune_answers().as_slice().iter().copied();
        for answer in answers.chain(dropped.as_slice().iter().map(|c| dropped_answer(c, gains))) {
            t.tune_answers += 1;
            let answer = TuneAnswer { stamp_ns: monotonic_ns(), seq: t.tune_answers, ..answer };
            if ipc::publish(&self.ports.tune_result, &answer).is_err() {
                t.publish_errors += 1;
            }
        }
        t.tune_unanswered += dropped.unanswered;
        dropped.clear();
    }
}

/// The answer to a tune command dropped as overflow: not looked at, the axis's gains unchanged.
fn dropped_answer(command: &TuneCommand, gains: &[PidGains; 4]) -> TuneAnswer {
    let in_force = PidAxis::from_u8(command.axis).map_or_else(PidGains::default, |axis| gains[axis as usize]);
    TuneAnswer {
        request_id: command.request_id,
        axis: command.axis,
        result: TuneResult::DroppedOverflow as u8,
        gains: in_force,
        ..TuneAnswer::default()
    }
}

/// Most tune commands answered as dropped in one cycle: what every publisher's whole queue
/// holds (a publisher cannot have more waiting), twice over for the warm-up's drains.
pub const DROPPED_TUNES_ANSWERED: usize = 2 * ipc::TUNE.buffer * ipc::TUNE.max_publishers;

/// The tune commands of a cycle dropped as overflow, to be answered after its outputs.
struct DroppedTunes {
    commands: [TuneCommand; DROPPED_TUNES_ANSWERED],
    len: usize,
    /// Dropped beyond `commands`' room.
    unanswered: u64,
}

impl Default for DroppedTunes {
    fn default() -> Self {
        Self { commands: [TuneCommand::default(); DROPPED_TUNES_ANSWERED], len: 0, unanswered: 0 }
    }
}

impl DroppedTunes {
    fn push(&mut self, command: TuneCommand) {
        match self.commands.get_mut(self.len) {
            Some(slot) => {
                *slot = command;
                self.len += 1;
            }
            None => self.unanswered += 1,
        }
    }

    fn as_slice(&self) -> &[TuneCommand] {
        &self.commands[..self.len]
    }

    fn clear(&mut self) {
        self.len = 0;
        self.unanswered = 0;
    }
}

/// The samples drained so far this cycle, the newest of each input.
#[derive(Default)]
struct InputBuffers {
    poses: NewestReceived<PoseSample, MAX_SAMPLES_PER_CYCLE>,
    rc: NewestReceived<RcSample, MAX_SAMPLES_PER_CYCLE>,
    servo: NewestReceived<ServoStatus, MAX_SAMPLES_PER_CYCLE>,
    tune: NewestReceived<TuneCommand, MAX_TUNES_PER_CYCLE>,
    dropped_tunes: DroppedTunes,
}

impl InputBuffers {
    /// What `step` is given: the samples kept, in the order they are in (sorted by the cycle).
    fn as_inputs(&self) -> Inputs<'_> {
        Inputs {
            poses: self.poses.as_slice(),
            rc: self.rc.as_slice(),
            servo: self.servo.as_slice(),
            tune: self.tune.as_slice(),
            overflowed: self.poses.evicted() + self.rc.evicted() + self.servo.evicted() + self.tune.evicted(),
        }
    }

    fn clear(&mut self) {
        self.poses.clear();
        self.rc.clear();
        self.servo.clear();
        self.tune.clear();
    }
}

/// One loaned sample per output, taken ahead of the deadline.
#[derive(Default)]
struct Loans {
    pwm: Option<Loan<PwmCommand>>,
    goal: Option<Loan<ServoGoal>>,
    telemetry: Option<Loan<Telemetry>>,
}

impl Loans {
    /// Writes the last outputs into the loans, so that their shared-memory lines are already
    /// ours when the cycle writes the new ones (with the connection refresh: the first send's
    /// median went from 1.6–2.1 µs to 1.6–1.9 µs in three pairs of 12 s `up` runs).
    fn prewrite(&mut self, out: &Outputs) {
        if let Some(l) = self.pwm.as_mut() {
            l.payload_mut().write(out.pwm);
        }
        if let Some(l) = self.goal.as_mut() {
            l.payload_mut().write(out.servo_goal);
        }
        if let Some(l) = self.telemetry.as_mut() {
            l.payload_mut().write(out.telemetry);
        }
    }

    /// Loans whatever output is not loaned yet (a failed loan is retried at the deadline).
    fn take(&mut self, ports: &Ports) {
        if self.pwm.is_none() {
            self.pwm = ports.pwm.loan_uninit().ok();
        }
        if self.goal.is_none() {
            self.goal = ports.goal.loan_uninit().ok();
        }
        if self.telemetry.is_none() {
            self.telemetry = ports.telemetry.loan_uninit().ok();
        }
    }
}

/// Writes `value` into the loaned sample in place and sends it.
fn send<T: core::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend>(loan: Option<Loan<T>>, value: &T) -> bool {
    match loan {
        Some(sample) => sample.write_payload(*value).send().is_ok(),
        None => false,
    }
}

/// The newest sample of each input seen.
#[derive(Debug, Clone, Copy, Default)]
struct LastSamples {
    pose: Option<PoseSample>,
    rc: Option<RcSample>,
    servo: Option<ServoStatus>,
}

impl LastSamples {
    fn remember(&mut self, inputs: &Inputs) {
        if let Some(p) = inputs.poses.last() {
            self.pose = Some(*p);
        }
        if let Some(r) = inputs.rc.last() {
            self.rc = Some(*r);
        }
        if let Some(s) = inputs.servo.last() {
            self.servo = Some(*s);
        }
    }
}

/// A copy of a sample as if it had just been published (for the rehearsal only).
fn restamp<T: Copy + Restamp>(mut sample: T, now_ns: u64) -> T {
    sample.restamp(now_ns);
    sample
}

trait Restamp {
    fn restamp(&mut self, now_ns: u64);
}

macro_rules! restamp_impl {
    ($($t:ty),*) => {$(
        impl Restamp for $t {
            fn restamp(&mut self, now_ns: u64) {
                self.stamp_ns = now_ns;
                self.seq = self.seq.wrapping_add(1);
            }
        }
    )*};
}
restamp_impl!(PoseSample, RcSample, ServoStatus);

#[cfg(test)]
mod tests {
    use super::*;

    /// A control loop on a private instance, with a feeder node beside it; removes the instance
    /// after `test`, failed or not.
    fn with_control_loop(tag: &str, test: impl FnOnce(&mut ControlLoop, &Bus)) {
        let instance = format!("t{}{tag}", std::process::id() % 100_000);
        // Dropped last: after the nodes, also when `test` panics.
        let _residue = ipc::InstanceResidue(instance.clone());
        let bus = Bus::open(&instance, "control-under-test").unwrap();
        let mut control = ControlLoop::new(&Config::load_default().unwrap(), Ports::open(&bus).unwrap());
        let feed = Bus::open(&instance, "feeder").unwrap();
        test(&mut control, &feed);
    }

    #[test]
    fn a_flood_taken_by_an_early_drain_leaves_room_for_the_newest_samples_of_the_later_ones() {
        with_control_loop("cyflood", |control, feed| {
            let pose = feed.publisher(&ipc::POSE).unwrap();
            let now = monotonic_ns();
            let publish = |seq: u64| {
                ipc::publish(&pose, &PoseSample { stamp_ns: now - 1_000_000 + seq, seq, ..PoseSample::default() })
                    .unwrap()
            };
            for seq in 1..=40 {
                publish(seq);
            }
            control.drain_inputs(); // as the warm-up does
            publish(41);
            control.run_cycle(now, now);
            assert_eq!(control.last.pose.map(|p| p.seq), Some(41), "the cycle's newest pose");
            assert_eq!(control.traffic.inputs[0].overflowed, 41 - MAX_SAMPLES_PER_CYCLE as u64);
        });
    }

    #[test]
    fn tunes_apply_in_stamp_order_whatever_order_they_arrived_in() {
        with_control_loop("cytune", |control, feed| {
            let tune = feed.publisher(&ipc::TUNE).unwrap();
            let now = monotonic_ns();
            for (stamp_ns, request_id) in [(now - 1_000, 2), (now - 2_000, 1)] {
                ipc::publish(&tune, &TuneCommand { stamp_ns, seq: request_id, request_id, ..TuneCommand::default() })
                    .unwrap();
            }
            control.run_cycle(now, now);
            assert_eq!(control.pipeline.outputs().telemetry.tune_request_id, 2, "the newer tune applied last");
        });
    }

    #[test]
    fn every_tune_command_of_a_cycle_gets_its_own_answer() {
        use quadpipe_shared::msg::{PidAxis, TuneResult};
        with_control_loop("cyanswer", |control, feed| {
            let answers = feed.subscriber(&ipc::TUNE_RESULT).unwrap();
            let tune = feed.publisher(&ipc::TUNE).unwrap();
            let now = monotonic_ns();
            let pitch = TuneCommand {
                stamp_ns: now - 2_000,
                seq: 1,
                request_id: 11,
                axis: PidAxis::Pitch as u8,
                fields: TuneCommand::KP,
                kp: 600.0,
                ..TuneCommand::default()
            };
            let roll = TuneCommand {
                stamp_ns: now - 1_000,
                seq: 2,
                request_id: 12,
                axis: PidAxis::Roll as u8,
                kp: 1e9,
                ..pitch
            };
            for command in [pitch, roll] {
                ipc::publish(&tune, &command).unwrap();
            }
            control.run_cycle(now, now);
            let mut got = [TuneAnswer::default(); 4];
            let (n, _) = ipc::drain(&answers, &mut got, 16);
            let got: Vec<(u64, Option<TuneResult>, u8, f64)> =
                got[..n].iter().map(|a| (a.request_id, TuneResult::from_u8(a.result), a.axis, a.gains.kp)).collect();
            let roll_kp = control.pipeline.outputs().telemetry.gains[PidAxis::Roll as usize].kp;
            assert_eq!(
                got,
                [
                    (11, Some(TuneResult::Applied), PidAxis::Pitch as u8, 600.0),
                    (12, Some(TuneResult::RejectedOutOfBounds), PidAxis::Roll as u8, roll_kp)
                ]
            );
            assert_eq!(control.traffic.tune_answers, 2);
            assert_eq!(control.pipeline.outputs().telemetry.tune_request_id, 12, "telemetry keeps the last");
        });
    }

    #[test]
    fn tune_commands_beyond_a_cycles_room_are_answered_as_dropped_in_the_same_cycle() {
        with_control_loop("cyroom", |control, feed| {
            let answers = feed.subscriber(&ipc::TUNE_RESULT).unwrap();
            // A flood fills its publisher's whole queue; a tuner beside it sends four.
            let (flood, tuner) = (feed.publisher(&ipc::TUNE).unwrap(), feed.publisher(&ipc::TUNE).unwrap());
            let now = monotonic_ns();
            let sent = ipc::TUNE.buffer as u64 + 4;
            for request_id in 1..=sent {
                let from_flood = request_id <= ipc::TUNE.buffer as u64;
                let seq = if from_flood { request_id } else { request_id - ipc::TUNE.buffer as u64 };
                let command =
                    TuneCommand { stamp_ns: now - 10_000 + request_id, seq, request_id, ..TuneCommand::default() };
                ipc::publish(if from_flood { &flood } else { &tuner }, &command).unwrap();
            }
            control.run_cycle(now, now);
            let mut got = [TuneAnswer::default(); 32];
            let (n, _) = ipc::drain(&answers, &mut got, 32);
            let mut answered: Vec<u64> = got[..n].iter().map(|a| a.request_id).collect();
            answered.sort_unstable();
            assert_eq!(answered, (1..=sent).collect::<Vec<_>>(), "each command answered once, in its cycle");
            let dropped = |a: &&TuneAnswer| a.result == TuneResult::DroppedOverflow as u8;
            let mut dropped_ids: Vec<u64> = got[..n].iter().filter(dropped).map(|a| a.request_id).collect();
            dropped_ids.sort_unstable();
            let dropped_count = sent - MAX_TUNES_PER_CYCLE as u64;
            assert_eq!(dropped_ids, (1..=dropped_count).collect::<Vec<_>>(), "the oldest taken are dropped");
            assert_eq!(control.traffic.inputs[3].overflowed, dropped_count);
            assert_eq!(control.traffic.tune_unanswered, 0);
            assert_eq!(control.pipeline.outputs().telemetry.tune_request_id, sent, "the newest applies last");
        });
    }

    #[test]
    fn without_a_rehearsal_a_warm_up_stage_keeps_its_whole_reserve() {
        assert_eq!(warm_up_reserve_ns(0), WARM_UP_STAGE_RESERVE_NS);
        assert_eq!(warm_up_reserve_ns(30_000), WARM_UP_STAGE_RESERVE_NS);
        assert_eq!(warm_up_reserve_ns(8_000), 4_000);
    }
}
