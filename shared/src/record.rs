//! Flight recordings: what the control loop gave `Pipeline::step` each cycle and what it got
//! back, so that a live run replays bit for bit (SPEC §1).
//!
//! Control publishes one [`CycleRecord`] per cycle on `control/record` when asked to
//! (`quadpipe up --record FILE`); the recorder writes them to a file; [`Replay`] steps a fresh
//! `Pipeline` built from the same configuration through them and compares every output.
//! A replay starts from the first cycle, with a fresh pipeline, or from a [`Keyframe`] (the
//! pipeline's state, which control sends once a second while recording), and then needs every
//! record after it. Passing a keyframe, it checks the state too.

use crate::keyframe::{self, Keyframe, KeyframeError, KEYFRAME_BYTES};
use crate::msg::{PoseSample, PwmCommand, RcSample, ServoGoal, ServoStatus, Stamped, Telemetry, TuneCommand};
use crate::pipeline::{MAX_SAMPLES_PER_CYCLE, MAX_TUNES_PER_CYCLE};
use crate::{Config, Inputs, Outputs, Pipeline};
use iceoryx2::prelude::ZeroCopySend;

/// Samples of each input one record holds: all that the control loop passes `step` in one
/// cycle, so that a flood is recorded too. (A record of fewer, which a file written with other
/// limits may hold, says what it left out, and its cycle cannot be replayed.)
pub const RECORD_POSES: usize = MAX_SAMPLES_PER_CYCLE;
pub const RECORD_RC: usize = MAX_SAMPLES_PER_CYCLE;
pub const RECORD_SERVO: usize = MAX_SAMPLES_PER_CYCLE;
pub const RECORD_TUNE: usize = MAX_TUNES_PER_CYCLE;

/// `control/record`: one control cycle's inputs and outputs.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CycleRecord {
    /// When the record was sent.
    pub stamp_ns: u64,
    /// The cycle's index from control's first cycle (0).
    pub seq: u64,
    /// The time the cycle gave `Pipeline::step`.
    pub now_ns: u64,
    /// `Inputs::overflowed`.
    pub overflowed: u64,
    /// Samples passed to `step`: pose, rc, servo, tune.
    pub counts: [u32; 4],
    /// Of those, how many did not fit in this record (non-zero: the cycle cannot be replayed).
    pub left_out: [u32; 4],
    pub poses: [PoseSample; RECORD_POSES],
    pub rc: [RcSample; RECORD_RC],
    pub servo: [ServoStatus; RECORD_SERVO],
    pub tune: [TuneCommand; RECORD_TUNE],
    /// What `step` returned (its stamps hold the cycle time, not the send times).
    pub pwm: PwmCommand,
    pub servo_goal: ServoGoal,
    pub telemetry: Telemetry,
}

impl Stamped for CycleRecord {
    fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }
    fn seq(&self) -> u64 {
        self.seq
    }
}

fn keep<T: Copy>(from: &[T], into: &mut [T]) -> (u32, u32) {
    let kept = from.len().min(into.len());
    into[..kept].copy_from_slice(&from[..kept]);
    (kept as u32, (from.len() - kept) as u32)
}

impl CycleRecord {
    /// Fills in one cycle (not `stamp_ns` nor `seq`). Allocates nothing.
    pub fn capture(&mut self, now_ns: u64, inputs: &Inputs, outputs: &Outputs) {
        self.now_ns = now_ns;
        self.overflowed = inputs.overflowed;
        let kept = [
            keep(inputs.poses, &mut self.poses),
            keep(inputs.rc, &mut self.rc),
            keep(inputs.servo, &mut self.servo),
            keep(inputs.tune, &mut self.tune),
        ];
        self.counts = kept.map(|(k, left)| k + left);
        self.left_out = kept.map(|(_, left)| left);
        self.pwm = outputs.pwm;
        self.servo_goal = outputs.servo_goal;
        self.telemetry = outputs.telemetry;
    }

    /// The inputs of the cycle, or `None` when the record does not hold them all (or says it
    /// holds more than it can: a damaged file).
    pub fn inputs(&self) -> Option<Inputs<'_>> {
        if self.left_out != [0; 4] {
            return None;
        }
        let n = self.counts.map(|c| c as usize);
        Some(Inputs {
            poses: self.poses.get(..n[0])?,
            rc: self.rc.get(..n[1])?,
            servo: self.servo.get(..n[2])?,
            tune: self.tune.get(..n[3])?,
            overflowed: self.overflowed,
        })
    }

    pub fn outputs(&self) -> Outputs {
        Outputs { pwm: self.pwm, servo_goal: self.servo_goal, telemetry: self.telemetry }
    }
}

/// Where a replay stopped agreeing with the recording.
#[derive(Debug, Clone, PartialEq)]
pub enum Divergence {
    /// A record is missing (lost by a recorder that fell behind, or cut off): the pipeline's
    /// state after it is unknown.
    Gap { expected_seq: u64, got_seq: u64 },
    /// A record of a cycle already replayed (out of order, or twice): not a file a recorder
    /// writes.
    OutOfOrder { expected_seq: u64, got_seq: u64 },
    /// The cycle took more samples than its record holds.
    NotRecorded { seq: u64, left_out: [u32; 4] },
    /// `step` returned different outputs; `outputs` names which (pwm, servo_goal, telemetry).
    Outputs { seq: u64, outputs: Vec<&'static str>, recorded: Box<Outputs>, replayed: Box<Outputs> },
    /// The outputs agreed, but the state after cycle `seq` is not the keyframe's.
    State { seq: u64 },
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Divergence::OutOfOrder { expected_seq, got_seq } => {
                write!(f, "the record of cycle {got_seq} comes again after cycle {}", expected_seq.saturating_sub(1))
            }
            Divergence::Gap { expected_seq, got_seq } => {
                write!(f, "record of cycle {expected_seq} is missing (the next one is cycle {got_seq})")
            }
            Divergence::NotRecorded { seq, left_out } => write!(
                f,
                "cycle {seq} took more samples than a record holds (left out: pose {}, rc {}, servo {}, tune {})",
                left_out[0], left_out[1], left_out[2], left_out[3]
            ),
            Divergence::Outputs { seq, outputs, .. } => {
                let verb = if outputs.len() == 1 { "differs" } else { "differ" };
                write!(f, "cycle {seq}: {} {verb} from the recording", outputs.join(", "))
            }
            Divergence::State { seq } => write!(
                f,
                "after cycle {seq} the flight core's state differs from the recorded keyframe (the outputs agreed)"
            ),
        }
    }
}

/// Steps a pipeline through a recording, record by record: a fresh one from cycle 0, or one
/// read from a keyframe from the cycle after it.
pub struct Replay {
    pipeline: Pipeline,
    next_seq: u64,
    replayed: u64,
    keyframes_checked: u64,
    /// Where the keyframe's encoding of the replayed state goes (8 KiB: kept off the stack).
    scratch: Box<[u8; KEYFRAME_BYTES]>,
}

impl Replay {
    pub fn new(cfg: &Config) -> Self {
        Self::starting(Pipeline::new(cfg), 0)
    }

    /// Starts from the state `keyframe` holds: the first record replayed is cycle `keyframe.seq + 1`.
    /// `cfg` is the configuration the recording says control had; the keyframe must be of a
    /// core built from it (the state it holds is what the replay goes on with).
    pub fn from_keyframe(keyframe: &Keyframe, cfg: &Config) -> Result<Self, KeyframeError> {
        let pipeline = keyframe.pipeline()?;
        keyframe::check_core_config(keyframe, cfg)?;
        Ok(Self::starting(pipeline, keyframe.seq.saturating_add(1)))
    }

    fn starting(pipeline: Pipeline, next_seq: u64) -> Self {
        Self { pipeline, next_seq, replayed: 0, keyframes_checked: 0, scratch: Box::new([0; KEYFRAME_BYTES]) }
    }

    /// Records replayed and found identical so far.
    pub fn cycles(&self) -> u64 {
        self.replayed
    }

    /// The cycle the next record must be.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Keyframes found identical to the replayed state.
    pub fn keyframes_checked(&self) -> u64 {
        self.keyframes_checked
    }

    /// Compares the replayed state with a keyframe of the cycle just replayed. `Ok(false)`: it
    /// was not checked (it is of another cycle, from another build, whose encoding differs, or
    /// damaged since it was taken: [`Keyframe::verify`]).
    pub fn check_keyframe(&mut self, keyframe: &Keyframe) -> Result<bool, Divergence> {
        if self.replayed == 0 || keyframe.seq.checked_add(1) != Some(self.next_seq) || keyframe.verify().is_err() {
            return Ok(false);
        }
        let same = keyframe::encode(&self.pipeline, &mut self.scratch[..])
            .is_ok_and(|n| self.scratch[..n] == *keyframe.state_bytes());
        if !same {
            return Err(Divergence::State { seq: keyframe.seq });
        }
        self.keyframes_checked += 1;
        Ok(true)
    }

    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }

    /// Replays the next record; after a divergence the replay cannot go on.
    pub fn step(&mut self, record: &CycleRecord) -> Result<(), Divergence> {
        if record.seq != self.next_seq {
            let (expected_seq, got_seq) = (self.next_seq, record.seq);
            return Err(if got_seq < expected_seq {
                Divergence::OutOfOrder { expected_seq, got_seq }
            } else {
                Divergence::Gap { expected_seq, got_seq }
            });
        }
        let inputs = record.inputs().ok_or(Divergence::NotRecorded { seq: record.seq, left_out: record.left_out })?;
        let replayed = *self.pipeline.step(record.now_ns, &inputs);
        let recorded = record.outputs();
        let differ = differing_outputs(&recorded, &replayed);
        if !differ.is_empty() {
            return Err(Divergence::Outputs {
                seq: record.seq,
                outputs: differ,
                recorded: Box::new(recorded),
                replayed: Box::new(replayed),
            });
        }
        self.next_seq = self.next_seq.saturating_add(1);
        self.replayed += 1;
        Ok(())
    }
}

/// Outputs whose bytes differ (bit for bit: a NaN equals the same NaN, 0.0 differs from −0.0).
fn differing_outputs(a: &Outputs, b: &Outputs) -> Vec<&'static str> {
    use bytemuck::bytes_of;
    let mut differ = Vec::new();
    if bytes_of(&a.pwm) != bytes_of(&b.pwm) {
        differ.push("pwm");
    }
    if bytes_of(&a.servo_goal) != bytes_of(&b.servo_goal) {
        differ.push("servo_goal");
    }
    if bytes_of(&a.telemetry) != bytes_of(&b.telemetry) {
        differ.push("telemetry");
    }
    differ
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Body, RcMode};

    fn config() -> Config {
        Config::load_default().expect("the standard config loads")
    }

    fn pose(seq: u64, now: u64) -> PoseSample {
        let mut p = PoseSample { stamp_ns: now, seq, frame_number: seq, ..Default::default() };
        for b in Body::ALL {
            let body = p.body_mut(b);
            body.id = b as u32 + 1;
            body.tracking_valid = 1;
            body.orientation_xyzw = [0.0, 0.0, 0.0, 1.0];
        }
        p.body_mut(Body::Quad).position_m = [0.0, 0.0, 1.0 + seq as f64 * 1e-3];
        p.body_mut(Body::Pickup).position_m = [1.0, 0.0, 0.2];
        p.body_mut(Body::Dropoff).position_m = [-1.0, 0.0, 0.2];
        p
    }

    fn rc(seq: u64, now: u64) -> RcSample {
        let mut r = RcSample { stamp_ns: now, seq, channels_us: [1500; 8], ..Default::default() };
        r.mode = RcMode::Auto as u8;
        r
    }

    /// Flies `cycles` cycles of 1 ms with a pose every 8th and RC every 20th, recording each.
    fn fly(cfg: &Config, cycles: u64) -> Vec<CycleRecord> {
        let mut pipeline = Pipeline::new(cfg);
        let mut records = Vec::new();
        for i in 0..cycles {
            let now = 1_000_000_000 + i * 1_000_000;
            let poses: Vec<_> = (i % 8 == 0).then(|| pose(i / 8, now - 200_000)).into_iter().collect();
            let rcs: Vec<_> = (i % 20 == 0).then(|| rc(i / 20, now - 300_000)).into_iter().collect();
            let inputs = Inputs { poses: &poses, rc: &rcs, ..Default::default() };
            let out = *pipeline.step(now, &inputs);
            let mut rec = CycleRecord { seq: i, ..Default::default() };
            rec.capture(now, &inputs, &out);
            records.push(rec);
        }
        records
    }

    #[test]
    fn a_recorded_flight_replays_identically() {
        let cfg = config();
        let records = fly(&cfg, 2000);
        let mut replay = Replay::new(&cfg);
        for r in &records {
            replay.step(r).unwrap();
        }
        assert_eq!(replay.cycles(), 2000);
        // The flight did something worth replaying: it accepted poses and RC.
        assert!(replay.pipeline().accepted()[0] > 200 && replay.pipeline().accepted()[1] > 50);
    }

    /// [`fly`], with the pipeline's keyframe after every cycle `k` with `(k + 1) % every == 0`.
    fn fly_with_keyframes(cfg: &Config, cycles: u64, every: u64) -> (Vec<CycleRecord>, Vec<Keyframe>) {
        let mut pipeline = Pipeline::new(cfg);
        let (mut records, mut keyframes) = (Vec::new(), Vec::new());
        let empty = Keyframe::of_core_built_from(cfg);
        for (i, rec) in fly(cfg, cycles).into_iter().enumerate() {
            let inputs = rec.inputs().expect("whole");
            pipeline.step(rec.now_ns, &inputs);
            if (i as u64 + 1) % every == 0 {
                let mut k = *empty;
                k.capture(i as u64, &pipeline).expect("the state fits a keyframe");
                keyframes.push(k);
            }
            records.push(rec);
        }
        (records, keyframes)
    }

    #[test]
    fn a_replay_from_a_keyframe_goes_on_bit_for_bit_and_checks_the_next_keyframe() {
        let cfg = config();
        let (records, keyframes) = fly_with_keyframes(&cfg, 3000, 1000);
        assert_eq!(keyframes.len(), 3);
        let mut replay = Replay::from_keyframe(&keyframes[0], &cfg).unwrap();
        assert_eq!(replay.next_seq(), 1000);
        for r in &records[1000..2000] {
            replay.step(r).unwrap();
        }
        assert_eq!(replay.check_keyframe(&keyframes[1]), Ok(true));
        // A keyframe of another cycle is not checked.
        assert_eq!(replay.check_keyframe(&keyframes[0]), Ok(false));
        assert_eq!((replay.cycles(), replay.keyframes_checked()), (1000, 1));
        // It needs the record after the keyframe.
        let mut replay = Replay::from_keyframe(&keyframes[1], &cfg).unwrap();
        assert_eq!(replay.step(&records[2001]), Err(Divergence::Gap { expected_seq: 2000, got_seq: 2001 }));
    }

    #[test]
    fn a_replay_from_a_keyframe_needs_the_configuration_its_core_was_built_from() {
        let cfg = config();
        let (_, keyframes) = fly_with_keyframes(&cfg, 1000, 1000);
        let mut other = config();
        other.profile.pid.thrust.kp *= 1.5;
        match Replay::from_keyframe(&keyframes[0], &other) {
            Err(KeyframeError::OtherConfig { keyframe, given }) => {
                assert_eq!((keyframe, given), (keyframe::core_config_hash(&cfg), keyframe::core_config_hash(&other)))
            }
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("started from a keyframe of another configuration"),
        }
        // What the core does not read is not the core's configuration.
        let mut moved = config();
        moved.system.mocap.listen = "127.0.0.1:9".into();
        assert!(Replay::from_keyframe(&keyframes[0], &moved).is_ok());
    }

    #[test]
    fn a_replay_from_cycle_0_checks_every_keyframe_it_passes_and_finds_a_changed_state() {
        let cfg = config();
        let (records, mut keyframes) = fly_with_keyframes(&cfg, 2000, 500);
        let mut replay = Replay::new(&cfg);
        let mut k = keyframes.iter();
        for r in &records {
            replay.step(r).unwrap();
            if let Some(next) = k.as_slice().first().filter(|k| k.seq == r.seq) {
                assert_eq!(replay.check_keyframe(next), Ok(true), "after cycle {}", r.seq);
                k.next();
            }
        }
        assert_eq!(replay.keyframes_checked(), 4);

        // One bit of state changed, which no output shows yet, with its checksum (control's state
        // differed, not the file): the keyframe check finds it.
        let mut replay = Replay::new(&cfg);
        records[..500].iter().for_each(|r| replay.step(r).unwrap());
        let changed = &mut keyframes[0];
        let last = changed.len as usize - 1;
        changed.state[last] ^= 1;
        assert_eq!(replay.check_keyframe(changed), Ok(false), "damaged since it was taken: not checked");
        changed.checksum = changed.content_checksum();
        assert_eq!(replay.check_keyframe(changed), Err(Divergence::State { seq: 499 }));
    }

    #[test]
    fn a_changed_input_shows_as_the_first_cycle_whose_outputs_differ() {
        let cfg = config();
        let mut records = fly(&cfg, 400);
        records[160].poses[0].bodies[0].position_m[2] += 0.05;
        let mut replay = Replay::new(&cfg);
        let err = records.iter().try_for_each(|r| replay.step(r)).unwrap_err();
        match err {
            Divergence::Outputs { seq, outputs, .. } => {
                assert_eq!(seq, 160);
                assert!(outputs.contains(&"telemetry"), "{outputs:?}");
            }
            other => panic!("expected differing outputs, got {other:?}"),
        }
        assert_eq!(replay.cycles(), 160);
    }

    #[test]
    fn a_missing_record_or_one_that_left_samples_out_stops_the_replay() {
        let cfg = config();
        let mut records = fly(&cfg, 50);
        let mut replay = Replay::new(&cfg);
        records.remove(10);
        let err = records.iter().try_for_each(|r| replay.step(r)).unwrap_err();
        assert_eq!(err, Divergence::Gap { expected_seq: 10, got_seq: 11 });

        let mut records = fly(&cfg, 50);
        records[5].left_out[0] = 1;
        let mut replay = Replay::new(&cfg);
        let err = records.iter().try_for_each(|r| replay.step(r)).unwrap_err();
        assert!(matches!(err, Divergence::NotRecorded { seq: 5, .. }), "{err:?}");
    }

    #[test]
    fn a_record_keeps_what_fits_and_counts_the_rest() {
        let poses: Vec<_> = (0..RECORD_POSES as u64 + 3).map(|i| pose(i, 1000 + i)).collect();
        let inputs = Inputs { poses: &poses, ..Default::default() };
        let mut rec = CycleRecord::default();
        rec.capture(5, &inputs, &Outputs::default());
        assert_eq!(rec.counts, [RECORD_POSES as u32 + 3, 0, 0, 0]);
        assert_eq!(rec.left_out, [3, 0, 0, 0]);
        assert!(rec.inputs().is_none());
        // A damaged count never reads past the arrays.
        let mut damaged = CycleRecord { counts: [u32::MAX, 0, 0, 0], ..Default::default() };
        assert!(damaged.inputs().is_none());
        damaged.counts = [2, 0, 0, 0];
        assert_eq!(damaged.inputs().map(|i| i.poses.len()), Some(2));
    }
}
