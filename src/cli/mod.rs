//! Command-line parsing and dispatch. Exit codes: 0 success, 1 the command ran and failed
//! (an unreachable point, a failed mission), 2 bad arguments or configuration.

mod bench;
mod check;
mod fault_schedule;
mod faults;
mod flight_file;
mod flight_view;
mod inject;
mod kin;
mod mocap;
mod record;
mod replay;
mod report;
mod servo;
mod sim;
mod spy;
mod supervise;
mod terminal;
mod tune;
mod up;

use clap::{Parser, Subcommand};
use quadpipe_shared::stdout_line;
use quadpipe_shared::{Config, ConfigError};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "quadpipe", version, about = "Realtime flight control for a quadrotor with a delta arm", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Start every service against the simulated world and fly a mission in real time (the
    /// default command).
    Up(up::UpArgs),
    /// Measure the realtime machinery: loop wake lateness, IPC hop latency, `Pipeline::step`, machine noise.
    Bench(bench::BenchArgs),
    /// Whether this machine gives the control loop what its configuration asks for (for the
    /// user, capabilities and limits this runs with): its CPU, SCHED_FIFO, locked memory, the CPU
    /// latency request, the machine's settings that bear on wake-ups, what the instance left in
    /// shared memory, and which of its processes a signal has stopped. Best run before a flight: what it costs beside one is in docs/realtime.md.
    /// Exit 1 when something asked for is not granted.
    Check(check::CheckArgs),
    /// Delta-arm kinematics with the configured geometry.
    Kin(kin::KinArgs),
    /// Fault campaigns against the lockstep simulation.
    Faults(faults::FaultsArgs),
    /// Publish bad samples, switch device faults, or kill or freeze a process on purpose, to prove the failsafes.
    Inject(inject::InjectArgs),
    /// Change one PID's gains in the running control loop, and show the answer.
    Tune(tune::TuneArgs),
    /// Watch a running instance's topics: rates, samples, gaps, ports, age; or echo one topic.
    Spy(spy::SpyArgs),
    /// Record every cycle of a running control (started with `--record`) to an MCAP file, as
    /// `up --record FILE` does, with the configuration control sends.
    Record(record::RecordArgs),
    /// Step the flight core through a recording (`up --record FILE`, `record`, `sim --record`),
    /// from cycle 0 or its first keyframe, and check that every output, and the state at each
    /// keyframe, is the recorded one, bit for bit.
    Replay(replay::ReplayArgs),
    /// What a recorded flight did: time per mission and failsafe state, position error, picks;
    /// and a plot (SVG) of position, set point, PWM and error.
    Report(report::ReportArgs),
    /// Fly a mission against the simulated world in lockstep: deterministic, faster than real time.
    Sim(sim::SimArgs),
    /// Talk to the Dynamixel XL-320 servo bus: scan for ids, read one servo.
    Servo(servo::Args),
    /// Decode NatNet motion-capture frames from a server.
    Mocap(mocap::Args),
    /// Run one service process in the foreground (what `up` starts when the quadpipe-NAME
    /// binaries are not installed beside this one).
    #[command(hide = true)]
    Service {
        #[arg(value_parser = ["control", "mocap", "rc", "servo", "fc", "sim", "inject"])]
        name: String,
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

/// `--config FILE`, shared by every command that reads the configuration.
#[derive(clap::Args, Debug, Clone)]
pub struct ConfigArg {
    /// System configuration file [default: $QUADPIPE_CONFIG, else ./config/default.toml, else the source tree's].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

impl ConfigArg {
    pub fn path(&self) -> PathBuf {
        self.config.clone().unwrap_or_else(quadpipe_shared::config::default_config_path)
    }

    pub fn load(&self, profile: Option<&str>) -> Result<Config, CliError> {
        Config::load_with_profile(&self.path(), profile).map_err(CliError::Config)
    }
}

/// A command's failure, mapped to its exit code.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{0}")]
    Config(#[from] ConfigError),
    #[error("{0}")]
    Usage(String),
    #[error("{0}")]
    Failed(String),
    /// Stopped by Ctrl-C (SIGINT, SIGTERM, SIGHUP) before it had a result: exit 130, as a shell
    /// reports a command SIGINT ended.
    #[error("{0}")]
    Interrupted(String),
}

impl CliError {
    fn exit_code(&self) -> u8 {
        match self {
            CliError::Config(_) | CliError::Usage(_) => ConfigError::EXIT_CODE,
            CliError::Failed(_) => 1,
            CliError::Interrupted(_) => 130,
        }
    }
}

pub fn run() -> ExitCode {
    let cli: Cli = quadpipe_shared::service::try_parse_from(std::env::args_os().collect()).unwrap_or_else(|e| e.exit());
    let result = match cli.command {
        Some(Command::Kin(args)) => kin::run(&args),
        Some(Command::Bench(args)) => bench::run(&args),
        Some(Command::Check(args)) => check::run(&args),
        Some(Command::Faults(args)) => faults::run(&args),
        Some(Command::Inject(args)) => inject::run(&args),
        Some(Command::Tune(args)) => tune::run(&args),
        Some(Command::Spy(args)) => spy::run(&args),
        Some(Command::Sim(args)) => sim::run(&args),
        Some(Command::Record(args)) => record::run(&args),
        Some(Command::Replay(args)) => replay::run(&args),
        Some(Command::Report(args)) => report::run(&args),
        Some(Command::Servo(args)) => servo::run(&args),
        Some(Command::Mocap(args)) => mocap::run(&args),
        Some(Command::Up(args)) => up::run(&args),
        Some(Command::Service { name, args }) => return run_service(&name, args),
        None => up::run(&up::UpArgs::default()),
    };
    let lost = {
        use std::io::Write;
        quadpipe_shared::note_stdout(std::io::stdout().flush());
        quadpipe_shared::stdout_lost()
    };
    match result {
        Ok(()) => match lost {
            None => ExitCode::SUCCESS,
            Some(why) => {
                quadpipe_shared::stderr_line!("quadpipe: writing stdout failed ({why}): the output is not all there");
                ExitCode::from(1)
            }
        },
        Err(e) => {
            // Not `eprintln!`: a terminal closed (`up` stopped by SIGHUP) must not turn the
            // failure's exit code into a panic's.
            quadpipe_shared::stderr_line!("quadpipe: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn run_service(name: &str, args: Vec<std::ffi::OsString>) -> ExitCode {
    let mut argv = vec![std::ffi::OsString::from(format!("quadpipe-{name}"))];
    argv.extend(args);
    match name {
        "control" => quadpipe_control::run(argv),
        "mocap" => quadpipe_mocap::run(argv),
        "rc" => quadpipe_rc::run(argv),
        "servo" => quadpipe_servo::run(argv),
        "fc" => quadpipe_fc::run(argv),
        "sim" => quadpipe_sim::run(argv),
        _ => quadpipe_inject::run(argv),
    }
}

/// Prints a value as one line of JSON on stdout.
pub fn print_json(value: &serde_json::Value) {
    stdout_line!("{value}");
}

/// Marks the summary of a run of `asked` trials that Ctrl-C (or SIGTERM, SIGHUP) stopped after
/// `flown` (`stopped_early`, `trials_asked`), and says so on stderr: its figures are of those.
pub fn note_stopped_early(summary: &mut serde_json::Value, what: &str, flown: usize, asked: usize, stopped: bool) {
    summary["stopped_early"] = stopped.into();
    summary["trials_asked"] = asked.into();
    if stopped {
        quadpipe_shared::stderr_line!(
            "{what}: stopped early after {flown} of {asked} trials; the figures are of those"
        );
    }
}
