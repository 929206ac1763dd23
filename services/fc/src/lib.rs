//! quadpipe-fc: the flight-controller output stage and its watchdog (SPEC §8, "control
//! process dead"). Subscribes `control/pwm` and `rc/input`, sends S.BUS frames to the flight
//! controller (100000 8E2; line inversion in hardware) and publishes `fc/output` for each.
//!
//! Source of the sticks (decided by the flight core's [`watchdog::Watchdog`]): control while
//! its PWM is fresh (`failsafe.pwm_watchdog_s`), else the pilot's RC passed through while RC
//! is fresh (`failsafe.rc_timeout_s`), else neutral with the S.BUS failsafe flag. Evaluated every
//! millisecond; frames go out at `fc.rate_hz` and at once on a change of source. Thrust, roll,
//! pitch and yaw go to the S.BUS channels `fc.channels`; the other twelve carry 1500 µs.
//!
//! S.BUS used: the 25-byte frame, 16 proportional channels, the failsafe flag. Not used: the
//! digital channels 17/18, the frame-lost flag (a receiver's report, not a sender's), S.BUS2
//! telemetry slots.
//!
//! `run` parses the command line; [`FcDriver`] is the loop, which tests run in a thread.

pub mod driver;
pub mod output;
pub mod watchdog;

pub use driver::{DriverError, FcDriver, Settings, Stats};

use clap::Parser;
use quadpipe_shared::device_wait::wait_for_device;
use quadpipe_shared::ipc::Bus;
use quadpipe_shared::service::{parse_args, run_driver, ServiceArgs};
use quadpipe_shared::Config;
use std::ffi::OsString;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

const NAME: &str = "quadpipe-fc";

#[derive(Parser, Debug)]
#[command(
    name = "quadpipe-fc",
    version,
    about = "Flight-controller output stage: S.BUS out, PWM watchdog with RC passthrough"
)]
struct Args {
    /// Serial port of the flight controller's S.BUS input (a /dev/pts path in simulation); waited for up to supervisor.device_wait_s at start.
    #[arg(long, value_name = "PATH")]
    port: String,
    #[command(flatten)]
    service: ServiceArgs,
}

pub fn run(args: Vec<OsString>) -> ExitCode {
    let args: Args = match parse_args(args) {
        Ok(args) => args,
        Err(code) => return code,
    };
    run_driver(
        NAME,
        "fc",
        args.service.load_off_control_cpu(NAME),
        |cfg, instance, stop| start(&args.port, cfg, instance, stop),
        |cfg, instance| {
            let settings = Settings::from_config(cfg);
            format!(
                "S.BUS on {} every {:.1} ms, PWM watchdog {:.0} ms, RC timeout {:.0} ms, instance {instance}",
                args.port,
                settings.frame_period_ns as f64 / 1e6,
                settings.pwm_watchdog_ns as f64 / 1e6,
                settings.rc_timeout_ns as f64 / 1e6,
            )
        },
        FcDriver::run,
    )
}

fn start(path: &str, cfg: &Config, instance: &str, stop: &AtomicBool) -> Result<(Bus, FcDriver), DriverError> {
    wait_for_device(NAME, path, cfg.supervisor.device_wait(), &cfg.system_file, stop)?;
    let port = output::open(path).map_err(|source| DriverError::Open { path: path.to_string(), source })?;
    let bus = Bus::open(instance, "fc")?;
    let driver = FcDriver::new(&Settings::from_config(cfg), port, &bus)?;
    Ok((bus, driver))
}
