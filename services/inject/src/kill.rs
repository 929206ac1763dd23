//! `kill NAME`: SIGKILL the process of a service on this instance, found by its command line
//! (the search and the signal serve `freeze NAME` too).

use crate::context::RunContext;
use crate::error::InjectError;
use crate::report::InjectReport;
use crate::schedule::wait_until;
use quadpipe_shared::process::{monotonic_ns, process_is_dead, process_state, send_signal};
use std::path::Path;

/// How long the injector waits for a killed process to be gone (or a zombie).
pub const DEATH_TIMEOUT_NS: u64 = 1_000_000_000;

/// What a process of service `name` on `instance` looks like, for messages.
pub fn search_pattern(name: &str, instance: &str) -> String {
    format!("argv[0] quadpipe-{name} or `quadpipe service {name}`, with `--instance {instance}`")
}

fn basename(arg: &str) -> &str {
    Path::new(arg).file_name().and_then(|n| n.to_str()).unwrap_or(arg)
}

/// True when `argv` runs service `name` on `instance`: argv[0] is (a path to)
/// `quadpipe-NAME`, or the command is `quadpipe service NAME ...`; and the arguments hold
/// `--instance INSTANCE` (or `--instance=INSTANCE`).
pub fn cmdline_matches(argv: &[String], name: &str, instance: &str) -> bool {
    let Some(program) = argv.first().map(|a| basename(a)) else { return false };
    let is_service = program == format!("quadpipe-{name}")
        || (program == "quadpipe"
            && argv.get(1).is_some_and(|a| a == "service")
            && argv.get(2).is_some_and(|a| a == name));
    let on_instance = argv.windows(2).any(|w| w[0] == "--instance" && w[1] == instance)
        || argv.iter().any(|a| a.strip_prefix("--instance=") == Some(instance));
    is_service && on_instance
}

fn read_cmdline(pid: u32) -> Option<Vec<String>> {
    let bytes = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let argv: Vec<String> =
        bytes.split(|b| *b == 0).filter(|a| !a.is_empty()).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
    (!argv.is_empty()).then_some(argv)
}

/// Live processes of service `name` on `instance` (never this process).
pub fn find_service_processes(name: &str, instance: &str) -> Result<Vec<u32>, InjectError> {
    let me = std::process::id();
    let entries = std::fs::read_dir("/proc").map_err(|e| InjectError::Proc(e.to_string()))?;
    let mut pids: Vec<u32> = entries
        .flatten()
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.parse::<u32>().ok()))
        .filter(|pid| *pid != me)
        .filter(|pid| read_cmdline(*pid).is_some_and(|argv| cmdline_matches(&argv, name, instance)))
        .filter(|pid| !process_is_dead(*pid))
        .collect();
    pids.sort_unstable();
    Ok(pids)
}

/// The instance's service processes stopped by a signal, as `NAME pid N` (a freeze whose
/// injector was killed, a debugger): they do not end on SIGTERM until they are continued.
pub fn stopped_service_processes(instance: &str) -> Vec<String> {
    service_processes_in_state(instance, 'T')
}

/// The instance's service processes in uninterruptible sleep, as `NAME pid N`: stuck in the
/// kernel (a hung device, a frozen cgroup), no signal ends them until the kernel lets them go.
/// (One caught in a short wait on its disk reads so too.)
pub fn stuck_service_processes(instance: &str) -> Vec<String> {
    service_processes_in_state(instance, 'D')
}

fn service_processes_in_state(instance: &str, state: char) -> Vec<String> {
    crate::PROCESS_TARGETS
        .iter()
        .flat_map(|name| {
            let pids = find_service_processes(name, instance).unwrap_or_default();
            pids.into_iter()
                .filter(|pid| process_state(*pid) == Some(state))
                .map(move |pid| format!("{name} pid {pid}"))
        })
        .collect()
}

/// The live processes of service `name` on the instance, or the error that names what was
/// searched for.
pub(crate) fn find_targets(ctx: &RunContext, name: &str) -> Result<Vec<u32>, InjectError> {
    let pids = find_service_processes(name, ctx.instance)?;
    if pids.is_empty() {
        return Err(InjectError::ProcessNotFound {
            fault: ctx.injection.fault.name(),
            instance: ctx.instance.to_string(),
            searched: search_pattern(name, ctx.instance),
        });
    }
    Ok(pids)
}

/// Waits for the injection's start, then finds its targets: `Ok(None)` when it was stopped
/// before (the report says so).
pub(crate) fn targets_at_start(
    ctx: &RunContext,
    name: &str,
    report: &mut InjectReport,
) -> Result<Option<Vec<u32>>, InjectError> {
    if !wait_until(ctx.start_ns, ctx.stop, &mut || {}) {
        report.stopped = true;
        return Ok(None);
    }
    find_targets(ctx, name).map(Some)
}

pub(crate) fn run(ctx: &RunContext, name: &str) -> Result<InjectReport, InjectError> {
    let mut report = ctx.report();
    let Some(pids) = targets_at_start(ctx, name, &mut report)? else { return Ok(report) };
    for &pid in &pids {
        // Gone between the search and the signal: it is dead, as wanted.
        send_signal(pid, libc::SIGKILL).map_err(|e| InjectError::SignalFailed {
            fault: ctx.injection.fault.name(),
            signal: "SIGKILL",
            pid,
            detail: e.to_string(),
        })?;
        report.note_action(monotonic_ns());
        report.killed_pids.push(pid);
    }
    let deadline = monotonic_ns() + DEATH_TIMEOUT_NS;
    while !pids.iter().all(|p| process_is_dead(*p)) && monotonic_ns() < deadline {
        if !wait_until(monotonic_ns() + 1_000_000, ctx.stop, &mut || {}) {
            break;
        }
    }
    for pid in pids.iter().filter(|p| !process_is_dead(**p)) {
        report.problems.push(format!("pid {pid} ({name}) is still alive 1 s after SIGKILL"));
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn argv(s: &str) -> Vec<String> {
        s.split(' ').map(str::to_string).collect()
    }

    #[test]
    fn matches_either_way_a_service_is_started_on_its_instance_only() {
        let yes = [
            "/opt/qp/bin/quadpipe-servo --config c.toml --instance t1",
            "quadpipe-servo --instance=t1",
            "./target/debug/quadpipe service servo --instance t1 --quiet",
        ];
        for s in yes {
            assert!(cmdline_matches(&argv(s), "servo", "t1"), "{s}");
        }
        let no = [
            "quadpipe-servo --instance t2",
            "quadpipe-servo --config t1",
            "quadpipe-rc --instance t1",
            "quadpipe sim --instance t1",
            "quadpipe service rc --instance t1",
            "quadpipe-servo-helper --instance t1",
            "vim quadpipe-servo --instance t1",
        ];
        for s in no {
            assert!(!cmdline_matches(&argv(s), "servo", "t1"), "{s}");
        }
        assert!(!cmdline_matches(&[], "servo", "t1"));
    }

    #[test]
    fn this_process_state_is_readable_and_alive() {
        assert!(process_state(std::process::id()).is_some());
        assert!(!process_is_dead(std::process::id()));
    }
}
