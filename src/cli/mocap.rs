//! `quadpipe mocap probe`: decode NatNet frames of data arriving on an address and print their
//! rigid bodies in the world frame (the configured up axis converted, as the driver does).

use super::{print_json, CliError, ConfigArg};
use quadpipe_mocap::driver::{parse_addr, parse_source_addr};
use quadpipe_mocap::receiver::frame_number;
use quadpipe_mocap::{NatNetReceiver, Outcome, RejectReason, WorldBodies};
use quadpipe_shared::devices::{role_ids, BodyReading};
use quadpipe_shared::msg::Body;
use quadpipe_shared::values::{Number, Whole};
use quadpipe_shared::{stderr_line, stdout_line};
use serde_json::json;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: MocapCommand,
}

#[derive(clap::Subcommand, Debug)]
enum MocapCommand {
    /// Print the rigid bodies of the NatNet frames arriving on an address.
    Probe(ProbeArgs),
}

#[derive(clap::Args, Debug)]
struct ProbeArgs {
    /// Address to receive on, like 127.0.0.1:1511 (unicast).
    #[arg(long, value_name = "ADDR")]
    listen: String,
    /// Accept datagrams only from this address [default: any].
    #[arg(long, value_name = "ADDR")]
    server: Option<String>,
    /// Frames to print.
    #[arg(long, default_value_t = 1, value_parser = Whole::<u64>::range(1, u64::MAX))]
    count: u64,
    /// Give up after this many seconds, at most 86400.
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = Number::run_seconds())]
    timeout: f64,
    /// One JSON object per frame: {"frame", "bodies": [{"id", "position_m", "orientation_xyzw",
    /// "tracking_valid", "mean_error_m"}]}.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    config: ConfigArg,
}

/// Longest wait in one receive, so the overall timeout is kept closely.
const RECEIVE_SLICE: Duration = Duration::from_millis(50);

pub fn run(args: &Args) -> Result<(), CliError> {
    match &args.command {
        MocapCommand::Probe(probe_args) => probe(probe_args),
    }
}

fn probe(args: &ProbeArgs) -> Result<(), CliError> {
    let usage = |e: quadpipe_mocap::DriverError| CliError::Usage(e.to_string());
    let listen = parse_addr("--listen", &args.listen).map_err(usage)?;
    let server = match &args.server {
        Some(s) => Some(parse_source_addr("--server", s).map_err(usage)?),
        None => None,
    };
    let cfg = args.config.load(None)?;
    let up_axis_is_y = cfg.mocap.up_axis == "y";
    let roles = role_ids(&cfg.mocap);

    let socket = UdpSocket::bind(listen).map_err(|e| CliError::Failed(format!("cannot bind UDP {listen}: {e}")))?;
    let mut rx = NatNetReceiver::new(socket, server, RECEIVE_SLICE)
        .map_err(|e| CliError::Failed(format!("UDP socket on {listen}: {e}")))?;
    // Port 0 binds a free port: the messages name the one bound.
    let listen = rx.local_addr().unwrap_or(listen);
    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout);
    let mut printed = 0u64;
    let mut rejected = [0u64; 3];
    while printed < args.count && Instant::now() < deadline {
        match rx.receive() {
            Ok(Outcome::Frame { frame, .. }) => {
                let bodies = WorldBodies::from_frame(&frame, up_axis_is_y);
                print_frame(frame_number(&frame), bodies.as_slice(), roles, args.json);
                printed += 1;
            }
            Ok(Outcome::Rejected { reason, .. }) => {
                if let Some(n) = RejectReason::ALL.iter().position(|r| *r == reason).and_then(|i| rejected.get_mut(i)) {
                    *n += 1;
                }
            }
            Ok(Outcome::Idle) => {}
            Err(e) => return Err(CliError::Failed(format!("receiving on {listen}: {e}"))),
        }
    }
    report_rejected(&rejected, server);
    if printed == 0 {
        return Err(CliError::Failed(format!(
            "no NatNet frame of data arrived on {listen}{} within {} s",
            server.map_or(String::new(), |s| format!(" from {s}")),
            args.timeout
        )));
    }
    if printed < args.count {
        stderr_line!("quadpipe: only {printed} of {} frames arrived within {} s", args.count, args.timeout);
    }
    Ok(())
}

fn print_frame(frame: u64, bodies: &[BodyReading], roles: [u32; 3], as_json: bool) {
    if as_json {
        let bodies: Vec<_> = bodies
            .iter()
            .map(|b| {
                json!({
                    "id": b.id,
                    "position_m": b.position_m,
                    "orientation_xyzw": b.orientation_xyzw,
                    "tracking_valid": b.tracked,
                    "mean_error_m": b.mean_error_m,
                })
            })
            .collect();
        print_json(&json!({ "frame": frame, "bodies": bodies }));
        return;
    }
    stdout_line!("frame {frame}: {} rigid bodies (world frame, z up)", bodies.len());
    for b in bodies {
        let role = Body::ALL.iter().zip(roles).find(|(_, id)| *id == b.id).map_or("-", |(role, _)| role.name());
        let [x, y, z] = b.position_m;
        let [qx, qy, qz, qw] = b.orientation_xyzw;
        stdout_line!(
            "  id {:>3} {role:<8} position [{x:+.4}, {y:+.4}, {z:+.4}] m  orientation [{qx:+.4}, {qy:+.4}, {qz:+.4}, {qw:+.4}]  {}  mean error {:.2} mm",
            b.id,
            if b.tracked { "tracked" } else { "NOT TRACKED" },
            f64::from(b.mean_error_m) * 1e3
        );
    }
}

fn report_rejected(rejected: &[u64; 3], server: Option<SocketAddr>) {
    for (reason, n) in RejectReason::ALL.iter().zip(rejected) {
        if *n == 0 {
            continue;
        }
        match (reason, server) {
            (RejectReason::WrongSource, Some(s)) => {
                stderr_line!("quadpipe: ignored {n} datagram(s) not from {s}")
            }
            _ => stderr_line!("quadpipe: ignored {n} {} datagram(s)", reason.name()),
        }
    }
}
