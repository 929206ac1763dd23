//! quadpipe-rc: the RC receiver driver. Reads a Spektrum DSM2/DSMX remote ("satellite")
//! receiver's serial frames (115200 8N1), 1024 or 2048 resolution per config, and publishes
//! one `rc/input` sample per complete set of channels, with the mode switch and the event
//! selector decoded from the configured channels.
//!
//! Spektrum used: the 16-byte frame (fade counter / system header, seven servo words), both
//! resolutions, channel ids 0..11, frame alignment by the idle gap, the fade counter as the
//! receiver's lost-frame report (see [`assemble`]). Not used: X-Plus channels, RSSI headers,
//! binding (a hardware pulse sequence on power-up), the system byte as a check.
//!
//! `run` parses the command line; [`RcDriver`] is the loop, which tests run in a thread.

pub mod assemble;
pub mod driver;

pub use driver::{open, DriverError, RcDriver, Stats};

use clap::Parser;
use quadpipe_shared::device_wait::wait_for_device;
use quadpipe_shared::ipc::Bus;
use quadpipe_shared::service::{parse_args, run_driver, ServiceArgs};
use quadpipe_shared::Config;
use std::ffi::OsString;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

const NAME: &str = "quadpipe-rc";

#[derive(Parser, Debug)]
#[command(name = "quadpipe-rc", version, about = "Spektrum satellite RC receiver driver: publishes rc/input")]
struct Args {
    /// Serial port of the receiver (a /dev/pts path when the simulator serves it); waited for up to supervisor.device_wait_s at start.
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
        "rc",
        args.service.load_off_control_cpu(NAME),
        |cfg, instance, stop| start(&args.port, cfg, instance, stop),
        |cfg, instance| {
            format!(
                "reading Spektrum {}-resolution frames on {} at {} baud, instance {instance}",
                cfg.rc.resolution, args.port, cfg.rc.baud
            )
        },
        RcDriver::run,
    )
}

fn start(path: &str, cfg: &Config, instance: &str, stop: &AtomicBool) -> Result<(Bus, RcDriver), DriverError> {
    wait_for_device(NAME, path, cfg.supervisor.device_wait(), &cfg.system_file, stop)?;
    let port = open(path, cfg.rc.baud)?;
    let bus = Bus::open(instance, "rc")?;
    let driver = RcDriver::new(&cfg.rc, port, &bus)?;
    Ok((bus, driver))
}
