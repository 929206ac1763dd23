//! `quadpipe tune`: new gains for one PID, in flight (as the paper tuned). The control loop
//! checks them against config `[tune]`, applies them between cycles without a bump, and answers
//! each command on `control/tune_result`; this command waits for the answer to its own.

use super::{print_json, CliError};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::{PidAxis, TuneAnswer, TuneBound, TuneCommand, TuneResult, PWM_MAX_US, PWM_MIN_US};
use quadpipe_shared::process::monotonic_ns;
use quadpipe_shared::stdout_line;
use quadpipe_shared::values::Number;
use serde_json::json;
use std::time::{Duration, Instant};

/// What a gain is whatever the config: control checks it against its own `[tune]` `*_max`.
const GAIN: Number = Number::non_negative();

/// What an output limit is whatever the config, a PWM: control checks it against its own
/// `[tune]` `output_min_us` and `output_max_us`.
const OUTPUT_US: Number = Number::from_to("µs", PWM_MIN_US as f64, PWM_MAX_US as f64)
    .hint("within config [tune] output_min_us to output_max_us, which control checks");

#[derive(clap::Args, Debug)]
pub struct TuneArgs {
    /// The PID to change.
    #[arg(long, value_parser = ["thrust", "pitch", "roll", "yaw"])]
    pid: String,
    /// Proportional gain: µs of stick per unit of the PID's error (m/s of velocity for thrust,
    /// pitch and roll, rad of heading for yaw); control accepts 0 to config [tune] kp_max.
    #[arg(long, value_parser = GAIN.hint("control checks it against config [tune] kp_max"))]
    kp: Option<f64>,
    /// Integral gain, µs per unit of error per second; 0 to [tune] ki_max.
    #[arg(long, value_parser = GAIN.hint("control checks it against config [tune] ki_max"))]
    ki: Option<f64>,
    /// Derivative gain, µs per unit of error per second of change; 0 to [tune] kd_max.
    #[arg(long, value_parser = GAIN.hint("control checks it against config [tune] kd_max"))]
    kd: Option<f64>,
    /// Lower output limit, µs; within [tune] output_min_us to output_max_us, and at most the
    /// PID's base.
    #[arg(long, value_parser = OUTPUT_US)]
    min: Option<f64>,
    /// Upper output limit, µs; within [tune] output_min_us to output_max_us, and at least the
    /// PID's base.
    #[arg(long, value_parser = OUTPUT_US)]
    max: Option<f64>,
    /// iceoryx2 instance of the running control loop [default: $QUADPIPE_INSTANCE or main].
    #[arg(long)]
    instance: Option<String>,
    /// How long to wait for control's answer, seconds.
    #[arg(long, default_value_t = 2.0, value_parser = Number::seconds(60.0))]
    timeout: f64,
    /// Print control's answer as one JSON object.
    #[arg(long)]
    json: bool,
    /// System configuration file whose `control_loop.cpu` this command keeps off [default:
    /// $QUADPIPE_CONFIG, else ./config/default.toml, else the source tree's]. The gains are
    /// checked by control, against its own.
    #[arg(long, value_name = "FILE")]
    config: Option<std::path::PathBuf>,
}

pub fn run(args: &TuneArgs) -> Result<(), CliError> {
    let axis = PidAxis::from_name(&args.pid).ok_or_else(|| CliError::Usage(format!("unknown PID {}", args.pid)))?;
    let mut cmd = TuneCommand { axis: axis as u8, ..TuneCommand::default() };
    for (value, bit, slot) in [
        (args.kp, TuneCommand::KP, &mut cmd.kp),
        (args.ki, TuneCommand::KI, &mut cmd.ki),
        (args.kd, TuneCommand::KD, &mut cmd.kd),
        (args.min, TuneCommand::MIN, &mut cmd.min_us),
        (args.max, TuneCommand::MAX, &mut cmd.max_us),
    ] {
        if let Some(v) = value {
            *slot = v;
            cmd.fields |= bit;
        }
    }
    if cmd.fields == 0 {
        return Err(CliError::Usage("give at least one of --kp --ki --kd --min --max".into()));
    }
    let instance = args.instance.clone().unwrap_or_else(ipc::instance_from_env);
    ipc::validate_instance(&instance).map_err(|e| CliError::Usage(e.to_string()))?;
    quadpipe_shared::cpus::keep_tool_off_control_cpu("quadpipe tune", args.config.as_deref())?;
    let _residue = ipc::InstanceResidue(instance.clone());
    let bus = Bus::open(&instance, "quadpipe-tune").map_err(|e| CliError::Failed(e.to_string()))?;
    // Subscribed before the command goes, so that the answer cannot come before it.
    let answers = bus.subscriber(&ipc::TUNE_RESULT).map_err(|e| CliError::Failed(e.to_string()))?;
    let publisher = bus.publisher(&ipc::TUNE).map_err(|e| CliError::Failed(e.to_string()))?;
    let now = monotonic_ns();
    cmd.stamp_ns = now;
    cmd.seq = 1;
    cmd.request_id = now ^ ((std::process::id() as u64) << 40);
    ipc::publish(&publisher, &cmd).map_err(|e| CliError::Failed(e.to_string()))?;

    let deadline = Instant::now() + Duration::from_secs_f64(args.timeout);
    let mut buf = [TuneAnswer::default(); 64];
    let per_drain = buf.len();
    while Instant::now() < deadline {
        // All waiting answers are looked through, 64 at a time: other requesters' come too.
        loop {
            let (n, _) = ipc::drain(&answers, &mut buf, per_drain);
            if let Some(answer) = buf[..n].iter().find(|a| a.request_id == cmd.request_id) {
                return report(args, axis, answer);
            }
            if n < per_drain {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Err(CliError::Failed(format!(
        "no answer from control on instance {instance:?} within {} s: is it running?",
        args.timeout
    )))
}

fn report(args: &TuneArgs, axis: PidAxis, answer: &TuneAnswer) -> Result<(), CliError> {
    let result = TuneResult::from_u8(answer.result).unwrap_or_default();
    let reason = answer.describe();
    let g = answer.gains;
    if args.json {
        // What a rejection was about, as control answered it (`field`, `value`, `bound`).
        let rejected = (answer.field != 0).then(|| {
            json!({
                "field": quadpipe_shared::msg::tune_field_name(answer.field),
                "value": answer.value,
                "bound": TuneBound::from_u8(answer.bound_kind).unwrap_or(TuneBound::None).name(),
                "bound_value": answer.bound,
            })
        });
        print_json(&json!({
            "pid": axis.name(),
            "request_id": answer.request_id,
            "result": reason,
            "applied": result == TuneResult::Applied,
            "rejected": rejected,
            "gains": { "kp": g.kp, "ki": g.ki, "kd": g.kd, "base_us": g.base_us, "min_us": g.min_us, "max_us": g.max_us },
        }));
    } else {
        stdout_line!(
            "{}: {}; in force: kp {} ki {} kd {} base {} us, output {}..{} us",
            axis.name(),
            reason,
            g.kp,
            g.ki,
            g.kd,
            g.base_us,
            g.min_us,
            g.max_us
        );
    }
    if result == TuneResult::Applied {
        Ok(())
    } else {
        Err(CliError::Failed(format!("{} gains not changed: {reason}", axis.name())))
    }
}
