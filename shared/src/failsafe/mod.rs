//! Input checks and failsafe decisions (SPEC §8), as pure functions of (now, inputs).

pub mod gate;
pub mod geofence;
pub mod monitor;
pub mod passthrough;

pub use gate::{PoseGate, RcGate, ServoGate};
pub use geofence::Geofence;
pub use monitor::{FailsafeMonitor, FailsafeState, FaultBit, Observations};
