//! `quadpipe servo scan` and `quadpipe servo read` (issue 4): the XL-320 bus at the bench,
//! with the configured baud, reply timeout and retries.

use super::{print_json, CliError, ConfigArg};
use quadpipe_servo::port;
use quadpipe_servo::{ServoBus, Timing};
use quadpipe_shared::proto::dynamixel::MAX_DEVICE_ID;
use quadpipe_shared::proto::xl320::{MODEL_NUMBER, POSITION_RANGE_DEG};
use quadpipe_shared::stdout_line;
use quadpipe_shared::values::Whole;
use serde_json::json;
use std::ops::RangeInclusive;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: ServoCommand,
}

#[derive(clap::Subcommand, Debug)]
enum ServoCommand {
    /// The IDs that answer a PING, with model number and firmware.
    Scan {
        /// Serial device of the servo bus.
        #[arg(long, value_name = "PATH")]
        port: String,
        /// IDs to try: `A-B` or one ID.
        #[arg(long, value_name = "A-B", default_value = "0-252", value_parser = parse_ids)]
        ids: RangeInclusive<u8>,
        #[command(flatten)]
        config: ConfigArg,
        /// Print `{"servos": [{"id", "model", "firmware"}, ...]}`.
        #[arg(long)]
        json: bool,
    },
    /// One servo's present position, speed and load, moving flag and hardware error status.
    Read {
        /// Serial device of the servo bus.
        #[arg(long, value_name = "PATH")]
        port: String,
        /// The servo's Dynamixel ID.
        #[arg(long, value_name = "N", value_parser = Whole::<u8>::range(0, MAX_DEVICE_ID as u64))]
        id: u8,
        #[command(flatten)]
        config: ConfigArg,
        /// Print `{"id", "position", "speed", "load", "moving", "hardware_error"}`.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: &Args) -> Result<(), CliError> {
    match &args.command {
        ServoCommand::Scan { port, ids, config, json } => scan(port, ids.clone(), config, *json),
        ServoCommand::Read { port, id, config, json } => read(port, *id, config, *json),
    }
}

fn open(path: &str, config: &ConfigArg) -> Result<ServoBus<port::TTYPort>, CliError> {
    let cfg = config.load(None)?;
    let port = port::open(path, cfg.servo.baud).map_err(|e| CliError::Failed(e.to_string()))?;
    Ok(ServoBus::new(port, path, Timing::from_config(&cfg.servo)))
}

fn scan(path: &str, ids: RangeInclusive<u8>, config: &ConfigArg, json: bool) -> Result<(), CliError> {
    let mut bus = open(path, config)?;
    let mut found = Vec::new();
    bus.scan(ids.clone(), |id, info| {
        if !json {
            let model = if info.model_number == MODEL_NUMBER { " (XL-320)" } else { "" };
            stdout_line!("id {id}: model {}{model}, firmware {}", info.model_number, info.firmware);
        }
        found.push(json!({ "id": id, "model": info.model_number, "firmware": info.firmware }));
    })
    .map_err(|e| CliError::Failed(bus.describe(&e).to_string()))?;
    if json {
        print_json(&json!({ "servos": found }));
    }
    let timing = bus.timing();
    let searched = format!(
        "ids {}-{}, {} baud, {} ms reply timeout, {} tr{} each",
        ids.start(),
        ids.end(),
        timing.baud,
        timing.reply_timeout_ns as f64 / 1e6,
        timing.tries,
        if timing.tries == 1 { "y" } else { "ies" }
    );
    if found.is_empty() {
        return Err(CliError::Failed(format!(
            "no servo answered a PING on {path} ({searched}); check the wiring, the power and \
             `servo.baud` in the configuration"
        )));
    }
    if !json {
        stdout_line!("{} servo{} on {path} ({searched})", found.len(), if found.len() == 1 { "" } else { "s" });
    }
    Ok(())
}

fn read(path: &str, id: u8, config: &ConfigArg, json: bool) -> Result<(), CliError> {
    let mut bus = open(path, config)?;
    let state = bus.read_state(id).map_err(|e| CliError::Failed(bus.describe(&e).to_string()))?;
    let (r, f) = (state.reading, state.flags);
    if json {
        print_json(&json!({
            "id": id,
            "position": r.position,
            "speed": r.speed,
            "load": r.load,
            "moving": f.moving,
            "hardware_error": f.hardware_error.0,
        }));
    } else {
        let degrees = f64::from(r.position) * POSITION_RANGE_DEG / 1024.0;
        stdout_line!(
            "id {id}: position {} ({degrees:.1} deg), speed {}, load {}, {}, hardware error {:#04x}",
            r.position,
            r.speed,
            r.load,
            if f.moving { "moving" } else { "not moving" },
            f.hardware_error.0
        );
    }
    Ok(())
}

/// `A-B` or `N`, IDs 0..=252.
fn parse_ids(text: &str) -> Result<RangeInclusive<u8>, String> {
    let id = |s: &str| -> Result<u8, String> {
        let value: u8 = s.trim().parse().map_err(|_| format!("{s:?} is not an ID (0-{MAX_DEVICE_ID})"))?;
        if value > MAX_DEVICE_ID {
            return Err(format!("{value} is not an ID (0-{MAX_DEVICE_ID})"));
        }
        Ok(value)
    };
    let (a, b) = match text.split_once('-') {
        Some((a, b)) => (id(a)?, id(b)?),
        None => {
            let n = id(text)?;
            (n, n)
        }
    };
    if a > b {
        return Err(format!("{a}-{b}: the first ID must not exceed the second"));
    }
    Ok(a..=b)
}
