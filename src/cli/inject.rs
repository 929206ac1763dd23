//! `quadpipe inject FAULT [--after S] [--for S] [--rate HZ] [--param N] [--instance NAME]
//! [--json]` and `quadpipe inject --list` (issue 6): runs the injection in this process,
//! through the quadpipe-inject library.

use super::{print_json, CliError};
use quadpipe_inject::cli::{list_json, list_text};
use quadpipe_inject::{InjectError, InjectOptions, Injector};
use quadpipe_shared::process;
use quadpipe_shared::{stdout_line, stdout_text};

#[derive(clap::Args, Debug)]
pub struct InjectArgs {
    #[command(flatten)]
    pub options: InjectOptions,
}

fn cli_error(e: InjectError) -> CliError {
    if e.exit_code() == process::EXIT_CONFIG {
        CliError::Usage(e.to_string())
    } else {
        CliError::Failed(e.to_string())
    }
}

pub fn run(args: &InjectArgs) -> Result<(), CliError> {
    let options = &args.options;
    if options.list {
        if options.json {
            print_json(&list_json());
        } else {
            stdout_text!("{}", list_text());
        }
        return Ok(());
    }
    let injection = options.injection().map_err(cli_error)?;
    options.keep_off_control_cpu("quadpipe inject").map_err(cli_error)?;
    let instance = options.instance();
    let stop = process::shutdown_flag();
    let injector = Injector::open(&instance, &injection).map_err(cli_error)?;
    let report = injector.run(&stop).map_err(cli_error)?;
    if options.json {
        print_json(&report.to_json());
    } else {
        stdout_line!("{}", report.summary_line());
    }
    if report.ok() {
        Ok(())
    } else {
        Err(CliError::Failed(format!("{}: {}", report.fault, report.problems.join("; "))))
    }
}
