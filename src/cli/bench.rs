//! `quadpipe bench loop` and `quadpipe bench ipc` (issue 5): the realtime figures, each against
//! its baseline measured in the same run.

use super::{print_json, CliError, ConfigArg};
use indicatif::{ProgressBar, ProgressStyle};
use quadpipe_control::bench;
use quadpipe_shared::cpus::{confine_this_thread, cpus_allowed_now_except};
use quadpipe_shared::host_steal::StealMeter;
use quadpipe_shared::values::{Number, Whole};
use quadpipe_shared::{stderr_line, stdout_line};
use quadpipe_shared::{Config, ConfigError};
use serde_json::Value;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchKind,
}

/// What the benchmarks that run on control's CPU share.
#[derive(clap::Args, Debug)]
struct RealtimeRun {
    /// Without pinning, SCHED_FIFO, mlockall, the zero CPU-latency request and keeping
    /// control's CPU out of idle states (`control_loop.poll_control_cpu`).
    #[arg(long)]
    no_rt: bool,
    /// Print the result as one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    config: ConfigArg,
}

#[derive(clap::Subcommand, Debug)]
enum BenchKind {
    /// Control-loop wake lateness against a bare timer loop (same pinning, priority, schedule).
    Loop {
        /// Seconds' worth of cycles of each loop at --rate. They take turns of one cycle, in random
        /// order, on one schedule at --rate, so each wakes every other period on average and the
        /// run takes twice as long.
        #[arg(long, default_value_t = 10.0, value_parser = Number::seconds(3600.0))]
        seconds: f64,
        /// The schedule's rate, Hz [default: the config's control_loop.rate_hz, 1000 as shipped].
        #[arg(long, value_parser = LOOP_RATE)]
        rate: Option<f64>,
        #[command(flatten)]
        run: RealtimeRun,
    },
    /// `Pipeline::step` alone, one timing per step, replaying a lockstep mission's inputs.
    Step {
        #[arg(long, default_value = "pick-place", value_parser = ["hover", "transit", "pick-place", "chase"])]
        mission: String,
        /// Simulated seconds to record and replay.
        #[arg(long, default_value_t = 60.0, value_parser = Number::seconds(600.0))]
        seconds: f64,
        /// Print the result as one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        config: ConfigArg,
    },
    /// How often this machine interrupts control's CPU: a thread spinning there, with control's
    /// pinning, priority and locked memory, records every gap between two clock reads.
    Noise {
        /// Seconds of spinning (in turns of 0.5 ms spinning, 0.5 ms asleep: the run takes twice as long).
        #[arg(long, default_value_t = 10.0, value_parser = Number::seconds(3600.0))]
        seconds: f64,
        /// Gaps longer than this count as interruptions, ns.
        #[arg(long, default_value_t = 500, value_parser = Whole::<u64>::range(50, 1_000_000))]
        threshold_ns: u64,
        #[command(flatten)]
        run: RealtimeRun,
    },
    /// One hop of a pose-sized sample, CPU 0 to CPU 1: iceoryx2 against UDP on 127.0.0.1 and a
    /// Unix socket (receivers blocking, and UDP polled), and a bare shared-memory slot (the floor).
    /// The iceoryx2 sender loans its sample `mocap.loan_ahead_us` (of --config) before each send,
    /// as the mocap driver does; a second iceoryx2 round loans at send time, and a third carries
    /// the pose as the newest value of a blackboard entry.
    Ipc {
        /// Messages per transport.
        #[arg(long, default_value_t = 5_000, value_parser = Whole::<u64>::range(100, 10_000_000))]
        messages: u64,
        /// Time between messages, microseconds (1000: the control rate). A comma-separated list
        /// (`20,500,1000,8333`) runs the whole benchmark once per gap and ends with the p50s by
        /// gap; with --json, `{"gaps": [one run's JSON per gap]}`.
        #[arg(long, value_delimiter = ',', default_value = "1000", num_args = 1,
              value_parser = Number::from_to("µs", 1.0, 1e6))]
        gap_us: Vec<f64>,
        /// Hold /dev/cpu_dma_latency at 0 through the run, as control does through `up` with
        /// `control_loop.zero_cpu_dma_latency = true` (not as shipped): idle CPUs poll rather
        /// than halt, which speeds up a blocked socket receiver's wake-up.
        #[arg(long)]
        cpu_latency_zero: bool,
        /// Print the result as one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        config: ConfigArg,
    },
}

pub fn run(args: &BenchArgs) -> Result<(), CliError> {
    match &args.what {
        BenchKind::Loop { seconds, rate, run: RealtimeRun { no_rt, json, config } } => {
            let cfg = config.load(None)?;
            // A rate given is checked by --rate's parser and against the config's spin here, the
            // config's own by the config's loading.
            if let Some(rate) = rate {
                spin_fits_rate(&cfg, *rate)?;
            }
            let rate = &rate.unwrap_or(cfg.control_loop.rate_hz);
            let stop = quadpipe_shared::process::shutdown_flag();
            stderr_line!(
                "bench loop: {} cycles of each loop, taking turns on one {rate} Hz schedule: {:.1} s in all (Ctrl-C stops it early) ...",
                bench::loop_pairs(*seconds, *rate),
                2.0 * seconds
            );
            let pairs = bench::loop_pairs(*seconds, *rate);
            let steal = StealMeter::start();
            let result = with_progress(pairs, cfg.control_loop.cpu, |done| {
                bench::bench_loop(&cfg, *seconds, *rate, *no_rt, done, &stop)
            })
            .map_err(CliError::Failed)?;
            if result.stopped_early {
                stderr_line!("bench loop: stopped early; the figures are of the {} cycles run", result.cycles);
            }
            let (mut v, mut warnings) = (result.to_json(), result.rt.warnings.clone());
            note_host_steal(steal, &mut v, &mut warnings);
            report("bench loop", &warnings, &v, *json, print_loop);
        }
        BenchKind::Step { mission, seconds, json, config } => {
            let cfg = config.load(None)?;
            let world = cfg.load_world()?;
            let mission = quadpipe_shared::msg::Event::from_name(mission).unwrap_or_default();
            let v = bench_step(&cfg, &world, mission, *seconds);
            if *json {
                print_json(&v);
            } else {
                stdout_line!("Pipeline::step, {} steps of {} replayed:", v["steps"], v["mission"]);
                header();
                row("step", &v["step"]);
            }
        }
        BenchKind::Noise { seconds, threshold_ns, run: RealtimeRun { no_rt, json, config } } => {
            let cfg = config.load(None)?;
            let place = if *no_rt { "unpinned".to_string() } else { format!("on CPU {}", cfg.control_loop.cpu) };
            stderr_line!("bench noise: spinning {seconds} s {place} (Ctrl-C stops it early) ...");
            let stop = quadpipe_shared::process::shutdown_flag();
            let steal = StealMeter::start();
            let result = quadpipe_control::noise::bench_noise(&cfg, *seconds, *threshold_ns, *no_rt, &stop);
            let (mut v, mut warnings) = (result.to_json(), result.rt.warnings.clone());
            note_host_steal(steal, &mut v, &mut warnings);
            let stopped_early = stop.load(Ordering::Relaxed);
            if stopped_early {
                stderr_line!("bench noise: stopped early; the figures are of the time spun");
            }
            v["stopped_early"] = stopped_early.into();
            report("bench noise", &warnings, &v, *json, print_noise);
        }
        BenchKind::Ipc { messages, gap_us, cpu_latency_zero, json, config } => {
            let loan_ahead_ns = quadpipe_shared::s_to_ns(config.load(None)?.mocap.loan_ahead_us * 1e-6);
            let stop = quadpipe_shared::process::shutdown_flag();
            let gaps = gap_us.iter().map(|g| g.to_string()).collect::<Vec<_>>().join(", ");
            stderr_line!(
                "bench ipc: {messages} messages per transport, one every {gaps} us (Ctrl-C stops it early) ..."
            );
            let latency = quadpipe_control::rt::apply(&quadpipe_control::rt::RtRequest {
                cpu: None,
                priority: None,
                lock_memory: false,
                zero_cpu_dma_latency: *cpu_latency_zero,
                poll_cpu: None,
            });
            let steal = StealMeter::start();
            let runs = ipc_runs(*messages, gap_us, loan_ahead_ns, &stop);
            quadpipe_control::rt::restore_normal_scheduling();
            let (runs, run_warnings) = runs.map_err(CliError::Failed)?;
            let mut warnings = latency.warnings;
            warnings.extend(run_warnings);
            let stopped_early = stop.load(Ordering::Relaxed);
            if stopped_early {
                stderr_line!("bench ipc: stopped early; the figures are of the samples sent");
            }
            let mut v = match &runs[..] {
                [one] if gap_us.len() == 1 => one.clone(),
                _ => serde_json::json!({ "gaps": runs }),
            };
            v["cpu_dma_latency_zero"] = latency.cpu_dma_latency_zero.into();
            note_host_steal(steal, &mut v, &mut warnings);
            v["stopped_early"] = stopped_early.into();
            v["warnings"] = warnings.clone().into();
            let table: fn(&Value) = if v.get("gaps").is_some() { print_ipc_sweep } else { print_ipc };
            report("bench ipc", &warnings, &v, *json, table);
        }
    }
    Ok(())
}

/// `bench ipc` once per gap (all of them but those after a Ctrl-C), each round's end on stderr;
/// the JSON of each run and their warnings.
fn ipc_runs(
    messages: u64,
    gaps_us: &[f64],
    loan_ahead_ns: u64,
    stop: &AtomicBool,
) -> Result<(Vec<Value>, Vec<String>), String> {
    let (mut runs, mut warnings) = (Vec::new(), Vec::new());
    let sweep = gaps_us.len() > 1;
    for (k, gap) in gaps_us.iter().enumerate() {
        if k > 0 && stop.load(Ordering::Relaxed) {
            break;
        }
        let of_sweep = if sweep { format!(" at {gap} us ({} of {})", k + 1, gaps_us.len()) } else { String::new() };
        let result = bench::bench_ipc(messages, *gap, loan_ahead_ns, stop, &mut |name, hop, round| {
            if hop.sent > 0 {
                let p50_us = hop.delivered.value_at_quantile(0.5) as f64 / 1e3;
                stderr_line!(
                    "bench ipc: {name} done ({round} of {}){of_sweep}, p50 {p50_us:.2} us",
                    bench::IPC_TRANSPORTS.len()
                );
            }
        })?;
        let at = if sweep { format!("at {gap} us: ") } else { String::new() };
        warnings.extend(result.warnings().into_iter().map(|w| format!("{at}{w}")));
        runs.push(result.to_json());
    }
    Ok((runs, warnings))
}

/// Runs `work` with a progress bar on stderr (drawn only on a terminal) fed from its counter of
/// `total` steps by a thread kept off `control_cpu`.
fn with_progress<T>(total: u64, control_cpu: usize, work: impl FnOnce(&AtomicU64) -> T) -> T {
    let done = AtomicU64::new(0);
    let finished = AtomicBool::new(false);
    std::thread::scope(|scope| {
        scope.spawn(|| {
            let others = cpus_allowed_now_except(control_cpu);
            if !others.is_empty() {
                confine_this_thread(&others);
            }
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template("[{bar:30}] {percent}%, {elapsed} elapsed, ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            while !finished.load(Ordering::Acquire) {
                bar.set_position(done.load(Ordering::Relaxed));
                std::thread::park_timeout(Duration::from_millis(250));
            }
            bar.finish_and_clear();
        });
        let result = work(&done);
        finished.store(true, Ordering::Release);
        result
    })
}

/// `bench loop`'s schedule rates: those of the control loop (config control_loop.rate_hz).
const LOOP_RATE: Number = Number::from_to("Hz", MIN_LOOP_RATE_HZ, quadpipe_shared::config::MAX_LOOP_RATE_HZ);
const MIN_LOOP_RATE_HZ: f64 = 10.0;

/// The rule the config holds `control_loop.spin_us` to at its own rate, at `--rate`: at most half
/// the period, so that a SCHED_FIFO loop does not spin through every period.
fn spin_fits_rate(cfg: &Config, rate: f64) -> Result<(), CliError> {
    let spin_us = cfg.control_loop.spin_us;
    let half_period_us = quadpipe_shared::config::max_spin_us(rate);
    if spin_us <= half_period_us {
        return Ok(());
    }
    let max_rate = (0.5e6 / spin_us).min(quadpipe_shared::config::MAX_LOOP_RATE_HZ);
    Err(CliError::Config(ConfigError::Option {
        option: "--rate".into(),
        value: rate.to_string(),
        allowed: format!(
            "{}: key `control_loop.spin_us` = {spin_us} must be a number from 0 to {half_period_us} at that rate (half \
             its period); with it --rate must be a number from {MIN_LOOP_RATE_HZ} to {max_rate} Hz",
            cfg.system_file.display()
        ),
    }))
}

/// The host's steal over a benchmark's run into its JSON (`host_steal_ms_by_cpu`), and a
/// warning for each CPU that lost a burst's worth of it: that run's tail is partly the host's.
fn note_host_steal(meter: Option<StealMeter>, v: &mut Value, warnings: &mut Vec<String>) {
    let Some(mut meter) = meter else { return };
    meter.look(0.0);
    v["host_steal_ms_by_cpu"] = meter.to_json()["ms_by_cpu"].take();
    for (cpu, ns) in meter.totals().into_iter().filter(|(_, ns)| *ns >= StealMeter::BURST_NS) {
        warnings.push(format!(
            "the host did not run CPU {cpu} for {:.0} ms of the run (steal, /proc/stat): the tail figures \
             (p99.9, max, misses) include that; a run without it shows the machine alone",
            ns as f64 / 1e6
        ));
    }
}

/// The realtime setup's warnings on stderr, then the result as JSON or as a table.
fn report(what: &str, warnings: &[String], v: &Value, json: bool, table: fn(&Value)) {
    for w in warnings {
        stderr_line!("{what}: warning: {w}");
    }
    if json {
        print_json(v);
    } else {
        table(v);
    }
}

/// A figure in ns of the JSON, in µs.
fn us(ns: &Value) -> f64 {
    ns.as_f64().unwrap_or(0.0) / 1000.0
}

fn row(name: &str, h: &Value) {
    let us = |k: &str| us(&h[k]);
    stdout_line!(
        "  {name:<21} {:>9} {:>9.2} {:>9.2} {:>9.2} {:>10.2}",
        h["count"].as_u64().unwrap_or(0),
        us("p50_ns"),
        us("p99_ns"),
        us("p999_ns"),
        us("max_ns")
    );
}

fn header() {
    stdout_line!("  {:<21} {:>9} {:>9} {:>9} {:>9} {:>10}", "", "count", "p50 us", "p99 us", "p99.9 us", "max us");
}

fn print_loop(v: &Value) {
    stdout_line!("wake lateness, {} cycles each:", v["cycles"]);
    header();
    row("control", &v["control"]);
    row("bare", &v["bare"]);
    stdout_line!("  p99 ratio control/bare: {:.3}", v["p99_ratio"].as_f64().unwrap_or(0.0));
    stdout_line!(
        "  late by more than {} us: control {}, bare {}",
        v["deadline_ns"].as_u64().unwrap_or(0) / 1000,
        v["control_misses"],
        v["bare_misses"]
    );
    stdout_line!(
        "  late by more than 1 us: control {}, bare {} (p99 lies in this tail only when it holds over 1 % of cycles)",
        v["control_late_over_1us"],
        v["bare_late_over_1us"]
    );
    let pairs = |key: &str, what: &str| {
        let p = &v[key];
        format!(
            "excess {} (pairs where only control {what}: {}, only bare: {}; the random order alone gives ±{:.1} at 95 %)",
            p["excess"],
            p["control_only"],
            p["bare_only"],
            p["order_noise_95"].as_f64().unwrap_or(0.0)
        )
    };
    stdout_line!("  late by more than 1 us, control − bare: {}", pairs("late_over_1us_pairs", "was late"));
    stdout_line!("  missed, control − bare: {}", pairs("miss_pairs", "missed"));
    let t = &v["misses_target"];
    let verdict = match (t["met"].as_bool(), t["inside_order_noise"].as_bool()) {
        (Some(true), _) => "met".to_string(),
        (_, Some(true)) => format!(
            "not met, but inside the random order's noise: resolving it takes ~{} cycles of each loop",
            t["cycles_to_resolve"]
        ),
        _ => "not met: control misses more than the random order explains".to_string(),
    };
    stdout_line!(
        "  misses target (excess ≤ {:.1}, 0.01 % of cycles): {verdict}",
        t["allowed_excess"].as_f64().unwrap_or(0.0)
    );
    stdout_line!("  what the late cycles were doing at the deadline (late / missed):");
    for cause in ["timer_woke_after_deadline", "early_work_ended_after_deadline", "interrupted_in_the_last_spin"] {
        let of = |side: &str| {
            let c = &v[format!("{side}_late_causes")][cause];
            format!("{} / {}", c["late"], c["missed"])
        };
        stdout_line!("    {:<33} control {:<12} bare {}", cause.replace('_', " "), of("control"), of("bare"));
    }
}

fn print_noise(v: &Value) {
    stdout_line!(
        "interruptions of {} longer than {} ns in {} s of spinning: {:.0} per second, {:.2} % of the time",
        v["cpu"].as_u64().map_or("an unpinned thread".to_string(), |cpu| format!("CPU {cpu}")),
        v["threshold_ns"],
        v["seconds"],
        v["per_second"].as_f64().unwrap_or(0.0),
        100.0 * v["lost_fraction"].as_f64().unwrap_or(0.0)
    );
    header();
    row("length", &v["interruptions"]);
    stdout_line!("  chance that a stage of this length is interrupted:");
    for w in quadpipe_control::noise::WINDOWS_NS {
        let p = v["window_hit_probability"][w.to_string()].as_f64().unwrap_or(0.0);
        stdout_line!("  {:>6.0} us  {:>6.2} %", w as f64 / 1000.0, 100.0 * p);
    }
    stdout_line!("  (above 1 %, that stage's p99 is set by the machine, not by the code)");
}

fn print_ipc(v: &Value) {
    stdout_line!(
        "one-way hop of a {}-byte pose sample, {} messages each, one every {} us:",
        v["payload_bytes"],
        v["messages"],
        v["gap_us"]
    );
    header();
    for name in bench::IPC_TRANSPORTS {
        row(name, &v[name]);
    }
    match v["loan_ahead_us"].as_f64() {
        Some(lead) if lead > 0.0 => {
            stdout_line!("  iceoryx2: its sample loaned {lead} us before it is due, as the mocap driver does")
        }
        _ => stdout_line!("  iceoryx2: its sample loaned when it is sent (no loan ahead at this gap)"),
    }
    stdout_line!("  iceoryx2_blackboard: the pose as the newest value of a blackboard entry (nothing queues; what a reader of the newest sample needs)");
    stdout_line!("  floor: the pose through one slot of shared memory, no transport (the least any shared-memory hop costs here)");
    if v["cpu_dma_latency_zero"].as_bool() == Some(true) {
        stdout_line!(
            "  /dev/cpu_dma_latency held at 0 through the run, as control holds it with control_loop.zero_cpu_dma_latency"
        );
    }
    stdout_line!("  the sender's send call (stamp → returned; a socket's returns after waking the receiver):");
    for name in bench::IPC_TRANSPORTS {
        row(name, &v["send"][name]);
    }
    stdout_line!(
        "  p50 ratios: udp/iceoryx2 {:.1}, uds/iceoryx2 {:.1}; udp/floor {:.1} (no shared-memory transport can be further below UDP here)",
        v["udp_over_iceoryx2_p50"].as_f64().unwrap_or(0.0),
        v["uds_over_iceoryx2_p50"].as_f64().unwrap_or(0.0),
        v["udp_over_floor_p50"].as_f64().unwrap_or(0.0)
    );
    let t = &v["targets"];
    let floor_note = if t["floor_over_p50_max"] == true {
        format!(
            "; the floor itself was {:.2} us, so no shared-memory hop could meet it in this run",
            us(&v["floor"]["p50_ns"])
        )
    } else {
        String::new()
    };
    stdout_line!(
        "  targets (SPEC §10): iceoryx2 p50 ≤ {:.0} us: {} ({:.2}); udp/iceoryx2 ≥ {:.0}: {} ({:.1}){floor_note}",
        us(&t["iceoryx2_p50_max_ns"]),
        verdict(&t["iceoryx2_p50_met"]),
        us(&v["iceoryx2"]["p50_ns"]),
        t["udp_over_iceoryx2_min"].as_f64().unwrap_or(0.0),
        verdict(&t["udp_over_iceoryx2_met"]),
        v["udp_over_iceoryx2_p50"].as_f64().unwrap_or(0.0),
    );
}

/// A `targets` entry of `bench ipc`'s JSON as a word: `null` when the samples did not all arrive.
fn verdict(met: &Value) -> &'static str {
    match met.as_bool() {
        Some(true) => "met",
        Some(false) => "NOT met",
        None => "not measured (samples missing)",
    }
}

/// The p50 of each transport by gap, and each run against SPEC §10 (`--json` has every figure).
fn print_ipc_sweep(v: &Value) {
    let runs = v["gaps"].as_array().map(Vec::as_slice).unwrap_or_default();
    let first = runs.first().unwrap_or(&Value::Null);
    stdout_line!(
        "p50 of a one-way hop of a {}-byte pose sample, {} messages each, us, by gap between messages:",
        first["payload_bytes"],
        first["messages"]
    );
    // The two other iceoryx2 rounds by what differs: `loan_at_send`, `blackboard`.
    let label = |name: &'static str| name.strip_prefix("iceoryx2_").unwrap_or(name);
    let width = |name: &'static str| label(name).len().max(9);
    let mut head = format!("  {:>9}", "gap us");
    for name in bench::IPC_TRANSPORTS {
        head += &format!(" {:>w$}", label(name), w = width(name));
    }
    stdout_line!("{head} {:>12}  p50 ≤ 1 us", "udp/iceoryx2");
    for run in runs {
        let mut line = format!("  {:>9}", run["gap_us"].as_f64().unwrap_or(0.0));
        for name in bench::IPC_TRANSPORTS {
            line += &format!(" {:>w$.2}", us(&run[name]["p50_ns"]), w = width(name));
        }
        let met = verdict(&run["targets"]["iceoryx2_p50_met"]);
        let floor_over = if run["targets"]["floor_over_p50_max"] == true { " (floor over it)" } else { "" };
        stdout_line!("{line} {:>12.1}  {met}{floor_over}", run["udp_over_iceoryx2_p50"].as_f64().unwrap_or(0.0));
    }
}

/// Records `seconds` of a lockstep mission's inputs, then replays them into a fresh copy of
/// the flight core, timing every step on its own (warm: back to back, one after another).
fn bench_step(
    cfg: &quadpipe_shared::Config,
    world: &quadpipe_shared::config::WorldConfig,
    mission: quadpipe_shared::msg::Event,
    seconds: f64,
) -> Value {
    use quadpipe_shared::process::monotonic_ns;
    use quadpipe_shared::{Inputs, Pipeline};
    let mut sim = quadpipe_sim::lockstep::Lockstep::new(cfg, world, mission, 1);
    let steps = (seconds * 1000.0) as usize;
    let mut recorded = Vec::with_capacity(steps);
    for _ in 0..steps {
        sim.step();
        recorded.push((sim.now_ns(), sim.last_inputs));
    }
    let mut pipeline = Pipeline::new(cfg);
    let mut hist = quadpipe_control::latency::new_histogram();
    for (now, d) in &recorded {
        let (pose, rc, servo) = (d.pose, d.rc, d.servo);
        let inputs =
            Inputs { poses: pose.as_slice(), rc: rc.as_slice(), servo: servo.as_slice(), tune: &[], overflowed: 0 };
        let t0 = monotonic_ns();
        std::hint::black_box(pipeline.step(*now, &inputs));
        hist.saturating_record((monotonic_ns() - t0).max(1));
    }
    serde_json::json!({
        "mission": mission.name(),
        "steps": steps,
        "step": quadpipe_control::latency::summary(&hist),
    })
}
