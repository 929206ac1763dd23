//! The lockstep runner: the flight core's `Pipeline::step` at the control rate against the
//! world, in simulated time. Motion capture arrives at its rate and latency, servo status and
//! RC at theirs; every sample is built by the same functions the drivers use.

use crate::world::{MocapFrame, Sticks, Truth, World, WorldSetup};
use quadpipe_shared::config::{Config, FailsafeConfig, WorldConfig};
use quadpipe_shared::devices::{self, BodyReading};
use quadpipe_shared::fault_samples::{self, BadTune};
use quadpipe_shared::msg::{
    Event, PidAxis, PoseSample, PwmCommand, RcSample, ServoGoal, ServoState, ServoStatus, TuneCommand, SERVO_COUNT,
};
use quadpipe_shared::record::CycleRecord;
use quadpipe_shared::{s_to_ns, Inputs, Outputs, Pipeline};

/// A sample read at one time and delivered later.
#[derive(Debug, Clone, Copy)]
struct Pending<T> {
    due_ns: u64,
    sample: T,
}

/// A fixed-rate reading schedule.
#[derive(Debug, Clone, Copy)]
struct Schedule {
    period_ns: u64,
    latency_ns: u64,
    next_ns: u64,
}

impl Schedule {
    fn new(rate_hz: f64, latency_s: f64, start_ns: u64) -> Self {
        Self { period_ns: s_to_ns(1.0 / rate_hz).max(1), latency_ns: s_to_ns(latency_s), next_ns: start_ns }
    }

    /// True (once) when a reading is due at `now`.
    fn due(&mut self, now: u64) -> bool {
        if now < self.next_ns {
            return false;
        }
        self.next_ns += self.period_ns;
        true
    }
}

/// The world, the flight core and the plumbing between them.
pub struct Lockstep {
    pub world: World,
    pub pipeline: Pipeline,
    mocap_ids: [u32; 3],
    rc_cfg: quadpipe_shared::config::RcConfig,
    /// The limits the flight core applies, which the injected samples must break.
    failsafe: FailsafeConfig,
    rc: Schedule,
    servo: Schedule,
    pending_rc: Option<Pending<RcSample>>,
    pending_servo: Option<Pending<ServoStatus>>,
    pose_seq: u64,
    rc_seq: u64,
    servo_seq: u64,
    sample_fault: Option<SampleFault>,
    /// Injected samples delivered to the flight core in the last step.
    pub injected_last_step: usize,
    fault_seq: u64,
    fault_started_ns: u64,
    last_real_pose: Option<PoseSample>,
    /// The samples delivered in the last step, if any (benchmarks replay them).
    pub last_inputs: Delivered,
    /// The last step's inputs and outputs, while recording.
    record: Option<Box<CycleRecord>>,
    steps: u64,
}

/// The samples one step delivered to the flight core.
#[derive(Debug, Clone, Copy, Default)]
pub struct Delivered {
    pub pose: Option<PoseSample>,
    pub rc: Option<RcSample>,
    pub servo: Option<ServoStatus>,
}

/// Sample faults injected between the world and the flight core: the lockstep stand-in for a
/// test publisher on the iceoryx2 services (`quadpipe-inject`). Bad samples go *beside* the
/// real ones, as a second publisher's would; `RcLoss` drops the real RC samples instead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SampleFault {
    /// A copy of each real pose with the quad position NaN.
    PoseNan,
    /// One real pose moved [`fault_samples::pose_jump_m`].
    PoseJump,
    /// A copy of each real pose stamped 1 s old.
    PoseStale,
    /// The last real pose again every cycle, same seq and stamp.
    PoseFrozen,
    /// Bad (NaN) poses at the live injector's flood rate, as many per step as it sends per
    /// millisecond.
    PoseFlood,
    /// A copy of each real RC sample with the mode switch flipped.
    RcGlitch,
    /// No RC samples.
    RcLoss,
    /// A copy of each real servo status with this servo's hardware error bit set.
    ServoError(usize),
    /// A NaN and an out-of-range tune command every 100 ms.
    TuneBad,
}

/// The live flood's samples per millisecond (each lockstep step is one cycle of the 1 kHz loop).
const FLOOD_PER_CYCLE: usize = (quadpipe_shared::fault_samples::FLOOD_RATE_HZ / 1000) as usize;

impl Lockstep {
    pub fn new(cfg: &Config, world_cfg: &WorldConfig, mission: Event, seed: u64) -> Self {
        let mocap_ids = devices::role_ids(&cfg.mocap);
        let world = World::new(&WorldSetup {
            world: world_cfg,
            arm: &cfg.arm,
            servo: &cfg.servo,
            rc: &cfg.rc,
            mocap_ids,
            mission,
            seed,
        });
        let start = world.now_ns();
        Self {
            world,
            pipeline: Pipeline::new(cfg),
            mocap_ids,
            rc_cfg: cfg.rc.clone(),
            failsafe: cfg.failsafe,
            rc: Schedule::new(world_cfg.rc_script.rate_hz, world_cfg.rc_script.latency_s, start),
            servo: Schedule::new(world_cfg.servo.status_rate_hz, world_cfg.servo.status_latency_s, start),
            pending_rc: None,
            pending_servo: None,
            pose_seq: 0,
            rc_seq: 0,
            servo_seq: 0,
            sample_fault: None,
            injected_last_step: 0,
            fault_seq: fault_samples::INJECTED_SEQ_FLOOR,
            fault_started_ns: 0,
            last_real_pose: None,
            last_inputs: Delivered::default(),
            record: None,
            steps: 0,
        }
    }

    /// From the next step on, keeps each step's inputs and outputs as a [`CycleRecord`]
    /// ([`Lockstep::last_record`]), numbered from the flight core's first step, as
    /// `quadpipe-control --record` publishes them.
    pub fn record_steps(&mut self) {
        self.record.get_or_insert_with(Box::default);
    }

    /// The last step's record, while recording.
    pub fn last_record(&self) -> Option<&CycleRecord> {
        self.record.as_deref()
    }

    pub fn now_ns(&self) -> u64 {
        self.world.now_ns()
    }

    /// Starts (or, with `None`, ends) a sample fault.
    pub fn set_sample_fault(&mut self, fault: Option<SampleFault>) {
        self.sample_fault = fault;
        self.fault_started_ns = self.world.now_ns();
    }

    pub fn sample_fault(&self) -> Option<SampleFault> {
        self.sample_fault
    }

    fn next_fault_seq(&mut self) -> u64 {
        self.fault_seq += 1;
        self.fault_seq
    }

    /// Advances one tick: physics, sensors, one control cycle, actuation. Returns the outputs.
    pub fn step(&mut self) -> &Outputs {
        self.world.tick();
        let now = self.world.now_ns();
        let fault = self.sample_fault;

        let mut poses = [PoseSample::default(); FLOOD_PER_CYCLE + 2];
        let mut n_poses = 0;
        if let Some(frame) = self.world.poll_mocap() {
            self.pose_seq += 1;
            poses[0] = pose_from_frame(&frame, now, self.pose_seq, self.mocap_ids);
            self.last_real_pose = Some(poses[0]);
            n_poses = 1;
        }
        let real_pose = n_poses > 0;
        n_poses += self.bad_poses(fault, now, real_pose, &mut poses[n_poses..]);

        if self.rc.due(now) {
            self.rc_seq += 1;
            let sample = devices::rc_sample(self.world.rc_channels(), 0, self.rc_seq, false, &self.rc_cfg);
            self.pending_rc = Some(Pending { due_ns: now + self.rc.latency_ns, sample });
        }
        let mut rc = [RcSample::default(); 2];
        let mut n_rc = 0usize;
        if let Some(p) = self.pending_rc.filter(|p| p.due_ns <= now) {
            self.pending_rc = None;
            if fault != Some(SampleFault::RcLoss) {
                rc[0] = RcSample { stamp_ns: now, ..p.sample };
                n_rc = 1;
                if fault == Some(SampleFault::RcGlitch) {
                    let mode = fault_samples::opposite_mode(rc[0].mode);
                    rc[1] = fault_samples::glitched_rc(&rc[0], mode, self.next_fault_seq(), now + 1);
                    n_rc = 2;
                }
            }
        }

        if self.servo.due(now) {
            let sample = self.read_servos();
            self.pending_servo = Some(Pending { due_ns: now + self.servo.latency_ns, sample });
        }
        let mut servo = [ServoStatus::default(); 2];
        let mut n_servo = 0usize;
        if let Some(p) = self.pending_servo.filter(|p| p.due_ns <= now) {
            self.pending_servo = None;
            self.servo_seq += 1;
            servo[0] = ServoStatus { stamp_ns: now, seq: self.servo_seq, ..p.sample };
            n_servo = 1;
            if let Some(SampleFault::ServoError(i)) = fault {
                servo[1] = fault_samples::servo_error_status(&servo[0], i, self.next_fault_seq(), now + 1);
                n_servo = 2;
            }
        }

        let mut tune = [TuneCommand::default(); 2];
        let mut n_tune = 0;
        if fault == Some(SampleFault::TuneBad) && (now - self.fault_started_ns) % 100_000_000 < self.world.tick_ns() {
            tune[0] = fault_samples::bad_tune_command(PidAxis::Pitch, BadTune::KpNan, self.next_fault_seq(), now);
            tune[1] = fault_samples::bad_tune_command(PidAxis::Pitch, BadTune::KpHuge, self.next_fault_seq(), now);
            n_tune = 2;
        }

        self.injected_last_step =
            (n_poses - usize::from(real_pose)) + n_rc.saturating_sub(1) + n_servo.saturating_sub(1) + n_tune;
        self.last_inputs = Delivered {
            pose: (n_poses > 0).then_some(poses[0]),
            rc: (n_rc > 0).then_some(rc[0]),
            servo: (n_servo > 0).then_some(servo[0]),
        };
        let inputs = Inputs {
            poses: &poses[..n_poses],
            rc: &rc[..n_rc],
            servo: &servo[..n_servo],
            tune: &tune[..n_tune],
            overflowed: 0,
        };
        let out = *self.pipeline.step(now, &inputs);
        if let Some(record) = self.record.as_deref_mut() {
            record.capture(now, &inputs, &out);
            (record.seq, record.stamp_ns) = (self.steps, now);
        }
        self.steps += 1;
        self.actuate(&out.pwm, &out.servo_goal);
        self.pipeline.outputs()
    }

    /// Writes the injected pose samples of this cycle into `out`; returns how many.
    fn bad_poses(&mut self, fault: Option<SampleFault>, now: u64, real_arrived: bool, out: &mut [PoseSample]) -> usize {
        let Some(real) = self.last_real_pose else { return 0 };
        match fault {
            Some(SampleFault::PoseNan) if real_arrived => {
                out[0] = fault_samples::nan_pose(&real, self.next_fault_seq(), now);
                1
            }
            Some(SampleFault::PoseJump) if real_arrived && now - self.fault_started_ns < 20_000_000 => {
                // A single jumped sample: the first real arrival after the fault starts.
                let seq = self.next_fault_seq();
                out[0] = fault_samples::jumped_pose(&real, &self.failsafe, seq, now + 1);
                self.sample_fault = None;
                1
            }
            Some(SampleFault::PoseStale) if real_arrived => {
                out[0] = fault_samples::stale_pose(&real, self.next_fault_seq(), now);
                1
            }
            Some(SampleFault::PoseFrozen) => {
                out[0] = fault_samples::frozen_pose(&real);
                1
            }
            Some(SampleFault::PoseFlood) => {
                for slot in out.iter_mut().take(FLOOD_PER_CYCLE) {
                    *slot = fault_samples::nan_pose(&real, self.next_fault_seq(), now);
                }
                FLOOD_PER_CYCLE.min(out.len())
            }
            _ => 0,
        }
    }

    fn read_servos(&mut self) -> ServoStatus {
        let mut status = ServoStatus::default();
        for i in 0..SERVO_COUNT {
            status.servos[i] = match self.world.read_servo(i) {
                Some(r) => ServoState {
                    position: r.position,
                    speed: r.speed,
                    load: r.load,
                    moving: r.moving as u8,
                    hardware_error: r.hardware_error,
                    responding: 1,
                    _pad: [0; 7],
                },
                None => ServoState::default(),
            };
        }
        status
    }

    fn actuate(&mut self, pwm: &PwmCommand, goal: &ServoGoal) {
        self.world.set_sticks(Sticks {
            thrust_us: pwm.thrust_us,
            roll_us: pwm.roll_us,
            pitch_us: pwm.pitch_us,
            yaw_us: pwm.yaw_us,
        });
        for i in 0..SERVO_COUNT {
            self.world.set_servo_torque(i, goal.torque_enable[i] != 0);
            self.world.set_servo_goal(i, goal.goal[i]);
        }
    }

    pub fn truth(&self) -> Truth {
        self.world.truth()
    }
}

/// A pose sample from a world mocap frame, through the driver's assembly function.
pub fn pose_from_frame(frame: &MocapFrame, stamp_ns: u64, seq: u64, ids: [u32; 3]) -> PoseSample {
    let readings = frame.bodies.map(|b| BodyReading {
        id: b.id,
        position_m: b.position_m,
        orientation_xyzw: b.orientation_xyzw,
        tracked: b.tracked,
        mean_error_m: b.mean_error_m,
    });
    devices::pose_sample(frame.frame_number, stamp_ns, seq, &readings, ids)
}
