//! `quadpipe replay FILE`: steps a fresh flight core, built from the configuration the
//! recording holds, through every recorded cycle, and checks that each cycle's outputs are the
//! recorded ones, bit for bit (SPEC §1). Exit 0: identical; 1: they diverged, or the file has
//! no replayable cycle; 2: the file cannot be read as a recording.

use super::flight_file::{Cut, FlightFile};
use super::{print_json, CliError};
use quadpipe_shared::pipeline::mission_state_json;
use quadpipe_shared::record::{Divergence, Replay};
use serde_json::{json, Value};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A recording made by `quadpipe up --record FILE`, `quadpipe record --out FILE` or `quadpipe sim --record FILE`.
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// Print the result as one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(args: &ReplayArgs) -> Result<(), CliError> {
    let file = FlightFile::open(&args.file).map_err(CliError::Usage)?;
    let texts = file.config().map_err(CliError::Usage)?;
    let cfg = texts.config().map_err(|e| {
        CliError::Usage(format!(
            "{}: the configuration it holds (recorded from {}) does not load: {e}",
            args.file.display(),
            texts.system_file.display()
        ))
    })?;
    let mut replay = Replay::new(&cfg);
    let mut divergence = None;
    let mut span_ns = (None, 0u64);
    let started = Instant::now();
    let mut joined_at = None;
    let cut = file
        .for_each_cycle(|record| {
            if span_ns.0.is_none() && record.seq != 0 {
                joined_at = Some(record.seq);
                return false;
            }
            span_ns.0.get_or_insert(record.now_ns);
            span_ns.1 = record.now_ns;
            match replay.step(record) {
                Ok(()) => true,
                Err(d) => {
                    divergence = Some(d);
                    false
                }
            }
        })
        .map_err(CliError::Usage)?;
    if let Some(first) = joined_at {
        if args.json {
            print_json(
                &json!({ "file": args.file.display().to_string(), "starts_at_cycle": first, "replayed": false }),
            );
        }
        return Err(CliError::Failed(format!(
            "{}: it starts at cycle {first}, not 0 (a recorder started after control, or one that lost \
             the first records); the flight core's state before it is not in the file, so it cannot be \
             replayed (`quadpipe report` reads it)",
            args.file.display()
        )));
    }
    let replay_s = started.elapsed().as_secs_f64();
    let flown_s = span_ns.0.map_or(0.0, |first| span_ns.1.saturating_sub(first) as f64 / 1e9);
    let summary = summary(&args.file, &cfg.profile_name, &replay, divergence.as_ref(), &cut, flown_s, replay_s);
    if args.json {
        print_json(&summary);
    } else {
        print_text(&summary, divergence.as_ref());
    }
    match (&divergence, replay.cycles()) {
        (Some(d), _) => Err(CliError::Failed(format!("replay diverged: {d}"))),
        (None, _) if matches!(cut, Cut::Damaged(_)) => {
            Err(CliError::Failed(format!("{}: a damaged record ends the replay", args.file.display())))
        }
        (None, 0) => Err(CliError::Failed(format!("{}: no cycle records to replay", args.file.display()))),
        (None, _) => Ok(()),
    }
}

fn summary(
    file: &std::path::Path,
    profile: &str,
    replay: &Replay,
    divergence: Option<&Divergence>,
    cut: &Cut,
    flown_s: f64,
    replay_s: f64,
) -> Value {
    let tel = replay.pipeline().outputs().telemetry;
    let divergence = divergence.map(|d| {
        let (kind, cycle, outputs) = match d {
            Divergence::Gap { expected_seq, .. } => ("gap", *expected_seq, vec![]),
            Divergence::NotRecorded { seq, .. } => ("not_recorded", *seq, vec![]),
            Divergence::Outputs { seq, outputs, .. } => ("outputs", *seq, outputs.clone()),
        };
        json!({ "kind": kind, "cycle": cycle, "outputs": outputs, "message": d.to_string() })
    });
    json!({
        "file": file.display().to_string(),
        "profile": profile,
        "cycles": replay.cycles(),
        "identical": divergence.is_none() && replay.cycles() > 0 && !matches!(cut, Cut::Damaged(_)),
        "divergence": divergence,
        // Unknown when the replay stopped at a divergence, before the end.
        "file_complete": match cut { Cut::End => Some(true), Cut::Stopped => None, _ => Some(false) },
        "truncated": match cut { Cut::Truncated(why) => Some(why.as_str()), _ => None },
        "damaged": match cut { Cut::Damaged(why) => Some(why.as_str()), _ => None },
        "flown_seconds": flown_s,
        "replay_seconds": replay_s,
        "faster_than_real_time": if replay_s > 0.0 { flown_s / replay_s } else { 0.0 },
        "final_state": mission_state_json(&tel),
    })
}

fn print_text(s: &Value, divergence: Option<&Divergence>) {
    println!(
        "quadpipe replay: {} (profile {}): {} cycles, {:.1} s of flight replayed in {:.2} s",
        s["file"].as_str().unwrap_or_default(),
        s["profile"].as_str().unwrap_or_default(),
        s["cycles"],
        s["flown_seconds"].as_f64().unwrap_or(0.0),
        s["replay_seconds"].as_f64().unwrap_or(0.0),
    );
    if let Some(why) = s["truncated"].as_str() {
        println!("  the file ends early ({why}): replayed what it holds");
    }
    if let Some(why) = s["damaged"].as_str() {
        println!("  DAMAGED: {why}; replayed the cycles before it");
    }
    match divergence {
        None if s["identical"] == true => println!("  every output identical to the recording, bit for bit"),
        None => {}
        Some(d) => {
            println!("  DIVERGED: {d}");
            if let Divergence::Outputs { recorded, replayed, outputs, .. } = d {
                for name in outputs {
                    let (a, b) = match *name {
                        "pwm" => (format!("{:?}", recorded.pwm), format!("{:?}", replayed.pwm)),
                        "servo_goal" => (format!("{:?}", recorded.servo_goal), format!("{:?}", replayed.servo_goal)),
                        _ => (format!("{:?}", recorded.telemetry), format!("{:?}", replayed.telemetry)),
                    };
                    println!("  {name} recorded: {a}\n  {name} replayed: {b}");
                }
            }
        }
    }
    let f = &s["final_state"];
    println!(
        "  final state: quad {} arm {} failsafe {}, picks {} releases {}",
        f["quad"], f["arm"], f["failsafe"], f["picks"], f["releases"]
    );
}
