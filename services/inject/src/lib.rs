//! quadpipe-inject: a test publisher that sends bad samples on purpose, beside the real
//! publishers, to prove the failsafes of SPEC §8 (issue 6).
//!
//! - Sample faults (`pose-*`, `rc-glitch`, `servo-error`, `tune-bad`) publish on the same
//!   iceoryx2 service as the real publisher: altered copies of its newest sample (the
//!   injector subscribes to the service and skips injected samples), or bad tune commands.
//!   Injected samples carry seq numbers from [`INJECTED_SEQ_FLOOR`] up, never a real one's.
//! - Device faults switch a fault of the simulated world on and off through `sim/fault`.
//! - `kill NAME` sends SIGKILL to the service's process on the instance; `freeze NAME` stops it
//!   (SIGSTOP) for `--for`, then lets it go on (SIGCONT).
//!
//! In-process use (what `quadpipe up --faults` and the tests do): [`inject`], which opens the
//! ports only [`OPEN_AHEAD_NS`] before the injection is due, or [`Injector::open`] then
//! [`Injector::run`] to separate opening the ports from the run.
//! iceoryx2 ports are not `Send`: open and run an injector on the thread that uses it.

pub mod cli;
mod context;
mod device;
pub mod error;
pub mod fault;
mod freeze;
pub mod injection;
pub mod kill;
mod latest;
pub mod report;
mod samples;
pub mod schedule;
pub mod seq;
pub mod tune;

pub use cli::{run, InjectOptions};
pub use error::InjectError;
pub use fault::{Fault, PROCESS_TARGETS};
pub use injection::Injection;
pub use latest::FIRST_SAMPLE_TIMEOUT_NS;
pub use report::{InjectReport, TuneAck};
pub use samples::{FROZEN_HOLD_NS, JUMP_PHASE_NS, OVERLOAD_ERROR_BIT, STALE_AGE_NS};
pub use seq::{is_injected_seq, INJECTED_SEQ_FLOOR};

use context::RunContext;
use device::DevicePorts;
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{PoseSample, RcSample, ServoStatus};
use quadpipe_shared::process::{monotonic_ns, sleep_until_ns};
use quadpipe_shared::s_to_ns;
use samples::CopyPorts;
use std::sync::atomic::AtomicBool;
use tune::TunePorts;

/// The iceoryx2 node name of every injector.
pub const NODE_NAME: &str = "quadpipe-inject";
/// How long an injector keeps its ports open after its last sample, so that every
/// subscriber (polling at 20 Hz or faster) has connected and can still take it.
pub const LINGER_NS: u64 = 50_000_000;
/// How long before it is due [`inject`] opens an injection's node and ports: time for every
/// subscriber (polling at 20 Hz or faster) to connect. Opened no earlier, so that a schedule's
/// injections count against a service's port limits only while they overlap.
pub const OPEN_AHEAD_NS: u64 = 250_000_000;

enum Ports {
    Pose(Box<CopyPorts<PoseSample>>),
    Rc(Box<CopyPorts<RcSample>>),
    Servo(Box<CopyPorts<ServoStatus>>),
    Tune(TunePorts),
    Device(DevicePorts),
    /// A kill opens no port.
    Process,
}

/// An injection with its ports open, ready to run.
pub struct Injector {
    instance: String,
    injection: Injection,
    // Declared in the order they drop: the ports, the bus, then what the instance left behind
    // (which a lone `quadpipe inject` would otherwise leave in /dev/shm).
    ports: Ports,
    _bus: Option<Bus>,
    _residue: Option<ipc::InstanceResidue>,
}

impl Injector {
    /// Validates the injection and opens what it publishes on (nothing for a kill or a freeze).
    pub fn open(instance: &str, injection: &Injection) -> Result<Self, InjectError> {
        injection.validate()?;
        ipc::validate_instance(instance)?;
        let (ports, bus, residue) = match &injection.fault {
            Fault::Kill(_) | Fault::Freeze(_) => (Ports::Process, None, None),
            fault => {
                let residue = ipc::InstanceResidue(instance.to_string());
                let b = Bus::open(instance, NODE_NAME)?;
                let ports = match fault {
                    Fault::RcGlitch => Ports::Rc(Box::new(CopyPorts::open(&b, &ipc::RC)?)),
                    Fault::ServoError => Ports::Servo(Box::new(CopyPorts::open(&b, &ipc::SERVO_STATUS)?)),
                    Fault::TuneBad => Ports::Tune(TunePorts::open(&b)?),
                    Fault::Device(_) => Ports::Device(DevicePorts::open(&b)?),
                    Fault::Kill(_) | Fault::Freeze(_) => Ports::Process,
                    Fault::PoseNan | Fault::PoseJump | Fault::PoseStale | Fault::PoseFrozen | Fault::PoseFlood => {
                        Ports::Pose(Box::new(CopyPorts::open(&b, &ipc::POSE)?))
                    }
                };
                (ports, Some(b), Some(residue))
            }
        };
        Ok(Self { instance: instance.to_string(), injection: injection.clone(), ports, _bus: bus, _residue: residue })
    }

    pub fn injection(&self) -> &Injection {
        &self.injection
    }

    /// Runs the injection to completion: waits `after_s`, then acts for `for_s`. Blocking,
    /// bounded (after_s + for_s, plus up to 2 s waiting for a sample to copy, 0.5 s for tune
    /// acknowledgements, 1 s for a killed process to die, [`LINGER_NS`] with the ports open), and ends early when `stop` is set.
    pub fn run(self, stop: &AtomicBool) -> Result<InjectReport, InjectError> {
        self.run_from(stop, monotonic_ns())
    }

    /// [`Injector::run`], with `after_s` counted from `run_ns` (CLOCK_MONOTONIC) rather than now.
    fn run_from(mut self, stop: &AtomicBool, run_ns: u64) -> Result<InjectReport, InjectError> {
        let ctx = RunContext::new(&self.instance, &self.injection, stop, run_ns);
        let result = match (&mut self.ports, &self.injection.fault) {
            (Ports::Pose(p), _) => samples::run_pose(p, &ctx),
            (Ports::Rc(p), _) => samples::run_rc(p, &ctx),
            (Ports::Servo(p), _) => samples::run_servo(p, &ctx),
            (Ports::Tune(p), _) => tune::run(p, &ctx),
            (Ports::Device(p), Fault::Device(d)) => device::run(p, &ctx, *d),
            (_, Fault::Kill(name)) => kill::run(&ctx, name),
            (_, Fault::Freeze(name)) => freeze::run(&ctx, name),
            (_, fault) => Err(InjectError::Invalid(format!("{fault}: no port open for it"))),
        };
        if !matches!(self.ports, Ports::Process) {
            // A subscriber connects to a publisher when it next polls; a publisher dropped
            // right after its last send could take that sample with it.
            sleep_until_ns(monotonic_ns() + LINGER_NS);
        }
        result
    }
}

/// Runs one injection to completion on `instance` (blocking; bounded by after_s + for_s and
/// the waits listed at [`Injector::run`]; honours `stop`). Its node and ports are open from
/// [`OPEN_AHEAD_NS`] before it is due until it ends.
pub fn inject(instance: &str, injection: &Injection, stop: &AtomicBool) -> Result<InjectReport, InjectError> {
    injection.validate()?;
    ipc::validate_instance(instance)?;
    let run_ns = monotonic_ns();
    let open_at_ns = (run_ns + s_to_ns(injection.after_s)).saturating_sub(OPEN_AHEAD_NS);
    if !schedule::wait_until(open_at_ns, stop, &mut || {}) {
        let mut report = RunContext::new(instance, injection, stop, run_ns).report();
        report.stopped = true;
        return Ok(report);
    }
    Injector::open(instance, injection)?.run_from(stop, run_ns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    #[test]
    fn an_injection_not_yet_due_holds_no_port_so_a_full_service_does_not_fail_it() {
        let instance = format!("injopen{}", std::process::id() % 100_000);
        let _residue = ipc::InstanceResidue(instance.clone());
        let bus = Bus::open(&instance, "full-pose").expect("bus");
        let all: Vec<_> =
            (0..ipc::POSE.max_publishers).map(|_| bus.publisher(&ipc::POSE).expect("publisher")).collect();
        assert!(bus.publisher(&ipc::POSE).is_err(), "the service is full");
        let stop = AtomicBool::new(true);
        let due_later = Injection { after_s: 60.0, ..Injection::new(Fault::PoseNan) };
        let report = inject(&instance, &due_later, &stop).expect("stopped before it opened anything");
        assert!(report.stopped && report.published == 0, "{report:?}");
        // Due now, it opens at once, and the service's limit is met.
        stop.store(false, Ordering::Relaxed);
        let due_now = Injection { after_s: 0.0, for_s: 0.0, ..Injection::new(Fault::PoseNan) };
        let failed = inject(&instance, &due_now, &stop).expect_err("no publisher left for it");
        assert!(failed.to_string().contains("ExceedsMaxSupportedPublishers"), "{failed}");
        drop(all);
    }
}
