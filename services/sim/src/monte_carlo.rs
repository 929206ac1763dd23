//! Many trials in parallel, one derived seed each, and the summary of SPEC §9 / issue 3.
//! The result depends only on the arguments: trials are seeded by index and collected in
//! order, whatever the thread count.

use crate::trial::{run_trial_until, TrialReport, TrialSpec};
use quadpipe_shared::config::{Config, WorldConfig};
use quadpipe_shared::msg::Event;
use rayon::prelude::*;
use serde_json::{json, Value};
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    pub mission: Event,
    /// The run flies trials `first_trial .. first_trial + trials` of the ones `seed` gives, so
    /// that one trial of a batch can be flown (or recorded) again alone.
    pub first_trial: usize,
    pub trials: usize,
    pub seed: u64,
    pub duration_s: f64,
}

/// The seed of trial `index` of a run seeded with `seed` (SplitMix64 of both).
pub fn trial_seed(seed: u64, index: usize) -> u64 {
    let mut z = seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl RunSpec {
    /// The indices of the trials this run flies.
    pub fn indices(&self) -> std::ops::Range<usize> {
        self.first_trial..self.first_trial.saturating_add(self.trials)
    }

    /// The spec of trial `index`.
    pub fn trial(&self, index: usize) -> TrialSpec {
        TrialSpec { mission: self.mission, seed: trial_seed(self.seed, index), duration_s: self.duration_s }
    }
}

/// Runs every trial on the current rayon pool; `on_trial_done` is called after each. Once
/// `stop` is set (Ctrl-C) no trial starts and those under way end at their next step; the
/// reports are of the trials flown to their end.
pub fn run(
    cfg: &Config,
    world: &WorldConfig,
    spec: &RunSpec,
    stop: &AtomicBool,
    on_trial_done: &(dyn Fn() + Sync),
) -> Vec<TrialReport> {
    spec.indices()
        .into_par_iter()
        .filter_map(|i| {
            if stop.load(Ordering::Relaxed) {
                return None;
            }
            let report = run_trial_until(cfg, world, &spec.trial(i), stop);
            on_trial_done();
            // A trial cut short measured part of its mission only: not counted.
            (!report.stopped_early).then_some(report)
        })
        .collect()
}

/// None (null in the JSON) when there is nothing to average: a figure never measured is not 0.
fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The JSON summary. `wall_seconds` and `realtime_factor` are the only fields that depend on
/// the machine.
pub fn summary(spec: &RunSpec, profile: &str, reports: &[TrialReport], wall_seconds: f64) -> Value {
    let n = reports.len().max(1) as f64;
    // Not `sum()`: the sum of no f64 is -0.0, printed as such.
    let sim_seconds = reports.iter().fold(0.0, |total, r| total + r.sim_seconds);
    let mut out = json!({
        "mission": spec.mission.name(),
        "profile": profile,
        "trials": reports.len(),
        "seed": spec.seed,
        "duration_s": spec.duration_s,
        // None flown (a run stopped before its first trial ended): no rate rather than 0.
        "success_rate": (!reports.is_empty()).then(|| reports.iter().filter(|r| r.success).count() as f64 / n),
        "flyaways": reports.iter().filter(|r| r.flyaway).count(),
        "sim_seconds": sim_seconds,
        "wall_seconds": wall_seconds,
        "realtime_factor": if wall_seconds > 0.0 { sim_seconds / wall_seconds } else { 0.0 },
    });
    let fields = out.as_object_mut().expect("summary is an object");
    match spec.mission {
        Event::Hover => {
            let hovers: Vec<_> =
                reports.iter().filter_map(|r| r.hover.as_ref()).filter(|h| h.measured_s > 0.0).collect();
            let std = [0, 1, 2].map(|k| mean(hovers.iter().map(|h| h.std_m[k])));
            let max_error = hovers.iter().map(|h| h.max_error_m).reduce(f64::max);
            fields.insert("hover_std_m".into(), if hovers.is_empty() { Value::Null } else { json!(std) });
            fields.insert("max_error_m".into(), json!(max_error));
        }
        Event::Transit => {
            let transits: Vec<_> = reports.iter().filter_map(|r| r.transit.as_ref()).collect();
            let settle = mean(transits.iter().flat_map(|t| t.settle_time_s.iter().copied()));
            let overshoot = mean(transits.iter().flat_map(|t| t.overshoot_m.iter().copied()));
            fields.insert("settle_time_s".into(), json!(settle));
            fields.insert("overshoot_m".into(), json!(overshoot));
            fields.insert("legs".into(), json!(mean(transits.iter().map(|t| t.legs as f64))));
        }
        Event::PickPlace | Event::Chase => {
            let blocks: Vec<_> = reports.iter().filter_map(|r| r.blocks.as_ref()).collect();
            let total = |f: fn(&crate::trial::BlocksReport) -> u32| blocks.iter().map(|b| f(b) as u64).sum::<u64>();
            fields.insert("blocks_delivered".into(), json!(total(|b| b.delivered)));
            fields.insert("blocks_attempted".into(), json!(total(|b| b.attempted)));
            fields.insert("blocks_per_minute".into(), json!(mean(blocks.iter().map(|b| b.per_minute))));
            fields.insert(
                "grasp_failures".into(),
                json!({
                    "pole_base": total(|b| b.pole_base),
                    "miss": total(|b| b.miss),
                    "slip": total(|b| b.slip),
                    "knocked_off": total(|b| b.knocked_off),
                }),
            );
            fields.insert("drops_missed".into(), json!(total(|b| b.drops_missed)));
        }
    }
    let detail = spec.indices().zip(reports).map(|(index, report)| {
        let mut v = serde_json::to_value(report).unwrap_or(Value::Null);
        v["trial"] = json!(index);
        v
    });
    fields.insert("trials_detail".into(), Value::Array(detail.collect()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trial_seeds_differ_and_repeat() {
        assert_eq!(trial_seed(1, 0), trial_seed(1, 0));
        assert_ne!(trial_seed(1, 0), trial_seed(1, 1));
        assert_ne!(trial_seed(1, 0), trial_seed(2, 0));
    }
}
