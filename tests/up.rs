//! Issue 5: `quadpipe up` with every real process, against the simulated world.

mod common;

use common::{allowed_cpus, instance, quadpipe, quadpipe_bin, repo_root, threads};
use quadpipe_shared::failsafe::FailsafeState;
use quadpipe_shared::fsm::QuadState;
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{FcOutput, FcSource, Telemetry};
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn run_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("run-{name}"))
}

fn up_args(inst: &str, mission: &str, duration: &str) -> Vec<String> {
    let dir = run_dir(inst);
    ["up", "--mission", mission, "--duration", duration, "--json", "--quiet", "--instance", inst, "--run-dir"]
        .iter()
        .map(|s| s.to_string())
        .chain([dir.display().to_string()])
        .collect()
}

fn spawn_up(args: &[String]) -> Child {
    Command::new(quadpipe_bin())
        .args(args)
        .current_dir(repo_root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("quadpipe up starts")
}

/// Processes whose command line names this instance.
fn processes_of(inst: &str) -> Vec<(u32, String)> {
    let mut found = Vec::new();
    let needle = format!("--instance\0{inst}\0");
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let text = String::from_utf8_lossy(&cmdline).to_string();
        if text.contains(&needle) && !text.starts_with(&format!("{}\0up\0", quadpipe_bin())) {
            found.push((pid, text.replace('\0', " ")));
        }
    }
    found
}

/// Whether a command line runs the service `name` (as `quadpipe-NAME` or `quadpipe service NAME`).
fn runs_service(cmdline: &str, name: &str) -> bool {
    let mut words = cmdline.split(' ');
    let program = words.next().unwrap_or_default();
    program.ends_with(&format!("quadpipe-{name}")) || (words.next() == Some("service") && words.next() == Some(name))
}

/// Waits (bounded) until the service `name` of the instance runs.
fn wait_for_process(inst: &str, what: &str, timeout: Duration) -> u32 {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some((pid, _)) = processes_of(inst).into_iter().find(|(_, c)| runs_service(c, what)) {
            return pid;
        }
        assert!(Instant::now() < deadline, "no {what} process of instance {inst} within {timeout:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (bounded) until the supervisor has logged `line` in the run directory's up.log.
fn wait_for_log(inst: &str, line: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    let log = run_dir(inst).join("up.log");
    loop {
        if std::fs::read_to_string(&log).is_ok_and(|s| s.contains(line)) {
            return;
        }
        assert!(Instant::now() < deadline, "{line:?} not in {} within {timeout:?}", log.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (bounded) until the instance flies: control's telemetry shows the hover mission in
/// force with the failsafe nominal and no fault (so its poses are trusted), and the
/// flight-controller driver sends frames made from control's PWM. What a test that kills a
/// process mid-flight needs first. Watches on a bus node of its own, gone when it returns (so
/// `up` finds nothing of it left at the end).
fn wait_until_flying(inst: &str, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    let bus = Bus::open(inst, "up-test-watch").expect("a bus node on the instance");
    let (mut telemetry, mut fc) = (None, None);
    let mut telemetry_buf = [Telemetry::default(); 64];
    let mut fc_buf = [FcOutput::default(); 64];
    let (mut hovering, mut fc_on_control) = (false, false);
    let mut last: Option<Telemetry> = None;
    loop {
        if telemetry.is_none() {
            telemetry = bus.tap(&ipc::TELEMETRY).expect("tap on telemetry");
        }
        if fc.is_none() {
            fc = bus.tap(&ipc::FC_OUTPUT).expect("tap on fc output");
        }
        if let Some(tap) = &telemetry {
            let (n, _) = ipc::drain(&tap.subscriber, &mut telemetry_buf, 1024);
            let got = &telemetry_buf[..n];
            hovering |= got.iter().any(|t| {
                t.quad_state == QuadState::Hover as u8 && t.failsafe == FailsafeState::Nominal as u8 && t.faults == 0
            });
            last = got.last().copied().or(last);
        }
        if let Some(tap) = &fc {
            let (n, _) = ipc::drain(&tap.subscriber, &mut fc_buf, 1024);
            fc_on_control |= fc_buf[..n].iter().any(|f| f.source == FcSource::Control as u8 && f.pwm_seq != 0);
        }
        if hovering && fc_on_control {
            return;
        }
        let last = last.map(|t| (t.cycle, t.quad_state, t.failsafe, t.faults));
        assert!(
            Instant::now() < deadline,
            "instance {inst} not flying within {timeout:?}: hovering with all clear {hovering}, fc on \
             control's PWM {fc_on_control}; last telemetry (cycle, quad_state, failsafe, faults) {last:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits for `up` to exit (at most 90 s: the longest run here is 20 s, with restarts) and
/// hands back its exit code, JSON summary and stderr.
fn finish(child: Child) -> (Option<i32>, Value, String) {
    finish_within(child, Duration::from_secs(90))
}

/// As `finish`, failing (and killing `up`) if it has not exited `within`.
fn finish_within(mut child: Child, within: Duration) -> (Option<i32>, Value, String) {
    let read_all = |mut pipe: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            let _ = pipe.read_to_end(&mut bytes);
            bytes
        })
    };
    let stdout = read_all(Box::new(child.stdout.take().expect("up's stdout is piped")));
    let stderr = read_all(Box::new(child.stderr.take().expect("up's stderr is piped")));
    let deadline = Instant::now() + within;
    let status = loop {
        if let Some(status) = child.try_wait().expect("up can be waited for") {
            break status;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            let stderr = String::from_utf8_lossy(&stderr.join().unwrap_or_default()).to_string();
            panic!("up did not exit within {within:?} (killed); stderr:\n{stderr}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = String::from_utf8_lossy(&stderr.join().unwrap_or_default()).to_string();
    let stdout = stdout.join().unwrap_or_default();
    let json = serde_json::from_slice(&stdout).unwrap_or_else(|e| panic!("no JSON summary ({e}); stderr:\n{stderr}"));
    (status.code(), json, stderr)
}

/// With more than one CPU, control runs alone on its configured CPU: every thread of the
/// supervisor and of every other service is kept off it.
fn assert_control_has_its_cpu_to_itself(inst: &str, up_pid: u32) {
    let control_cpu = quadpipe_shared::config::Config::load_default().expect("default config").control_loop.cpu;
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    if cpus <= control_cpu {
        eprintln!("only {cpus} CPU(s): control_loop.cpu {control_cpu} cannot be kept free here");
        return;
    }
    let control = wait_for_process(inst, "control", Duration::from_secs(10));
    assert_eq!(allowed_cpus(control, control), Some(vec![control_cpu]), "control's loop thread");
    let others = processes_of(inst).into_iter().map(|(pid, _)| pid).filter(|p| *p != control);
    for pid in others.chain([up_pid]) {
        for tid in threads(pid) {
            if let Some(allowed) = allowed_cpus(pid, tid) {
                assert!(!allowed.contains(&control_cpu), "pid {pid} thread {tid} may run on {allowed:?}");
            }
        }
    }
}

fn count(v: &Value, stage: &str) -> f64 {
    v[stage]["count"].as_f64().unwrap_or_else(|| panic!("no {stage}.count in {v}"))
}

fn assert_clean(inst: &str, summary: &Value) {
    assert_eq!(summary["leftover_resources"], serde_json::json!([]), "iceoryx2 files left behind");
    assert!(processes_of(inst).is_empty(), "processes left: {:?}", processes_of(inst));
    assert!(quadpipe_shared::ipc::residual_files(inst).is_empty());
}

#[test]
fn hover_runs_every_stage_counts_every_event_and_leaves_nothing_behind() {
    let _one = common::one_up_at_a_time();
    let inst = instance("hover");
    let up = spawn_up(&up_args(&inst, "hover", "8"));
    wait_for_log(&inst, "all services ready", Duration::from_secs(30));
    assert_control_has_its_cpu_to_itself(&inst, up.id());
    let (code, s, stderr) = finish(up);
    assert_eq!(code, Some(0), "{stderr}");
    let warnings = s["rt"]["warnings"].as_array().cloned().unwrap_or_default();
    assert!(!warnings.iter().any(|w| w.as_str().is_some_and(|w| w.contains("does not exist"))), "{warnings:?}");
    let cycles = s["cycles"].as_f64().unwrap();
    let control_s = s["control_seconds"].as_f64().unwrap();
    let expected = control_s * 1000.0;
    assert!((cycles - expected).abs() <= 0.05 * expected, "cycles {cycles} in {control_s} s");
    for stage in ["wake_lateness", "compute", "cycle"] {
        assert_eq!(count(&s, stage), cycles, "{stage}");
    }
    let poses = s["services"]["mocap/pose"]["received"].as_f64().unwrap();
    assert!((poses - 120.0 * control_s).abs() <= 0.05 * 120.0 * control_s, "poses {poses}");
    // Poses that came bunched in one cycle (the simulator or the driver stalled) are flown on
    // as one, the newest, and counted once.
    let superseded = s["poses_superseded"].as_f64().unwrap();
    for stage in ["pose_age", "end_to_end"] {
        let n = count(&s, stage);
        assert!(n <= poses, "{stage} counted {n} for {poses} poses");
        assert!(
            (n + superseded - poses).abs() <= 0.05 * poses,
            "{stage} counted {n} (+{superseded} superseded) for {poses} poses"
        );
    }
    for input in ["mocap/pose", "rc/input", "servo/status"] {
        let svc = &s["services"][input];
        assert_eq!(svc["lost"], 0, "{input} lost samples: {}", s["services"]);
        // Control starts last and stops first: it sees a window of what the driver published.
        let (published, received) = (svc["published"].as_u64().unwrap(), svc["received"].as_u64().unwrap());
        assert!(received > 0 && received <= published, "{input}: {svc}");
    }
    // The flight-controller driver runs before control starts and after it stops: every PWM
    // sample control published reached it, unless the driver's loop stalled for longer than
    // the PWM buffer holds (a host stall of its CPU; then it counts what it lost).
    let pwm = &s["services"]["control/pwm"];
    let (published, received, lost) =
        (pwm["published"].as_u64(), pwm["received_by_fc"].as_u64(), pwm["lost_by_fc"].as_u64());
    assert_eq!(published, received.zip(lost).map(|(r, l)| r + l), "{pwm}");
    let fc = &s["drivers"]["fc"]["fc"];
    let period_ns = quadpipe_shared::config::Config::load_default().expect("default config").period_ns();
    let buffer_span_ns = u64::try_from(quadpipe_shared::ipc::PWM.buffer).unwrap() * period_ns;
    let fc_kept_up = fc["longest_tick_gap_ns"].as_u64().unwrap() < buffer_span_ns;
    assert!(lost == Some(0) || !fc_kept_up, "the fc driver kept up and still lost PWM: {pwm}, {fc}");
    // The simulator's ptys stay up for the whole run: no serial driver lost its line.
    for driver in ["fc", "rc", "servo"] {
        let line = &s["drivers"][driver][driver]["line"];
        assert_eq!(line["line_failures"], 0, "{driver}: {line}");
    }
    assert_eq!(s["final_state"]["quad"], "hover");
    assert_eq!(s["mission_result"]["flyaway"], false);
    // What the host took from each CPU over the run, for every CPU online; each burst within it.
    let steal = &s["host_steal"];
    let by_cpu = steal["ms_by_cpu"].as_object().unwrap_or_else(|| panic!("host_steal: {steal}"));
    let online: std::collections::BTreeSet<String> =
        quadpipe_shared::cpus::online_cpus().iter().map(usize::to_string).collect();
    assert_eq!(by_cpu.keys().cloned().collect::<std::collections::BTreeSet<_>>(), online, "{steal}");
    for burst in steal["bursts"].as_array().unwrap() {
        let cpu_total = by_cpu[&burst["cpu"].to_string()].as_f64().unwrap();
        assert!(burst["ms"].as_f64().unwrap() <= cpu_total, "{steal}");
        assert!(burst["t_s"].as_f64().unwrap() <= s["run_seconds"].as_f64().unwrap() + 1.0, "{steal}");
    }
    assert_eq!(steal["summary"].is_null(), by_cpu.values().all(|ms| ms == 0.0), "{steal}");
    assert_clean(&inst, &s);
}

/// The flight controller passed the RC through once control's newest PWM was 50 ms old: its
/// watchdog checks every millisecond, later when the host stalled the driver's loop (it reports
/// its longest gap between ticks). Returns the PWM's age at the switch, in ms.
fn assert_passed_through_on_the_watchdog(s: &Value) -> f64 {
    let switch = &s["control_died"]["passthrough"];
    let age = switch["pwm_age_at_switch_ms"].as_f64().unwrap_or_else(|| panic!("no passthrough switch: {s}"));
    let fc_gap_ms = s["drivers"]["fc"]["fc"]["longest_tick_gap_ns"]
        .as_f64()
        .unwrap_or_else(|| panic!("no fc tick gap: {}", s["drivers"]))
        / 1e6;
    let latest_ms = 53.0_f64.max(50.0 + fc_gap_ms + 1.0);
    assert!((50.0..=latest_ms).contains(&age), "switched with PWM {age} ms old (fc's longest tick gap {fc_gap_ms} ms)");
    age
}

/// Starts `up` hovering for `duration` s and returns it once it flies on control's PWM, with
/// the pid of its `service` process.
fn flying_up(inst: &str, duration: &str, service: &str) -> (Child, u32) {
    let child = spawn_up(&up_args(inst, "hover", duration));
    wait_for_log(inst, "all services ready", Duration::from_secs(20));
    let pid = wait_for_process(inst, service, Duration::from_secs(5));
    wait_until_flying(inst, Duration::from_secs(10));
    (child, pid)
}

/// Starts a 20 s hover, waits until it flies on control's PWM, then SIGKILLs its control
/// process.
fn up_with_control_killed(inst: &str) -> Child {
    let (child, control) = flying_up(inst, "20", "control");
    common::kill(control, libc::SIGKILL);
    child
}

#[test]
fn control_killed_hands_over_to_rc_passthrough_then_up_stops_and_the_next_up_is_clean() {
    let _one = common::one_up_at_a_time();
    let inst = instance("kill");
    // Control keeps its CPU out of idle states, a setting that outlives it: `up` puts it back.
    let cpu = quadpipe_shared::config::Config::load_default().expect("default config").control_loop.cpu;
    let idle_limit = || quadpipe_control::idle_hold::idle_limit(cpu);
    let before = idle_limit();
    let (child, control) = flying_up(&inst, "20", "control");
    let while_flying = idle_limit();
    common::kill(control, libc::SIGKILL);
    let (code, s, stderr) = finish(child);
    assert_ne!(code, Some(0), "up must fail when control dies: {stderr}");
    let died = &s["control_died"];
    assert!(died["status"].as_str().unwrap().contains("SIGKILL"), "{died}");
    assert_passed_through_on_the_watchdog(&s);
    assert_clean(&inst, &s);
    // SAFETY: geteuid has no preconditions.
    if before.is_some() && unsafe { libc::geteuid() } == 0 {
        assert_eq!(while_flying.as_deref(), Some(quadpipe_control::idle_hold::NO_IDLE), "CPU {cpu} while control flew");
    }
    assert_eq!(idle_limit(), before, "CPU {cpu}'s idle-state limit after control was killed: {stderr}");

    let (code, s, stderr) = finish(spawn_up(&up_args(&inst, "hover", "2")));
    assert_eq!(code, Some(0), "the next up: {stderr}");
    assert_clean(&inst, &s);
}

#[test]
fn a_stalled_control_is_killed_and_counts_as_dead_but_a_stop_shorter_than_the_stall_timeout_is_ridden_out() {
    let _one = common::one_up_at_a_time();
    let inst = instance("stall");
    let (child, control) = flying_up(&inst, "20", "control");
    // Stopped for 0.15 s: the flight controller passes the RC through, then takes control's
    // PWM again; `up` (supervisor.control_stall_s 0.5) leaves it be.
    common::kill(control, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(150));
    common::kill(control, libc::SIGCONT);
    wait_until_flying(&inst, Duration::from_secs(10));
    // Stopped for good.
    common::kill(control, libc::SIGSTOP);
    let (code, s, stderr) = finish(child);
    assert_ne!(code, Some(0), "up must fail when control stalls: {stderr}");
    let log = std::fs::read_to_string(run_dir(&inst).join("up.log")).expect("up.log");
    assert_eq!(log.matches("control stalled").count(), 1, "the short stop is not a stall:\n{log}");
    assert!(s["result"].as_str().is_some_and(|r| r.contains("stalled")), "{}", s["result"]);
    let died = &s["control_died"];
    assert!(died["status"].as_str().unwrap().contains("SIGKILL"), "{died}");
    let stalled = &died["stalled"];
    assert!(stalled["process_state"].as_str().is_some_and(|p| p.contains("stopped by a signal")), "{stalled}");
    let silent_s = stalled["silent_s"].as_f64().unwrap_or_else(|| panic!("{stalled}"));
    assert!((0.5..2.0).contains(&silent_s), "killed after {silent_s} s of silence");
    let age = assert_passed_through_on_the_watchdog(&s);
    // Counted from control's last telemetry, stamped in the same cycle as its last PWM.
    let after_ms = died["passthrough"]["after_death_ms"].as_f64().unwrap_or_else(|| panic!("{died}"));
    assert!((after_ms - age).abs() < 2.0, "switched {after_ms} ms after the last telemetry, PWM {age} ms old");
    assert!(s["run_seconds"].as_f64().unwrap() < 20.0, "ended by the stall, not --duration: {}", s["run_seconds"]);
    assert_clean(&inst, &s);
}

#[test]
fn ctrl_c_during_controls_grace_period_still_ends_the_run_as_failed() {
    let _one = common::one_up_at_a_time();
    let inst = instance("killint");
    let child = up_with_control_killed(&inst);
    wait_for_log(&inst, "control is dead", Duration::from_secs(5));
    common::kill(child.id(), libc::SIGINT);
    let (code, s, stderr) = finish(child);
    assert_ne!(code, Some(0), "control died, then Ctrl-C in its grace period: {stderr}");
    assert!(s["result"].as_str().is_some_and(|r| r.contains("control died")), "{}", s["result"]);
    assert!(s["control_died"]["status"].as_str().unwrap().contains("SIGKILL"), "{}", s["control_died"]);
    assert_clean(&inst, &s);
}

/// A hangup (the terminal closed, an ssh session dropped) stops `up` as Ctrl-C does: every
/// child stopped, the summary printed, nothing left. By default it would kill `up` outright.
#[test]
fn a_hangup_mid_flight_stops_everything_cleanly_like_ctrl_c() {
    let _one = common::one_up_at_a_time();
    let inst = instance("hangup");
    let (child, _) = flying_up(&inst, "20", "control");
    common::kill(child.id(), libc::SIGHUP);
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(s["result"], "ok", "{stderr}");
    assert!(s["run_seconds"].as_f64().unwrap() < 20.0, "ended by the hangup, not --duration: {}", s["run_seconds"]);
    assert!(s["cycles"].as_u64().unwrap() > 0, "{s}");
    assert_clean(&inst, &s);
}

/// A systemd stop of a unit running `up` (KillMode=control-group) sends SIGTERM to `up` and to
/// each of its children at once: their exits are the stop's, not failures, and the run ends as
/// cleanly as on Ctrl-C.
#[test]
fn sigterm_to_up_and_every_child_at_once_ends_the_run_cleanly() {
    let _one = common::one_up_at_a_time();
    let inst = instance("unitstop");
    let (child, _) = flying_up(&inst, "20", "control");
    let children: Vec<u32> = processes_of(&inst).into_iter().map(|(pid, _)| pid).collect();
    assert!(children.len() >= 6, "the simulator, 4 drivers and control: {:?}", processes_of(&inst));
    common::kill(child.id(), libc::SIGTERM);
    for pid in children {
        common::kill(pid, libc::SIGTERM);
    }
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(s["result"], "ok", "{stderr}");
    assert!(s["run_seconds"].as_f64().unwrap() < 20.0, "ended by the stop, not --duration: {}", s["run_seconds"]);
    assert_clean(&inst, &s);
}

#[test]
fn a_killed_mocap_driver_is_restarted_and_the_pose_stream_resumes() {
    let _one = common::one_up_at_a_time();
    let inst = instance("mocap");
    // Control flies on the first driver's poses before it goes.
    let (child, mocap) = flying_up(&inst, "8", "mocap");
    common::kill(mocap, libc::SIGKILL);
    wait_for_log(&inst, "mocap is back", Duration::from_secs(5));
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(s["processes"]["mocap"]["starts"], 2, "{}", s["processes"]);
    let pose = &s["services"]["mocap/pose"];
    assert_eq!(pose["publishers"], 2, "poses from the restarted driver arrived: {pose}");
    assert_eq!(pose["lost"], 0, "{pose}");
    // Pose resumed: nominal again once the new driver was back and its poses trusted (0.5 s).
    let back_s = s["processes"]["mocap"]["back_s"].as_array().and_then(|b| b.last()).and_then(Value::as_f64);
    let back_s = back_s.unwrap_or_else(|| panic!("when mocap was back: {}", s["processes"]));
    common::assert_recovered_by(&s, back_s + 1.0);
    assert_clean(&inst, &s);
}

/// `supervisor.restart = "on-failure"` (the default, as the drivers' units): a driver stopped
/// cleanly (SIGTERM, exit 0) is not a failure, so it is not restarted; the rest fly on without
/// it to the end of `--duration`, and the run then fails, naming it.
#[test]
fn a_driver_stopped_cleanly_is_not_restarted_and_the_run_fails_at_its_end() {
    let _one = common::one_up_at_a_time();
    let inst = instance("mocapterm");
    let (child, mocap) = flying_up(&inst, "6", "mocap");
    common::kill(mocap, libc::SIGTERM);
    wait_for_log(&inst, "mocap ended (exit code 0) and was not restarted", Duration::from_secs(5));
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(1), "{stderr}");
    let result = s["result"].as_str().unwrap_or_default();
    assert!(result.contains("mocap ended") && result.contains("on-failure"), "{result}");
    assert_eq!(s["processes"]["mocap"]["starts"], 1, "{}", s["processes"]);
    // Flown on to the end: the pose missing is the failsafe's business.
    assert!(s["control_seconds"].as_f64().unwrap() > 5.0, "control ran {} s", s["control_seconds"]);
    assert!(s["failsafe_events"].as_array().is_some_and(|e| !e.is_empty()), "no failsafe event without poses");
    assert_clean(&inst, &s);
}

#[test]
fn a_stopped_mocap_driver_is_killed_for_its_stall_and_restarted_and_the_pose_stream_resumes() {
    let _one = common::one_up_at_a_time();
    let inst = instance("mocapstall");
    let (child, mocap) = flying_up(&inst, "8", "mocap");
    // Alive, but its loop no longer feeds the watchdog `up` gave it (supervisor.driver_stall_s 1 s).
    common::kill(mocap, libc::SIGSTOP);
    wait_for_log(&inst, "mocap is back", Duration::from_secs(10));
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    let log = std::fs::read_to_string(run_dir(&inst).join("up.log")).expect("up.log");
    let stalled = log.lines().find(|l| l.contains("mocap stalled")).unwrap_or_else(|| panic!("{log}"));
    assert!(stalled.contains("stopped by a signal"), "{stalled}");
    let mocap_s = &s["processes"]["mocap"];
    assert_eq!(mocap_s["starts"], 2, "{mocap_s}");
    assert_eq!(mocap_s["killed_for_stalls"], 1, "{mocap_s}");
    assert!(mocap_s["exits"][0].as_str().is_some_and(|e| e.contains("SIGKILL") && e.contains("stall")), "{mocap_s}");
    for other in ["rc", "servo", "fc"] {
        assert_eq!(s["processes"][other]["killed_for_stalls"], 0, "{other} fed its watchdog: {}", s["processes"]);
    }
    assert_eq!(s["services"]["mocap/pose"]["publishers"], 2, "{}", s["services"]["mocap/pose"]);
    let back_s = mocap_s["back_s"].as_array().and_then(|b| b.last()).and_then(Value::as_f64);
    common::assert_recovered_by(&s, back_s.unwrap_or_else(|| panic!("{mocap_s}")) + 1.0);
    assert_clean(&inst, &s);
}

#[test]
fn a_stopped_simulator_is_killed_for_its_stall_and_fails_the_run() {
    let _one = common::one_up_at_a_time();
    let inst = instance("simstall");
    let (child, sim) = flying_up(&inst, "20", "sim");
    // A world that stands still would otherwise fly on, its drivers' inputs silent, to --duration.
    common::kill(sim, libc::SIGSTOP);
    let (code, s, stderr) = finish(child);
    assert_ne!(code, Some(0), "{stderr}");
    let result = s["result"].as_str().unwrap_or_default();
    assert!(result.contains("simulator died") && result.contains("(SIGKILL), by up for its stall"), "{result}");
    assert_eq!(s["processes"]["sim"]["killed_for_stalls"], 1, "{}", s["processes"]);
    assert!(s["run_seconds"].as_f64().unwrap() < 20.0, "ended by the stall, not --duration: {}", s["run_seconds"]);
    assert_clean(&inst, &s);
}

/// A process frozen by a cgroup-v1 freezer cgroup of the test's own: it reads D in /proc, and
/// SIGKILL does not end it until it is thawed, as with a process stuck on a hung device. Thawed
/// (a SIGKILL pending then ends it) and removed when dropped.
struct Frozen {
    cgroup: PathBuf,
    pid: u32,
}

impl Frozen {
    /// `None` where this kernel has no cgroup-v1 freezer to use (a cgroup-v2-only host, whose
    /// freezer lets SIGKILL through, or no permission).
    fn freeze(pid: u32, test: &str) -> Option<Self> {
        let cgroup =
            PathBuf::from("/sys/fs/cgroup/freezer").join(format!("quadpipe-test-{test}-{}", std::process::id()));
        std::fs::create_dir(&cgroup).ok()?;
        let frozen = Self { cgroup, pid };
        std::fs::write(frozen.cgroup.join("cgroup.procs"), pid.to_string()).expect("moved into the freezer cgroup");
        std::fs::write(frozen.cgroup.join("freezer.state"), "FROZEN").expect("frozen");
        let state = || std::fs::read_to_string(frozen.cgroup.join("freezer.state")).unwrap_or_default();
        common::until("the freezer cgroup frozen", Duration::from_secs(5), || state().trim() == "FROZEN");
        Some(frozen)
    }
}

impl Drop for Frozen {
    fn drop(&mut self) {
        let _ = std::fs::write(self.cgroup.join("freezer.state"), "THAWED");
        let deadline = Instant::now() + Duration::from_secs(10);
        while !quadpipe_shared::process::process_is_dead(self.pid) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = std::fs::remove_dir(&self.cgroup);
    }
}

/// Starts `up` hovering for `duration` s and, once it flies, freezes its `service` process:
/// `None` (`up` finished, why said) where there is no cgroup-v1 freezer.
fn up_with_a_frozen(inst: &str, duration: &str, service: &str) -> Option<(Child, u32, Frozen)> {
    let (child, pid) = flying_up(inst, duration, service);
    let Some(frozen) = Frozen::freeze(pid, inst) else {
        eprintln!("no cgroup-v1 freezer here (/sys/fs/cgroup/freezer): a process stuck in the kernel cannot be made");
        drop(finish(child));
        return None;
    };
    Some((child, pid, frozen))
}

/// Thaws the frozen process (its pending SIGKILL then ends it), waits until the instance has no
/// process left, and checks that the next `up` on it runs and leaves nothing behind.
fn thaw_then_the_next_up_is_clean(frozen: Frozen, inst: &str) {
    drop(frozen);
    common::until("the thawed process gone", Duration::from_secs(10), || processes_of(inst).is_empty());
    let (code, s, stderr) = finish(spawn_up(&up_args(inst, "hover", "2")));
    assert_eq!(code, Some(0), "the next up: {stderr}");
    assert_clean(inst, &s);
}

#[test]
fn a_driver_that_outlives_its_sigkill_is_given_up_and_left_behind_and_up_still_ends() {
    let _one = common::one_up_at_a_time();
    let inst = instance("mocapstuck");
    let Some((child, mocap, frozen)) = up_with_a_frozen(&inst, "8", "mocap") else { return };
    let started = Instant::now();
    // supervisor.driver_stall_s 1 s, then stop_timeout_s 2 s after its SIGKILL.
    wait_for_log(&inst, "mocap not exited 2s after SIGKILL", Duration::from_secs(10));
    let (code, s, stderr) = finish_within(child, Duration::from_secs(30));
    assert_ne!(code, Some(0), "{stderr}");
    assert!(started.elapsed() < Duration::from_secs(20), "up took {:?} to end an 8 s flight", started.elapsed());
    let log = std::fs::read_to_string(run_dir(&inst).join("up.log")).expect("up.log");
    let stalled = log.lines().find(|l| l.contains("mocap stalled")).unwrap_or_else(|| panic!("{log}"));
    assert!(stalled.contains("uninterruptible sleep"), "{stalled}");
    let result = s["result"].as_str().unwrap_or_default();
    assert!(result.contains("mocap not exited 2s after SIGKILL") && result.contains("cannot be restarted"), "{result}");
    let mocap_s = &s["processes"]["mocap"];
    assert_eq!(mocap_s["starts"], 1, "given up, not restarted: {mocap_s}");
    assert_eq!(mocap_s["killed_for_stalls"], 1, "{mocap_s}");
    let left = mocap_s["left_behind"].as_str().unwrap_or_else(|| panic!("{mocap_s}"));
    assert!(left.contains(&format!("left behind as pid {mocap}")), "{left}");
    for other in ["control", "rc", "servo", "fc", "sim"] {
        assert!(s["processes"][other]["left_behind"].is_null(), "{other}: {}", s["processes"][other]);
    }
    assert!(processes_of(&inst).iter().all(|(pid, _)| *pid == mocap), "{:?}", processes_of(&inst));
    // While it is there, the next `up` on the instance refuses and names it, as `check` does.
    let out = quadpipe(&["up", "--instance", &inst, "--duration", "1", "--json"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("stuck in the kernel: mocap pid {mocap}")), "{err}");
    let out = quadpipe(&["check", "--instance", &inst, "--json"]);
    let checks: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {out:?}"));
    let finding = checks["checks"].as_array().unwrap().iter().find(|c| c["check"] == "instance").unwrap().clone();
    assert!(
        finding["found"].as_str().unwrap().contains(&format!("stuck in the kernel: mocap pid {mocap}")),
        "{finding}"
    );
    thaw_then_the_next_up_is_clean(frozen, &inst);
}

#[test]
fn a_control_that_outlives_its_sigkill_counts_as_dead_and_ends_the_run() {
    let _one = common::one_up_at_a_time();
    let inst = instance("controlstuck");
    let Some((child, control, frozen)) = up_with_a_frozen(&inst, "20", "control") else { return };
    // Silent 0.5 s (supervisor.control_stall_s), SIGKILLed, given up 2 s later, then 2 s of grace.
    let (code, s, stderr) = finish_within(child, Duration::from_secs(30));
    assert_ne!(code, Some(0), "{stderr}");
    assert!(
        s["run_seconds"].as_f64().unwrap() < 20.0,
        "ended by control's death, not --duration: {}",
        s["run_seconds"]
    );
    let result = s["result"].as_str().unwrap_or_default();
    assert!(result.contains("control died") && result.contains("not exited 2s after SIGKILL"), "{result}");
    assert_passed_through_on_the_watchdog(&s);
    let left = s["processes"]["control"]["left_behind"].as_str().unwrap_or_else(|| panic!("{}", s["processes"]));
    assert!(left.contains(&format!("left behind as pid {control}")), "{left}");
    thaw_then_the_next_up_is_clean(frozen, &inst);
}

/// Exit 2 is a bad argument or configuration: a restart would fail the same way, so none is
/// tried (whatever `supervisor.restart` says, as the units' `RestartPreventExitStatus=2`).
#[test]
fn a_driver_whose_restart_finds_its_configuration_broken_is_not_retried_and_fails_the_run() {
    let _one = common::one_up_at_a_time();
    // Every mocap driver started from now on finds its configuration broken and exits 2 at once.
    let (inst, child) = up_whose_restarts_find("restart", "mocap", None, 4.0, |config| {
        std::fs::write(config, "not = [toml").unwrap();
    });
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(1), "{stderr}");
    assert_eq!(s["processes"]["mocap"]["starts"], 2, "the first start and 1 restart: {}", s["processes"]);
    assert_eq!(s["processes"]["mocap"]["exits"][1], "exit code 2", "{}", s["processes"]);
    let result = s["result"].as_str().unwrap_or_default();
    assert!(result.contains("mocap ended (exit code 2) and was not restarted: exit 2 is a bad"), "{result}");
    assert_clean(&inst, &s);
}

/// Starts `up` (hover, `duration` s) on a copy of the configuration (with `ready_timeout_s`
/// when given), waits until it flies, lets `change` alter the copy (which every driver started
/// from then on reads), and kills `driver`. Returns once `up` has begun restarting it.
fn up_whose_restarts_find(
    test: &str,
    driver: &str,
    ready_timeout_s: Option<f64>,
    duration: f64,
    change: impl FnOnce(&std::path::Path),
) -> (String, Child) {
    let config = common::temp_config_dir(test).join("default.toml");
    if let Some(timeout) = ready_timeout_s {
        let default = "ready_timeout_s = 10.0";
        let text = std::fs::read_to_string(&config).unwrap();
        assert!(text.contains(default), "the default config has {default}");
        // A serial driver's wait for its device may not exceed half the ready timeout.
        let device_wait = "device_wait_s = 5.0";
        assert!(text.contains(device_wait), "the default config has {device_wait}");
        let text = text
            .replace(default, &format!("ready_timeout_s = {timeout:?}"))
            .replace(device_wait, &format!("device_wait_s = {:?}", (timeout / 2.0).min(5.0)));
        std::fs::write(&config, text).unwrap();
    }
    let inst = instance(test);
    let mut args = up_args(&inst, "hover", &duration.to_string());
    args.extend(["--config".to_string(), config.display().to_string()]);
    let child = spawn_up(&args);
    wait_for_log(&inst, "all services ready", Duration::from_secs(20));
    // In AUTO on control's PWM first: an RC lost before the pilot's AUTO reached control leaves
    // it in MANUAL, on neutral sticks (SPEC §8), where the world's gusts carry it off.
    wait_until_flying(&inst, Duration::from_secs(10));
    let pid = wait_for_process(&inst, driver, Duration::from_secs(5));
    change(&config);
    common::kill(pid, libc::SIGKILL);
    wait_for_log(&inst, &format!("restarting {driver}"), Duration::from_secs(5));
    (inst, child)
}

/// [`up_whose_restarts_find`] a FIFO nobody writes as their configuration: every driver
/// started from then on blocks for ever reading it.
fn up_whose_restarts_hang(test: &str, driver: &str, ready_timeout_s: f64, duration: f64) -> (String, Child) {
    up_whose_restarts_find(test, driver, Some(ready_timeout_s), duration, |config| {
        std::fs::remove_file(config).unwrap();
        let fifo = std::ffi::CString::new(config.display().to_string()).unwrap();
        // SAFETY: mkfifo(3) with a NUL-terminated path we own.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o600) }, 0, "mkfifo {}", config.display());
    })
}

#[test]
fn a_restart_that_hangs_before_ready_holds_up_neither_the_end_of_the_run_nor_the_rest() {
    let _one = common::one_up_at_a_time();
    // A ready timeout far beyond the run: waiting for the hung restart would outlast it. The
    // servo driver and then RC: without them the vehicle holds and lands where it is, in the
    // geofence (without poses for that long the world's gusts would carry it out).
    let duration = 8.0;
    let (inst, child) = up_whose_restarts_hang("hang", "servo", 60.0, duration);
    // Meanwhile the rest is still supervised: a second crash is noticed and restarted too.
    let rc = wait_for_process(&inst, "rc", Duration::from_secs(5));
    common::kill(rc, libc::SIGKILL);
    wait_for_log(&inst, "restarting rc", Duration::from_secs(5));
    let (code, s, stderr) = finish(child);
    assert_eq!(code, Some(0), "the run ended at --duration with the restarts under way: {stderr}");
    let run_s = s["run_seconds"].as_f64().unwrap();
    assert!(run_s < duration + 4.0, "ended {run_s:.1} s after start, not at --duration {duration} + stopping");
    let processes = &s["processes"];
    for name in ["servo", "rc"] {
        assert_eq!(processes[name]["starts"], 2, "{processes}");
        assert_eq!(processes[name]["restarting"], true, "{processes}");
    }
    assert_eq!(processes["mocap"]["restarting"], false, "{processes}");
    assert!(stderr.contains("stopping while servo was still restarting"), "{stderr}");
    assert_clean(&inst, &s);
}

#[test]
fn a_restart_not_ready_in_time_is_killed_and_retried_as_the_policy_allows() {
    let _one = common::one_up_at_a_time();
    let (inst, child) = up_whose_restarts_hang("hangkill", "mocap", 1.0, 30.0);
    let (code, s, stderr) = finish(child);
    assert_ne!(code, Some(0), "{stderr}");
    assert!(s["result"].as_str().is_some_and(|r| r.contains("mocap failed more than 3 times")), "{}", s["result"]);
    let mocap = &s["processes"]["mocap"];
    assert_eq!(mocap["starts"], 4, "the first start and 3 restarts: {mocap}");
    assert_eq!(stderr.matches("mocap was not ready within 1 s: killing it").count(), 3, "{stderr}");
    for backing_off in ["restarting mocap in 0.50 s (restart 2", "restarting mocap in 1.00 s (restart 3"] {
        assert!(stderr.contains(backing_off), "no {backing_off:?} in {stderr}");
    }
    assert!(s["run_seconds"].as_f64().unwrap() < 20.0, "gave up well before --duration: {}", s["run_seconds"]);
    assert_clean(&inst, &s);
}

/// Restarts that fail at once (a port taken, a USB adapter gone for a second) do not use up
/// the policy's 3 within milliseconds: each after the first backs off (0.5 s, then 1 s), and the
/// third finds the port free again.
#[test]
fn restarts_that_fail_at_once_back_off_and_outlast_a_port_taken_for_a_second() {
    let _one = common::one_up_at_a_time();
    let inst = instance("backoff");
    let (child, mocap) = flying_up(&inst, "10", "mocap");
    let devices = std::fs::read_to_string(run_dir(&inst).join("devices.json")).unwrap();
    let devices: Value = serde_json::from_str(&devices).unwrap();
    let listen = devices["natnet_destination"].as_str().unwrap().to_string();
    // `up` paused while its mocap dies and the test takes the port, so that no restart gets it first.
    common::kill(child.id(), libc::SIGSTOP);
    common::kill(mocap, libc::SIGKILL);
    let mut taken = None;
    common::until("mocap's port free", Duration::from_secs(5), || {
        taken = std::net::UdpSocket::bind(&listen).ok();
        taken.is_some()
    });
    common::kill(child.id(), libc::SIGCONT);
    wait_for_log(&inst, "restarting mocap in 1.00 s (restart 3", Duration::from_secs(5));
    drop(taken);
    wait_for_log(&inst, "mocap is back", Duration::from_secs(5));
    let (_, s, stderr) = finish(child);
    let mocap = &s["processes"]["mocap"];
    assert_eq!(mocap["starts"], 4, "the first start and 3 restarts: {mocap}");
    for failed in [1, 2] {
        assert_eq!(mocap["exits"][failed], "exit code 1", "restart {failed} found the port taken: {mocap}");
    }
    assert_eq!(mocap["restarting"], false, "{mocap}");
    let driver_log = std::fs::read_to_string(run_dir(&inst).join("mocap.log")).unwrap();
    assert_eq!(driver_log.matches("cannot bind UDP").count(), 2, "{driver_log}");
    assert!(stderr.contains("restarting mocap in 0.50 s (restart 2"), "{stderr}");
    let result = s["result"].as_str().unwrap_or_default();
    assert!(!result.contains("mocap"), "{result}");
    assert_clean(&inst, &s);
}

#[test]
fn up_on_an_instance_held_by_a_stopped_process_refuses_and_names_it() {
    let _one = common::one_up_at_a_time();
    let inst = instance("heldstopped");
    let _on_failure = ipc::InstanceResidue(inst.clone());
    let (mut mocap, stdout, _stderr) = common::spawn_reading_lines(
        Command::new(quadpipe_bin())
            .args(["service", "mocap", "--listen", "127.0.0.1:0", "--instance", &inst, "--config"])
            .arg(repo_root().join("config/default.toml")),
    );
    let ready = common::lines_until(&stdout, "READY", Duration::from_secs(10));
    assert_eq!(ready.last().map(String::as_str), Some("READY"), "{ready:?}");
    let pid = mocap.id();
    // As a freeze whose injector was killed leaves it: SIGTERM alone would not end it.
    common::kill(pid, libc::SIGSTOP);
    let out = quadpipe(&["up", "--instance", &inst, "--duration", "1", "--json"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in ["is in use by live processes", "stopped by a signal", &format!("mocap pid {pid}"), "kill -CONT"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
    // `check` says so too, before a flight.
    let out = quadpipe(&["check", "--instance", &inst, "--json"]);
    let checks: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {out:?}"));
    let finding = checks["checks"].as_array().unwrap().iter().find(|c| c["check"] == "instance").unwrap().clone();
    assert_eq!(finding["verdict"], "warn", "{finding}");
    assert!(finding["found"].as_str().unwrap().contains(&format!("mocap pid {pid}")), "{finding}");
    common::kill(pid, libc::SIGCONT);
    common::kill(pid, libc::SIGTERM);
    assert!(mocap.wait_within(Duration::from_secs(10)).success(), "mocap, continued, stops on SIGTERM");
}

#[test]
fn bad_config_stops_up_before_anything_starts() {
    let _one = common::one_up_at_a_time();
    let dir = common::temp_config_dir("upbad");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap().replace("rate_hz = 1000.0", "rate_hz = -5.0");
    std::fs::write(&file, text).unwrap();
    let out = quadpipe(&["up", "--config", file.to_str().unwrap(), "--duration", "1", "--instance", &instance("bad")]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("control_loop.rate_hz"));
    assert!(processes_of(&instance("bad")).is_empty());
}

/// A scratch system file naming a profile that is not there, for `name`.
fn config_naming_a_missing_profile(name: &str) -> PathBuf {
    let dir = common::temp_config_dir(name);
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("\nprofile = \"tuned\"\n"), "the shipped system file names its profile");
    std::fs::write(&file, text.replace("\nprofile = \"tuned\"\n", "\nprofile = \"missing\"\n")).unwrap();
    file
}

#[test]
fn every_child_loads_the_profile_up_was_given_not_the_one_the_system_file_names() {
    let _one = common::one_up_at_a_time();
    let inst = instance("profileall");
    let file = config_naming_a_missing_profile("profileall");
    let profile = repo_root().join("config/profiles/tuned.toml");
    let mut args = up_args(&inst, "hover", "1");
    args.extend(["--config".into(), file.display().to_string(), "--profile".into(), profile.display().to_string()]);
    let (code, s, stderr) = finish(spawn_up(&args));
    assert!(!stderr.contains("exited before it was ready"), "{stderr}");
    assert_eq!(code, Some(0), "{s}\n{stderr}");
    for child in ["sim", "servo", "rc", "fc", "mocap", "control"] {
        let log = std::fs::read_to_string(run_dir(&inst).join(format!("{child}.log"))).unwrap_or_default();
        assert!(!log.contains("key `profile`"), "{child} looked for the system file's profile: {log}");
    }
    assert_clean(&inst, &s);
}

#[test]
fn a_system_file_naming_a_missing_profile_stops_up_before_anything_starts() {
    let _one = common::one_up_at_a_time();
    let inst = instance("profilemissing");
    let file = config_naming_a_missing_profile("profilemissing");
    let run_dir = run_dir(&inst);
    let _ = std::fs::remove_dir_all(&run_dir);
    let out = quadpipe(&[
        "up",
        "--config",
        file.to_str().unwrap(),
        "--duration",
        "1",
        "--instance",
        &inst,
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in ["default.toml", "key `profile` = \"missing\"", "missing.toml does not exist"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
    assert!(!run_dir.exists(), "nothing started, no run directory");
    assert!(processes_of(&inst).is_empty());
}
