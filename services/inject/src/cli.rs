//! The command line shared by the `quadpipe-inject` binary and `quadpipe inject`.

use crate::error::InjectError;
use crate::fault::Fault;
use crate::injection::{Injection, MAX_AFTER_S, MAX_FOR_S, MAX_RATE_HZ};
use crate::report::InjectReport;
use crate::Injector;
use clap::Parser;
use quadpipe_shared::ipc;
use quadpipe_shared::msg::SERVO_COUNT;
use quadpipe_shared::process::{self, EXIT_RUNTIME};
use quadpipe_shared::values::{Number, Whole};
use quadpipe_shared::Config;
use quadpipe_shared::{stderr_line, stdout_text};
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;

/// Publish bad samples, switch device faults, or kill or freeze a process on purpose, to prove
/// the failsafes (`--list` names the faults).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct InjectOptions {
    /// The fault (see --list); `kill` and `freeze` take the process as a second word: `kill servo`.
    #[arg(value_name = "FAULT", required_unless_present = "list")]
    pub fault: Option<String>,
    /// For `kill` and `freeze`: servo, rc, fc, mocap, sim or control.
    #[arg(value_name = "TARGET")]
    pub target: Option<String>,
    /// Seconds to wait before injecting, 0 to 3600 [default: 0].
    #[arg(long, value_name = "S", value_parser = Number::seconds_or_zero(MAX_AFTER_S))]
    pub after: Option<f64>,
    /// Seconds the fault lasts, 0 to 600 [default: per fault; 0 = one sample].
    #[arg(long = "for", value_name = "S", value_parser = Number::seconds_or_zero(MAX_FOR_S))]
    pub for_s: Option<f64>,
    /// Samples per second, at most 100000 [default: per fault, e.g. 120 for pose faults, 10000 for pose-flood].
    #[arg(long, value_name = "HZ", value_parser = Number::hz(MAX_RATE_HZ))]
    pub rate: Option<f64>,
    /// Servo index (0..3) for servo-unplug and servo-error [default: 1].
    #[arg(long, value_name = "N", value_parser = Whole::<u32>::range(0, SERVO_COUNT as u64 - 1).hint("a servo index"))]
    pub param: Option<u32>,
    /// iceoryx2 instance [default: $QUADPIPE_INSTANCE or main].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// System configuration file of the flight core under test: pose-jump breaks its failsafe
    /// limits, and the injector keeps off its `control_loop.cpu` [default: $QUADPIPE_CONFIG,
    /// else ./config/default.toml, else the source tree's].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the report as one line of JSON (`quadpipe-inject`, the service `up` starts, always
    /// does, after a READY line once its ports are open, with a line for people on stderr); with
    /// --list, the fault names as JSON.
    #[arg(long)]
    pub json: bool,
    /// List the faults and exit.
    #[arg(long)]
    pub list: bool,
}

impl InjectOptions {
    /// The fault's full name: FAULT, or `FAULT TARGET` (`kill servo`).
    pub fn fault_name(&self) -> String {
        let fault = self.fault.clone().unwrap_or_default();
        match &self.target {
            Some(t) => format!("{fault} {t}"),
            None => fault,
        }
    }

    pub fn injection(&self) -> Result<Injection, InjectError> {
        let mut injection = Injection::from_parts(&self.fault_name(), self.after, self.for_s, self.rate, self.param)?;
        if let Some(path) = &self.config {
            let cfg = Config::load(path).map_err(|e| InjectError::Invalid(e.to_string()))?;
            injection.failsafe = Some(cfg.failsafe);
        }
        Ok(injection)
    }

    pub fn instance(&self) -> String {
        self.instance.clone().unwrap_or_else(ipc::instance_from_env)
    }

    /// Moves this process off the control loop's CPU, that of `--config` or of the default
    /// configuration (a process that floods a topic must not take control's core).
    pub fn keep_off_control_cpu(&self, name: &str) -> Result<(), InjectError> {
        quadpipe_shared::cpus::keep_tool_off_control_cpu(name, self.config.as_deref())
            .map_err(|e| InjectError::Invalid(e.to_string()))
    }
}

/// The `--list` text: one fault a line, its name and what it does.
pub fn list_text() -> String {
    let all = Fault::all();
    let width = all.iter().map(|f| f.name().len()).max().unwrap_or(0);
    all.iter().map(|f| format!("{:<width$}  {}\n", f.name(), f.describe())).collect()
}

/// The `--list --json` value: the fault names.
pub fn list_json() -> serde_json::Value {
    serde_json::json!({ "faults": Fault::all_names() })
}

#[derive(Parser, Debug)]
#[command(
    name = "quadpipe-inject",
    version,
    about = "Publish bad samples, switch device faults, or kill or freeze a process on purpose, to prove the failsafes"
)]
struct Args {
    #[command(flatten)]
    options: InjectOptions,
}

/// The `quadpipe-inject` binary: prints READY once its ports are open, runs the injection,
/// prints the report as one JSON line on stdout (and a human line on stderr). Exit 0, 1 when
/// the injection failed or found a problem (see [`InjectReport::problems`]), 2 for bad
/// arguments.
pub fn run(args: Vec<OsString>) -> ExitCode {
    let args: Args = match quadpipe_shared::service::parse_args(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    let options = args.options;
    if options.list {
        if options.json {
            process::print_summary(&list_json().to_string());
        } else {
            stdout_text!("{}", list_text());
        }
        return ExitCode::SUCCESS;
    }
    match serve(&options) {
        Ok(report) => {
            stderr_line!("quadpipe-inject: {}", report.summary_line());
            process::print_summary(&report.to_json().to_string());
            if report.ok() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(EXIT_RUNTIME)
            }
        }
        Err(e) => {
            stderr_line!("quadpipe-inject: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn serve(options: &InjectOptions) -> Result<InjectReport, InjectError> {
    let injection = options.injection()?;
    options.keep_off_control_cpu("quadpipe-inject")?;
    let instance = options.instance();
    let stop = process::shutdown_flag();
    let injector = Injector::open(&instance, &injection)?;
    process::notify_ready();
    injector.run(&stop)
}
