//! quadpipe-control: the pinned, fixed-rate control loop. Each cycle it takes the newest
//! samples of every input from iceoryx2, runs the flight core and publishes PWM, servo goals
//! and telemetry, timing every stage against its deadline (SPEC §9, §10).
//!
//! The loop thread owns everything it touches; once a second it leaves a snapshot for a
//! reporter thread (`try_lock`, never blocking), which prints the live status line, and every
//! cycle it stores its cycle count, the heartbeat that thread passes on to systemd's watchdog
//! (`WatchdogSec=` in the unit) while the loop goes on.

pub mod bench;
pub mod cycle;
pub mod idle_hold;
pub mod latency;
pub mod noise;
pub mod phase;
pub mod recording;
pub mod rt;

use clap::Parser;
use cycle::{ControlLoop, Ports, INPUT_NAMES, OUTPUT_NAMES};
use latency::Stage;
use quadpipe_shared::failsafe::FailsafeState;
use quadpipe_shared::fsm::{ArmState, QuadState};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::pipeline::mission_state_json;
use quadpipe_shared::process::{self, monotonic_ns, stopping};
use quadpipe_shared::service::{parse_args, ServiceArgs};
use quadpipe_shared::stderr_line;
use quadpipe_shared::values;
use serde_json::{json, Value};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(name = "quadpipe-control", version, about = "The pinned fixed-rate control loop of quadpipe")]
pub struct Args {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Stop after this many seconds, at most 86400 [default: run until SIGINT, SIGTERM or SIGHUP].
    #[arg(long, value_parser = values::Number::run_seconds().hint(values::UNTIL_STOPPED))]
    pub duration: Option<f64>,
    /// Where to write control.hlog (HdrHistogram interval log) and control.json; created (with
    /// its parents) at start, and one that cannot be is a bad argument (exit 2).
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Do not pin, raise the priority, lock memory, request zero CPU latency or keep this CPU
    /// out of idle states (`control_loop.poll_control_cpu`), for shared development machines.
    #[arg(long)]
    pub no_rt: bool,
    /// Print no live status line.
    #[arg(long)]
    pub quiet: bool,
    /// Publish every cycle's inputs and outputs on control/record, for a recorder
    /// (`quadpipe up --record FILE` starts one and passes this), and a keyframe of the flight
    /// core's state once a second on control/keyframe (a recorder that joins later replays
    /// from it).
    #[arg(long)]
    pub record: bool,
    /// Only put back the idle-state limit of each CPU a control that died left held out of idle
    /// states (control_loop.poll_control_cpu), then exit; the unit's ExecStopPost= runs this.
    #[arg(long)]
    pub put_back_idle_limits: bool,
    /// Wait until process PID, the one that started this, has ended (at once if it has or is
    /// not this one's parent), then do what --put-back-idle-limits does. Control
    /// (and `quadpipe bench loop`) starts one of these beside itself while it holds its CPU out
    /// of idle states, so that one killed by hand does not leave it so; it ignores SIGINT,
    /// SIGTERM and SIGHUP.
    #[arg(long, value_name = "PID", conflicts_with = "put_back_idle_limits", value_parser = values::Whole::<u32>::range(1, u32::MAX as u64))]
    pub put_back_idle_limits_after: Option<u32>,
}

pub fn run(args: Vec<OsString>) -> ExitCode {
    let args: Args = match parse_args(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    if args.put_back_idle_limits {
        return put_back_idle_limits(idle_hold::put_back_after_dead_holders());
    }
    if let Some(pid) = args.put_back_idle_limits_after {
        return put_back_idle_limits(idle_hold::guard_idle_limits_of(pid));
    }
    match serve(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            stderr_line!("quadpipe-control: {msg}");
            ExitCode::from(code)
        }
    }
}

/// `--put-back-idle-limits` and the guard: says what was put back, and exits 1 when a limit
/// could not be.
fn put_back_idle_limits(done: Vec<Result<idle_hold::PutBack, String>>) -> ExitCode {
    let mut failed = false;
    for done in done {
        match done {
            Ok(put_back) => stderr_line!("quadpipe-control: {put_back}"),
            Err(e) => {
                failed = true;
                stderr_line!("quadpipe-control: warning: {e}");
            }
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

/// What the loop leaves for the reporter thread once a second.
#[derive(Debug, Clone, Copy, Default)]
struct Snapshot {
    cycles: u64,
    cycles_missed: u64,
    p99_ns: [u64; 5],
    quad: u8,
    arm: u8,
    failsafe: u8,
    done: bool,
}

fn serve(args: &Args) -> Result<(), (u8, String)> {
    let (cfg, instance) = args.service.load().map_err(|e| (process::EXIT_CONFIG, e))?;
    // --duration's parser bounds it; the run directory is made now, before anything starts.
    if let Some(dir) = &args.run_dir {
        values::create_dir("--run-dir", dir).map_err(|e| (process::EXIT_CONFIG, e))?;
    }
    let stop = process::shutdown_flag();
    let _residue = ipc::InstanceResidue(instance.clone());
    let bus = Bus::open(&instance, "quadpipe-control").map_err(|e| (process::EXIT_RUNTIME, e.to_string()))?;
    let ports = Ports::open(&bus).map_err(|e| (process::EXIT_RUNTIME, e.to_string()))?;
    let mut control = ControlLoop::new(&cfg, ports);
    if args.record {
        let recording = recording::Recording::open(&bus, &cfg).map_err(|e| (process::EXIT_RUNTIME, e.to_string()))?;
        if let Some(why) = &recording.config_not_sent {
            stderr_line!(
                "quadpipe-control: warning: {why}; a recorder records the configuration it is given (its \
                 --config and --profile must be control's)"
            );
        }
        control.recording = Some(recording);
    }

    let snapshot = Arc::new(Mutex::new(Snapshot::default()));
    let heartbeat = Arc::new(AtomicU64::new(0));
    let watchdog = process::WatchdogFeeder::from_env();
    let reporter = (!args.quiet || watchdog.every().is_some()).then(|| {
        let report =
            Report { snapshot: Arc::clone(&snapshot), heartbeat: Arc::clone(&heartbeat), print: !args.quiet, watchdog };
        spawn_reporter(report)
    });

    let lc = &cfg.control_loop;
    let (status, _idle_guard) = rt::apply_with_idle_guard(&rt::RtRequest::from_config(lc, args.no_rt));
    for w in &status.warnings {
        stderr_line!("quadpipe-control: warning: {w}");
    }
    if !status.warnings.is_empty() {
        stderr_line!(
            "quadpipe-control: `quadpipe check --config {}` says what this machine lacks, and what to change",
            cfg.system_file.display()
        );
    }
    stderr_line!(
        "quadpipe-control: {} Hz, profile {}, instance {instance}, cpu {:?}, SCHED_FIFO {:?}, memory locked {}",
        lc.rate_hz,
        cfg.profile_name,
        status.pinned_cpu,
        status.fifo_priority,
        status.memory_locked
    );
    process::notify_ready();

    let period = cfg.period_ns();
    let started = monotonic_ns();
    let end = args.duration.map(|d| started.saturating_add(quadpipe_shared::s_to_ns(d)));
    let cycles_per_report = (lc.rate_hz.round() as u64).max(1);
    let mut skipped = 0u64;
    let mut next = started + period;
    let spin_ns = quadpipe_shared::s_to_ns(lc.spin_us * 1e-6);
    let warm_ns = quadpipe_shared::s_to_ns(lc.warm_up_us * 1e-6);
    let mut aligner = (lc.pose_lead_us > 0.0).then(|| {
        let us = |v: f64| quadpipe_shared::s_to_ns(v * 1e-6);
        phase::PhaseAligner::new(period, us(lc.pose_lead_us), us(lc.phase_max_shift_us))
    });
    while !stopping(&stop) && end.is_none_or(|e| next < e) {
        let wake = process::wait_until_ns(next, spin_ns, warm_ns, || control.warm_up(next));
        control.run_cycle(next, wake);
        heartbeat.store(control.cycles, Ordering::Relaxed);
        if let (Some(a), Some(stamp)) = (aligner.as_mut(), control.new_pose_stamp) {
            next = next.wrapping_add_signed(-a.observe(next, stamp));
        }
        next += period;
        let now = monotonic_ns();
        if now > next + period {
            // Overran by more than a period: resume on the schedule rather than burst.
            let behind = (now - next) / period;
            skipped += behind;
            next += behind * period;
        }
        if control.cycles % cycles_per_report == 0 {
            leave_snapshot(&snapshot, &control, false);
        }
    }
    let run_time = Duration::from_nanos(monotonic_ns() - started);
    process::notify_stopping();
    rt::restore_normal_scheduling();
    leave_snapshot(&snapshot, &control, true);
    if let Some(handle) = reporter {
        let _ = handle.join();
    }

    let mut summary = summary_json(&control, &status, skipped, run_time);
    summary["phase_alignment"] = match &aligner {
        Some(a) => json!({
            "pose_lead_us": lc.pose_lead_us,
            "locked": a.locked(),
            "concentration": a.concentration(),
            "mean_pose_age_us": a.mean_age_ns() as f64 / 1e3,
            "shifts": a.shifts,
            "shifted_us": a.shifted_ns as f64 / 1e3,
        }),
        None => json!(null),
    };
    if let Some(dir) = &args.run_dir {
        write_run_files(dir, &control, &summary, run_time);
    }
    process::print_summary(&summary.to_string());
    Ok(())
}

/// The loop never waits for the reporter's lock; the last snapshot, after the loop, waits for it,
/// since the reporter runs until it sees `done`.
fn leave_snapshot(snapshot: &Mutex<Snapshot>, control: &ControlLoop, done: bool) {
    let tel = control.pipeline.outputs().telemetry;
    let guard = if done { snapshot.lock().ok() } else { snapshot.try_lock().ok() };
    if let Some(mut s) = guard {
        *s = Snapshot {
            cycles: control.cycles,
            cycles_missed: control.cycles_missed,
            p99_ns: Stage::ALL.map(|st| control.stages.p99(st)),
            quad: tel.quad_state,
            arm: tel.arm_state,
            failsafe: tel.failsafe,
            done,
        };
    }
}

/// What the reporter thread reads, and what it does with it.
struct Report {
    snapshot: Arc<Mutex<Snapshot>>,
    heartbeat: Arc<AtomicU64>,
    /// Print the live status line (and send it to systemd) once a second.
    print: bool,
    /// Fed while the heartbeat advances.
    watchdog: process::WatchdogFeeder,
}

fn spawn_reporter(mut report: Report) -> std::thread::JoinHandle<()> {
    // A look for every ping the watchdog wants (a quarter of its interval).
    let tick = report
        .watchdog
        .every()
        .map_or(Duration::from_millis(200), |every| every.clamp(Duration::from_millis(10), Duration::from_millis(200)));
    std::thread::spawn(move || {
        let (mut last_printed, mut last_beat) = (u64::MAX, 0);
        let mut printed_at = Instant::now();
        loop {
            std::thread::sleep(tick);
            let beat = report.heartbeat.load(Ordering::Relaxed);
            if beat != last_beat {
                last_beat = beat;
                report.watchdog.feed(monotonic_ns());
            }
            let s = match report.snapshot.lock() {
                Ok(s) => *s,
                Err(_) => return,
            };
            if s.done {
                return;
            }
            if !report.print
                || s.cycles == last_printed
                || s.cycles == 0
                || printed_at.elapsed() < Duration::from_millis(900)
            {
                continue;
            }
            (last_printed, printed_at) = (s.cycles, Instant::now());
            let us = |ns: u64| ns as f64 / 1000.0;
            let line = format!(
                "cycles {} missed {} | p99 us: wake {:.1} compute {:.2} cycle {:.1} pose_age {:.0} e2e {:.0} | quad {} arm {} failsafe {}",
                s.cycles,
                s.cycles_missed,
                us(s.p99_ns[0]),
                us(s.p99_ns[1]),
                us(s.p99_ns[2]),
                us(s.p99_ns[3]),
                us(s.p99_ns[4]),
                QuadState::from_u8(s.quad).map_or("?", |q| q.name()),
                ArmState::from_u8(s.arm).map_or("?", |a| a.name()),
                FailsafeState::from_u8(s.failsafe).map_or("?", |f| f.name()),
            );
            stderr_line!("control: {line}");
            process::notify_status(&line);
        }
    })
}

fn summary_json(control: &ControlLoop, status: &rt::RtStatus, skipped: u64, run_time: Duration) -> Value {
    let mut out = match control.stages.to_json() {
        Value::Object(m) => m,
        _ => serde_json::Map::new(),
    };
    out.insert("cycle_drain_inputs".into(), latency::summary(&control.drain_hist));
    out.insert("cycle_publish_outputs".into(), latency::summary(&control.publish_hist));
    out.insert("cycles".into(), json!(control.cycles));
    out.insert("deadline_misses".into(), json!(control.cycles_missed));
    out.insert("poses_superseded".into(), json!(control.poses_superseded));
    out.insert("skipped_cycles".into(), json!(skipped));
    out.insert("warm_ups_skipped".into(), json!(control.warm_ups_skipped()));
    out.insert("warm_up_stages_cut".into(), json!(control.warm_up_stages_cut));
    out.insert("warm_up_stalls".into(), control.warm_up_stalls_json());
    out.insert("run_seconds".into(), json!(run_time.as_secs_f64()));
    out.insert("rt".into(), status.to_json());
    let t = &control.traffic;
    let mut services = serde_json::Map::new();
    let accepted = control.pipeline.accepted();
    for (i, (name, tracker)) in INPUT_NAMES.iter().zip(t.inputs.iter()).enumerate() {
        // Every sample received is accepted, rejected (counted by reason) or overflowed.
        let mut entry = json!({
            "received": tracker.received,
            "lost": tracker.lost(),
            "overflowed": tracker.overflowed,
            "publishers": tracker.publishers(),
        });
        if let Some(n) = accepted.get(i) {
            entry["accepted"] = json!(n);
        }
        services.insert(name.to_string(), entry);
    }
    for (name, published) in OUTPUT_NAMES.iter().zip(t.published.iter()) {
        services.insert(name.to_string(), json!({ "published": published }));
    }
    if let Some(r) = &control.recording {
        out.insert("cycle_record".into(), latency::summary(&r.hist));
        services.insert(
            quadpipe_shared::ipc::RECORD.name.to_string(),
            json!({ "published": r.published, "errors": r.errors, "incomplete": r.incomplete }),
        );
        out.insert("keyframe".into(), latency::summary(&r.keyframe_hist));
        services.insert(
            quadpipe_shared::ipc::KEYFRAME.name.to_string(),
            json!({ "published": r.keyframes, "errors": r.keyframe_errors, "bytes": r.keyframe_bytes }),
        );
        services.insert(
            quadpipe_shared::ipc::CONFIG.name.to_string(),
            json!({ "published": u64::from(r.config_not_sent.is_none()), "not_sent": r.config_not_sent }),
        );
    }
    out.insert("services".into(), Value::Object(services));
    out.insert("publish_errors".into(), json!(t.publish_errors));
    let rejected = control.pipeline.rejected();
    let rejected: serde_json::Map<String, Value> = quadpipe_shared::msg::Rejection::ALL
        .iter()
        .map(|r| (r.name().to_string(), json!(rejected[*r as usize])))
        .collect();
    out.insert("rejected".into(), Value::Object(rejected));
    out.insert("place_jumps".into(), json!(control.pipeline.place_jumps()));
    let tel = control.pipeline.outputs().telemetry;
    out.insert("final_state".into(), mission_state_json(&tel));
    Value::Object(out)
}

fn write_run_files(dir: &std::path::Path, control: &ControlLoop, summary: &Value, run_time: Duration) {
    if let Err(e) = std::fs::create_dir_all(dir) {
        stderr_line!("quadpipe-control: warning: cannot create {}: {e}", dir.display());
        return;
    }
    let hlog = dir.join("control.hlog");
    if let Err(e) = control.stages.write_interval_log(&hlog, run_time) {
        stderr_line!("quadpipe-control: warning: cannot write {}: {e}", hlog.display());
    }
    let json_path = dir.join("control.json");
    if let Err(e) = std::fs::write(&json_path, format!("{summary:#}\n")) {
        stderr_line!("quadpipe-control: warning: cannot write {}: {e}", json_path.display());
    }
}
