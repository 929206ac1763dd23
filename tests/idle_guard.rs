//! The guard a control starts beside itself while it holds its CPU out of idle states: a
//! control killed by hand, outside `up` and systemd, gets its CPU put back by it, and a control
//! that ends cleanly takes it along.

mod common;

use common::{idle_guard_of, instance, repo_root, until, KillOnDrop};
use quadpipe_control::idle_hold::{idle_limit, resume_latency_path, NO_IDLE};
use quadpipe_shared::ipc;
use quadpipe_shared::process::process_is_dead;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Control's CPU and its idle-state limit now, when this test may hold it and it is not held.
fn holdable_control_cpu() -> Option<(usize, String)> {
    let cfg = quadpipe_shared::Config::load(&repo_root().join("config/default.toml")).unwrap();
    let cpu = cfg.control_loop.cpu;
    let before = idle_limit(cpu).filter(|limit| limit != NO_IDLE)?;
    std::fs::OpenOptions::new().write(true).open(resume_latency_path(cpu)).ok()?;
    Some((cpu, before))
}

/// `program ARGS control --instance INST ...` for `seconds`, its output dropped.
fn control(program: &str, service_args: &[&str], inst: &str, seconds: &str) -> KillOnDrop {
    let run_dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("guard-{inst}"));
    KillOnDrop::new(
        Command::new(program)
            .args(service_args)
            .args(["--instance", inst, "--quiet", "--duration", seconds, "--config"])
            .arg(repo_root().join("config/default.toml"))
            .arg("--run-dir")
            .arg(run_dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// The signals the guard ignores, from its /proc status (`SigIgn`, a mask of bit signal − 1).
fn ignored_signals(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let mask = status.lines().find_map(|l| l.strip_prefix("SigIgn:")).unwrap().trim();
    u64::from_str_radix(mask, 16).unwrap()
}

#[test]
fn a_control_killed_by_hand_has_its_cpu_put_back_by_its_guard() {
    let _one = common::one_up_at_a_time();
    let Some((cpu, before)) = holdable_control_cpu() else { return };
    let inst = instance("guardkill");
    let _residue = ipc::InstanceResidue(inst.clone());
    let mut control = control(env!("CARGO_BIN_EXE_quadpipe-control"), &[], &inst, "30");
    let pid = control.id();
    until(&format!("CPU {cpu} held by control {pid}"), Duration::from_secs(10), || {
        idle_limit(cpu).as_deref() == Some(NO_IDLE)
    });
    let guard = idle_guard_of(pid).expect("a guard beside a control that holds its CPU");
    // It takes none of control's realtime settings, and outlives a Ctrl-C or SIGTERM to the group.
    assert_eq!(common::allowed_cpus(guard, guard), Some(quadpipe_shared::cpus::cpus_allowed_now()), "guard {guard}");
    let stat = std::fs::read_to_string(format!("/proc/{guard}/stat")).unwrap();
    let policy: u32 = stat.rsplit_once(')').unwrap().1.split_whitespace().nth(41 - 3).unwrap().parse().unwrap();
    assert_eq!(policy, libc::SCHED_OTHER as u32, "guard {guard}'s scheduling policy");
    for signal in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        assert_ne!(ignored_signals(guard) & (1 << (signal - 1)), 0, "guard {guard} does not ignore signal {signal}");
    }

    common::kill(pid, libc::SIGKILL);
    control.wait_within(Duration::from_secs(5));
    until(
        &format!("CPU {cpu}'s limit back to {before:?} after control {pid} was killed"),
        Duration::from_secs(5),
        || idle_limit(cpu).as_deref() == Some(before.as_str()),
    );
    until(&format!("guard {guard} gone"), Duration::from_secs(5), || process_is_dead(guard));
}

#[test]
fn a_control_that_ends_cleanly_takes_its_guard_along() {
    let _one = common::one_up_at_a_time();
    let Some((cpu, before)) = holdable_control_cpu() else { return };
    let inst = instance("guardend");
    let _residue = ipc::InstanceResidue(inst.clone());
    // As `quadpipe service control`, the other way control is started: its guard is too.
    let mut control = control(common::quadpipe_bin(), &["service", "control"], &inst, "1");
    let pid = control.id();
    until(&format!("CPU {cpu} held by control {pid}"), Duration::from_secs(10), || {
        idle_limit(cpu).as_deref() == Some(NO_IDLE)
    });
    let guard = idle_guard_of(pid).expect("a guard beside a control that holds its CPU");
    let cmdline = std::fs::read(format!("/proc/{guard}/cmdline")).unwrap();
    assert!(cmdline.starts_with(format!("{}\0service\0control\0", common::quadpipe_bin()).as_bytes()), "{cmdline:?}");
    assert!(control.wait_within(Duration::from_secs(20)).success());
    assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu} after control's end");
    until(&format!("guard {guard} gone"), Duration::from_secs(5), || process_is_dead(guard));
}
