//! `quadpipe check`: each finding agrees with what this machine grants, a finding that is not
//! ok says what to change, and the exit code follows the failures.

mod common;

use common::{instance, quadpipe_bin, repo_root, temp_config_dir, KillOnDrop};
use quadpipe_shared::ipc;
use serde_json::Value;
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::time::{Duration, Instant};

const CHECKS: [&str; 11] = [
    "control_cpu",
    "sched_fifo",
    "memory_lock",
    "cpu_latency",
    "rt_throttle",
    "isolation",
    "frequency",
    "clock",
    "kernel",
    "shared_memory",
    "instance",
];

/// Runs `command` (a `quadpipe check`, `--json` added) and gives its exit code and JSON.
fn run_json(command: &mut Command) -> (Option<i32>, Value) {
    let out = command.arg("--json").current_dir(repo_root()).output().expect("quadpipe check runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("{e}: {stdout} / {}", String::from_utf8_lossy(&out.stderr)));
    (out.status.code(), json)
}

fn check(args: &[&str]) -> (Option<i32>, Value) {
    run_json(Command::new(quadpipe_bin()).arg("check").args(args))
}

/// Held by every test that runs a check: each check puts back what a dead control left out of
/// idle states, which one test leaves to be put back by its own check.
fn one_check_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn finding<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["check"] == name)
        .unwrap_or_else(|| panic!("no {name}: {report}"))
}

/// The report's own consistency: every check in order, a verdict each, advice exactly where not
/// ok, the counts, and exit 1 exactly when something failed.
fn assert_well_formed(code: Option<i32>, report: &Value) {
    let checks = report["checks"].as_array().unwrap();
    let names: Vec<&str> = checks.iter().map(|c| c["check"].as_str().unwrap()).collect();
    assert_eq!(names, CHECKS, "{report}");
    for c in checks {
        let verdict = c["verdict"].as_str().unwrap();
        assert!(["ok", "warn", "fail", "skip"].contains(&verdict), "{c}");
        assert!(!c["found"].as_str().unwrap().is_empty(), "{c}");
        assert_eq!(
            c["advice"].is_null(),
            ["ok", "skip"].contains(&verdict),
            "advice exactly where it warns or fails: {c}"
        );
    }
    let count = |v: &str| checks.iter().filter(|c| c["verdict"] == v).count() as u64;
    assert_eq!(report["failed"], count("fail"), "{report}");
    assert_eq!(report["warned"], count("warn"), "{report}");
    assert_eq!(code, Some(if count("fail") == 0 { 0 } else { 1 }), "{report}");
}

fn default_config() -> quadpipe_shared::Config {
    quadpipe_shared::Config::load(&repo_root().join("config/default.toml")).unwrap()
}

/// Whether this process holds `capability` (its effective set).
fn has_capability(capability: u32) -> bool {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let hex = status.lines().find_map(|l| l.strip_prefix("CapEff:")).unwrap().trim();
    u64::from_str_radix(hex, 16).unwrap() & (1 << capability) != 0
}

fn memlock_unlimited() -> bool {
    let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit fills a struct we own.
    assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) }, 0);
    limit.rlim_cur == libc::RLIM_INFINITY
}

#[test]
fn check_agrees_with_what_this_process_is_granted() {
    let _one = one_check_at_a_time();
    let inst = instance("check");
    let config = repo_root().join("config/default.toml");
    let (code, report) = check(&["--config", config.to_str().unwrap(), "--instance", &inst]);
    assert_well_formed(code, &report);
    assert_eq!(report["instance"], inst.as_str());

    // check runs as this process does (same user, capabilities and limits).
    let cfg = default_config();
    let priority = cfg.control_loop.priority;
    let fifo = std::thread::spawn(move || quadpipe_shared::process::sched_fifo(priority).is_ok()).join().unwrap();
    assert_eq!(finding(&report, "sched_fifo")["verdict"] == "ok", fifo, "{report}");
    let may_lock = has_capability(14) || memlock_unlimited();
    if may_lock {
        assert_eq!(finding(&report, "memory_lock")["verdict"], "ok", "{report}");
    }
    // The default config keeps control's CPU alone out of idle states.
    assert!(cfg.control_loop.poll_control_cpu && !cfg.control_loop.zero_cpu_dma_latency);
    let idle_limit = quadpipe_control::idle_hold::resume_latency_path(cfg.control_loop.cpu);
    // Control records its hold in idle_hold::RECORD_DIR, to be put back after it if it dies.
    let record_dir = quadpipe_control::idle_hold::RECORD_DIR;
    let record_dir_c = std::ffi::CString::new(record_dir).unwrap();
    // SAFETY: access(2) on a NUL-terminated path.
    let may_record =
        std::fs::create_dir_all(record_dir).is_ok() && unsafe { libc::access(record_dir_c.as_ptr(), libc::W_OK) } == 0;
    let may_hold = std::fs::OpenOptions::new().write(true).open(idle_limit).is_ok() && may_record;
    assert_eq!(finding(&report, "cpu_latency")["verdict"] == "ok", may_hold, "{report}");
    let allowed = quadpipe_shared::cpus::cpus_allowed_now();
    if allowed.contains(&cfg.control_loop.cpu) && allowed.len() > 1 {
        assert_eq!(finding(&report, "control_cpu")["verdict"], "ok", "{report}");
    }
    assert_eq!(finding(&report, "instance")["verdict"], "ok", "a fresh instance has nothing left: {report}");

    let bad = Command::new(quadpipe_bin()).args(["check", "--instance", "no/slash"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2), "an instance name iceoryx2 refuses is a bad argument");
}

#[test]
fn a_control_cpu_the_machine_does_not_have_fails_naming_the_key_and_file() {
    let _one = one_check_at_a_time();
    let dir = temp_config_dir("check-cpu");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert_eq!(text.matches("\ncpu = 1\n").count(), 1, "the default's control_loop.cpu");
    std::fs::write(&file, text.replace("\ncpu = 1\n", "\ncpu = 1000\n")).unwrap();
    let inst = instance("checkcpu");
    let (code, report) = check(&["--config", file.to_str().unwrap(), "--instance", &inst]);
    assert_well_formed(code, &report);
    assert_eq!(code, Some(1));
    let cpu = finding(&report, "control_cpu");
    assert_eq!(cpu["verdict"], "fail", "{report}");
    let found = cpu["found"].as_str().unwrap();
    assert!(found.contains("control_loop.cpu = 1000") && found.contains(file.to_str().unwrap()), "{found}");
    assert!(cpu["advice"].as_str().unwrap().contains("set control_loop.cpu"), "{cpu}");
    for per_cpu in ["isolation", "frequency", "cpu_latency"] {
        assert_eq!(finding(&report, per_cpu)["verdict"], "skip", "{report}");
    }

    let missing =
        Command::new(quadpipe_bin()).args(["check", "--config", "/nonexistent/quadpipe.toml"]).output().unwrap();
    assert_eq!(missing.status.code(), Some(2), "a configuration that does not load is a bad argument");
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/quadpipe.toml"));
}

/// Without CAP_SYS_NICE and CAP_IPC_LOCK and with no rtprio or memlock allowance, control gets
/// neither SCHED_FIFO nor locked memory: check says so, and what to grant.
#[test]
fn without_the_capabilities_check_fails_and_names_what_to_grant() {
    let _one = one_check_at_a_time();
    let inst = instance("checkcaps");
    let mut command = if !has_capability(23) && !has_capability(14) {
        Command::new(quadpipe_bin())
    } else if Command::new("setpriv").arg("--version").output().is_ok_and(|o| o.status.success()) {
        let mut setpriv = Command::new("setpriv");
        setpriv.args(["--inh-caps=-sys_nice,-ipc_lock", "--bounding-set=-sys_nice,-ipc_lock", quadpipe_bin()]);
        setpriv
    } else {
        eprintln!("skipped: this process holds CAP_SYS_NICE or CAP_IPC_LOCK, and there is no setpriv to drop them");
        return;
    };
    command.args(["check", "--instance", &inst]);
    // SAFETY: setrlimit only, between fork and exec.
    unsafe {
        command.pre_exec(|| {
            let none = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
            for resource in [libc::RLIMIT_RTPRIO, libc::RLIMIT_MEMLOCK] {
                if libc::setrlimit(resource, &none) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        })
    };
    let (code, report) = run_json(&mut command);
    assert_well_formed(code, &report);
    assert_eq!(code, Some(1), "{report}");
    let fifo = finding(&report, "sched_fifo");
    assert_eq!(fifo["verdict"], "fail", "{report}");
    let found = fifo["found"].as_str().unwrap();
    assert!(found.contains("not permitted") && found.contains("rtprio limit 0"), "{fifo}");
    let priority = default_config().control_loop.priority;
    let advice = fifo["advice"].as_str().unwrap();
    assert!(advice.contains("CAP_SYS_NICE") && advice.contains(&format!("LimitRTPRIO={priority}")), "{advice}");
    let memory = finding(&report, "memory_lock");
    assert_eq!(memory["verdict"], "fail", "{report}");
    assert!(memory["found"].as_str().unwrap().contains("memlock limit is 0 KiB"), "{memory}");
    assert!(memory["advice"].as_str().unwrap().contains("CAP_IPC_LOCK"), "{memory}");
}

#[test]
fn check_finds_what_a_killed_process_left_and_clean_removes_it() {
    let _one = one_check_at_a_time();
    let inst = instance("checkdead");
    let _on_failure = ipc::InstanceResidue(inst.clone());
    let mut spy = KillOnDrop::new(
        Command::new(quadpipe_bin())
            .args(["spy", "--instance", &inst, "--seconds", "30"])
            .current_dir(repo_root())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    while ipc::live_nodes(&inst).unwrap().is_empty() {
        assert!(Instant::now() < deadline, "spy made no node within 10 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    let files_while_running = ipc::residual_files(&inst);
    let (_, running) = check(&["--instance", &inst, "--clean"]);
    let found = finding(&running, "instance");
    assert_eq!(found["verdict"], "ok", "{running}");
    assert!(found["found"].as_str().unwrap().contains("quadpipe-spy"), "{found}");
    assert!(found["found"].as_str().unwrap().contains("segment stays, in use"), "{found}");
    assert_eq!(ipc::live_nodes(&inst).unwrap(), ["quadpipe-spy"], "--clean leaves a running instance alone");
    assert_eq!(ipc::residual_files(&inst), files_while_running);

    common::kill(spy.id(), libc::SIGKILL);
    spy.wait_within(Duration::from_secs(5));
    let (code, left) = check(&["--instance", &inst]);
    assert_well_formed(code, &left);
    let found = finding(&left, "instance");
    assert_eq!(found["verdict"], "warn", "{left}");
    assert!(found["found"].as_str().unwrap().starts_with("1 process(es)"), "{found}");
    assert!(found["advice"].as_str().unwrap().contains("--clean"), "{found}");
    assert!(!ipc::residual_files(&inst).is_empty(), "a check without --clean removes nothing");

    let (_, cleaned) = check(&["--instance", &inst, "--clean"]);
    let found = finding(&cleaned, "instance");
    assert_eq!(found["verdict"], "ok", "{cleaned}");
    assert!(found["found"].as_str().unwrap().contains("--clean removed 1 dead process(es)' resources"), "{found}");
    assert_eq!(ipc::residual_files(&inst), Vec::<String>::new());
}

#[test]
fn control_run_without_what_it_asks_for_points_at_check() {
    let dir = temp_config_dir("check-control");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    std::fs::write(&file, text.replace("\ncpu = 1\n", "\ncpu = 1000\n")).unwrap();
    let inst = instance("checkctl");
    let _on_failure = ipc::InstanceResidue(inst.clone());
    let run_dir = dir.join("run");
    let mut control = KillOnDrop::new(
        Command::new(quadpipe_bin())
            .args(["service", "control", "--config", file.to_str().unwrap(), "--instance", &inst, "--quiet"])
            .args(["--duration", "0.2", "--run-dir", run_dir.to_str().unwrap()])
            .current_dir(repo_root())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let stderr = control.0.as_mut().unwrap().stderr.take().unwrap();
    let status = control.wait_within(Duration::from_secs(20));
    let stderr = std::io::read_to_string(stderr).unwrap();
    assert!(status.success(), "control still runs, unpinned: {status} {stderr}");
    assert!(stderr.contains("CPU 1000 is not online"), "{stderr}");
    assert!(stderr.contains(&format!("`quadpipe check --config {}`", file.display())), "{stderr}");
}

#[test]
fn check_puts_back_the_cpu_a_killed_control_and_its_guard_left_out_of_idle_states_and_says_so() {
    let _one = one_check_at_a_time();
    use quadpipe_control::idle_hold::{idle_limit, NO_IDLE};
    let Some((cpu, before)) = common::holdable_control_cpu() else { return };
    let inst = instance("checkidle");
    let _on_failure = ipc::InstanceResidue(inst.clone());
    let mut control = common::control_by_hand(quadpipe_bin(), &["service", "control"], &inst, "30");
    common::until(&format!("CPU {cpu} held by control"), Duration::from_secs(10), || {
        idle_limit(cpu).as_deref() == Some(NO_IDLE)
    });
    let pid = control.id();
    // With its guard: as a kill of its whole process group would.
    common::kill_idle_guard_of(pid);
    common::kill(pid, libc::SIGKILL);
    control.wait_within(Duration::from_secs(5));
    assert_eq!(idle_limit(cpu).as_deref(), Some(NO_IDLE), "CPU {cpu} once control and its guard were killed");

    let (code, report) = check(&["--instance", &inst]);
    assert_well_formed(code, &report);
    let found = finding(&report, "cpu_latency");
    assert_eq!(found["verdict"], "ok", "{report}");
    let said = format!("put CPU {cpu}'s idle-state limit back to {before:?}: process {pid}");
    assert!(found["found"].as_str().unwrap().contains(&said), "{found}");
    assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu} after the check");
    let (_, again) = check(&["--instance", &inst]);
    assert!(!finding(&again, "cpu_latency")["found"].as_str().unwrap().contains("put CPU"), "{again}");
}
