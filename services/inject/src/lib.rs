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
//! In-process use (what `quadpipe up --faults` and the tests do): [`inject`], or
//! [`Injector::open`] then [`Injector::run`] to separate opening the ports from the run.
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
use samples::CopyPorts;
use std::sync::atomic::AtomicBool;
use tune::TunePorts;

/// The iceoryx2 node name of every injector.
pub const NODE_NAME: &str = "quadpipe-inject";
/// How long an injector keeps its ports open after its last sample, so that every
/// subscriber (polling at 20 Hz or faster) has connected and can still take it.
pub const LINGER_NS: u64 = 50_000_000;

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
    pub fn run(mut self, stop: &AtomicBool) -> Result<InjectReport, InjectError> {
        let ctx = RunContext::new(&self.instance, &self.injection, stop, monotonic_ns());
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
/// the waits listed at [`Injector::run`]; honours `stop`).
pub fn inject(instance: &str, injection: &Injection, stop: &AtomicBool) -> Result<InjectReport, InjectError> {
    Injector::open(instance, injection)?.run(stop)
}
