//! The run's summary (JSON and table) and its result.

use super::{Run, Watch};
use quadpipe_shared::ipc;
use serde_json::{json, Value};
use std::io::Write;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Adds to an injection's report when it acted first and last (`started_s`, `ended_s`) in
/// seconds since the flight started, the clock of `failsafe_events`' `t_s`, so that a reader can
/// tell which failsafe event followed which injection.
pub(super) fn with_times_of_the_flight(report: &mut Value, flight_started_ns: u64) {
    for (from, to) in [("started_ns", "started_s"), ("ended_ns", "ended_s")] {
        if let Some(ns) = report[from].as_u64().filter(|ns| *ns > 0) {
            report[to] = json!(ns.saturating_sub(flight_started_ns) as f64 * 1e-9);
        }
    }
}

impl Run<'_> {
    pub(super) fn summary(
        &self,
        elapsed: Duration,
        watch: &Watch,
        death: Option<&(Instant, u64, String)>,
        failure: Option<&str>,
    ) -> Value {
        let mut out = serde_json::Map::new();
        out.insert("mission".into(), json!(self.mission.name()));
        out.insert("profile".into(), json!(self.args.profile.clone().unwrap_or_else(|| self.cfg.profile_name.clone())));
        out.insert("instance".into(), json!(self.instance));
        out.insert("run_dir".into(), json!(self.run_dir.display().to_string()));
        out.insert("run_seconds".into(), json!(elapsed.as_secs_f64()));
        if let Some(Value::Object(control)) = self.summaries.get("control") {
            for (k, v) in control {
                let key = if k == "run_seconds" { "control_seconds".to_string() } else { k.clone() };
                out.insert(key, v.clone());
            }
        }
        let mut services = out.remove("services").and_then(|v| v.as_object().cloned()).unwrap_or_default();
        // What each driver's last run counted (a driver killed with SIGKILL prints nothing, so
        // after a restart these cover the last run only).
        let driver_counts = [
            ("mocap", "published", ipc::POSE.name, "published"),
            ("rc", "published", ipc::RC.name, "published"),
            ("servo", "published", ipc::SERVO_STATUS.name, "published"),
            ("fc", "pwm_received", ipc::PWM.name, "received_by_fc"),
            ("fc", "pwm_lost", ipc::PWM.name, "lost_by_fc"),
            ("fc", "frames_sent", ipc::FC_OUTPUT.name, "published"),
        ];
        for (driver, field, topic, key) in driver_counts {
            let Some(n) = self.summaries.get(driver).and_then(|s| s[driver].get(field)) else { continue };
            let restarted = self.children.get(driver).is_some_and(|c| c.generation > 1);
            let key = if restarted { format!("{key}_last_run") } else { key.to_string() };
            let entry = services.entry(topic.to_string()).or_insert_with(|| json!({}));
            entry[key] = n.clone();
        }
        out.insert("services".into(), Value::Object(services));
        let drivers: serde_json::Map<String, Value> = self
            .summaries
            .iter()
            .filter(|(n, _)| n.as_str() != "control")
            .map(|(n, s)| (n.clone(), s.clone()))
            .collect();
        out.insert("drivers".into(), Value::Object(drivers));
        let processes: serde_json::Map<String, Value> = self
            .children
            .iter()
            .map(|(n, c)| {
                let restarting = self.restarting.contains_key(n);
                let back_s = self.back_s.get(n).cloned().unwrap_or_default();
                let stalled = self.stall_kills.get(n).copied().unwrap_or(0);
                let p = json!({ "starts": c.generation, "exits": c.exits, "restarting": restarting, "back_s": back_s,
                                "killed_for_stalls": stalled, "left_behind": c.left_behind });
                (n.clone(), p)
            })
            .collect();
        out.insert("processes".into(), Value::Object(processes));
        if let Some(t) = &watch.truth {
            out.insert(
                "mission_result".into(),
                json!({
                    "blocks_delivered": t.blocks_delivered,
                    "grasp_attempts": t.grasp_attempts,
                    "pole_base": t.pole_base,
                    "miss": t.miss,
                    "slip": t.slip,
                    "drops_missed": t.drops_missed,
                    "flyaway": t.flyaway != 0,
                    "final_position_m": t.position_m,
                }),
            );
        }
        if let Some((_, died_ns, status)) = death {
            let switch = watch.first_passthrough.map(|f| {
                json!({
                    "pwm_age_at_switch_ms": f.pwm_age_ns as f64 / 1e6,
                    "after_death_ms": (f.stamp_ns as f64 - *died_ns as f64) / 1e6,
                    "after_last_pwm_frame_ms": watch.last_control_fc.map(|l| (f.stamp_ns as f64 - l.stamp_ns as f64) / 1e6),
                })
            });
            let stalled = self
                .control_stall
                .as_ref()
                .map(|s| json!({ "silent_s": s.silent_s, "process_state": s.process_state }));
            out.insert("control_died".into(), json!({ "status": status, "stalled": stalled, "passthrough": switch }));
        }
        if let Some(r) = &self.record_report {
            let mut record = r.to_json();
            record["summary"] = json!(r.describe());
            out.insert("record".into(), record);
        }
        out.insert("fc_frames_seen".into(), json!(watch.fc_frames));
        let events: Vec<Value> = watch
            .events
            .iter()
            .map(|(t, state, faults)| json!({ "t_s": t, "failsafe": state, "faults": faults }))
            .collect();
        out.insert("failsafe_events".into(), Value::Array(events));
        out.insert("result".into(), json!(failure.unwrap_or("ok")));
        Value::Object(out)
    }
}

/// The reports of the `scheduled` injections, told to stop: each reports at once, and all of
/// them are waited for 5 s in all, not each.
pub(super) fn collect_fault_reports(reports: &mpsc::Receiver<Value>, scheduled: usize) -> Vec<Value> {
    let give_up = Instant::now() + Duration::from_secs(5);
    let mut got = Vec::new();
    while got.len() < scheduled {
        match reports.recv_timeout(give_up.saturating_duration_since(Instant::now())) {
            Ok(r) => got.push(r),
            Err(_) => break,
        }
    }
    got
}

/// The run's failure: what ended it (a child's death, control's, a driver given up on, an
/// interrupted start-up), or else a driver left ended and a flyaway, both when both (the first is
/// then likely the cause: a pose stream gone, say).
pub(super) fn run_failure(ended_by: Option<String>, flyaway: bool, not_restarted: Option<&str>) -> Option<String> {
    const FLYAWAY: &str =
        "flyaway: in AUTO the vehicle left the geofence, or climbed or sank faster than failsafe.max_vertical_speed_mps";
    ended_by.or(match (not_restarted, flyaway) {
        (Some(ended), true) => Some(format!("{ended}; {FLYAWAY}")),
        (Some(ended), false) => Some(ended.to_string()),
        (None, true) => Some(FLYAWAY.to_string()),
        (None, false) => None,
    })
}

/// The summary as one line of JSON on stdout, a failed write dropped as in [`print_table`].
pub(super) fn print_json(s: &Value) {
    let _ = writeln!(std::io::stdout().lock(), "{s}");
}

/// The summary as a table on stdout. A write that fails (the terminal closed: `up` stops
/// cleanly on SIGHUP) is dropped: the summary is in the run directory's up.json anyway.
pub(super) fn print_table(s: &Value) {
    let _ = write_table(&mut std::io::stdout().lock(), s);
}

/// The summary as a table.
fn write_table(out: &mut impl Write, s: &Value) -> std::io::Result<()> {
    writeln!(
        out,
        "quadpipe up: {} ({}), {:.1} s, result: {}",
        s["mission"].as_str().unwrap_or("?"),
        s["profile"].as_str().unwrap_or("?"),
        s["run_seconds"].as_f64().unwrap_or(0.0),
        s["result"].as_str().unwrap_or("?")
    )?;
    if s["cycles"].is_null() {
        let why = match s["control_died"]["status"].as_str() {
            Some(status) => format!("it ended: {status}"),
            None => "it did not start, or did not get to its end".to_string(),
        };
        writeln!(out, "  control printed no summary ({why}): its latency histograms are lost")?;
    } else {
        write_latency_table(out, s)?;
    }
    if let Some(services) = s["services"].as_object() {
        for (name, v) in services {
            writeln!(out, "  {name:<20} {v}")?;
        }
    }
    if let Some(m) = s.get("mission_result") {
        writeln!(out, "  mission: {m}")?;
    }
    if let Some(d) = s.get("control_died") {
        writeln!(out, "  control died: {d}")?;
    }
    if let Some(summary) = s.get("record").and_then(|r| r["summary"].as_str()) {
        writeln!(out, "  recorded {summary}")?;
    }
    for (name, p) in s["processes"].as_object().into_iter().flatten() {
        let starts = p["starts"].as_u64().unwrap_or(0);
        if starts > 1 || p["restarting"] == true {
            let end = if p["restarting"] == true { ", still restarting at the end" } else { "" };
            writeln!(out, "  {name}: started {starts} times{end}; exits {}", p["exits"])?;
        }
        if let Some(left) = p["left_behind"].as_str() {
            writeln!(out, "  {name}: {left}")?;
        }
    }
    if let Some(line) = s["host_steal"]["summary"].as_str() {
        writeln!(out, "  {line}")?;
    }
    writeln!(out, "  logs, histograms and summaries: {}", s["run_dir"].as_str().unwrap_or("?"))?;
    Ok(())
}

fn write_latency_table(out: &mut impl Write, s: &Value) -> std::io::Result<()> {
    writeln!(
        out,
        "  {:<14} {:>8} {:>10} {:>10} {:>10} {:>10} {:>10} {:>7}",
        "stage", "count", "p50 us", "p99 us", "p99.9 us", "max us", "deadline", "misses"
    )?;
    for stage in ["wake_lateness", "compute", "cycle", "pose_age", "end_to_end"] {
        let h = &s[stage];
        let us = |k: &str| h[k].as_f64().unwrap_or(0.0) / 1000.0;
        writeln!(
            out,
            "  {:<14} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>7}",
            stage,
            h["count"],
            us("p50_ns"),
            us("p99_ns"),
            us("p999_ns"),
            us("max_ns"),
            us("deadline_ns"),
            h["deadline_misses"]
        )?;
    }
    writeln!(out, "  cycles {}, cycles with a missed deadline {}", s["cycles"], s["deadline_misses"])?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{run_failure, write_table};

    /// A terminal that closed: every write fails.
    struct Closed;

    impl std::io::Write for Closed {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from_raw_os_error(libc::EIO))
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Err(std::io::Error::from_raw_os_error(libc::EIO))
        }
    }

    #[test]
    fn the_table_is_written_and_a_closed_terminal_is_an_error_not_a_panic() {
        let summary = serde_json::json!({ "mission": "hover", "result": "ok", "run_dir": "runs/x" });
        let mut table = Vec::new();
        write_table(&mut table, &summary).unwrap();
        let table = String::from_utf8(table).unwrap();
        assert!(table.starts_with("quadpipe up: hover (?), 0.0 s, result: ok\n"), "{table}");
        assert!(table.ends_with("logs, histograms and summaries: runs/x\n"), "{table}");
        assert_eq!(write_table(&mut Closed, &summary).unwrap_err().raw_os_error(), Some(libc::EIO));
    }

    #[test]
    fn a_flyaway_fails_the_run_beside_a_driver_left_ended_and_what_ended_the_run_is_told_alone() {
        assert_eq!(run_failure(None, false, None), None, "a clean run");
        assert!(run_failure(None, true, None).is_some_and(|f| f.starts_with("flyaway")));
        let both = run_failure(None, true, Some("mocap ended")).unwrap();
        assert!(both.starts_with("mocap ended; flyaway"), "{both}");
        assert_eq!(run_failure(None, false, Some("mocap ended")).as_deref(), Some("mocap ended"));
        let died = run_failure(Some("control died (SIGKILL)".into()), true, Some("mocap ended"));
        assert_eq!(died.as_deref(), Some("control died (SIGKILL)"));
    }
}
