//! `freeze NAME`: SIGSTOP the process of a service on this instance for `--for`, then SIGCONT:
//! a process alive but doing nothing, as a deadlock, a debugger or a starved CPU leaves it.

use crate::context::RunContext;
use crate::error::InjectError;
use crate::kill::targets_at_start;
use crate::report::InjectReport;
use crate::schedule::wait_until;
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::process::HeldProcess;

/// The processes stopped so far: they go on when this drops, whenever the injection's own code
/// ends (its time is up, the stop flag, an error while stopping the next one, a panic that
/// unwinds). A process that ends without unwinding (inject SIGKILLed, `up` dying with its
/// injection threads) leaves them stopped: `up` and systemd then kill each for its stall
/// (its watchdog), and `quadpipe up` on that instance names any left so.
struct Frozen {
    held: Vec<HeldProcess>,
    gone_when_resumed: Vec<u32>,
    problems: Vec<String>,
}

impl Frozen {
    fn resume(&mut self) {
        for process in std::mem::take(&mut self.held) {
            let pid = process.pid;
            match process.signal(libc::SIGCONT) {
                Ok(true) => {}
                Ok(false) => self.gone_when_resumed.push(pid),
                Err(e) => self.problems.push(format!("SIGCONT to pid {pid} failed: {e}; it is still stopped")),
            }
        }
    }
}

impl Drop for Frozen {
    fn drop(&mut self) {
        self.resume();
    }
}

pub(crate) fn run(ctx: &RunContext, name: &str) -> Result<InjectReport, InjectError> {
    let mut report = ctx.report();
    let Some(pids) = targets_at_start(ctx, name, &mut report)? else { return Ok(report) };
    let mut frozen = Frozen { held: Vec::new(), gone_when_resumed: Vec::new(), problems: Vec::new() };
    for &pid in &pids {
        let failed = |e: std::io::Error| InjectError::SignalFailed {
            fault: ctx.injection.fault.name(),
            signal: "SIGSTOP",
            pid,
            detail: e.to_string(),
        };
        // Gone between the search and the signal: nothing to freeze.
        let Some(process) = HeldProcess::open(pid).map_err(failed)? else { continue };
        if process.signal(libc::SIGSTOP).map_err(failed)? {
            frozen.held.push(process);
            report.frozen_pids.push(pid);
            report.note_action(monotonic_ns());
        }
    }
    if !wait_until(monotonic_ns() + ctx.duration_ns(), ctx.stop, &mut || {}) {
        report.stopped = true;
    }
    frozen.resume();
    if !report.frozen_pids.is_empty() {
        // It acted until the processes went on.
        report.ended_ns = monotonic_ns();
    }
    report.gone_when_resumed = std::mem::take(&mut frozen.gone_when_resumed);
    report.problems.append(&mut frozen.problems);
    Ok(report)
}
