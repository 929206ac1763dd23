//! `quadpipe faults campaign` (issue 6): every fault that exists at the flight-core level,
//! injected into the lockstep simulation during each mission phase, for many seeds. Per fault:
//! how often it was detected, how long after its threshold, what the vehicle did, flyaways,
//! whether the mission still completed, and blocks lost.
//!
//! Faults below the flight core (garbage on the servo bus, a driver or control process
//! dying) are proven on the real processes by the integration tests instead.

use crate::lockstep::{Lockstep, SampleFault};
use crate::monte_carlo::trial_seed;
use crate::trial::{run_trial_with, Intervention, TrialSpec};
use nalgebra::Vector3;
use quadpipe_shared::config::{Config, WorldConfig};
use quadpipe_shared::failsafe::{FailsafeState, FaultBit};
use quadpipe_shared::fault_samples::is_injected_seq;
use quadpipe_shared::fsm::{ArmState, QuadState};
use quadpipe_shared::kinematics::ServoMap;
use quadpipe_shared::msg::{Event, Rejection, Telemetry, GRIPPER};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{json, Value};
use std::sync::atomic::{AtomicBool, Ordering};

/// A fault the campaign can inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fault {
    Sample(SampleFault),
    MocapDropout,
    MocapUntracked,
    ServoUnplug,
    BlockSlip,
}

/// One row of the campaign: a fault, how long it lasts, and what detecting it means.
#[derive(Debug, Clone, Copy)]
pub struct Case {
    pub name: &'static str,
    pub fault: Fault,
    pub duration_s: f64,
    /// A transient fault (the mission must still complete afterwards).
    pub transient: bool,
}

pub const CASES: [Case; 15] = [
    Case { name: "pose-nan", fault: Fault::Sample(SampleFault::PoseNan), duration_s: 0.3, transient: true },
    Case { name: "pose-jump", fault: Fault::Sample(SampleFault::PoseJump), duration_s: 0.02, transient: true },
    Case { name: "pose-stale", fault: Fault::Sample(SampleFault::PoseStale), duration_s: 0.3, transient: true },
    Case { name: "pose-frozen", fault: Fault::Sample(SampleFault::PoseFrozen), duration_s: 0.3, transient: true },
    Case { name: "pose-flood", fault: Fault::Sample(SampleFault::PoseFlood), duration_s: 0.3, transient: true },
    Case { name: "rc-glitch", fault: Fault::Sample(SampleFault::RcGlitch), duration_s: 0.5, transient: true },
    Case { name: "rc-loss", fault: Fault::Sample(SampleFault::RcLoss), duration_s: 0.5, transient: true },
    Case { name: "rc-loss-long", fault: Fault::Sample(SampleFault::RcLoss), duration_s: 4.0, transient: false },
    Case { name: "servo-error", fault: Fault::Sample(SampleFault::ServoError(1)), duration_s: 0.3, transient: true },
    Case { name: "tune-bad", fault: Fault::Sample(SampleFault::TuneBad), duration_s: 0.5, transient: true },
    Case { name: "mocap-dropout", fault: Fault::MocapDropout, duration_s: 0.5, transient: true },
    Case { name: "mocap-dropout-long", fault: Fault::MocapDropout, duration_s: 3.0, transient: false },
    Case { name: "mocap-untracked", fault: Fault::MocapUntracked, duration_s: 0.3, transient: true },
    Case { name: "servo-unplug", fault: Fault::ServoUnplug, duration_s: 0.3, transient: true },
    Case { name: "block-slip", fault: Fault::BlockSlip, duration_s: 0.0, transient: true },
];

/// When in a mission the fault is injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Hover,
    Transit,
    Carrying,
    OverBucket,
}

impl Phase {
    pub const ALL: [Phase; 4] = [Phase::Hover, Phase::Transit, Phase::Carrying, Phase::OverBucket];

    fn mission(self) -> Event {
        match self {
            Phase::Hover => Event::Hover,
            Phase::Transit => Event::Transit,
            Phase::Carrying | Phase::OverBucket => Event::PickPlace,
        }
    }

    fn duration_s(self) -> f64 {
        match self {
            Phase::Hover => 20.0,
            Phase::Transit => 40.0,
            Phase::Carrying | Phase::OverBucket => 120.0,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Phase::Hover => "hover",
            Phase::Transit => "transit",
            Phase::Carrying => "carrying",
            Phase::OverBucket => "over_bucket",
        }
    }
}

/// What one injection did.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub fault: &'static str,
    pub phase: Phase,
    pub seed: u64,
    pub injected: bool,
    pub detected: bool,
    /// Detection time minus the fault's threshold instant, in control cycles.
    pub latency_cycles: Option<f64>,
    pub reaction: String,
    pub flyaway: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flyaway_reason: Option<&'static str>,
    pub completed: bool,
    pub blocks_lost: u32,
}

/// Injects one fault at the start of one phase and watches what the flight core makes of it.
struct Injector {
    case: Case,
    phase: Phase,
    rc_period_ns: u64,
    pose_timeout_ns: u64,
    rc_timeout_ns: u64,
    servo_map: ServoMap,
    gripper_close_deg: f64,
    reached_tolerance_deg: f64,
    mission_start: Option<u64>,
    phase_entered: Option<u64>,
    injected_at: Option<u64>,
    ended: bool,
    /// When the fault's threshold was crossed (the earliest the core could know).
    threshold_at: Option<u64>,
    detected_at: Option<u64>,
    last_real_pose_ns: u64,
    last_rc_ns: u64,
    rejected_before: [u64; quadpipe_shared::msg::REJECTION_COUNT],
    reactions: std::collections::BTreeSet<&'static str>,
    blocks_lost_before: u32,
    blocks_lost_window: u32,
    hold: Option<Vector3<f64>>,
    last_5s_max_error: f64,
    end_ns: u64,
}

impl Injector {
    fn new(cfg: &Config, case: Case, phase: Phase, rc_period_ns: u64, end_ns: u64) -> Self {
        Self {
            case,
            phase,
            rc_period_ns,
            pose_timeout_ns: quadpipe_shared::s_to_ns(cfg.failsafe.pose_timeout_s),
            rc_timeout_ns: quadpipe_shared::s_to_ns(cfg.failsafe.rc_timeout_s),
            servo_map: ServoMap::from_config(&cfg.servo),
            gripper_close_deg: cfg.servo.gripper_close_deg,
            reached_tolerance_deg: cfg.profile.gripper.reached_tolerance_deg,
            mission_start: None,
            phase_entered: None,
            injected_at: None,
            ended: false,
            threshold_at: None,
            detected_at: None,
            last_real_pose_ns: 0,
            last_rc_ns: 0,
            rejected_before: [0; quadpipe_shared::msg::REJECTION_COUNT],
            reactions: Default::default(),
            blocks_lost_before: 0,
            blocks_lost_window: 0,
            hold: None,
            last_5s_max_error: 0.0,
            end_ns,
        }
    }

    /// More than a second after the fault ended: later reactions are the mission's own.
    fn ended_long_ago(&self, now: u64) -> bool {
        self.injected_at.is_some_and(|at| now > at + quadpipe_shared::s_to_ns(self.case.duration_s) + 1_000_000_000)
    }

    fn due(&self, now: u64) -> bool {
        let delay = match self.phase {
            Phase::Hover => 5_000_000_000,
            Phase::Transit => 500_000_000,
            Phase::Carrying => 300_000_000,
            Phase::OverBucket => 0,
        };
        let since = if self.phase == Phase::Hover { self.mission_start } else { self.phase_entered };
        since.is_some_and(|t| now >= t + delay)
    }

    fn set_fault(&self, sim: &mut Lockstep, on: bool) {
        let faults = sim.world.faults_mut();
        match self.case.fault {
            Fault::Sample(f) => sim.set_sample_fault(on.then_some(f)),
            Fault::MocapDropout => faults.mocap_dropout = on,
            Fault::MocapUntracked => faults.mocap_untracked = on,
            Fault::ServoUnplug => faults.unplug_only(on.then_some(1)),
            Fault::BlockSlip => faults.block_slip = on,
        }
    }

    /// Released blocks that did not land in the bucket (a slipped block falls and counts here).
    fn blocks_lost(sim: &Lockstep) -> u32 {
        sim.world.stats().drops_missed
    }

    fn detected_now(&self, tel: &Telemetry) -> bool {
        let rejected = |r: Rejection| tel.rejected[r as usize] > self.rejected_before[r as usize];
        let bit = |b: FaultBit| tel.faults & b.mask() != 0;
        let failsafe = FailsafeState::from_u8(tel.failsafe).unwrap_or_default();
        match self.case.fault {
            Fault::Sample(SampleFault::PoseNan | SampleFault::PoseFlood) => rejected(Rejection::PoseNotFinite),
            Fault::Sample(SampleFault::PoseJump) => rejected(Rejection::PoseJump),
            Fault::Sample(SampleFault::PoseStale) => rejected(Rejection::PoseStale),
            Fault::Sample(SampleFault::PoseFrozen) => rejected(Rejection::PoseFrozen),
            Fault::Sample(SampleFault::RcGlitch) => rejected(Rejection::RcModeFlicker),
            Fault::Sample(SampleFault::RcLoss) => bit(FaultBit::RcMissing),
            Fault::Sample(SampleFault::ServoError(_)) => bit(FaultBit::ServoHardwareError),
            Fault::Sample(SampleFault::TuneBad) => rejected(Rejection::TuneInvalid),
            Fault::MocapDropout | Fault::MocapUntracked => failsafe.is_position_lost(),
            Fault::ServoUnplug => bit(FaultBit::ServoNotResponding),
            Fault::BlockSlip => tel.arm_state != ArmState::PickSuccess as u8,
        }
    }

    /// The threshold instant: the earliest the flight core could know of the fault.
    fn note_threshold(&mut self, sim: &Lockstep, now: u64) {
        if self.threshold_at.is_some() || self.injected_at.is_none() {
            return;
        }
        let delivered = sim.last_inputs;
        let t = match self.case.fault {
            Fault::Sample(SampleFault::RcLoss) => Some(self.last_rc_ns + self.rc_timeout_ns).filter(|t| now >= *t),
            Fault::MocapDropout => Some(self.last_real_pose_ns + self.pose_timeout_ns).filter(|t| now >= *t),
            Fault::MocapUntracked => delivered.pose.filter(|p| !p.bodies[0].is_tracked()).map(|_| now),
            Fault::ServoUnplug => delivered.servo.filter(|s| s.servos.iter().any(|v| v.responding == 0)).map(|_| now),
            // A flicker is one once the switch is back: the real sample one RC period later.
            Fault::Sample(SampleFault::RcGlitch) => (sim.injected_last_step > 0).then_some(now + self.rc_period_ns),
            // Physically knowable once the jaws, no longer held apart, reach their commanded angle.
            Fault::BlockSlip => delivered.servo.and_then(|s| {
                let angle = self.servo_map.checked_angle_rad(GRIPPER, s.servos[GRIPPER].position)?.to_degrees();
                ((self.gripper_close_deg - angle).abs() < self.reached_tolerance_deg).then_some(now)
            }),
            Fault::Sample(_) => (sim.injected_last_step > 0).then_some(now),
        };
        self.threshold_at = t;
    }
}

impl Intervention for Injector {
    fn before_step(&mut self, sim: &mut Lockstep) {
        let now = sim.now_ns();
        if self.injected_at.is_none() && self.due(now) {
            self.injected_at = Some(now);
            self.rejected_before = *sim.pipeline.rejected();
            self.blocks_lost_before = Self::blocks_lost(sim);
            self.set_fault(sim, true);
        }
        if let Some(at) = self.injected_at {
            let end = at + quadpipe_shared::s_to_ns(self.case.duration_s);
            // The fault lasts at least the step it was injected in (a one-shot slip included).
            if !self.ended && now >= end && now > at {
                self.ended = true;
                self.set_fault(sim, false);
            }
            if now < end + 3_000_000_000 {
                self.blocks_lost_window = Self::blocks_lost(sim).saturating_sub(self.blocks_lost_before);
            }
        }
    }

    fn after_step(&mut self, sim: &Lockstep, tel: &Telemetry) {
        let now = sim.now_ns();
        let state = QuadState::from_u8(tel.quad_state).unwrap_or_default();
        if self.mission_start.is_none() && state != QuadState::Idle {
            self.mission_start = Some(now);
            self.hold = Some(Vector3::from(tel.setpoint_m));
        }
        let phase_state = match self.phase {
            Phase::Hover => QuadState::Hover,
            Phase::Transit => QuadState::Transit,
            Phase::Carrying => QuadState::MoveWithBlock,
            Phase::OverBucket => QuadState::DropOffBlock,
        };
        if self.phase_entered.is_none() && state == phase_state {
            self.phase_entered = Some(now);
        }
        if let Some(p) = sim.last_inputs.pose {
            if !is_injected_seq(p.seq) && self.injected_at.is_none_or(|_| p.bodies[0].is_tracked()) {
                self.last_real_pose_ns = now;
            }
        }
        if sim.last_inputs.rc.is_some() && self.injected_at.is_none() {
            self.last_rc_ns = now;
        }
        self.note_threshold(sim, now);
        if self.injected_at.is_some() && self.detected_at.is_none() && self.detected_now(tel) {
            self.detected_at = Some(now);
        }
        if self.injected_at.is_some() {
            let failsafe = FailsafeState::from_u8(tel.failsafe).unwrap_or_default();
            if failsafe != FailsafeState::Nominal {
                self.reactions.insert(failsafe.name());
            }
            let arm_fault = matches!(
                self.case.fault,
                Fault::Sample(SampleFault::ServoError(_)) | Fault::ServoUnplug | Fault::BlockSlip
            );
            if arm_fault && tel.arm_state == ArmState::Reset as u8 && !self.ended_long_ago(now) {
                self.reactions.insert("arm reset");
            }
        }
        if let (Some(hold), true) = (self.hold, now + 5_000_000_000 >= self.end_ns) {
            let truth = sim.truth();
            self.last_5s_max_error = self.last_5s_max_error.max((truth.position_m - hold).norm());
        }
    }
}

fn run_case(cfg: &Config, world: &WorldConfig, case: Case, phase: Phase, seed: u64) -> Outcome {
    let spec = TrialSpec { mission: phase.mission(), seed, duration_s: phase.duration_s() };
    let end_ns = crate::world::START_NS + quadpipe_shared::s_to_ns(spec.duration_s);
    let period_ns = cfg.period_ns();
    let rc_period_ns = quadpipe_shared::s_to_ns(1.0 / world.rc_script.rate_hz);
    let mut injector = Injector::new(cfg, case, phase, rc_period_ns, end_ns);
    let report = run_trial_with(cfg, world, &spec, &mut injector);
    let completed = match phase {
        Phase::Hover => injector.last_5s_max_error < 0.1 && !report.flyaway,
        _ => report.success,
    };
    let latency = match (injector.detected_at, injector.threshold_at) {
        (Some(d), Some(t)) => Some((d as f64 - t as f64) / period_ns as f64),
        (Some(_), None) => Some(0.0),
        _ => None,
    };
    let mut reaction: Vec<&str> = injector.reactions.iter().copied().collect();
    if reaction.is_empty() && injector.detected_at.is_some() {
        reaction.push(match case.fault {
            Fault::Sample(SampleFault::RcGlitch) => "flicker ignored (debounce)",
            Fault::Sample(SampleFault::TuneBad) => "command rejected",
            _ => "samples dropped",
        });
    }
    Outcome {
        fault: case.name,
        phase,
        seed,
        injected: injector.injected_at.is_some(),
        detected: injector.detected_at.is_some(),
        latency_cycles: latency,
        reaction: reaction.join(", "),
        flyaway: report.flyaway,
        flyaway_reason: report.flyaway_reason,
        completed,
        blocks_lost: injector.blocks_lost_window,
    }
}

/// Whether a case means anything in a phase (a block can only slip while one is carried).
fn applies(case: &Case, phase: Phase) -> bool {
    !(case.fault == Fault::BlockSlip && matches!(phase, Phase::Hover | Phase::Transit))
}

/// One case in one phase with one seed (for tools and tests).
pub fn run_one(cfg: &Config, world: &WorldConfig, case: &Case, phase: Phase, seed: u64) -> Outcome {
    run_case(cfg, world, *case, phase, seed)
}

/// Every case × phase × seed, in parallel on the current rayon pool. Once `stop` is set
/// (Ctrl-C) no trial starts, those under way finish, and the outcomes are of the trials flown.
pub fn run(
    cfg: &Config,
    world: &WorldConfig,
    (seeds, seed): (usize, u64),
    stop: &AtomicBool,
    on_done: &(dyn Fn() + Sync),
) -> Vec<Outcome> {
    let jobs: Vec<(Case, Phase, u64)> = CASES
        .iter()
        .flat_map(|c| Phase::ALL.iter().filter(|p| applies(c, **p)).map(move |p| (*c, *p)))
        .flat_map(|(c, p)| (0..seeds).map(move |i| (c, p, trial_seed(seed, i))))
        .collect();
    jobs.into_par_iter()
        .filter_map(|(c, p, s)| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            let o = run_case(cfg, world, c, p, s);
            on_done();
            Some(o)
        })
        .collect()
}

/// Number of trials `run` will fly.
pub fn job_count(seeds: usize) -> usize {
    CASES.iter().map(|c| Phase::ALL.iter().filter(|p| applies(c, **p)).count()).sum::<usize>() * seeds
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted.get(i).copied()
}

/// One row per fault, and the per-phase detail.
pub fn summary(outcomes: &[Outcome], seeds: usize, seed: u64, wall_seconds: f64) -> Value {
    let mut rows = Vec::new();
    for case in CASES {
        let mine: Vec<&Outcome> = outcomes.iter().filter(|o| o.fault == case.name).collect();
        let injected = mine.iter().filter(|o| o.injected).count();
        let detected = mine.iter().filter(|o| o.injected && o.detected).count();
        let mut latencies: Vec<f64> = mine.iter().filter_map(|o| o.latency_cycles).collect();
        latencies.sort_by(|a, b| a.total_cmp(b));
        let mut reactions: Vec<String> = mine.iter().map(|o| o.reaction.clone()).filter(|r| !r.is_empty()).collect();
        reactions.sort();
        reactions.dedup();
        let completed = mine.iter().filter(|o| o.injected && o.completed).count();
        // Null where nothing was injected (a campaign stopped early): not measured is not 0.
        let frac = |n: usize| (injected > 0).then(|| n as f64 / injected as f64);
        let by_phase: serde_json::Map<String, Value> = Phase::ALL
            .iter()
            .filter(|p| applies(&case, **p))
            .map(|p| {
                let ph: Vec<&&Outcome> = mine.iter().filter(|o| o.phase == *p).collect();
                let n = ph.len() as f64;
                (
                    p.name().to_string(),
                    json!({
                        "completed": (!ph.is_empty()).then(|| ph.iter().filter(|o| o.completed).count() as f64 / n),
                        "flyaways": ph.iter().filter(|o| o.flyaway).count(),
                    }),
                )
            })
            .collect();
        rows.push(json!({
            "by_phase": by_phase,
            "fault": case.name,
            "transient": case.transient,
            "duration_s": case.duration_s,
            "injected": injected,
            "detected": frac(detected),
            "latency_cycles_p50": percentile(&latencies, 0.5),
            "latency_cycles_max": latencies.last(),
            "reaction": reactions,
            "flyaways": mine.iter().filter(|o| o.flyaway).count(),
            "completed": frac(completed),
            "blocks_lost": mine.iter().map(|o| o.blocks_lost as u64).sum::<u64>(),
        }));
    }
    json!({
        "seeds": seeds,
        "seed": seed,
        "trials": outcomes.len(),
        "flyaways": outcomes.iter().filter(|o| o.flyaway).count(),
        "wall_seconds": wall_seconds,
        "faults": rows,
    })
}
