//! `quadpipe sim`: lockstep, deterministic Monte Carlo of one mission against the standard
//! world, much faster than real time.

use super::flight_file::{ConfigTexts, FlightWriter};
use super::{print_json, CliError, ConfigArg};
use indicatif::{ProgressBar, ProgressStyle};
use quadpipe_shared::config::SHIPPED_PROFILES;
use quadpipe_shared::keyframe::{self, Keyframe};
use quadpipe_shared::msg::Event;
use quadpipe_shared::stdout_line;
use quadpipe_shared::values::{self, Claimed, Number, Whole};
use quadpipe_sim::lockstep::Lockstep;
use quadpipe_sim::monte_carlo::{self, RunSpec};
use quadpipe_sim::trial::default_duration_s;
use quadpipe_sim::trial::{run_trial_with, Intervention};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// Mission to fly.
    #[arg(long, default_value = "pick-place", value_parser = ["hover", "transit", "pick-place", "chase"])]
    mission: String,
    /// Number of trials, each with its own seed derived from --seed.
    #[arg(long, default_value_t = 1, value_parser = Whole::<u32>::range(1, 100_000))]
    trials: u32,
    /// Fly only trial K of the run (0-based, `trial` in `trials_detail`), the same as in the
    /// whole run: to look again at, or --record, one trial of a batch.
    #[arg(long, value_name = "K", conflicts_with = "trials", value_parser = Whole::<u32>::range(0, u32::MAX as u64))]
    trial: Option<u32>,
    /// Seed of the run: trial K flies with a seed derived from it and K, so the same --seed
    /// and --trials give the same trials.
    #[arg(long, default_value_t = 1, value_parser = values::seed())]
    seed: u64,
    /// Controller profile (a name in config/profiles/, or a .toml path) [default: the one the
    /// system configuration names].
    #[arg(long)]
    profile: Option<String>,
    /// Simulated seconds per trial, at most 86400 [default: hover 36.5, transit 30, pick-place
    /// 120, chase 180].
    #[arg(long, value_parser = Number::run_seconds().hint("leave it out for the mission's own"))]
    duration: Option<f64>,
    /// Worker threads [default, or 0: one per core]. The result does not depend on it.
    #[arg(long, value_parser = values::threads())]
    threads: Option<usize>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Record the trial's every step to this MCAP file, which must not exist yet, as `up
    /// --record` records a live flight (`quadpipe replay FILE` checks it); one trial only
    /// (--trials 1, or --trial K).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    #[command(flatten)]
    config: ConfigArg,
}

pub fn run(args: &SimArgs) -> Result<(), CliError> {
    let mission =
        Event::from_name(&args.mission).ok_or_else(|| CliError::Usage(format!("unknown mission {}", args.mission)))?;
    let duration_s = args.duration.unwrap_or_else(|| default_duration_s(mission));
    if let Some(p) = &args.profile {
        let profiles = args.config.path().with_file_name("profiles");
        if !p.ends_with(".toml")
            && !SHIPPED_PROFILES.contains(&p.as_str())
            && !profiles.join(format!("{p}.toml")).exists()
        {
            return Err(CliError::Usage(format!(
                "--profile {p}: must be one of {}, a name in {}, or a .toml file",
                SHIPPED_PROFILES.join(", "),
                profiles.display()
            )));
        }
    }
    let (first_trial, trials) = match args.trial {
        Some(k) => (k as usize, 1),
        None => (0, args.trials as usize),
    };
    let record = match &args.record {
        Some(_) if trials != 1 => {
            return Err(CliError::Usage(format!("--record records one trial: --trials {} must be 1", args.trials)));
        }
        // Created now: a path that cannot be written is a bad argument, found before the trial
        // flies (and removed if the configuration then stops it).
        Some(path) => Some(Claimed::new_file("--record", path).map_err(CliError::Usage)?),
        None => None,
    };
    let cfg = args.config.load(args.profile.as_deref())?;
    let world = cfg.load_world()?;
    let spec = RunSpec { mission, first_trial, trials, seed: args.seed, duration_s };
    if let Some(file) = record {
        return record_one_trial(&cfg, &world, &spec, file, args.json);
    }

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .map_err(|e| CliError::Failed(format!("cannot start worker threads: {e}")))?;
    let bar = ProgressBar::new(spec.trials as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} trials, {elapsed} elapsed, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(format!("sim {} ({})", mission.name(), cfg.profile_name));
    let started = Instant::now();
    let stop = quadpipe_shared::process::shutdown_flag();
    let reports = pool.install(|| monte_carlo::run(&cfg, &world, &spec, &stop, &|| bar.inc(1)));
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut summary = monte_carlo::summary(&spec, &cfg.profile_name, &reports, wall);
    super::note_stopped_early(&mut summary, "sim", reports.len(), spec.trials, stop.load(Ordering::Relaxed));
    if args.json {
        print_json(&summary);
    } else {
        print_human(&summary);
    }
    Ok(())
}

/// Writes each step of a trial to the recording, and a keyframe once a second, as control does.
struct Recorder {
    writer: FlightWriter,
    records: u64,
    error: Option<String>,
    keyframe: Box<Keyframe>,
    keyframe_every: u64,
    /// Set by Ctrl-C: the trial ends at the next step and the recording is finished there.
    stop: Arc<AtomicBool>,
}

impl Intervention for Recorder {
    fn before_step(&mut self, sim: &mut Lockstep) {
        sim.record_steps();
    }

    fn after_step(&mut self, sim: &Lockstep, _: &quadpipe_shared::msg::Telemetry) {
        if let (Some(record), None) = (sim.last_record(), &self.error) {
            match self.writer.write(record) {
                Ok(()) => self.records += 1,
                Err(e) => self.error = Some(e),
            }
            if self.error.is_none() && keyframe::due_after(record.seq, self.keyframe_every) {
                self.keyframe.stamp_ns = record.stamp_ns;
                let written = match self.keyframe.capture(record.seq, &sim.pipeline) {
                    Ok(()) => self.writer.write_keyframe(&self.keyframe),
                    Err(e) => Err(format!("keyframe after cycle {}: {e}", record.seq)),
                };
                if let Err(e) = written {
                    self.error = Some(e);
                }
            }
        }
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// The run's single trial (the same as without `--record`), recorded.
fn record_one_trial(
    cfg: &quadpipe_shared::Config,
    world: &quadpipe_shared::config::WorldConfig,
    spec: &RunSpec,
    file: Claimed,
    json: bool,
) -> Result<(), CliError> {
    let texts = ConfigTexts::of(cfg).map_err(CliError::Failed)?;
    let (file, path) = file.keep();
    let path = path.as_path();
    let writer = FlightWriter::on_file(file, path, &texts).map_err(CliError::Failed)?;
    let keyframe_every = keyframe::keyframe_every_cycles(cfg.control_loop.rate_hz);
    let mut recorder = Recorder {
        writer,
        records: 0,
        error: None,
        keyframe: Keyframe::of_core_built_from(cfg),
        keyframe_every,
        stop: quadpipe_shared::process::shutdown_flag(),
    };
    let trial = spec.trial(spec.first_trial);
    let started = Instant::now();
    let report = run_trial_with(cfg, world, &trial, &mut recorder);
    let wall = started.elapsed().as_secs_f64();
    let Recorder { writer, records, error, .. } = recorder;
    let error = error.or_else(|| writer.finish().err());
    let stopped = report.stopped_early;
    let mut summary = monte_carlo::summary(spec, &cfg.profile_name, &[report], wall);
    summary["stopped_early"] = stopped.into();
    if stopped {
        quadpipe_shared::stderr_line!(
            "sim: stopped early after {:.1} of {:.1} simulated seconds; the figures and the recording (finished, \
             replayable) are of those",
            summary["sim_seconds"].as_f64().unwrap_or(0.0),
            spec.duration_s
        );
    }
    summary["record"] = serde_json::json!({ "file": path.display().to_string(), "records": records, "error": error });
    if json {
        print_json(&summary);
    } else {
        print_human(&summary);
        stdout_line!("  recorded {records} steps to {}", path.display());
    }
    match error {
        Some(e) => Err(CliError::Failed(format!("recording: {e}"))),
        None => Ok(()),
    }
}

fn print_human(s: &serde_json::Value) {
    let get = |k: &str| s.get(k).cloned().unwrap_or(serde_json::Value::Null);
    stdout_line!(
        "{} / {}: {} trials, seed {}, success {}, flyaways {}",
        get("mission").as_str().unwrap_or(""),
        get("profile").as_str().unwrap_or(""),
        get("trials"),
        get("seed"),
        get("success_rate").as_f64().map_or("none flown".into(), |rate| format!("{rate:.3}")),
        get("flyaways")
    );
    for key in [
        "hover_std_m",
        "max_error_m",
        "settle_time_s",
        "overshoot_m",
        "legs",
        "blocks_delivered",
        "blocks_attempted",
        "blocks_per_minute",
        "grasp_failures",
        "drops_missed",
    ] {
        match s.get(key) {
            Some(serde_json::Value::Null) => stdout_line!("  {key:<18} not measured (the run ended before its window)"),
            Some(v) => stdout_line!("  {key:<18} {v}"),
            None => {}
        }
    }
    stdout_line!(
        "  {:.1} s simulated in {:.2} s wall: {:.0}x real time",
        get("sim_seconds").as_f64().unwrap_or(0.0),
        get("wall_seconds").as_f64().unwrap_or(0.0),
        get("realtime_factor").as_f64().unwrap_or(0.0)
    );
}
