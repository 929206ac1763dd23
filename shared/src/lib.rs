//! quadpipe's shared library: the messages every process exchanges, the configuration schema,
//! and the pure flight core.
//!
//! The core is `Pipeline::step(now, &inputs) -> &outputs`: it reads no clock, does no I/O,
//! never allocates and never panics on bad input. The realtime control service and the
//! lockstep simulator drive the same code.

pub mod alloc_count;
pub mod config;
pub mod control;
pub mod cpus;
pub mod device_wait;
pub mod devices;
pub mod failsafe;
pub mod fault_samples;
pub mod fsm;
pub mod host_steal;
pub mod ipc;
pub mod keyframe;
pub mod kinematics;
pub mod msg;
pub mod newest;
pub mod pipeline;
pub mod poll;
pub mod process;
pub mod proto;
pub mod reconnect;
pub mod record;
pub mod service;
#[cfg(feature = "test-support")]
pub mod test_support;
pub mod values;

pub use config::{Config, ConfigError};
pub use pipeline::{Inputs, Outputs, Pipeline};

/// `eprintln!` that never panics: a service whose stderr is gone (the supervisor reading it
/// killed, a terminal closed) goes on flying and still stops cleanly, where `eprintln!` would
/// panic at its next line. In unit tests it is `eprintln!`, whose output the test harness
/// captures.
#[macro_export]
macro_rules! stderr_line {
    ($($arg:tt)*) => { $crate::__write_unless_gone!(eprintln, writeln, stderr, ::core::mem::drop, $($arg)*) };
}

/// `println!` that never panics: a one-shot command whose reader went away (`quadpipe report
/// F | head -1`, a terminal closed) finishes its work and exits with its own code, where
/// `println!` would end it with a panic's at its next line. Any other failure (a full disk) is
/// kept for [`stdout_lost`]. In unit tests it is `println!`, whose output the test harness
/// captures.
#[macro_export]
macro_rules! stdout_line {
    ($($arg:tt)*) => { $crate::__write_unless_gone!(println, writeln, stdout, $crate::note_stdout, $($arg)*) };
}

/// `print!` that never panics, as [`stdout_line!`] is to `println!`.
#[macro_export]
macro_rules! stdout_text {
    ($($arg:tt)*) => { $crate::__write_unless_gone!(print, write, stdout, $crate::note_stdout, $($arg)*) };
}

/// The body of the three above: `$in_tests` under `cfg(test)` (expanded in the caller's crate),
/// otherwise `$write` to `std::io::$stream()`, its result handed to `$then`.
#[doc(hidden)]
#[macro_export]
macro_rules! __write_unless_gone {
    ($in_tests:ident, $write:ident, $stream:ident, $then:path, $($arg:tt)*) => {{
        if cfg!(test) {
            ::std::$in_tests!($($arg)*);
        } else {
            use ::std::io::Write as _;
            $then(::std::$write!(::std::io::$stream(), $($arg)*));
        }
    }};
}

static STDOUT_LOST: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Keeps the first failure of a write to stdout other than its reader going away (a full disk,
/// an I/O error), for the command to exit with: output lost so must not look like success.
pub fn note_stdout(written: std::io::Result<()>) {
    if let Err(e) = written {
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            let _ = STDOUT_LOST.set(e.to_string());
        }
    }
}

/// Why some of what was written to stdout was lost, if any was (see [`note_stdout`]).
pub fn stdout_lost() -> Option<&'static str> {
    STDOUT_LOST.get().map(String::as_str)
}

/// Nanoseconds per second, for converting monotonic stamps.
pub const NS_PER_S: f64 = 1e9;

/// Seconds between two monotonic stamps (`later - earlier`), negative if `later` is earlier.
#[inline]
pub fn seconds_between(earlier_ns: u64, later_ns: u64) -> f64 {
    (later_ns as i128 - earlier_ns as i128) as f64 / NS_PER_S
}

/// Seconds to nanoseconds, to the nearest (100 µs given as `100.0 * 1e-6` is 100 000 ns, not
/// 99 999), saturating at 0 and `u64::MAX`.
#[inline]
pub fn s_to_ns(s: f64) -> u64 {
    if s.is_nan() || s <= 0.0 {
        0
    } else {
        (s * NS_PER_S).round().min(u64::MAX as f64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::s_to_ns;

    #[test]
    fn seconds_to_nanoseconds_rounds_to_the_nearest_and_saturates() {
        assert_eq!(s_to_ns(100.0 * 1e-6), 100_000);
        assert_eq!(s_to_ns(30.0 * 1e-6), 30_000);
        assert_eq!(s_to_ns(1.0 / 1000.0), 1_000_000);
        assert_eq!(s_to_ns(-1.0), 0);
        assert_eq!(s_to_ns(f64::NAN), 0);
        assert_eq!(s_to_ns(f64::INFINITY), u64::MAX);
    }
}
