//! One lockstep trial of a mission and what it measured (issue 3's per-mission metrics).

use crate::lockstep::Lockstep;
use crate::world::Truth;
use nalgebra::Vector3;
use quadpipe_shared::config::{Config, WorldConfig};
use quadpipe_shared::failsafe::Geofence;
use quadpipe_shared::fsm::QuadState;
use quadpipe_shared::msg::{Event, RcMode, Telemetry};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};

/// HOVER is measured over this long after settling.
pub const HOVER_WINDOW_S: f64 = 30.0;
pub const HOVER_SETTLE_S: f64 = 5.0;
/// A hover trial fails when, after settling, the quad strays further than this from its hold
/// point.
pub const HOVER_MAX_ERROR_M: f64 = 0.1;
/// TRANSIT succeeds after this many legs.
pub const TRANSIT_LEGS: u32 = 3;
/// Distance from the target that counts as settled (issue 3).
pub const SETTLED_M: f64 = 0.05;
/// PICK_PLACE and CHASE succeed with this many blocks delivered.
pub const BLOCKS_FOR_SUCCESS: u32 = 3;

/// The default `--duration` of each mission, seconds of simulated time.
pub fn default_duration_s(mission: Event) -> f64 {
    match mission {
        Event::Hover => 1.0 + HOVER_SETTLE_S + HOVER_WINDOW_S + 0.5,
        Event::Transit => 30.0,
        Event::PickPlace => 120.0,
        Event::Chase => 180.0,
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    pub mission: Event,
    pub seed: u64,
    pub duration_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HoverReport {
    pub std_m: [f64; 3],
    /// Furthest from the hold point over the measured window.
    pub max_error_m: f64,
    /// Seconds of the measuring window the trial lasted (it opens `HOVER_SETTLE_S` after the
    /// hover starts); 0 if it never opened, when nothing was measured.
    pub measured_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TransitReport {
    pub legs: u32,
    /// Per leg: leaving one point until staying within 0.05 m of the other.
    pub settle_time_s: Vec<f64>,
    /// Per leg: furthest past the target along the leg.
    pub overshoot_m: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BlocksReport {
    pub delivered: u32,
    pub attempted: u32,
    pub per_minute: f64,
    pub pole_base: u32,
    pub miss: u32,
    pub slip: u32,
    pub knocked_off: u32,
    pub drops_missed: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialReport {
    pub seed: u64,
    pub success: bool,
    pub flyaway: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flyaway_reason: Option<&'static str>,
    pub sim_seconds: f64,
    /// Ended by a stop request before its duration (or its last block): its figures are of a
    /// part of the mission only.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub stopped_early: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hover: Option<HoverReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transit: Option<TransitReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blocks: Option<BlocksReport>,
}

/// The geofence of SPEC §8 built from the world's true places: a flyaway leaves it.
pub fn world_geofence(cfg: &Config, world: &WorldConfig, mission: Event) -> Geofence {
    let p = &world.places;
    let dropoff = Vector3::from(p.dropoff_m);
    let reach = Vector3::new(world.bucket.chase_half_range_m, 0.0, 0.0);
    let mut points = vec![Vector3::from(p.quad_start_m)];
    match mission {
        Event::Hover => {}
        Event::Transit => points.push(Vector3::from(cfg.mission.transit_target_m)),
        Event::PickPlace => points.extend([Vector3::from(p.pickup_block_top_m), dropoff]),
        Event::Chase => points.extend([Vector3::from(p.pickup_block_top_m), dropoff - reach, dropoff + reach]),
    }
    Geofence::around(&points, cfg.failsafe.geofence_margin_m)
}

/// Flyaway detection (SPEC §8): outside the geofence, or climbing/sinking too fast, in AUTO.
struct FlyawayWatch {
    fence: Geofence,
    max_vz: f64,
    reason: Option<&'static str>,
}

impl FlyawayWatch {
    fn observe(&mut self, truth: &Truth, auto: bool) {
        if self.reason.is_some() || !auto {
            return;
        }
        if !self.fence.contains(&truth.position_m) {
            self.reason = Some("left the geofence");
        } else if truth.velocity_mps.z.abs() > self.max_vz {
            self.reason = Some("vertical speed over the limit");
        }
    }
}

/// Running mean and variance (Welford).
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    n: f64,
    mean: Vector3<f64>,
    m2: Vector3<f64>,
}

impl Moments {
    fn add(&mut self, x: Vector3<f64>) {
        self.n += 1.0;
        let d = x - self.mean;
        self.mean += d / self.n;
        self.m2 += d.component_mul(&(x - self.mean));
    }

    fn std(&self) -> [f64; 3] {
        if self.n < 2.0 {
            return [0.0; 3];
        }
        (self.m2 / (self.n - 1.0)).map(f64::sqrt).into()
    }
}

struct HoverWatch {
    start_ns: Option<u64>,
    hold: Vector3<f64>,
    moments: Moments,
    max_error: f64,
}

impl HoverWatch {
    fn observe(&mut self, now: u64, truth: &Truth, tel: &Telemetry) {
        if tel.quad_state != QuadState::Hover as u8 {
            return;
        }
        let start = *self.start_ns.get_or_insert_with(|| {
            self.hold = Vector3::from(tel.setpoint_m);
            now
        });
        let t = quadpipe_shared::seconds_between(start, now);
        if (HOVER_SETTLE_S..HOVER_SETTLE_S + HOVER_WINDOW_S).contains(&t) {
            self.moments.add(truth.position_m);
            self.max_error = self.max_error.max((truth.position_m - self.hold).norm());
        }
    }
}

struct Leg {
    start_ns: u64,
    from: Vector3<f64>,
    target: Vector3<f64>,
    last_outside_ns: u64,
    overshoot: f64,
}

struct TransitWatch {
    in_transit: bool,
    current: Option<Leg>,
    settle: Vec<f64>,
    overshoot: Vec<f64>,
}

impl TransitWatch {
    fn observe(&mut self, now: u64, truth: &Truth, tel: &Telemetry) {
        let transit = tel.quad_state == QuadState::Transit as u8;
        if transit && !self.in_transit {
            self.finish_leg();
            self.current = Some(Leg {
                start_ns: now,
                from: truth.position_m,
                target: Vector3::from(tel.setpoint_m),
                last_outside_ns: now,
                overshoot: 0.0,
            });
        }
        self.in_transit = transit;
        if let Some(leg) = &mut self.current {
            let to_target = leg.target - truth.position_m;
            if to_target.norm() > SETTLED_M {
                leg.last_outside_ns = now;
            }
            let direction = (leg.target - leg.from).try_normalize(1e-9).unwrap_or_else(Vector3::zeros);
            leg.overshoot = leg.overshoot.max(-to_target.dot(&direction));
        }
    }

    fn finish_leg(&mut self) {
        if let Some(leg) = self.current.take() {
            self.settle.push(quadpipe_shared::seconds_between(leg.start_ns, leg.last_outside_ns));
            self.overshoot.push(leg.overshoot);
        }
    }
}

/// Something that acts on a trial while it runs (a fault campaign's injector and observer).
pub trait Intervention {
    /// Before each step: may set faults on the simulation.
    fn before_step(&mut self, sim: &mut Lockstep);
    /// After each step, with the flight core's telemetry of that step.
    fn after_step(&mut self, sim: &Lockstep, telemetry: &Telemetry);
    /// Asked after each step: true ends the trial there (Ctrl-C), its report `stopped_early`.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// Acts on nothing; ends the trial once its flag is set.
struct UntilStopped<'a>(&'a AtomicBool);

impl Intervention for UntilStopped<'_> {
    fn before_step(&mut self, _: &mut Lockstep) {}
    fn after_step(&mut self, _: &Lockstep, _: &Telemetry) {}
    fn stop_requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Runs one trial to its duration (PICK_PLACE and CHASE stop early once no block is left).
pub fn run_trial(cfg: &Config, world: &WorldConfig, spec: &TrialSpec) -> TrialReport {
    run_trial_until(cfg, world, spec, &AtomicBool::new(false))
}

/// [`run_trial`], ended early once `stop` is set (its report then `stopped_early`).
pub fn run_trial_until(cfg: &Config, world: &WorldConfig, spec: &TrialSpec, stop: &AtomicBool) -> TrialReport {
    run_trial_with(cfg, world, spec, &mut UntilStopped(stop))
}

/// [`run_trial`] with an intervention acting on every step.
pub fn run_trial_with(cfg: &Config, world: &WorldConfig, spec: &TrialSpec, hook: &mut dyn Intervention) -> TrialReport {
    let mut sim = Lockstep::new(cfg, world, spec.mission, spec.seed);
    let start = sim.now_ns();
    let end = start + quadpipe_shared::s_to_ns(spec.duration_s);
    let mut flyaway = FlyawayWatch {
        fence: world_geofence(cfg, world, spec.mission),
        max_vz: cfg.failsafe.max_vertical_speed_mps,
        reason: None,
    };
    let mut hover = HoverWatch { start_ns: None, hold: Vector3::zeros(), moments: Moments::default(), max_error: 0.0 };
    let mut transit = TransitWatch { in_transit: false, current: None, settle: Vec::new(), overshoot: Vec::new() };
    let mut auto_start: Option<u64> = None;
    let mut last_delivery_ns: Option<u64> = None;
    let mut delivered = 0;
    let mut stopped_early = false;

    while sim.now_ns() < end {
        hook.before_step(&mut sim);
        let tel = sim.step().telemetry;
        hook.after_step(&sim, &tel);
        if hook.stop_requested() {
            stopped_early = true;
            break;
        }
        let now = sim.now_ns();
        let truth = sim.truth();
        let auto = tel.mode == RcMode::Auto as u8;
        if auto && auto_start.is_none() {
            auto_start = Some(now);
        }
        flyaway.observe(&truth, auto);
        match spec.mission {
            Event::Hover => hover.observe(now, &truth, &tel),
            Event::Transit => transit.observe(now, &truth, &tel),
            Event::PickPlace | Event::Chase => {
                let stats = sim.world.stats();
                if stats.blocks_delivered > delivered {
                    delivered = stats.blocks_delivered;
                    last_delivery_ns = Some(now);
                }
                let nothing_left =
                    stats.blocks_remaining == 0 && !truth.holding_block && truth.falling_block_m.is_none();
                if nothing_left {
                    break;
                }
            }
        }
    }
    transit.finish_leg();

    let sim_seconds = quadpipe_shared::seconds_between(start, sim.now_ns());
    let stats = *sim.world.stats();
    let mut report = TrialReport {
        seed: spec.seed,
        success: false,
        flyaway: flyaway.reason.is_some(),
        flyaway_reason: flyaway.reason,
        sim_seconds,
        stopped_early,
        hover: None,
        transit: None,
        blocks: None,
    };
    let mission_ok = match spec.mission {
        Event::Hover => {
            let r = HoverReport {
                std_m: hover.moments.std(),
                max_error_m: hover.max_error,
                measured_s: hover.moments.n * quadpipe_shared::seconds_between(0, cfg.period_ns()),
            };
            let ok = hover.moments.n >= 2.0 && r.max_error_m < HOVER_MAX_ERROR_M;
            // A window that never opened measured nothing: no figures rather than zeros.
            report.hover = (r.measured_s > 0.0).then_some(r);
            ok
        }
        Event::Transit => {
            let legs = sim.pipeline.transit_legs();
            report.transit = Some(TransitReport {
                legs,
                settle_time_s: transit.settle.clone(),
                overshoot_m: transit.overshoot.clone(),
            });
            legs >= TRANSIT_LEGS
        }
        Event::PickPlace | Event::Chase => {
            let active_end =
                if stats.blocks_remaining == 0 { last_delivery_ns.unwrap_or(sim.now_ns()) } else { sim.now_ns() };
            let active_s = auto_start.map_or(0.0, |a| quadpipe_shared::seconds_between(a, active_end));
            report.blocks = Some(BlocksReport {
                delivered: stats.blocks_delivered,
                attempted: stats.grasp_attempts,
                per_minute: if active_s > 0.0 { 60.0 * stats.blocks_delivered as f64 / active_s } else { 0.0 },
                pole_base: stats.pole_base,
                miss: stats.miss,
                slip: stats.slip,
                knocked_off: stats.knocked_off,
                drops_missed: stats.drops_missed,
            });
            stats.blocks_delivered >= BLOCKS_FOR_SUCCESS
        }
    };
    report.success = mission_ok && !report.flyaway;
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_give_the_sample_standard_deviation() {
        let mut m = Moments::default();
        for v in [1.0, 2.0, 3.0, 4.0] {
            m.add(Vector3::new(v, 2.0 * v, 10.0 + v));
        }
        let s = m.std();
        let want = (5.0f64 / 3.0).sqrt();
        assert!(
            (s[0] - want).abs() < 1e-12 && (s[1] - 2.0 * want).abs() < 1e-12 && (s[2] - want).abs() < 1e-12,
            "{s:?}"
        );
    }
}
