//! Who commands the flight controller (SPEC §8, "control process dead"): the decision lives in
//! the flight core ([`quadpipe_shared::failsafe::passthrough`]); the driver feeds it the
//! `control/pwm` and `rc/input` samples and sends what it selects.

pub use quadpipe_shared::failsafe::passthrough::{RcMap, Selection, SticksUs as Sticks, Watchdog};
