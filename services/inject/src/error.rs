//! Why an injection could not run.

use quadpipe_shared::ipc::IpcError;
use quadpipe_shared::process::{EXIT_CONFIG, EXIT_RUNTIME};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InjectError {
    /// A bad fault name, duration, rate or parameter: nothing was published.
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A copying fault found no real sample to copy.
    #[error(
        "no real sample on {service} within {waited_s} s to copy (is its publisher running on instance {instance:?}?)"
    )]
    NoSample { service: String, instance: String, waited_s: f64 },
    #[error("{fault}: no live process of it on instance {instance:?} (searched /proc/*/cmdline for {searched})")]
    ProcessNotFound { fault: String, instance: String, searched: String },
    #[error("{fault}: {signal} to pid {pid} failed: {detail}")]
    SignalFailed { fault: String, signal: &'static str, pid: u32, detail: String },
    #[error("reading /proc: {0}")]
    Proc(String),
}

impl InjectError {
    /// The process exit code for this error: 2 for bad arguments, 1 for a failure at run time.
    pub fn exit_code(&self) -> u8 {
        match self {
            InjectError::Invalid(_) | InjectError::Ipc(IpcError::BadInstance(_)) => EXIT_CONFIG,
            _ => EXIT_RUNTIME,
        }
    }
}
