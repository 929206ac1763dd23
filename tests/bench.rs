//! The JSON contracts of `quadpipe bench loop`, `bench ipc` and `bench noise` (issue 5): every cycle
//! and every message counted, for both sides of each comparison. Short runs without realtime
//! scheduling: these check what the benchmarks report, not how fast this machine is.

mod common;

use common::quadpipe;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn json_of(args: &[&str]) -> Value {
    json_and_stderr(args).0
}

/// Runs `quadpipe ARGS`, which must succeed and print JSON; returns it and what went to stderr.
fn json_and_stderr(args: &[&str]) -> (Value, String) {
    let out = quadpipe(args);
    assert!(out.status.success(), "{args:?}: {out:?}");
    let v = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{args:?}: not JSON ({e}): {out:?}"));
    (v, String::from_utf8_lossy(&out.stderr).into_owned())
}

/// The CPUs whose steal (time the hypervisor did not run them) over a benchmark's run reached
/// 20 ms, each of which gets a warning; every CPU online is listed.
fn cpus_the_host_stalled(v: &Value) -> usize {
    let by_cpu = v["host_steal_ms_by_cpu"].as_object().unwrap_or_else(|| panic!("host_steal_ms_by_cpu: {v}"));
    assert_eq!(by_cpu.len(), quadpipe_shared::cpus::online_cpus().len(), "{v}");
    by_cpu.values().filter(|ms| ms.as_f64().is_some_and(|ms| ms >= 20.0)).count()
}

fn assert_histogram(v: &Value, name: &str, count: u64) {
    let h = &v[name];
    assert_eq!(h["count"].as_u64(), Some(count), "{name}: {h}");
    let (p50, p99, p999, max) =
        (h["p50_ns"].as_u64(), h["p99_ns"].as_u64(), h["p999_ns"].as_u64(), h["max_ns"].as_u64());
    assert!(p50 <= p99 && p99 <= p999 && p999 <= max && p50.is_some(), "{name}: {h}");
}

#[test]
fn bench_loop_times_every_cycle_of_both_loops_and_control_flies_on_live_inputs() {
    let v = json_of(&["bench", "loop", "--seconds", "0.4", "--no-rt", "--json"]);
    assert_eq!(v["cycles"].as_u64(), Some(400), "{v}");
    assert_histogram(&v, "control", 400);
    assert_histogram(&v, "bare", 400);
    assert!(v["p99_ratio"].as_f64().is_some_and(|r| r.is_finite() && r > 0.0), "{v}");
    assert_eq!(v["deadline_ns"].as_u64(), Some(200_000), "the configured wake_lateness deadline: {v}");
    for side in ["control", "bare"] {
        let misses = v[format!("{side}_misses")].as_u64().unwrap();
        let late = v[format!("{side}_late_over_1us")].as_u64().unwrap();
        assert!(misses <= late && late <= 400, "{side}: misses {misses}, late over 1 us {late}");
        // Every late cycle, and every miss, has exactly one cause.
        let causes = v[format!("{side}_late_causes")].as_object().cloned().unwrap_or_default();
        assert_eq!(causes.len(), 3, "{side}: {causes:?}");
        let sum = |key: &str| causes.values().map(|c| c[key].as_u64().unwrap()).sum::<u64>();
        assert_eq!((sum("late"), sum("missed")), (late, misses), "{side}: {causes:?}");
    }
    // Turns of one cycle: each pair holds one cycle of each loop, so the pairs add up to each
    // loop's count.
    for (pairs, of) in [("miss_pairs", "misses"), ("late_over_1us_pairs", "late_over_1us")] {
        let p = &v[pairs];
        let n = |k: &str| p[k].as_u64().unwrap_or_else(|| panic!("{pairs}.{k}: {v}"));
        assert_eq!(n("both") + n("control_only"), v[format!("control_{of}")].as_u64().unwrap(), "{pairs}: {v}");
        assert_eq!(n("both") + n("bare_only"), v[format!("bare_{of}")].as_u64().unwrap(), "{pairs}: {v}");
        assert_eq!(p["excess"].as_i64(), Some(n("control_only") as i64 - n("bare_only") as i64), "{pairs}: {v}");
    }
    let target = &v["misses_target"];
    assert!((target["allowed_excess"].as_f64().unwrap() - 0.04).abs() < 1e-9, "0.01 % of 400 cycles: {v}");
    assert_eq!(target["met"].as_bool(), Some(v["miss_pairs"]["excess"].as_i64().unwrap() <= 0), "{v}");
    assert_eq!(v["stopped_early"].as_bool(), Some(false), "{v}");
    cpus_the_host_stalled(&v);
    let stages = &v["control_stages"];
    assert_eq!(stages["cycle"]["count"].as_u64(), Some(400), "{stages}");
    assert_eq!(stages["compute"]["count"].as_u64(), Some(400), "{stages}");
    assert!(stages["pose_age"]["count"].as_u64().is_some_and(|n| n > 0), "the feeder's poses were used: {stages}");
    let stalls = &stages["warm_up_stalls"];
    for stage in ["drain", "loans", "rehearsal", "second_round"] {
        assert!(stalls[stage].as_u64().is_some_and(|n| n <= 400), "{stage}: {stalls}");
    }
    assert_eq!(stalls["over_ns"].as_u64(), Some(100_000), "{stalls}");
}

#[test]
fn ctrl_c_stops_bench_loop_early_with_the_figures_of_the_cycles_run() {
    let mut child = Command::new(common::quadpipe_bin())
        .args(["bench", "loop", "--seconds", "600", "--no-rt", "--json"])
        .current_dir(common::repo_root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("quadpipe runs");
    // Its first line on stderr comes once SIGINT is handled.
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    stderr.read_line(&mut first).unwrap();
    assert!(first.starts_with("bench loop:"), "{first}");
    common::kill(child.id(), libc::SIGINT);
    let status = wait_bounded(&mut child, "bench loop after SIGINT");
    let mut out = String::new();
    child.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    assert!(status.success(), "{status:?}: {out}");
    let v: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"));
    assert_eq!(v["stopped_early"].as_bool(), Some(true), "{v}");
    let cycles = v["cycles"].as_u64().unwrap();
    assert!(cycles < 600_000, "{v}");
    assert_eq!(v["control"]["count"].as_u64(), Some(cycles), "{v}");
    assert_eq!(v["bare"]["count"].as_u64(), Some(cycles), "{v}");
}

const TRANSPORTS: [&str; 7] = quadpipe_control::bench::IPC_TRANSPORTS;

#[test]
fn bench_ipc_delivers_every_message_on_each_transport() {
    let (v, stderr) = json_and_stderr(&["bench", "ipc", "--messages", "300", "--gap-us", "200", "--json"]);
    // Each round says when it is done, on stderr, so that a long run shows its progress.
    for (i, transport) in TRANSPORTS.iter().enumerate() {
        let line = format!("bench ipc: {transport} done ({} of {}), p50 ", i + 1, TRANSPORTS.len());
        assert!(stderr.contains(&line), "no {line:?} in {stderr}");
    }
    for transport in ["iceoryx2", "iceoryx2_loan_at_send", "udp", "udp_polled", "uds"] {
        assert_histogram(&v, transport, 300);
        assert_histogram(&v["send"], transport, 300);
    }
    // The floor and the blackboard are one slot, not a queue: a sample the sender gave up
    // waiting for (a receiver stalled for 5 ms) may be overwritten unread.
    let mut slots_short = 0;
    for slot in ["floor", "iceoryx2_blackboard"] {
        assert_histogram(&v["send"], slot, 300);
        let taken = v[slot]["count"].as_u64().unwrap();
        let gave_up = v["sender_gave_up"][slot].as_u64().unwrap();
        assert!(taken <= 300 && taken + gave_up >= 300, "{slot}: {v}");
        assert!(taken >= 150, "{slot}: most samples are taken before the next overwrites them: {v}");
        slots_short += usize::from(taken < 300);
    }
    let floor_taken = v["floor"]["count"].as_u64().unwrap();
    // The receiver runs on another CPU than the sender, as control does than the drivers.
    let two_cpus = std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2);
    for transport in TRANSPORTS {
        let cpus = &v["cpus"][transport];
        assert!(cpus["sender"].is_u64() && cpus["receiver"].is_u64(), "{transport}: {cpus}");
        assert!(!two_cpus || cpus["sender"] != cpus["receiver"], "{transport}: {cpus}");
    }
    // With a gap longer than the mocap driver's loan_ahead_us (100), its sample is loaned ahead.
    assert_eq!(v["loan_ahead_us"].as_f64(), Some(100.0), "{v}");
    assert_eq!(v["payload_bytes"].as_u64(), Some(std::mem::size_of::<quadpipe_shared::msg::PoseSample>() as u64));
    assert!(v["udp_over_iceoryx2_p50"].as_f64().is_some_and(|r| r.is_finite() && r > 0.0), "{v}");
    assert!(v["udp_over_floor_p50"].as_f64().is_some_and(|r| r.is_finite() && r > 0.0) || floor_taken < 300, "{v}");
    assert!(v["warnings"].as_array().is_some_and(|w| w.len() == slots_short + cpus_the_host_stalled(&v)), "{v}");
    assert_eq!(v["cpu_dma_latency_zero"].as_bool(), Some(false), "not asked for: {v}");
    // The run read against SPEC §10, from its own figures.
    let t = &v["targets"];
    let p50 = |transport: &str| v[transport]["p50_ns"].as_u64().unwrap();
    assert_eq!(t["iceoryx2_p50_met"].as_bool(), Some(p50("iceoryx2") <= 1_000), "{t}");
    let ratio = v["udp_over_iceoryx2_p50"].as_f64().unwrap();
    assert_eq!(t["udp_over_iceoryx2_met"].as_bool(), Some(ratio >= 20.0), "{t}");
    if floor_taken == 300 {
        assert_eq!(t["floor_over_p50_max"].as_bool(), Some(p50("floor") > 1_000), "{t}");
    }
}

#[test]
fn bench_ipc_with_a_list_of_gaps_runs_once_per_gap() {
    let (v, stderr) = json_and_stderr(&["bench", "ipc", "--messages", "100", "--gap-us", "50,300", "--json"]);
    let runs = v["gaps"].as_array().unwrap_or_else(|| panic!("{v}"));
    assert_eq!(runs.iter().map(|r| r["gap_us"].as_f64()).collect::<Vec<_>>(), [Some(50.0), Some(300.0)], "{v}");
    for run in runs {
        for transport in ["iceoryx2", "udp", "uds"] {
            assert_histogram(run, transport, 100);
        }
        assert!(run["targets"]["iceoryx2_p50_met"].is_boolean(), "{run}");
    }
    // A 100 µs loan ahead fits a 300 µs gap, not a 50 µs one.
    assert_eq!((runs[0]["loan_ahead_us"].as_f64(), runs[1]["loan_ahead_us"].as_f64()), (Some(0.0), Some(100.0)));
    assert!(stderr.contains("bench ipc: floor done (7 of 7) at 300 us (2 of 2), p50 "), "{stderr}");

    let out = quadpipe(&["bench", "ipc", "--messages", "100", "--gap-us", "50,300"]);
    assert!(out.status.success(), "{out:?}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<&str> =
        stdout.lines().filter(|l| l.split_whitespace().next().is_some_and(|g| g == "50" || g == "300")).collect();
    assert_eq!(rows.len(), 2, "one row per gap: {stdout}");
    assert!(rows.iter().all(|r| r.contains("met")), "{stdout}");

    for (gaps, said) in [("100,0", "--gap-us 0: must be"), ("100,abc", "--gap-us abc: must be")] {
        let out = quadpipe(&["bench", "ipc", "--gap-us", gaps]);
        assert_eq!(out.status.code(), Some(2), "{out:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(said) && stderr.contains("from 1 to 1000000"), "{out:?}");
    }
}

#[test]
fn bench_ipc_says_whether_the_run_met_the_hop_targets() {
    let out = quadpipe(&["bench", "ipc", "--messages", "100", "--gap-us", "100"]);
    assert!(out.status.success(), "{out:?}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().find(|l| l.contains("targets (SPEC §10)")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(line.contains("iceoryx2 p50 ≤ 1 us: ") && line.contains("udp/iceoryx2 ≥ 20: "), "{line}");
    assert!(line.matches("met").count() >= 2, "a verdict on each: {line}");
}

/// Starts `bench ipc` with `args`; returns it once its first stderr line (written once SIGINT
/// is handled) is out.
fn start_bench_ipc(args: &[&str]) -> std::process::Child {
    let mut child = Command::new(common::quadpipe_bin())
        .args([&["bench", "ipc", "--json"][..], args].concat())
        .current_dir(common::repo_root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("quadpipe runs");
    let mut first = String::new();
    BufReader::new(child.stderr.as_mut().unwrap()).read_line(&mut first).unwrap();
    assert!(first.starts_with("bench ipc:"), "{first}");
    child
}

fn wait_bounded(child: &mut std::process::Child, what: &str) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(Instant::now() < deadline, "{what}: still running after 30 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (bounded) until the first round's subscriber has connected to its publisher, so that no port is
/// being created when the test signals: a process killed while iceoryx2 0.10 creates a node or a
/// port can leave files that its dead-node cleanup does not find or cannot remove (a node's
/// details file is written before the monitoring token that says it died; a dead node's service
/// tag left behind, as in eclipse-iceoryx/iceoryx2#1967).
fn wait_for_connected_ports(instance: &str) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !quadpipe_shared::ipc::residual_files(instance).iter().any(|f| f.ends_with(".connection")) {
        assert!(Instant::now() < deadline, "{instance}: no publisher-subscriber connection within 10 s");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A long `bench ipc`, sent `signal` once its first round is under way; returns it, how it
/// ended and the instance's name.
fn bench_ipc_signalled(signal: i32) -> (std::process::Child, std::process::ExitStatus, String) {
    let mut child = start_bench_ipc(&["--messages", "100000"]);
    let instance = format!("benchipc{}", child.id());
    wait_for_connected_ports(&instance);
    common::kill(child.id(), signal);
    let status = wait_bounded(&mut child, &format!("bench ipc after signal {signal}"));
    (child, status, instance)
}

#[test]
fn ctrl_c_stops_bench_ipc_early_and_leaves_no_shared_memory_behind() {
    let (mut child, status, instance) = bench_ipc_signalled(libc::SIGINT);
    let mut out = String::new();
    child.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    assert!(status.success(), "{status:?}: {out}");
    let v: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"));
    assert_eq!(v["stopped_early"].as_bool(), Some(true), "{v}");
    assert!(v["iceoryx2"]["count"].as_u64().is_some_and(|n| n < 100_000), "{v}");
    let host_stalls = cpus_the_host_stalled(&v);
    assert!(v["warnings"].as_array().is_some_and(|w| w.len() == host_stalls), "samples not sent are not lost: {v}");
    assert_eq!(quadpipe_shared::ipc::residual_files(&instance), Vec::<String>::new());
}

#[test]
fn the_next_bench_ipc_cleans_up_after_one_that_was_killed() {
    let (_killed, _, instance) = bench_ipc_signalled(libc::SIGKILL);
    assert!(!quadpipe_shared::ipc::residual_files(&instance).is_empty(), "SIGKILL leaves its files");
    let _next = json_of(&["bench", "ipc", "--messages", "100", "--gap-us", "200", "--json"]);
    assert_eq!(quadpipe_shared::ipc::residual_files(&instance), Vec::<String>::new(), "cleaned by the next run");
}

#[test]
fn bench_ipc_holds_the_cpu_latency_request_when_asked_or_says_why_not() {
    let v = json_of(&["bench", "ipc", "--messages", "100", "--gap-us", "200", "--cpu-latency-zero", "--json"]);
    assert_histogram(&v, "iceoryx2", 100);
    let warnings = v["warnings"].as_array().unwrap();
    match v["cpu_dma_latency_zero"].as_bool() {
        Some(true) => {}
        Some(false) => {
            assert!(warnings.iter().any(|w| w.as_str().is_some_and(|w| w.contains("/dev/cpu_dma_latency"))), "{v}")
        }
        None => panic!("cpu_dma_latency_zero missing: {v}"),
    }
}

#[test]
fn bench_noise_reports_interruptions_and_window_chances_that_grow_with_the_window() {
    let v = json_of(&["bench", "noise", "--seconds", "0.3", "--no-rt", "--json"]);
    let count = v["interruptions"]["count"].as_u64().unwrap();
    let per_second = v["per_second"].as_f64().unwrap();
    // Rates are over the time spent spinning: 0.3 s asked for, more when a gap ran over a spin's end.
    let spun_s = v["spun_seconds"].as_f64().unwrap();
    let lost = v["lost_fraction"].as_f64().unwrap();
    // Each spin runs its 0.5 ms and over it only by the gap that ended it (and one clock read).
    assert!(spun_s >= 0.3 * 0.999 && spun_s <= 0.3 + lost * spun_s + 0.001, "{v}");
    assert!((per_second * spun_s - count as f64).abs() <= 1e-6 * count as f64 + 1e-6, "{v}");
    assert!((0.0..1.0).contains(&lost), "{v}");
    let chances: Vec<f64> = ["1000", "2000", "5000", "10000"]
        .iter()
        .map(|w| v["window_hit_probability"][*w].as_f64().unwrap_or_else(|| panic!("window {w}: {v}")))
        .collect();
    assert!(chances.windows(2).all(|p| p[0] <= p[1]) && chances[3] <= 1.0, "{chances:?}");
    // A stage of W is interrupted when an interruption begins within W of its start: at most
    // (interruptions × W) of the running time, and some of it when there were any.
    let running_s = spun_s * (1.0 - lost);
    for (p, w_s) in chances.iter().zip([1e-6, 2e-6, 5e-6, 10e-6]) {
        assert!(*p <= 1.05 * count as f64 * w_s / running_s + 1e-9, "{p} for {w_s} s: {v}");
    }
    assert!(count == 0 || chances[0] > 0.0, "{v}");
}
