//! Device faults: on and off commands to the simulated world on `sim/fault`.

use crate::context::RunContext;
use crate::error::InjectError;
use crate::report::InjectReport;
use crate::schedule::wait_until;
use crate::seq;
use iceoryx2::port::publisher::Publisher;
use quadpipe_shared::ipc::{self, Bus, Svc};
use quadpipe_shared::msg::{DeviceFault, FaultCommand};
use quadpipe_shared::process::monotonic_ns;

pub(crate) struct DevicePorts {
    publisher: Publisher<Svc, FaultCommand, ()>,
}

impl DevicePorts {
    pub fn open(bus: &Bus) -> Result<Self, InjectError> {
        Ok(Self { publisher: bus.publisher(&ipc::SIM_FAULT)? })
    }
}

pub fn fault_command(fault: DeviceFault, active: bool, param: u32, seq: u64, now: u64) -> FaultCommand {
    FaultCommand { stamp_ns: now, seq, fault: fault as u8, active: u8::from(active), _pad: [0; 2], param }
}

/// Publishes one command; returns how many subscribers it reached.
fn send(
    ports: &DevicePorts,
    report: &mut InjectReport,
    fault: DeviceFault,
    active: bool,
    param: u32,
    seq: u64,
) -> Result<usize, InjectError> {
    let now = monotonic_ns();
    let reached = ipc::publish(&ports.publisher, &fault_command(fault, active, param, seq, now))?;
    report.note_published(now, seq);
    Ok(reached)
}

/// On, wait `for_s` (the stop flag cuts it short), off; `block-slip` is the on command alone.
/// With `for_s` 0 the off follows the on at once: the simulator keeps a fault for at least one
/// sample period of the device it silences, which makes it the one sample `--for 0` means.
pub(crate) fn run(ports: &mut DevicePorts, ctx: &RunContext, fault: DeviceFault) -> Result<InjectReport, InjectError> {
    let mut report = ctx.report();
    if !wait_until(ctx.start_ns, ctx.stop, &mut || {}) {
        report.stopped = true;
        return Ok(report);
    }
    let seq_base = seq::next_base();
    let param = ctx.injection.param;
    let reached = send(ports, &mut report, fault, true, param, seq_base)?;
    if reached == 0 {
        report.problems.push(format!(
            "nobody received the {} on command on {} (is quadpipe-sim running on instance {:?}?)",
            fault.name(),
            ipc::SIM_FAULT.name,
            ctx.instance
        ));
    }
    if ctx.injection.fault.is_one_shot() {
        return Ok(report);
    }
    let on_ns = report.started_ns;
    report.stopped = !wait_until(on_ns + ctx.duration_ns(), ctx.stop, &mut || {});
    // Off even when stopped early: a fault must never outlive its injector.
    send(ports, &mut report, fault, false, param, seq_base + 1)?;
    Ok(report)
}
