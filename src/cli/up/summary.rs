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

/// The reports of the `scheduled` injections (their fault names, in schedule order), told to
/// stop: each reports at once, and all of them are waited for 5 s in all, not each. In schedule
/// order; one that did not report in time is there as an error.
pub(super) fn collect_fault_reports(reports: &mpsc::Receiver<(usize, Value)>, scheduled: &[String]) -> Vec<Value> {
    let give_up = Instant::now() + Duration::from_secs(5);
    let mut got: Vec<Option<Value>> = vec![None; scheduled.len()];
    while got.iter().any(Option::is_none) {
        match reports.recv_timeout(give_up.saturating_duration_since(Instant::now())) {
            Ok((index, r)) => {
                if let Some(slot) = got.get_mut(index) {
                    *slot = Some(r);
                }
            }
            Err(_) => break,
        }
    }
    got.into_iter()
        .zip(scheduled)
        .map(|(r, fault)| {
            r.unwrap_or_else(|| json!({ "fault": fault, "error": "no report within 5 s of being told to stop" }))
        })
        .collect()
}

/// Why an injection's report is a failure: its error (it could not run), or the problems it
/// found (a tune applied, a command nobody received, a killed process still alive).
fn fault_report_failed(report: &Value) -> Option<String> {
    if let Some(error) = report.get("error").filter(|e| !e.is_null()) {
        return Some(error.as_str().map_or_else(|| error.to_string(), str::to_string));
    }
    let problems: Vec<&str> = report["problems"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
    (!problems.is_empty()).then(|| problems.join("; "))
}

/// The injections' failure, naming the first that failed and counting the others.
pub(super) fn fault_failure(reports: &[Value]) -> Option<String> {
    let failed: Vec<(&Value, String)> = reports.iter().filter_map(|r| Some((r, fault_report_failed(r)?))).collect();
    let (first, why) = failed.first()?;
    let more = match failed.len() - 1 {
        0 => String::new(),
        n => format!(" (and {n} more: see `faults` in up.json)"),
    };
    Some(format!(
        "{} of {} fault injections failed: {}: {why}{more}",
        failed.len(),
        reports.len(),
        first["fault"].as_str().unwrap_or("?")
    ))
}

/// What else went wrong in a flight, besides what ended it.
#[derive(Debug, Default)]
pub(super) struct Found<'a> {
    /// A driver left ended (not restarted), and why.
    pub not_restarted: Option<&'a str>,
    pub flyaway: bool,
    /// Fault injections that failed ([`fault_failure`]).
    pub faults: Option<String>,
    /// The `--record` file's error.
    pub recording: Option<String>,
}

/// The run's failure: what ended it (a child's death, control's, a driver given up on, an
/// interrupted start-up), or else all that was `found`, in order (the first is then likely the
/// cause: a pose stream gone, say, before a flyaway).
pub(super) fn run_failure(ended_by: Option<String>, found: Found) -> Option<String> {
    const FLYAWAY: &str =
        "flyaway: in AUTO the vehicle left the geofence, or climbed or sank faster than failsafe.max_vertical_speed_mps";
    ended_by.or_else(|| {
        let all: Vec<String> = [
            found.not_restarted.map(str::to_string),
            found.flyaway.then(|| FLYAWAY.to_string()),
            found.faults,
            found.recording,
        ]
        .into_iter()
        .flatten()
        .collect();
        (!all.is_empty()).then(|| all.join("; "))
    })
}

impl Run<'_> {
    /// The run's failure once every child has stopped ([`run_failure`]), or else a child that
    /// outlived its SIGKILL (it is still there, and its services with it).
    pub(super) fn failure_at_the_end(
        &self,
        ended_by: Option<String>,
        flyaway: bool,
        fault_reports: &[Value],
    ) -> Option<String> {
        let recording = self
            .record_report
            .as_ref()
            .and_then(|r| Some(format!("recording {}: {}", r.path.display(), recording_failure(r)?)));
        let found = Found {
            not_restarted: self.not_restarted.first().map(String::as_str),
            flyaway,
            faults: fault_failure(fault_reports),
            recording,
        };
        run_failure(ended_by, found)
            .or_else(|| self.children.iter().find_map(|(name, c)| Some(format!("{name} {}", c.left_behind.as_ref()?))))
    }
}

/// Why a recording failed: its recorder's error, or a file without a single cycle in it.
fn recording_failure(report: &crate::cli::record::RecordReport) -> Option<String> {
    match (&report.error, report.records) {
        (Some(error), _) => Some(error.clone()),
        (None, 0) => Some("no cycle was recorded (control sent no record before the run ended)".into()),
        (None, _) => None,
    }
}

/// One line on the scheduled injections: how many acted cleanly, failed, or never came due.
fn faults_line(reports: &[Value]) -> String {
    let failed = reports.iter().filter(|r| fault_report_failed(r).is_some()).count();
    let not_reached = reports
        .iter()
        .filter(|r| fault_report_failed(r).is_none() && r["stopped"] == true && r["published"] == 0)
        .count();
    let injected = reports.len() - failed - not_reached;
    let mut line = format!("faults: {} scheduled, {injected} injected, {failed} failed", reports.len());
    if not_reached > 0 {
        line.push_str(&format!(", {not_reached} not reached (the flight ended first)"));
    }
    line
}

/// The summary as one line of JSON on stdout, a failed write as in [`print_table`].
pub(super) fn print_json(s: &Value) {
    quadpipe_shared::stdout_line!("{s}");
}

/// The summary as a table on stdout. A write whose reader went away (the terminal closed: `up`
/// stops cleanly on SIGHUP) is dropped, any other failure kept for the exit code
/// ([`quadpipe_shared::note_stdout`]); the summary is in the run directory's up.json anyway.
pub(super) fn print_table(s: &Value) {
    quadpipe_shared::note_stdout(write_table(&mut std::io::stdout().lock(), s));
}

/// The summary as a table.
fn write_table(out: &mut impl Write, s: &Value) -> std::io::Result<()> {
    // The flight (control's run, what --duration counts) first; the whole run with start-up
    // and shutdown after it.
    let flown = match s["control_seconds"].as_f64() {
        Some(flown) => format!("{flown:.1} s flown, "),
        None => String::new(),
    };
    writeln!(
        out,
        "quadpipe up: {} ({}), {flown}{:.1} s in all, result: {}",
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
    if let Some(reports) = s["faults"].as_array() {
        writeln!(out, "  {}", faults_line(reports))?;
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
    use super::{collect_fault_reports, fault_failure, run_failure, write_table, Found};
    use crate::cli::record::RecordReport;
    use crate::cli::up::test_run;
    use serde_json::json;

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
        assert!(table.starts_with("quadpipe up: hover (?), 0.0 s in all, result: ok\n"), "{table}");
        assert!(table.ends_with("logs, histograms and summaries: runs/x\n"), "{table}");
        assert_eq!(write_table(&mut Closed, &summary).unwrap_err().raw_os_error(), Some(libc::EIO));
        let flown = serde_json::json!({ "mission": "hover", "control_seconds": 10.01, "run_seconds": 11.6 });
        let mut table = Vec::new();
        write_table(&mut table, &flown).unwrap();
        let table = String::from_utf8(table).unwrap();
        assert!(table.starts_with("quadpipe up: hover (?), 10.0 s flown, 11.6 s in all, result: ?\n"), "{table}");
    }

    #[test]
    fn a_flyaway_fails_the_run_beside_a_driver_left_ended_and_what_ended_the_run_is_told_alone() {
        assert_eq!(run_failure(None, Found::default()), None, "a clean run");
        let flyaway = |not_restarted| Found { not_restarted, flyaway: true, ..Found::default() };
        assert!(run_failure(None, flyaway(None)).is_some_and(|f| f.starts_with("flyaway")));
        let both = run_failure(None, flyaway(Some("mocap ended"))).unwrap();
        assert!(both.starts_with("mocap ended; flyaway"), "{both}");
        let ended = Found { not_restarted: Some("mocap ended"), ..Found::default() };
        assert_eq!(run_failure(None, ended).as_deref(), Some("mocap ended"));
        let died = run_failure(Some("control died (SIGKILL)".into()), flyaway(Some("mocap ended")));
        assert_eq!(died.as_deref(), Some("control died (SIGKILL)"));
    }

    #[test]
    fn a_recording_that_failed_fails_the_run_naming_the_file_and_the_error() {
        let mut run = test_run(&["control"]);
        assert_eq!(run.failure_at_the_end(None, false, &[]), None, "a clean run");
        let mut report = RecordReport::default();
        report.path = "/tmp/flight.mcap".into();
        report.records = 10;
        run.record_report = Some(report.clone());
        assert_eq!(run.failure_at_the_end(None, false, &[]), None, "a recording without an error");
        report.error = Some("writing the file: No space left on device (os error 28)".into());
        run.record_report = Some(report);
        let failure = run.failure_at_the_end(None, false, &[]).expect("the run fails");
        assert_eq!(failure, "recording /tmp/flight.mcap: writing the file: No space left on device (os error 28)");
        let with_flyaway = run.failure_at_the_end(None, true, &[]).unwrap();
        assert!(with_flyaway.starts_with("flyaway") && with_flyaway.ends_with(&failure), "{with_flyaway}");
        let mut empty = RecordReport::default();
        empty.path = "/tmp/empty.mcap".into();
        run.record_report = Some(empty);
        let failure = run.failure_at_the_end(None, false, &[]).expect("an empty recording fails the run");
        assert!(failure.starts_with("recording /tmp/empty.mcap: no cycle was recorded"), "{failure}");
    }

    #[test]
    fn an_injection_that_failed_or_found_problems_fails_the_run_and_the_table_counts_them() {
        let clean = json!({ "fault": "pose-nan", "published": 1, "stopped": false, "problems": [] });
        let full =
            json!({ "fault": "pose-nan", "error": "iceoryx2: publisher on mocap/pose: ExceedsMaxSupportedPublishers" });
        let unheard =
            json!({ "fault": "rc-loss", "published": 2, "problems": ["nobody received the rc-loss on command"] });
        let not_reached = json!({ "fault": "kill mocap", "published": 0, "stopped": true, "problems": [] });
        let run = test_run(&["control"]);
        assert_eq!(run.failure_at_the_end(None, false, &[clean.clone(), not_reached.clone()]), None);
        let reports = [clean, full, unheard, not_reached];
        let failure = run.failure_at_the_end(None, false, &reports).expect("the run fails");
        assert_eq!(
            failure,
            "2 of 4 fault injections failed: pose-nan: iceoryx2: publisher on mocap/pose: \
             ExceedsMaxSupportedPublishers (and 1 more: see `faults` in up.json)"
        );
        let problems_alone = fault_failure(&reports[2..3]).unwrap();
        assert_eq!(problems_alone, "1 of 1 fault injections failed: rc-loss: nobody received the rc-loss on command");
        let summary = json!({ "mission": "hover", "result": failure, "run_dir": "runs/x", "faults": reports });
        let mut table = Vec::new();
        write_table(&mut table, &summary).unwrap();
        let table = String::from_utf8(table).unwrap();
        let line = "\n  faults: 4 scheduled, 1 injected, 2 failed, 1 not reached (the flight ended first)\n";
        assert!(table.contains(line), "{table}");
    }

    #[test]
    fn a_report_that_never_came_is_a_failed_injection_and_the_others_keep_their_place() {
        let (tx, rx) = std::sync::mpsc::channel();
        tx.send((1, json!({ "fault": "kill rc", "problems": [] }))).unwrap();
        // The thread of the first ended without a report.
        drop(tx);
        let scheduled = ["pose-nan".to_string(), "kill rc".to_string()];
        let reports = collect_fault_reports(&rx, &scheduled);
        assert_eq!(reports[0]["fault"], "pose-nan");
        assert!(reports[0]["error"].as_str().is_some_and(|e| e.starts_with("no report within 5 s")), "{reports:?}");
        assert_eq!(reports[1]["fault"], "kill rc");
        assert!(fault_failure(&reports).is_some_and(|f| f.starts_with("1 of 2 fault injections failed: pose-nan")));
    }
}
