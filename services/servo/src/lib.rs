//! quadpipe-servo: the Dynamixel XL-320 bus driver (SPEC §3, issue 4).
//!
//! `quadpipe-servo --port PATH [--config FILE] [--instance NAME]` opens the bus at the
//! configured baud (waiting up to `supervisor.device_wait_s` for a device not there yet),
//! enables torque, then at `servo.rate_hz` writes the newest `control/servo_goal` with one
//! SYNC_WRITE, reads every servo back with one SYNC_READ and publishes `servo/status` (see
//! [`driver`] for the cycle and how a silent servo is handled). It prints `READY` once serving
//! and stops cleanly on SIGINT / SIGTERM, leaving torque as it is. Exit codes: 2 for bad
//! arguments or configuration; 1 when the device does not appear within
//! `supervisor.device_wait_s`, the port cannot be opened or the IPC cannot be set up; 0 when
//! stopped, also while waiting for the device.
//!
//! Protocol use: PING, READ, WRITE, SYNC_READ and SYNC_WRITE of Dynamixel Protocol 2.0
//! ([`quadpipe_shared::proto::dynamixel`]), XL-320 addresses 24 (torque enable), 30 (goal
//! position), 37..=42 (present position, speed, load) and 49..=50 (moving, hardware error).
//! The library parts ([`bus::ServoBus`], [`port`]) also serve the `quadpipe servo` tools.

pub mod bus;
pub mod driver;
pub mod error;
pub mod log;
pub mod port;
pub mod serve;

pub use bus::{Budget, ServoBus, ServoSnapshot, Timing};
pub use error::BusError;

use clap::Parser;
use quadpipe_shared::device_wait::{wait_for_device, DeviceWaitError};
use quadpipe_shared::ipc;
use quadpipe_shared::process::{self, EXIT_CONFIG, EXIT_RUNTIME};
use quadpipe_shared::service::ServiceArgs;
use quadpipe_shared::stderr_line;
use std::ffi::OsString;
use std::process::ExitCode;

const NAME: &str = "quadpipe-servo";

/// Drive the arm's Dynamixel XL-320 servos: goals in from control/servo_goal, state out on
/// servo/status.
#[derive(Parser, Debug)]
#[command(name = "quadpipe-servo", version)]
struct Args {
    /// Serial device of the servo bus (a pty path when the simulator serves it); waited for up to supervisor.device_wait_s at start.
    #[arg(long, value_name = "PATH")]
    port: String,
    #[command(flatten)]
    service: ServiceArgs,
}

pub fn run(args: Vec<OsString>) -> ExitCode {
    let args: Args = match quadpipe_shared::service::parse_args(args) {
        Ok(args) => args,
        Err(code) => return code,
    };
    let (cfg, instance) = match args.service.load_off_control_cpu(NAME) {
        Ok(loaded) => loaded,
        Err(e) => return fail(EXIT_CONFIG, &e),
    };
    let stop = process::shutdown_flag();
    match wait_for_device(NAME, &args.port, cfg.supervisor.device_wait(), &cfg.system_file, &stop) {
        Ok(()) => {}
        Err(e @ DeviceWaitError::Stopped { .. }) => {
            stderr_line!("{NAME}: {e}");
            process::notify_stopping();
            return ExitCode::SUCCESS;
        }
        Err(e) => return fail(EXIT_RUNTIME, &e),
    }
    let port = match port::open(&args.port, cfg.servo.baud) {
        Ok(port) => port,
        Err(e) => return fail(EXIT_RUNTIME, &e),
    };
    let mut bus = ServoBus::new(port, &args.port, Timing::from_config(&cfg.servo));
    // The last process of the instance to stop takes its global segment with it (`serve` holds
    // the bus, so this drops after it).
    let _residue = ipc::InstanceResidue(instance.clone());
    let serving = format!("serving the servo bus on {} at {} baud, instance {instance}", args.port, cfg.servo.baud);
    let ready = || {
        process::notify_status(&serving);
        process::notify_ready();
    };
    let served = serve::serve(&mut bus, &cfg.servo, &instance, &stop, ready);
    process::notify_stopping();
    match served {
        Ok(summary) => {
            stderr_line!("{NAME}: stopped: {summary}");
            let json = serde_json::json!({
                "servo": {
                    "published": summary.published,
                    "publish_errors": summary.publish_errors,
                    "overruns": summary.overruns,
                    "reply_timeouts": bus.stats().timeouts,
                    "line": summary.line,
                }
            });
            process::print_summary(&json.to_string());
            ExitCode::SUCCESS
        }
        Err(e) => fail(EXIT_RUNTIME, &e),
    }
}

fn fail(code: u8, message: &dyn std::fmt::Display) -> ExitCode {
    stderr_line!("{NAME}: {message}");
    ExitCode::from(code)
}
