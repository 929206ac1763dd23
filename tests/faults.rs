//! Issue 6: each fault class on the real processes, through `quadpipe up --faults FILE`:
//! detection, reaction, recovery, no flyaway, and counts that add up.

mod common;

use common::{instance, repo_root};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn up_with_faults(inst: &str, mission: &str, duration: &str, faults: &str) -> (Option<i32>, Value, String) {
    up_with_schedule(inst, mission, duration, &repo_root().join("config/faults").join(faults))
}

fn up_with_schedule(inst: &str, mission: &str, duration: &str, schedule: &Path) -> (Option<i32>, Value, String) {
    let run_dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("run-{inst}"));
    let out = common::output_within(
        Command::new(common::quadpipe_bin())
            .args(["up", "--mission", mission, "--duration", duration, "--json", "--quiet", "--instance", inst])
            .arg("--run-dir")
            .arg(&run_dir)
            .arg("--faults")
            .arg(schedule)
            .current_dir(repo_root()),
        common::QUADPIPE_DEADLINE,
    );
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let json = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("no summary ({e}):\n{stderr}"));
    (out.status.code(), json, stderr)
}

/// A schedule file of `name` faults, one at each of `after_s`, each lasting `for_s`.
fn schedule_of(test: &str, name: &str, after_s: &[f64], for_s: f64) -> PathBuf {
    let file = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("faults-{test}-{}.toml", std::process::id()));
    let entries: Vec<String> =
        after_s.iter().map(|a| format!("[[fault]]\nname = \"{name}\"\nafter_s = {a}\nfor_s = {for_s}\n")).collect();
    std::fs::write(&file, entries.join("\n")).expect("the schedule is written");
    file
}

fn report<'a>(s: &'a Value, fault: &str) -> &'a Value {
    s["faults"]
        .as_array()
        .and_then(|a| a.iter().find(|r| r["fault"] == fault))
        .unwrap_or_else(|| panic!("no report for {fault}: {}", s["faults"]))
}

fn published(s: &Value, fault: &str) -> u64 {
    report(s, fault)["published"].as_u64().unwrap_or_else(|| panic!("{fault}: {}", report(s, fault)))
}

fn rejected(s: &Value, reason: &str) -> u64 {
    s["rejected"][reason].as_u64().unwrap_or_else(|| panic!("no rejected.{reason}"))
}

fn states_seen(s: &Value) -> Vec<String> {
    events(s).map(|e| e["failsafe"].as_str().unwrap_or_default().to_string()).collect()
}

fn fault_names<'a>(events: impl Iterator<Item = &'a Value>) -> Vec<String> {
    events
        .flat_map(|e| e["faults"].as_array().cloned().unwrap_or_default())
        .filter_map(|f| f.as_str().map(str::to_string))
        .collect()
}

fn events(s: &Value) -> impl Iterator<Item = &Value> {
    s["failsafe_events"].as_array().into_iter().flatten()
}

fn faults_seen(s: &Value) -> Vec<String> {
    fault_names(events(s))
}

/// The fault names of the failsafe events from the first one that is nominal with no fault on.
fn faults_seen_once_flying(s: &Value) -> Vec<String> {
    fault_names(events(s).skip_while(|e| !common::all_clear(e)))
}

/// An upper bound on the longest time between two of control's cycles (and so between two
/// drains of its inputs): a period, plus the latest wake-up, the longest cycle and every
/// cycle skipped after an overrun.
fn longest_gap_between_cycles_ns(s: &Value) -> f64 {
    let max = |stage: &str| s[stage]["max_ns"].as_f64().unwrap_or(f64::INFINITY);
    let period_ns = quadpipe_shared::config::Config::load_default().expect("default config").period_ns() as f64;
    let skipped = s["skipped_cycles"].as_f64().unwrap_or(f64::INFINITY);
    period_ns * (1.0 + skipped) + max("wake_lateness") + max("cycle")
}

/// How many real poses may be rejected as stale beside the injected ones: none, unless the host
/// held up control or the mocap driver for about the pose timeout or longer.
/// - Control held up (seen: ~100 ms stalls of control's CPU on 2026-12-24): the poses that waited
///   in its queue past the timeout are stale on arrival; at most the stream's poses in all the
///   cycles skipped after late wake-ups, and one more per stall at the edges.
/// - The driver's CPU held up (its steal time, in `host_steal`): the driver stamps a frame when
///   the kernel took it in, so frames that waited in its socket through the stall are as old on
///   arrival; at most the stream's frames over all the time stolen from the other CPUs, and one
///   more.
fn real_poses_gone_stale_at_most(s: &Value) -> u64 {
    let cfg = quadpipe_shared::config::Config::load_default().expect("default config");
    let timeout_ns = quadpipe_shared::s_to_ns(cfg.failsafe.pose_timeout_s) as f64;
    let pose_rate_hz = cfg.load_world().expect("standard world").mocap.rate_hz;
    let held_up_control = if longest_gap_between_cycles_ns(s) <= timeout_ns {
        0
    } else {
        let skipped = s["skipped_cycles"].as_f64().unwrap_or_else(|| panic!("no skipped_cycles: {s}"));
        let stalled_s = skipped * cfg.period_ns() as f64 * 1e-9;
        let stalls_at_most = 1.0 + skipped * cfg.period_ns() as f64 / timeout_ns;
        (stalled_s * pose_rate_hz + stalls_at_most).ceil() as u64
    };
    let by_cpu = s["host_steal"]["ms_by_cpu"].as_object().unwrap_or_else(|| panic!("no host_steal: {s}"));
    let stolen_elsewhere_ms: f64 = by_cpu
        .iter()
        .filter(|(cpu, _)| **cpu != cfg.control_loop.cpu.to_string())
        .map(|(_, ms)| ms.as_f64().unwrap_or(f64::INFINITY))
        .sum();
    // A frame also waits up to a period for control's next cycle.
    let frame_wait_ms = cfg.period_ns() as f64 * 1e-6;
    let held_up_driver = if stolen_elsewhere_ms + frame_wait_ms < timeout_ns * 1e-6 {
        0
    } else {
        (stolen_elsewhere_ms * 1e-3 * pose_rate_hz).ceil() as u64 + 1
    };
    held_up_control + held_up_driver
}

/// How long after an injection ends its effects may still show: a returning pose is trusted
/// after 0.5 s (`pose_resuming`), a servo answering again is seen within ~0.1 s.
const INJECTION_SETTLE_S: f64 = 1.0;

/// No flyaway, still hovering, nothing left behind, and the failsafe back to nominal once the
/// last injection has ended and settled (the injections' `ended_s` are on the failsafe events'
/// clock), with only a stall's input timeouts after that.
fn assert_safe_and_recovered(s: &Value) {
    assert_eq!(s["mission_result"]["flyaway"], false, "flyaway: {}", s["mission_result"]);
    assert_eq!(s["final_state"]["quad"], "hover");
    assert_eq!(s["leftover_resources"], serde_json::json!([]));
    let last_injection_ended_s = s["faults"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|r| r["ended_s"].as_f64().unwrap_or_else(|| panic!("no ended_s: {r}")))
        .fold(0.0, f64::max);
    common::assert_recovered_by(s, last_injection_ended_s + INJECTION_SETTLE_S);
}

#[test]
fn bad_samples_are_all_dropped_and_counted_and_the_flight_never_notices() {
    let _one = common::one_up_at_a_time();
    let inst = instance("fsamples");
    let (code, s, stderr) = up_with_faults(&inst, "hover", "12", "samples.toml");
    assert_eq!(code, Some(0), "{stderr}");
    for r in s["faults"].as_array().unwrap() {
        assert!(r.get("error").is_none() && r["problems"] == serde_json::json!([]), "{r}");
    }
    // Every bad pose sample was received, and each pose received was accepted, rejected for a reason or drained as overflow (the oldest in a flooded cycle).
    let pose = &s["services"]["mocap/pose"];
    let count = |key: &str| pose[key].as_u64().unwrap_or_else(|| panic!("mocap/pose.{key}: {pose}"));
    let injected: u64 =
        ["pose-nan", "pose-jump", "pose-stale", "pose-frozen", "pose-flood"].iter().map(|f| published(&s, f)).sum();
    // (The driver publishes a few poses before control subscribes and after it stops; gaps in
    // any publisher's sequence show as `lost`, checked below.)
    assert!(count("received") >= injected && count("received") - injected <= count("published"), "{pose}");
    let pose_rejected: u64 = ["pose_not_finite", "pose_jump", "pose_stale", "pose_frozen", "pose_untracked"]
        .iter()
        .map(|r| rejected(&s, r))
        .sum();
    assert_eq!(count("received"), count("accepted") + pose_rejected + count("overflowed"), "{pose} {}", s["rejected"]);
    // Every NaN and flood sample was rejected, but those drained as overflow.
    let nan = published(&s, "pose-nan") + published(&s, "pose-flood");
    let not_finite = rejected(&s, "pose_not_finite");
    assert!(not_finite <= nan && not_finite + count("overflowed") >= nan, "{nan} NaN: {pose} {}", s["rejected"]);
    assert!(count("overflowed") * 10 < published(&s, "pose-flood"), "a flood is mostly checked, not dropped: {pose}");
    let stale = rejected(&s, "pose_stale");
    let stale_injected = published(&s, "pose-stale");
    let stale_allowed = stale_injected + real_poses_gone_stale_at_most(&s);
    assert!(
        (stale_injected..=stale_allowed).contains(&stale),
        "pose_stale {stale} against pose-stale {stale_injected} (at most {stale_allowed} with the real poses a stall \
         of control or of the driver left waiting; longest gap between cycles {} ms, host steal {}): rejected {}, \
         failsafe events {}",
        longest_gap_between_cycles_ns(&s) * 1e-6,
        s["host_steal"],
        s["rejected"],
        s["failsafe_events"]
    );
    for (reason, fault) in [("pose_jump", "pose-jump"), ("pose_frozen", "pose-frozen"), ("tune_invalid", "tune-bad")] {
        assert_eq!(
            rejected(&s, reason),
            published(&s, fault),
            "{reason} against {fault}: rejected {}, faults {}, failsafe events {}",
            s["rejected"],
            s["faults"],
            s["failsafe_events"]
        );
    }
    // Half of the glitch samples flip the switch away and are undone by the next real one.
    let glitches = published(&s, "rc-glitch");
    assert!(rejected(&s, "rc_mode_flicker") + 2 >= glitches / 2, "{}", s["rejected"]);
    // Nothing was lost: every real sample arrived, and the flight stayed nominal throughout.
    // (Unless the host stalled control longer than the pose buffer holds of the 10 kHz flood;
    // then the flood's overwritten samples show as lost, and the stall in control's stages.)
    let flood_span_ns = quadpipe_shared::ipc::POSE.buffer as f64 / 10_000.0 * 1e9;
    assert!(
        s["services"]["mocap/pose"]["lost"] == 0 || longest_gap_between_cycles_ns(&s) >= flood_span_ns,
        "poses lost while control kept up: {pose}"
    );
    assert_eq!(s["services"]["rc/input"]["lost"], 0);
    // No bad sample raised a failsafe: the rejections above equal what was injected, so no real
    // sample was rejected in their place. A stall of this shared VM can still hold the real
    // streams back past their timeouts (seen: 50 ms without a pose, once in six runs; in CI,
    // pose, RC and servo status all missing in the same cycle), which is the failsafe working;
    // so input timeouts are allowed, any other fault is not.
    // Until every input's first sample is in, the loop reports what it lacks (`rc_missing`,
    // `servo_missing` for a few cycles after start): start-up, not a fault, so the events
    // before the first all-clear one are left out.
    // A servo reported not responding follows a reply the servo driver waited for in vain (seen
    // once in CI: one timeout in the first 0.1 s of flying, with every process just started on
    // the drivers' CPU).
    let from_a_stall = common::stall_faults(&s);
    let faults = faults_seen_once_flying(&s);
    assert!(
        faults.iter().all(|f| from_a_stall.contains(&f.as_str())),
        "{} (servo reply timeouts {})",
        s["failsafe_events"],
        s["drivers"]["servo"]["servo"]["reply_timeouts"]
    );
    // At most one such hold, unless the host held control itself up (cycles skipped after a late
    // wake-up: seen, two 70 ms stalls of control in one run on a noisy hour), when each stall
    // may make its own.
    let episodes = states_seen(&s).windows(2).filter(|w| w[0] == "nominal" && w[1] != "nominal").count();
    let control_stalled = s["skipped_cycles"].as_u64().unwrap_or_else(|| panic!("no skipped_cycles: {s}")) > 0;
    assert!(episodes <= 1 || control_stalled, "{}", s["failsafe_events"]);
    assert_eq!(s["final_state"]["quad"], "hover", "the mode never flickered out of AUTO");
    assert_safe_and_recovered(&s);
}

#[test]
fn device_faults_trigger_their_failsafes_and_the_flight_recovers() {
    let _one = common::one_up_at_a_time();
    let inst = instance("fdevices");
    let (code, s, stderr) = up_with_faults(&inst, "hover", "14", "devices.toml");
    assert_eq!(code, Some(0), "{stderr}");
    let states = states_seen(&s);
    let faults = faults_seen(&s);
    assert!(states.iter().any(|st| st == "position_lost_hold"), "dropout/untracked: {states:?}");
    assert!(states.iter().any(|st| st == "rc_lost_hold"), "rc loss: {states:?}");
    for f in ["pose_missing", "rc_missing", "servo_not_responding"] {
        assert!(faults.iter().any(|x| x == f), "{f} never reported: {}", s["failsafe_events"]);
    }
    assert!(rejected(&s, "pose_untracked") > 0);
    assert_eq!(s["services"]["servo/status"]["lost"], 0, "the servo driver kept publishing through the noise");
    assert_safe_and_recovered(&s);
}

#[test]
fn killed_drivers_are_restarted_and_their_streams_resume() {
    let _one = common::one_up_at_a_time();
    let inst = instance("fprocs");
    let (code, s, stderr) = up_with_faults(&inst, "hover", "10", "processes.toml");
    assert_eq!(code, Some(0), "{stderr}");
    for driver in ["mocap", "servo", "rc"] {
        assert_eq!(s["processes"][driver]["starts"], 2, "{driver}: {}", s["processes"]);
        assert!(report(&s, &format!("kill {driver}"))["killed_pids"].as_array().is_some_and(|p| !p.is_empty()));
    }
    for input in ["mocap/pose", "servo/status", "rc/input"] {
        assert_eq!(s["services"][input]["publishers"], 2, "{input} resumed from the new driver: {}", s["services"]);
    }
    assert_safe_and_recovered(&s);
}

#[test]
fn processes_frozen_for_less_than_the_stall_timeout_go_on_and_the_flight_rides_the_gaps_out() {
    let _one = common::one_up_at_a_time();
    let inst = instance("ffreeze");
    let (code, s, stderr) = up_with_faults(&inst, "hover", "12", "freezes.toml");
    assert_eq!(code, Some(0), "{stderr}");
    for process in ["mocap", "rc", "servo", "fc", "control"] {
        let r = report(&s, &format!("freeze {process}"));
        assert!(r["frozen_pids"].as_array().is_some_and(|p| p.len() == 1), "{r}");
        assert_eq!(r["gone_when_resumed"], serde_json::json!([]), "{process} was still there to go on: {r}");
        assert_eq!(s["processes"][process]["starts"], 1, "{process} neither restarted nor killed: {}", s["processes"]);
    }
    assert!(s.get("control_died").is_none(), "control, frozen 0.2 s, is not a stalled control: {}", s["control_died"]);
    let faults = faults_seen(&s);
    for f in ["pose_missing", "rc_missing", "servo_missing"] {
        assert!(faults.iter().any(|x| x == f), "{f} never reported: {}", s["failsafe_events"]);
    }
    assert_safe_and_recovered(&s);
}

#[test]
fn more_pose_faults_than_a_service_has_publishers_all_run_when_they_do_not_overlap() {
    let _one = common::one_up_at_a_time();
    let inst = instance("fmany");
    let count = quadpipe_shared::ipc::POSE.max_publishers + 2;
    let after_s: Vec<f64> = (0..count).map(|k| 0.5 + 0.1 * k as f64).collect();
    let schedule = schedule_of("many", "pose-nan", &after_s, 0.01);
    let (code, s, stderr) = up_with_schedule(&inst, "hover", "3.5", &schedule);
    let reports = s["faults"].as_array().unwrap_or_else(|| panic!("no faults: {s}"));
    assert_eq!(reports.len(), count, "{}", s["faults"]);
    for r in reports {
        assert!(r.get("error").is_none() && r["problems"] == serde_json::json!([]), "{r}");
        assert!(r["published"].as_u64().is_some_and(|n| n >= 1), "{r}");
    }
    assert_eq!((code, s["result"].as_str()), (Some(0), Some("ok")), "{stderr}");
    assert_eq!(s["leftover_resources"], serde_json::json!([]));
}

#[test]
fn injections_that_fail_fail_the_run_and_the_result_names_them() {
    let _one = common::one_up_at_a_time();
    let inst = instance("ffull");
    // All at once, beside the driver's: more publishers on mocap/pose than it takes.
    let count = quadpipe_shared::ipc::POSE.max_publishers + 1;
    let schedule = schedule_of("full", "pose-nan", &vec![0.5; count], 0.3);
    let (code, s, stderr) = up_with_schedule(&inst, "hover", "1.5", &schedule);
    let reports = s["faults"].as_array().unwrap_or_else(|| panic!("no faults: {s}"));
    let failed = reports.iter().filter(|r| r.get("error").is_some()).count();
    assert!(failed >= 2, "{}", s["faults"]);
    assert_eq!(code, Some(1), "{stderr}");
    let result = s["result"].as_str().unwrap_or_default();
    let says = format!("{failed} of {count} fault injections failed: pose-nan: iceoryx2: ");
    assert!(result.starts_with(&says), "{result}");
    assert!(stderr.contains(&says), "the failure is told on stderr too: {stderr}");
    assert_eq!(s["leftover_resources"], serde_json::json!([]));
}
