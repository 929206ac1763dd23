//! The guard a control starts beside itself while it holds its CPU out of idle states: a
//! control killed by hand, outside `up` and systemd, gets its CPU put back by it, and a control
//! that ends cleanly takes it along.

mod common;

use common::{idle_guard_of, instance, until};
use quadpipe_control::idle_hold::{idle_limit, NO_IDLE};
use quadpipe_shared::ipc;
use quadpipe_shared::process::process_is_dead;
use std::time::Duration;

/// The signals the guard ignores, from its /proc status (`SigIgn`, a mask of bit signal − 1).
fn ignored_signals(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let mask = status.lines().find_map(|l| l.strip_prefix("SigIgn:")).unwrap().trim();
    u64::from_str_radix(mask, 16).unwrap()
}

/// A control started by hand (`program SERVICE_ARGS`, for `seconds`) once it holds its CPU out
/// of idle states, with its guard; `None` where this test may not hold that CPU.
struct Holding {
    cpu: usize,
    before: String,
    control: common::KillOnDrop,
    pid: u32,
    guard: u32,
    _residue: ipc::InstanceResidue,
}

fn control_holding(name: &str, program: &str, service_args: &[&str], seconds: &str) -> Option<Holding> {
    let (cpu, before) = common::holdable_control_cpu()?;
    let inst = instance(name);
    let _residue = ipc::InstanceResidue(inst.clone());
    let control = common::control_by_hand(program, service_args, &inst, seconds);
    let pid = control.id();
    until(&format!("CPU {cpu} held by control {pid}"), Duration::from_secs(10), || {
        idle_limit(cpu).as_deref() == Some(NO_IDLE)
    });
    let guard = idle_guard_of(pid).expect("a guard beside a control that holds its CPU");
    Some(Holding { cpu, before, control, pid, guard, _residue })
}

#[test]
fn a_control_killed_by_hand_has_its_cpu_put_back_by_its_guard() {
    let _one = common::one_up_at_a_time();
    let Some(Holding { cpu, before, mut control, pid, guard, _residue }) =
        control_holding("guardkill", env!("CARGO_BIN_EXE_quadpipe-control"), &[], "30")
    else {
        return;
    };
    // It takes none of control's realtime settings, and outlives a Ctrl-C or SIGTERM to the group.
    assert_eq!(common::allowed_cpus(guard, guard), Some(quadpipe_shared::cpus::cpus_allowed_now()), "guard {guard}");
    let stat = std::fs::read_to_string(format!("/proc/{guard}/stat")).unwrap();
    let policy: u32 = stat.rsplit_once(')').unwrap().1.split_whitespace().nth(41 - 3).unwrap().parse().unwrap();
    assert_eq!(policy, libc::SCHED_OTHER as u32, "guard {guard}'s scheduling policy");
    // Found by its command line, which it has from its start; it ignores them once it has read it.
    let ignores = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP].iter().fold(0u64, |mask, s| mask | 1 << (s - 1));
    until(&format!("guard {guard} ignoring SIGINT, SIGTERM and SIGHUP"), Duration::from_secs(5), || {
        ignored_signals(guard) & ignores == ignores
    });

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
    // As `quadpipe service control`, the other way control is started: its guard is too.
    let Some(Holding { cpu, before, mut control, guard, _residue, .. }) =
        control_holding("guardend", common::quadpipe_bin(), &["service", "control"], "1")
    else {
        return;
    };
    let cmdline = std::fs::read(format!("/proc/{guard}/cmdline")).unwrap();
    assert!(cmdline.starts_with(format!("{}\0service\0control\0", common::quadpipe_bin()).as_bytes()), "{cmdline:?}");
    assert!(control.wait_within(Duration::from_secs(20)).success());
    assert_eq!(idle_limit(cpu), Some(before), "CPU {cpu} after control's end");
    until(&format!("guard {guard} gone"), Duration::from_secs(5), || process_is_dead(guard));
}
