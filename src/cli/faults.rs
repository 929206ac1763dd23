//! `quadpipe faults campaign`: every flight-core fault × every mission phase × N seeds in the
//! lockstep simulation (issue 6).

use super::{print_json, CliError, ConfigArg};
use indicatif::{ProgressBar, ProgressStyle};
use quadpipe_shared::stdout_line;
use quadpipe_shared::values::{self, Whole};
use quadpipe_sim::campaign;
use serde_json::Value;
use std::sync::atomic::Ordering;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct FaultsArgs {
    #[command(subcommand)]
    what: FaultsKind,
}

#[derive(clap::Subcommand, Debug)]
enum FaultsKind {
    /// Inject every fault during every mission phase it applies to, for N seeds, in lockstep;
    /// one row per fault.
    Campaign {
        /// Trials of each fault and phase, 1 to 10000, each with its own seed.
        #[arg(long, default_value_t = 20, value_parser = Whole::<u32>::range(1, 10_000))]
        seeds: u32,
        /// The run's seed, from which each trial's is derived: the same seed, the same result.
        #[arg(long, default_value_t = 1, value_parser = values::seed())]
        seed: u64,
        /// Worker threads [default, or 0: one per core]. The result does not depend on it.
        #[arg(long, value_parser = values::threads())]
        threads: Option<usize>,
        /// Print the summary as one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        config: ConfigArg,
    },
}

pub fn run(args: &FaultsArgs) -> Result<(), CliError> {
    let FaultsKind::Campaign { seeds, seed, threads, json, config } = &args.what;
    let cfg = config.load(None)?;
    let world = cfg.load_world()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .map_err(|e| CliError::Failed(format!("cannot start worker threads: {e}")))?;
    let bar = ProgressBar::new(campaign::job_count(*seeds as usize) as u64);
    bar.set_style(
        ProgressStyle::with_template("fault campaign [{bar:30}] {pos}/{len} trials, {elapsed} elapsed, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let stop = quadpipe_shared::process::shutdown_flag();
    let outcomes = pool.install(|| campaign::run(&cfg, &world, (*seeds as usize, *seed), &stop, &|| bar.inc(1)));
    bar.finish_and_clear();
    let mut summary = campaign::summary(&outcomes, *seeds as usize, *seed, started.elapsed().as_secs_f64());
    let asked = campaign::job_count(*seeds as usize);
    super::note_stopped_early(&mut summary, "faults campaign", outcomes.len(), asked, stop.load(Ordering::Relaxed));
    if *json {
        print_json(&summary);
    } else {
        print_table(&summary);
    }
    Ok(())
}

fn print_table(s: &Value) {
    stdout_line!(
        "fault campaign: {} seeds x every phase, {} trials, {} flyaways, {:.0} s",
        s["seeds"],
        s["trials"],
        s["flyaways"],
        s["wall_seconds"].as_f64().unwrap_or(0.0)
    );
    stdout_line!(
        "  {:<19} {:>8} {:>8} {:>9} {:>9} {:>8} {:>9} {:>6}  reaction",
        "fault",
        "injected",
        "detected",
        "lat p50",
        "lat max",
        "flyaway",
        "completed",
        "lost"
    );
    for row in s["faults"].as_array().into_iter().flatten() {
        let cycles = |k: &str| row[k].as_f64().map_or("-".to_string(), |v| format!("{v:.1} cyc"));
        let fraction = |k: &str| row[k].as_f64().map_or("-".to_string(), |v| format!("{v:.2}"));
        let reactions: Vec<&str> = row["reaction"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
        stdout_line!(
            "  {:<19} {:>8} {:>8} {:>9} {:>9} {:>8} {:>9} {:>6}  {}",
            row["fault"].as_str().unwrap_or("?"),
            row["injected"],
            fraction("detected"),
            cycles("latency_cycles_p50"),
            cycles("latency_cycles_max"),
            row["flyaways"],
            fraction("completed"),
            row["blocks_lost"],
            reactions.join(" | ")
        );
    }
}
