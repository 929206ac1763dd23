//! quadpipe-mocap: the OptiTrack motion-capture driver. Receives NatNet 4.1 frames of data
//! over unicast UDP, only from the configured server address, converts the rigid bodies to
//! the world frame (z up) and publishes one `mocap/pose` sample per new frame, stamped with the
//! time its datagram arrived (a repeated or late frame number is dropped: [`order`]).
//!
//! NatNet used: the frame of data (message 7) and its rigid bodies (id, position, quaternion,
//! mean marker error, tracking-valid flag), decoded by `quadpipe_shared::proto::natnet`.
//! Not used: the command channel (NAT_CONNECT, server info, model descriptions, keep-alives),
//! so Motive (or the simulator) must be set to stream to this address with bitstream 4.1;
//! markers, skeletons, assets and devices are skipped; multicast is not supported.
//!
//! `run` parses the command line; [`MocapDriver`] is the loop, which tests run in a thread.

pub mod ahead;
pub mod driver;
pub mod order;
pub mod receiver;

pub use driver::{bind, DriverError, MocapDriver, Settings, Stats};
pub use receiver::{NatNetReceiver, Outcome, RejectReason, WorldBodies};

use clap::Parser;
use quadpipe_shared::ipc::Bus;
use quadpipe_shared::service::{parse_args, run_driver, ServiceArgs};
use std::ffi::OsString;
use std::process::ExitCode;

const NAME: &str = "quadpipe-mocap";

#[derive(Parser, Debug)]
#[command(name = "quadpipe-mocap", version, about = "OptiTrack NatNet motion-capture driver: publishes mocap/pose")]
struct Args {
    /// Address to receive NatNet frames on [default: config mocap.listen].
    #[arg(long, value_name = "ADDR")]
    listen: Option<String>,
    /// The only source address accepted [default: config mocap.server].
    #[arg(long, value_name = "ADDR")]
    server: Option<String>,
    #[command(flatten)]
    service: ServiceArgs,
}

/// Everything checked before anything starts (exit 2 on failure).
fn settings(args: &Args) -> Result<(Settings, String), String> {
    let (cfg, instance) = args.service.load_off_control_cpu(NAME)?;
    let mut settings = Settings::from_config(&cfg.mocap).map_err(|e| e.to_string())?;
    if let Some(listen) = &args.listen {
        settings.listen = driver::parse_addr("--listen", listen).map_err(|e| e.to_string())?;
    }
    if let Some(server) = &args.server {
        settings.server = driver::parse_source_addr("--server", server).map_err(|e| e.to_string())?;
    }
    Ok((settings, instance))
}

pub fn run(args: Vec<OsString>) -> ExitCode {
    let args: Args = match parse_args(args) {
        Ok(args) => args,
        Err(code) => return code,
    };
    run_driver(
        NAME,
        "mocap",
        settings(&args),
        |settings, instance, _stop| start(settings, instance),
        |settings, instance| {
            format!(
                "receiving NatNet on {} from {} (up axis {}), instance {instance}",
                settings.listen,
                settings.server,
                if settings.up_axis_is_y { "y" } else { "z" }
            )
        },
        MocapDriver::run,
    )
}

fn start(settings: &Settings, instance: &str) -> Result<(Bus, MocapDriver), DriverError> {
    let socket = bind(settings.listen)?;
    let bus = Bus::open(instance, "mocap")?;
    let driver = MocapDriver::new(settings, socket, &bus)?;
    Ok((bus, driver))
}
