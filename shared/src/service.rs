//! The command line every service process shares: `--config FILE`, `--instance NAME` and
//! `--profile`, and what an argument error exits with (2; help and version exit 0).

use crate::config::{default_config_path, Config};
use crate::ipc;
use crate::process::EXIT_CONFIG;
use crate::stderr_line;
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct ServiceArgs {
    /// System configuration file [default: $QUADPIPE_CONFIG, else ./config/default.toml, else the source tree's].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// iceoryx2 instance [default: $QUADPIPE_INSTANCE, or main].
    #[arg(long, value_name = "NAME")]
    pub instance: Option<String>,
    /// Controller profile, a name in config/profiles/ or a .toml path [default: the one the
    /// system file names]. `quadpipe up` gives every service the one it loaded.
    #[arg(long)]
    pub profile: Option<String>,
}

impl ServiceArgs {
    pub fn config_path(&self) -> PathBuf {
        self.config.clone().unwrap_or_else(default_config_path)
    }

    /// The instance named, or the environment's; checked.
    pub fn instance(&self) -> Result<String, String> {
        let instance = self.instance.clone().unwrap_or_else(ipc::instance_from_env);
        ipc::validate_instance(&instance).map_err(|e| format!("--instance: {e}"))?;
        Ok(instance)
    }

    /// Loads the configuration (with `--profile` overriding the file's) and checks the instance:
    /// everything that must hold before anything starts.
    pub fn load(&self) -> Result<(Config, String), String> {
        let cfg = Config::load_with_profile(&self.config_path(), self.profile.as_deref()).map_err(|e| e.to_string())?;
        Ok((cfg, self.instance()?))
    }

    /// [`load`](Self::load) for a service other than control, which then moves this process
    /// off control's CPU (config `control_loop.cpu`; a refusal is a warning on stderr).
    pub fn load_off_control_cpu(&self, name: &str) -> Result<(Config, String), String> {
        let (cfg, instance) = self.load()?;
        crate::cpus::keep_off_control_cpu_or_warn(name, &cfg);
        Ok((cfg, instance))
    }
}

/// `cmd` with every option that takes a value accepting a negative number after a space
/// (`--duration -5`), so that the value's own check names the option and what it allows,
/// rather than clap taking `-5` for an unknown flag.
pub fn negative_numbers_allowed(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| if a.get_action().takes_values() { a.allow_negative_numbers(true) } else { a })
        .mut_subcommands(negative_numbers_allowed)
}

/// Parses a command line with [`negative_numbers_allowed`].
pub fn try_parse_from<T: clap::Parser>(args: Vec<OsString>) -> Result<T, clap::Error> {
    let matches = negative_numbers_allowed(T::command()).try_get_matches_from(args)?;
    T::from_arg_matches(&matches)
}

/// Parses a service's command line. On `--help` or `--version` it prints them and answers
/// exit 0; on an error it prints it and answers exit 2.
pub fn parse_args<T: clap::Parser>(args: Vec<OsString>) -> Result<T, ExitCode> {
    try_parse_from::<T>(args).map_err(|e| {
        let _ = e.print();
        if e.use_stderr() {
            ExitCode::from(EXIT_CONFIG)
        } else {
            ExitCode::SUCCESS
        }
    })
}

/// The life of a driver process once its arguments are parsed: the settings and instance
/// `loaded` (an error exits 2), `start` opens its device and iceoryx2 ports (an error exits 1;
/// the bus comes first so that it outlives the driver's ports; `start` is given the stop flag for
/// what it may wait for, and a start cut short by SIGINT/SIGTERM exits 0), it logs `banner` (also
/// systemd's status line) and says READY, `serve`s until SIGINT/SIGTERM and prints its counts as the summary line
/// `{summary_key: counts}`. The last process of the instance to stop removes its global segment.
pub fn run_driver<S, D, E: std::fmt::Display, R: serde::Serialize>(
    name: &str,
    summary_key: &str,
    loaded: Result<(S, String), String>,
    start: impl FnOnce(&S, &str, &AtomicBool) -> Result<(ipc::Bus, D), E>,
    banner: impl FnOnce(&S, &str) -> String,
    serve: impl FnOnce(&mut D, &AtomicBool) -> R,
) -> ExitCode {
    let (settings, instance) = match loaded {
        Ok(s) => s,
        Err(e) => {
            stderr_line!("{name}: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let stop = crate::process::shutdown_flag();
    // The last process of the instance to stop takes its global segment with it.
    let _residue = ipc::InstanceResidue(instance.clone());
    let (_bus, mut driver) = match start(&settings, &instance, &stop) {
        Ok(started) => started,
        Err(e) if crate::process::stopping(&stop) => {
            stderr_line!("{name}: {e}");
            crate::process::notify_stopping();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            stderr_line!("{name}: {e}");
            return ExitCode::from(crate::process::EXIT_RUNTIME);
        }
    };
    let banner = banner(&settings, &instance);
    stderr_line!("{name}: {banner}");
    crate::process::notify_status(&banner);
    crate::process::notify_ready();
    let counts = serve(&mut driver, &stop);
    stderr_line!("{name}: stopping");
    crate::process::notify_stopping();
    crate::process::print_summary(&serde_json::json!({ summary_key: counts }).to_string());
    ExitCode::SUCCESS
}
