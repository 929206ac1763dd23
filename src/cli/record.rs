//! The recorder `up --record FILE` runs beside the flight, and `quadpipe record --out FILE` runs
//! on its own (on the vehicle, beside control started with `--record`): a thread (on `up`'s
//! CPUs, never control's) that subscribes to `control/config`, `control/record` and
//! `control/keyframe`, before control starts so that the file begins at control's first cycle
//! (or while it flies: then a replay starts from the first keyframe). The file holds the
//! configuration control sends (the one the recorder was given only when control sends none),
//! then each record as it comes, each keyframe after its cycle's record. It drains in batches
//! every few milliseconds rather than being woken per cycle: a wake-up would cost the control
//! loop a notification each cycle, and the topic's buffer holds a second of cycles.

use super::flight_file::{FlightFile, FlightWriter};
use super::replay::{replay_command, shipped_profile_building, SystemConfig};
use super::{CliError, ConfigArg};
use quadpipe_shared::config::{self, ConfigSample, ConfigTexts};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::keyframe::{self, Keyframe};
use quadpipe_shared::process::{shutdown_flag, stopping};
use quadpipe_shared::values::{Claimed, Number, UNTIL_STOPPED};
use quadpipe_shared::Config;
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const DRAIN_EVERY: Duration = Duration::from_millis(5);
/// The recorder must be subscribed within this.
const READY_TIMEOUT: Duration = Duration::from_secs(10);

/// What a recording holds, for `up`'s summary.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordReport {
    pub path: PathBuf,
    pub records: u64,
    pub first_seq: Option<u64>,
    /// Records control sent that never reached the file (sequence gaps).
    pub lost: u64,
    /// Records of cycles that took more samples than a record holds.
    pub incomplete: u64,
    /// Keyframes written, and the cycle of the first.
    pub keyframes: u64,
    pub first_keyframe: Option<u64>,
    /// The configuration of the first keyframe's core ([`keyframe::core_config_hash`]), when
    /// it is of this build (another build's hash of the same configuration differs).
    first_keyframe_core_config: Option<u64>,
    /// Failed receives (the first is in `error` when nothing else failed).
    pub receive_errors: u64,
    pub bytes: u64,
    /// The configuration the file holds, and whose it is.
    pub config: Option<(ConfigTexts, ConfigSource)>,
    /// Why the file holds the configuration the recorder was given rather than control's.
    pub config_not_from_control: Option<String>,
    /// The first failure; a write failure ends the writing (the file is then short).
    pub error: Option<String>,
    /// Why no file is left (`quadpipe record` removes one that holds no record).
    pub no_file: Option<String>,
    write_failed: bool,
    /// Control started again (its cycles began at 0 again): the recording ended with its first
    /// run, at the cycle given.
    pub control_restarted_after: Option<u64>,
    /// The flight core rebuilt from the recorded configuration did not give control's outputs in
    /// the first cycles, or (a recording that joined a flight) control's keyframes are of a core
    /// built from another configuration: `quadpipe record` was given another `--config` or
    /// `--profile` than control.
    pub config_differs: Option<String>,
}

/// Whose configuration a recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigSource {
    /// The one control sent on `control/config`: the configuration it flies.
    Control,
    /// The one the recorder was given (`--config`, `--profile`), as control sent none.
    Given,
}

impl RecordReport {
    pub fn to_json(&self) -> Value {
        let config = self.config.as_ref().map(|(texts, from)| {
            json!({
                "from": match from { ConfigSource::Control => "control", ConfigSource::Given => "given" },
                "system_file": texts.system_file.display().to_string(),
                "profile_file": texts.profile_file.display().to_string(),
            })
        });
        json!({
            "config": config,
            "config_not_from_control": self.config_not_from_control,
            "file": self.no_file.is_none().then(|| self.path.display().to_string()),
            "no_file": self.no_file,
            "records": self.records,
            "first_seq": self.first_seq,
            "lost": self.lost,
            "incomplete": self.incomplete,
            "keyframes": self.keyframes,
            "first_keyframe": self.first_keyframe,
            "receive_errors": self.receive_errors,
            "bytes": self.bytes,
            "error": self.error,
            "control_restarted_after": self.control_restarted_after,
            "config_differs": self.config_differs,
            "replayable": self.replayable(),
        })
    }

    pub fn replayable(&self) -> bool {
        !self.write_failed
            && self.lost == 0
            && self.incomplete == 0
            && (self.first_seq == Some(0) || self.joined_replayable_from().is_some())
            && self.config_differs.is_none()
    }

    /// For a recording that joined a flight under way: the keyframe its replay starts from,
    /// when records follow it.
    fn joined_replayable_from(&self) -> Option<u64> {
        let last_seq = self.first_seq? + self.records.checked_sub(1)? + self.lost;
        self.first_keyframe.filter(|k| *k < last_seq)
    }

    /// One line for a person: what was recorded, and what can be done with it.
    pub fn describe(&self) -> String {
        let file = self.path.display();
        let head = format!("{} cycles ({} bytes) to {file}", self.records, self.bytes);
        match (self.replayable(), self.first_seq.filter(|first| *first > 0)) {
            (true, None) => format!("{head}: `quadpipe replay {file}` checks them"),
            (true, Some(first)) => format!(
                "{head}, from cycle {first} of a flight under way: `quadpipe replay {file}` checks the cycles \
                 after its first keyframe (cycle {})",
                self.first_keyframe.unwrap_or_default()
            ),
            (false, Some(first))
                if !self.write_failed
                    && self.lost == 0
                    && self.config_differs.is_none()
                    && self.joined_replayable_from().is_none() =>
            {
                format!(
                    "{head}, from cycle {first} of a flight under way, with no keyframe of control's (one a \
                     second) before its last record: `quadpipe report {file}` reads it; `replay` needs a \
                     keyframe or cycle 0"
                )
            }
            (false, _) if self.lost > 0 && !self.write_failed && self.config_differs.is_none() => format!(
                "{head}, {} records lost (the recorder fell behind): `quadpipe replay {file}` checks the others \
                 it can, going on from the keyframe after each gap",
                self.lost
            ),
            (false, _) if self.config_differs.is_some() && !self.write_failed => {
                format!("{head}: it will not replay (the warning below says why)")
            }
            _ => format!("{head}, not all replayable: {}", self.to_json()),
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// The recording to write (MCAP): its directory must exist, the file not yet.
    #[arg(long, value_name = "FILE.mcap")]
    out: PathBuf,
    #[command(flatten)]
    config: ConfigArg,
    /// Controller profile for the configuration recorded when control sends none (a control of
    /// a build without `control/config`); control's own is recorded when it sends it. `--config`
    /// also names control's CPU, which the recorder keeps off.
    #[arg(long)]
    profile: Option<String>,
    /// iceoryx2 instance [default: $QUADPIPE_INSTANCE, or main].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// Stop after this many seconds, at most 86400 [default: at Ctrl-C, SIGTERM or SIGHUP; a
    /// recording also ends when control starts again].
    #[arg(long, value_parser = Number::run_seconds().hint(UNTIL_STOPPED))]
    seconds: Option<f64>,
    /// At the end, the recording's summary as one line of JSON.
    #[arg(long)]
    json: bool,
}

/// `quadpipe record`: records `control/record` (control started with `--record`) until Ctrl-C,
/// SIGTERM, SIGHUP, `--seconds`, a write failure or control starting again.
pub fn run(args: &RecordArgs) -> Result<(), CliError> {
    // At most a day (the value parser's bound), which the clock counts to.
    let until = args.seconds.map(|s| Instant::now() + Duration::from_secs_f64(s));
    // Created now: a path that cannot be written is a bad argument, found before anything starts.
    let out = Claimed::new_file("--out", &args.out).map_err(CliError::Usage)?;
    let cfg = args.config.load(args.profile.as_deref())?;
    let instance = args.instance.clone().unwrap_or_else(ipc::instance_from_env);
    ipc::validate_instance(&instance).map_err(|e| CliError::Usage(format!("--instance: {e}")))?;
    quadpipe_shared::cpus::keep_off_control_cpu_or_warn("quadpipe record", &cfg);
    // SIGHUP too: a dropped terminal session ends the recording cleanly (the file gets its footer).
    // So every line is written with `writeln!`, its failure ignored: `eprintln!` to a terminal
    // that is gone would panic, leaving an unfinished file and a panic's exit code.
    let stop = shutdown_flag();
    let _residue = ipc::InstanceResidue(instance.clone());
    let recorder = Recorder::start(&instance, out, &cfg).map_err(|e| {
        if e.contains("ExceedsMaxSupportedSubscribers") {
            CliError::Failed(format!(
                "instance {instance:?} is already being recorded (by another `quadpipe record` or \
                 `up --record`): {} takes one recorder",
                ipc::RECORD.name
            ))
        } else {
            CliError::Failed(e)
        }
    })?;
    let _ = writeln!(
        std::io::stderr(),
        "record: recording {} of instance {instance:?} to {} ({}); control must run with --record",
        ipc::RECORD.name,
        args.out.display(),
        match args.seconds {
            Some(s) => format!("for {s} s"),
            None => "Ctrl-C to stop".into(),
        }
    );
    while !stopping(&stop) && !recorder.ended() && until.is_none_or(|t| Instant::now() < t) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut report = recorder.finish();
    // The configuration the file holds (control's, unless it sent none), where it loads here.
    let held = match &report.config {
        Some((texts, ConfigSource::Control)) => match texts.config() {
            Ok(held) => Some(held),
            Err(e) => {
                report.error.get_or_insert(format!(
                    "the recording holds control's configuration ({}, {}), which does not load in this build of \
                     quadpipe: {e}; replay it with control's build",
                    texts.system_file.display(),
                    texts.profile_file.display()
                ));
                None
            }
        },
        Some((_, ConfigSource::Given)) => Some(cfg.clone()),
        None => None,
    };
    match (&report.config_not_from_control, &held) {
        (Some(why), Some(_)) => {
            let _ = writeln!(
                std::io::stderr(),
                "record: warning: {why}; the recording holds the configuration given ({}, profile {})",
                cfg.system_file.display(),
                cfg.profile_name
            );
        }
        (Some(why), None) => {
            let _ = writeln!(std::io::stderr(), "record: warning: {why}");
        }
        (None, Some(held)) if held.system != cfg.system || held.profile != cfg.profile => {
            let differences = config::differences(held, &cfg);
            let _ = writeln!(
                std::io::stderr(),
                "record: the recording holds control's configuration ({}, profile {}), not the one given ({}, \
                 profile {}){}",
                held.system_file.display(),
                held.profile_name,
                cfg.system_file.display(),
                cfg.profile_name,
                match differences.is_empty() {
                    true => String::new(),
                    false => format!(
                        "; they differ in {} setting{}: {}",
                        differences.len(),
                        if differences.len() == 1 { "" } else { "s" },
                        config::describe_differences(&differences, ("control's", "given"), 6)
                    ),
                }
            );
        }
        (None, _) => {}
    }
    report.config_differs = held.as_ref().and_then(|held| config_differs(&report, held, &args.out));
    let nothing_recorded = format!(
        "nothing recorded: no control of instance {instance:?} published on {} (start it with --record)",
        ipc::RECORD.name
    );
    if report.records == 0 {
        // Nothing was recorded: leave no file that looks like a recording.
        match std::fs::remove_file(&args.out) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {}
            _ => {
                report.no_file = Some(nothing_recorded.clone());
                report.bytes = 0;
            }
        }
    }
    if args.json {
        quadpipe_shared::stdout_line!("{}", report.to_json());
    } else if report.records > 0 {
        let _ = writeln!(std::io::stderr(), "record: {}", report.describe());
    }
    if let (Some(divergence), Some(held)) = (&report.config_differs, &held) {
        let advice = match report.config {
            Some((_, ConfigSource::Control)) => "run the same build of quadpipe as control",
            _ => {
                "give `quadpipe record` control's --config and --profile, and run the same build of quadpipe as control"
            }
        };
        let _ = writeln!(
            std::io::stderr(),
            "record: warning: this recording will not replay with the configuration it holds ({}, profile \
             {}): {divergence}; {advice}{}",
            held.system_file.display(),
            held.profile_name,
            replay_remedy(&report, held, &args.out).map(|r| format!("; {r}")).unwrap_or_default()
        );
    }
    if let Some(last) = report.control_restarted_after {
        let _ = writeln!(
            std::io::stderr(),
            "record: control started again after cycle {last}: this recording holds its run until then; \
             start `quadpipe record` again for the next"
        );
    }
    match (&report.error, report.records) {
        (Some(e), _) => Err(CliError::Failed(format!("recording {}: {e}", args.out.display()))),
        (None, 0) => Err(CliError::Failed(nothing_recorded)),
        (None, _) => Ok(()),
    }
}

/// How to replay the recording at `out`, recorded with `cfg`, when control's core was built from
/// another configuration: with control's, named when its keyframes are of a shipped profile's
/// core (with `cfg`'s system file). None when control's keyframes are of `cfg`'s core, or a
/// joined recording has none of this build to tell by (the trouble is another).
fn replay_remedy(report: &RecordReport, cfg: &Config, out: &Path) -> Option<String> {
    match report.first_keyframe_core_config {
        Some(theirs) if theirs == keyframe::core_config_hash(cfg) => None,
        Some(theirs) => {
            // The system configuration the recording holds, which `replay --profile` pairs with.
            let texts = FlightFile::open(out).and_then(|file| file.config()).ok();
            let system = texts.as_ref().map(SystemConfig::Held);
            Some(match system.and_then(|system| Some((system, shipped_profile_building(system, theirs)?))) {
                Some((system, name)) => format!(
                    "control's keyframes are of profile {name}'s core: `{}` replays this file",
                    replay_command(out, system, name)
                ),
                None => format!("`quadpipe replay {} --config … --profile …` replays it with control's", out.display()),
            })
        }
        None if report.first_seq == Some(0) => Some(format!(
            "if control ran another configuration, `quadpipe replay {} --config … --profile …` replays it with \
             control's",
            out.display()
        )),
        None => None,
    }
}

/// Whether control's flight core was built from another configuration than `cfg` (the one the
/// recording at `path` holds), and how that shows: a replayable file is stepped through its
/// first cycles; one not replayable for another reason (records lost, say) is judged by
/// control's first keyframe, when there is one of this build.
fn config_differs(report: &RecordReport, cfg: &Config, path: &Path) -> Option<String> {
    if report.replayable() {
        return first_cycles_diverge(path);
    }
    let core_config = keyframe::core_config_hash(cfg);
    let theirs = report.first_keyframe_core_config.filter(|theirs| *theirs != core_config)?;
    Some(format!(
        "control's keyframes are of a flight core built from another configuration (core configuration \
         {theirs:016x}; this configuration builds {core_config:016x})"
    ))
}

/// Cycles stepped to check a recording's configuration against what control did.
const CONFIG_CHECK_CYCLES: u64 = 50;

/// Whether the flight core rebuilt from the configuration `path` holds diverges from the recorded
/// outputs within its first cycles (from cycle 0, or from the first keyframe), and how.
fn first_cycles_diverge(path: &Path) -> Option<String> {
    let checked = || -> Result<Option<String>, String> {
        let file = FlightFile::open(path)?;
        let cfg = file.config()?.config().map_err(|e| e.to_string())?;
        let replayed = super::replay::replay_file(&file, &cfg, Some(CONFIG_CHECK_CYCLES))?;
        Ok(match (replayed.divergence, replayed.cycles) {
            (Some(d), _) => Some(d.to_string()),
            (None, 0) => Some(format!(
                "no cycle replayed ({})",
                replayed.keyframe_error.as_deref().unwrap_or("no keyframe with records after it")
            )),
            (None, _) => None,
        })
    };
    checked().unwrap_or_else(|e| Some(format!("the file does not read back: {e}")))
}

pub struct Recorder {
    stop: Arc<AtomicBool>,
    /// Set by the thread when it stopped recording on its own (a write failed, control started
    /// again).
    ended: Arc<AtomicBool>,
    thread: JoinHandle<RecordReport>,
}

impl Recorder {
    /// Writes to `file` (created before anything started), subscribes to `control/record` on
    /// `instance` and returns once subscribed; on a failure the file is removed. The file holds
    /// the configuration control sends; `cfg`'s only when control sends none.
    pub fn start(instance: &str, file: Claimed, cfg: &Config) -> Result<Self, String> {
        let (file, path) = file.keep();
        let output = Output { file: Some(file), path: path.clone(), given: ConfigTexts::of(cfg) };
        let stop = Arc::new(AtomicBool::new(false));
        let ended = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = mpsc::channel();
        let instance = instance.to_string();
        let (thread_stop, thread_ended) = (Arc::clone(&stop), Arc::clone(&ended));
        let thread = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let report = record(&instance, output, &thread_stop, ready_tx);
                thread_ended.store(true, Ordering::Relaxed);
                report
            })
            .map_err(|e| {
                let _ = std::fs::remove_file(&path);
                format!("cannot start the recorder thread: {e}")
            })?;
        let failed = match ready_rx.recv_timeout(READY_TIMEOUT) {
            Ok(Ok(())) => return Ok(Self { stop, ended, thread }),
            Ok(Err(e)) => {
                let _ = thread.join();
                format!("recorder: {e}")
            }
            Err(_) => {
                stop.store(true, Ordering::Relaxed);
                format!("recorder: not subscribed to {} within {READY_TIMEOUT:?}", ipc::RECORD.name)
            }
        };
        // Nothing was recorded: leave no file that looks like a recording.
        let _ = std::fs::remove_file(&path);
        Err(failed)
    }

    /// Whether the recording ended on its own: a write failed, or control started again.
    pub fn ended(&self) -> bool {
        self.ended.load(Ordering::Relaxed)
    }

    /// Takes what is left (call it once control has exited), closes the file. A file that got
    /// no cycle record is removed: it would look like a recording, and stop the same command run
    /// again (a recording is never written over).
    pub fn finish(self) -> RecordReport {
        self.stop.store(true, Ordering::Relaxed);
        let mut report = self
            .thread
            .join()
            .unwrap_or_else(|_| RecordReport { error: Some("the recorder panicked".into()), ..Default::default() });
        if report.records == 0 && report.no_file.is_none() && std::fs::remove_file(&report.path).is_ok() {
            report.no_file = Some("no cycle was recorded, so the file was removed".into());
            report.bytes = 0;
        }
        report
    }
}

/// Where a recording goes, before its writer exists: the file, created empty, and the
/// configuration the recorder was given, for when control sends none.
struct Output {
    file: Option<std::fs::File>,
    path: PathBuf,
    given: Result<ConfigTexts, String>,
}

impl Output {
    /// The recording's writer, holding `texts` (control's), or the configuration given when
    /// control sent none (`why` says so).
    fn writer(&mut self, control: Result<ConfigTexts, String>, report: &mut RecordReport) -> Option<FlightWriter> {
        match control {
            Ok(texts) => self.start(texts, ConfigSource::Control, report),
            Err(why) => {
                report.config_not_from_control = Some(why);
                self.given_writer(report)
            }
        }
    }

    /// The recording's writer, holding the configuration given.
    fn given_writer(&mut self, report: &mut RecordReport) -> Option<FlightWriter> {
        match &self.given {
            Ok(texts) => self.start(texts.clone(), ConfigSource::Given, report),
            Err(e) => {
                report.error.get_or_insert(e.clone());
                report.write_failed = true;
                None
            }
        }
    }

    fn start(&mut self, texts: ConfigTexts, from: ConfigSource, report: &mut RecordReport) -> Option<FlightWriter> {
        let file = self.file.take()?;
        match FlightWriter::on_file(file, &self.path, &texts) {
            Ok(writer) => {
                report.config = Some((texts, from));
                Some(writer)
            }
            Err(e) => {
                report.error.get_or_insert(e);
                report.write_failed = true;
                None
            }
        }
    }
}

/// How long a recorder that has records waits for control's configuration before it holds
/// the one it was given: control hands it over before the record of the cycle after the
/// recorder subscribed, so this is only for a control of a build that sends none. No record is
/// taken meanwhile, so at the fastest loop rate the wait must fill at most half the topic's
/// buffer.
const CONFIG_WAIT: Duration = Duration::from_millis(50);
const _: () =
    assert!(CONFIG_WAIT.as_millis() as f64 * config::MAX_LOOP_RATE_HZ / 1000.0 <= (ipc::RECORD.buffer / 2) as f64);

fn record(
    instance: &str,
    mut output: Output,
    stop: &AtomicBool,
    ready: mpsc::Sender<Result<(), String>>,
) -> RecordReport {
    let mut report = RecordReport { path: output.path.clone(), ..Default::default() };
    // Subscribed to the configuration first: control hands it to a new subscriber before it
    // sends the next record.
    let opened = Bus::open(instance, "quadpipe-record")
        .and_then(|bus| {
            let config = bus.subscriber(&ipc::CONFIG)?;
            Ok((config, bus.subscriber(&ipc::RECORD)?, bus.subscriber(&ipc::KEYFRAME)?, bus))
        })
        .map_err(|e| e.to_string());
    let (config, subscriber, keyframes, _bus) = match opened {
        Ok(ports) => {
            let _ = ready.send(Ok(()));
            ports
        }
        Err(e) => {
            let _ = ready.send(Err(e.clone()));
            report.error = Some(e);
            return report;
        }
    };
    let mut next_seq = None;
    let mut pending = Pending::default();
    let mut last_drain = false;
    let mut writer = None;
    let mut records_since = None;
    loop {
        // The stop is looked at before draining, so the last drain comes after it.
        if stop.load(Ordering::Relaxed) {
            last_drain = true;
        }
        if writer.is_none() {
            match controls_config(&config, &subscriber, &mut records_since, last_drain) {
                Some(control) => match output.writer(control, &mut report) {
                    Some(w) => writer = Some(w),
                    None => break,
                },
                None if last_drain => break,
                None => {
                    std::thread::sleep(DRAIN_EVERY);
                    continue;
                }
            }
        }
        let Some(writer) = writer.as_mut() else { break };
        loop {
            let sample = match subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    report.receive_errors += 1;
                    report.error.get_or_insert(format!("receiving from {}: {e:?}", ipc::RECORD.name));
                    break;
                }
            };
            let rec = sample.payload();
            // Control sends keyframe k before record k + 1, so the keyframes of the cycles before
            // this record are all there now.
            pending.receive(&keyframes, &mut report);
            if next_seq.is_some_and(|expected| rec.seq < expected) {
                // A new control run: its cycles belong in a recording of their own.
                report.control_restarted_after = next_seq.map(|next| next - 1);
                break;
            }
            report.first_seq.get_or_insert(rec.seq);
            if let Some(expected) = next_seq {
                report.lost += rec.seq.saturating_sub(expected);
            }
            pending.write_before(rec.seq, next_seq, writer, &mut report);
            next_seq = Some(rec.seq + 1);
            report.records += 1;
            if rec.left_out != [0; 4] {
                report.incomplete += 1;
            }
            if !report.write_failed {
                if let Err(e) = writer.write(rec) {
                    report.write_failed = true;
                    report.error.get_or_insert(e);
                }
            }
        }
        // The keyframe of the last record written, if it came (a new run's are dropped as stale).
        pending.receive(&keyframes, &mut report);
        if let Some(next) = next_seq {
            pending.write_before(next, next_seq, writer, &mut report);
        }
        if last_drain || report.write_failed || report.control_restarted_after.is_some() {
            break;
        }
        std::thread::sleep(DRAIN_EVERY);
    }
    // Nothing came: the file still holds a configuration, so that it reads as a recording.
    if writer.is_none() && !report.write_failed {
        writer = output.given_writer(&mut report);
    }
    if let Some(writer) = writer {
        if let Err(e) = writer.finish() {
            report.write_failed = true;
            report.error.get_or_insert(e);
        }
    }
    report.bytes = std::fs::metadata(&output.path).map(|m| m.len()).unwrap_or(0);
    report
}

/// Control's configuration once it has come: its texts, or why the recording holds the
/// given one instead (control had records out but no configuration for [`CONFIG_WAIT`], or at
/// the end; or its sample did not read). `None` while there is nothing to decide on yet.
fn controls_config(
    config: &ipc::TopicSubscriber<ConfigSample>,
    records: &ipc::TopicSubscriber<quadpipe_shared::record::CycleRecord>,
    records_since: &mut Option<Instant>,
    last_drain: bool,
) -> Option<Result<ConfigTexts, String>> {
    // Records first: control's configuration came before them.
    let has_records = records.has_samples().unwrap_or(false);
    match config.receive() {
        Ok(Some(sample)) => return Some(sample.payload().texts()),
        Ok(None) => {}
        // Tried again at the next drain, until the wait is over.
        Err(e) if last_drain => return Some(Err(format!("receiving from {}: {e:?}", ipc::CONFIG.name))),
        Err(_) => {}
    }
    if !has_records {
        return None;
    }
    let since = *records_since.get_or_insert_with(Instant::now);
    (last_drain || since.elapsed() >= CONFIG_WAIT)
        .then(|| Err(format!("control sent no configuration on {} (a build without it?)", ipc::CONFIG.name)))
}

/// Keyframes received whose cycle's record is not written yet.
#[derive(Default)]
struct Pending(std::collections::VecDeque<Box<Keyframe>>);

impl Pending {
    /// Control sends one a second, and the topic holds eight: more waiting than that is stale.
    const MAX: usize = 8;

    /// Takes every keyframe received.
    fn receive(&mut self, keyframes: &ipc::TopicSubscriber<Keyframe>, report: &mut RecordReport) {
        loop {
            match keyframes.receive() {
                Ok(Some(k)) => self.push(k.payload()),
                Ok(None) => return,
                Err(e) => {
                    report.receive_errors += 1;
                    report.error.get_or_insert(format!("receiving from {}: {e:?}", ipc::KEYFRAME.name));
                    return;
                }
            }
        }
    }

    fn push(&mut self, keyframe: &Keyframe) {
        if self.0.len() == Self::MAX {
            self.0.pop_front();
        }
        self.0.push_back(Box::new(*keyframe));
    }

    /// Writes the keyframes of cycles before `seq` (the next record's), in order: each after
    /// its cycle's record, or, where that record was lost, before the next one (a replay goes
    /// on from it). One older than the records written (`next_seq`: the cycle after the last)
    /// is dropped: it is of cycles the file has passed, or of a new run of control.
    fn write_before(&mut self, seq: u64, next_seq: Option<u64>, writer: &mut FlightWriter, report: &mut RecordReport) {
        while let Some(k) = self.0.front().filter(|k| k.seq < seq) {
            let stale = k.seq.saturating_add(1) < next_seq.unwrap_or(seq);
            if !stale && !report.write_failed {
                match writer.write_keyframe(k) {
                    Ok(()) => {
                        report.keyframes += 1;
                        if report.first_keyframe.is_none() && k.fingerprint == keyframe::build_fingerprint() {
                            report.first_keyframe_core_config = Some(k.core_config);
                        }
                        report.first_keyframe.get_or_insert(k.seq);
                    }
                    Err(e) => {
                        report.write_failed = true;
                        report.error.get_or_insert(e);
                    }
                }
            }
            self.0.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::flight_file::items_in_order;
    use super::*;
    use quadpipe_shared::record::CycleRecord;

    fn keyframe(seq: u64) -> Keyframe {
        Keyframe { seq, len: 1, ..Keyframe::default() }
    }

    #[test]
    fn a_recording_of_another_configuration_than_controls_is_described_as_one_that_will_not_replay() {
        let joined = RecordReport {
            path: "f.mcap".into(),
            records: 2500,
            first_seq: Some(1492),
            keyframes: 3,
            first_keyframe: Some(1999),
            ..Default::default()
        };
        assert!(joined.replayable() && joined.describe().contains("checks the cycles after its first keyframe"));
        let other = RecordReport { config_differs: Some("no cycle replayed".into()), ..joined };
        assert!(!other.replayable());
        assert!(
            other.describe().ends_with(": it will not replay (the warning below says why)"),
            "{}",
            other.describe()
        );
    }

    #[test]
    fn a_recording_not_replayable_for_lost_records_is_still_judged_by_controls_keyframes() {
        let cfg = Config::load_default().unwrap();
        let system = quadpipe_shared::config::default_config_path();
        let paper = Config::load_with_profile(&system, Some("paper")).unwrap();
        let lossy = RecordReport {
            path: "never-opened.mcap".into(),
            records: 2500,
            first_seq: Some(0),
            lost: 7,
            keyframes: 2,
            first_keyframe: Some(999),
            first_keyframe_core_config: Some(keyframe::core_config_hash(&cfg)),
            ..Default::default()
        };
        assert!(!lossy.replayable());
        // Of this configuration's core: nothing to say (the file is not opened).
        assert_eq!(config_differs(&lossy, &cfg, &lossy.path), None);
        // Recorded with another profile than control's.
        let said = config_differs(&lossy, &paper, &lossy.path).unwrap_or_default();
        assert!(
            said.starts_with("control's keyframes are of a flight core built from another configuration"),
            "{said}"
        );
        // No keyframe of this build to judge by.
        let unknown = RecordReport { first_keyframe_core_config: None, ..lossy };
        assert_eq!(config_differs(&unknown, &paper, &unknown.path), None);
    }

    #[test]
    fn the_remedy_is_named_only_when_controls_keyframes_show_another_configuration() {
        let cfg = Config::load_default().unwrap();
        let paper = Config::load_with_profile(&quadpipe_shared::config::default_config_path(), Some("paper")).unwrap();
        // A recording that holds `cfg` (the remedy pairs a profile with its system configuration).
        let dir = std::env::temp_dir().join(format!("quadpipe-remedy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("f.mcap");
        let _ = std::fs::remove_file(&out);
        FlightWriter::create(&out, &ConfigTexts::of(&cfg).unwrap()).unwrap().finish().unwrap();
        let out = out.as_path();
        let joined = RecordReport { first_seq: Some(1492), ..Default::default() };
        let of = |c: &Config| RecordReport {
            first_keyframe_core_config: Some(keyframe::core_config_hash(c)),
            ..joined.clone()
        };
        // Control's keyframes are of this configuration's core: the trouble is another.
        assert_eq!(replay_remedy(&of(&cfg), &cfg, out), None);
        // Of another shipped profile's: named, with the command (the file holds the system file).
        let said = replay_remedy(&of(&paper), &cfg, out).unwrap_or_default();
        let command = format!("profile paper's core: `quadpipe replay {} --profile paper` replays", out.display());
        assert!(said.contains(&command), "{said}");
        // Of no shipped profile's.
        let mut changed = cfg.clone();
        changed.profile.pid.yaw.kp += 1.0;
        assert!(replay_remedy(&of(&changed), &cfg, out).is_some_and(|r| r.contains("--config … --profile …")));
        // No keyframe of this build: only a file from cycle 0 gets the conditional remedy.
        assert_eq!(replay_remedy(&joined, &cfg, out), None);
        let from_0 = RecordReport { first_seq: Some(0), ..joined };
        assert!(replay_remedy(&from_0, &cfg, out).is_some_and(|r| r.starts_with("if control ran another")));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A recorder on a fresh instance, and a stand-in for control there that sends `config` (if
    /// any) and then three records, as control does; answers the recorder's report and the
    /// configuration its file holds.
    fn record_beside(test: &str, given: &Config, config: Option<&Config>) -> (RecordReport, ConfigTexts) {
        let instance = format!("rec-{test}-{}", std::process::id());
        let _residue = ipc::InstanceResidue(instance.clone());
        let dir = std::env::temp_dir().join(format!("quadpipe-record-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.mcap");
        let _ = std::fs::remove_file(&path);
        let recorder = Recorder::start(&instance, Claimed::new_file("--out", &path).unwrap(), given).unwrap();
        let bus = Bus::open(&instance, "stand-in-control").unwrap();
        let config_publisher = bus.publisher(&ipc::CONFIG).unwrap();
        if let Some(cfg) = config {
            ipc::publish(&config_publisher, &ConfigSample::of(&ConfigTexts::of(cfg).unwrap()).unwrap()).unwrap();
        }
        let records = bus.publisher(&ipc::RECORD).unwrap();
        for seq in 0..3 {
            ipc::publish(&records, &CycleRecord { seq, ..Default::default() }).unwrap();
        }
        let report = recorder.finish();
        let held = FlightFile::open(&path).and_then(|f| f.config()).unwrap();
        drop((records, config_publisher, bus));
        std::fs::remove_dir_all(&dir).unwrap();
        (report, held)
    }

    #[test]
    fn a_recording_holds_the_configuration_control_sends_not_the_one_the_recorder_was_given() {
        let tuned = Config::load_default().unwrap();
        let paper = Config::load_with_profile(&quadpipe_shared::config::default_config_path(), Some("paper")).unwrap();
        let (report, held) = record_beside("from-control", &tuned, Some(&paper));
        assert_eq!((report.records, report.error.as_deref()), (3, None), "{report:?}");
        assert_eq!(held, ConfigTexts::of(&paper).unwrap());
        assert_eq!(report.config, Some((held, ConfigSource::Control)));
        assert_eq!(report.config_not_from_control, None);
        assert_eq!(report.to_json()["config"]["from"], "control");
    }

    #[test]
    fn a_recording_holds_the_configuration_given_when_control_sends_none_and_says_so() {
        let tuned = Config::load_default().unwrap();
        let (report, held) = record_beside("given", &tuned, None);
        assert_eq!((report.records, report.error.as_deref()), (3, None), "{report:?}");
        assert_eq!(held, ConfigTexts::of(&tuned).unwrap());
        assert_eq!(report.config, Some((held, ConfigSource::Given)));
        let why = report.config_not_from_control.clone().unwrap_or_default();
        assert!(why.starts_with("control sent no configuration on control/config"), "{why}");
        assert_eq!(report.to_json()["config"]["from"], "given");
    }

    /// Writes records of `seqs` as the recorder does, with the keyframes `arrived` before each
    /// record (by its index); answers the file's order as "r<seq>" and "k<seq>".
    fn order(test: &str, seqs: &[u64], arrived: &[(usize, u64)]) -> Vec<String> {
        let dir = std::env::temp_dir().join(format!("quadpipe-pending-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.mcap");
        let _ = std::fs::remove_file(&path);
        let cfg = Config::load_default().unwrap();
        let mut writer = FlightWriter::create(&path, &ConfigTexts::of(&cfg).unwrap()).unwrap();
        let (mut pending, mut report, mut next_seq) = (Pending::default(), RecordReport::default(), None);
        for (i, &seq) in seqs.iter().enumerate() {
            arrived.iter().filter(|(at, _)| *at == i).for_each(|(_, k)| pending.push(&keyframe(*k)));
            pending.write_before(seq, next_seq, &mut writer, &mut report);
            writer.write(&CycleRecord { seq, ..Default::default() }).unwrap();
            next_seq = Some(seq + 1);
        }
        arrived.iter().filter(|(at, _)| *at == seqs.len()).for_each(|(_, k)| pending.push(&keyframe(*k)));
        pending.write_before(next_seq.unwrap(), next_seq, &mut writer, &mut report);
        writer.finish().unwrap();
        let items = items_in_order(&path);
        std::fs::remove_dir_all(&dir).unwrap();
        items
    }

    #[test]
    fn a_keyframe_is_written_after_its_cycle_s_record_or_where_that_was_lost_before_the_next() {
        // Keyframe 11 arrives before record 12 is taken (control sends it first).
        assert_eq!(order("after", &[10, 11, 12], &[(2, 11)]), ["r10", "r11", "k11", "r12"]);
        // Its record lost: before the next record, where a replay goes on from it.
        assert_eq!(order("lost", &[10, 13], &[(1, 11)]), ["r10", "k11", "r13"]);
        // The last record's keyframe, taken after the records.
        assert_eq!(order("last", &[10, 11], &[(2, 11)]), ["r10", "r11", "k11"]);
        // The one just before the first record is kept; older ones are of cycles not in the file.
        assert_eq!(order("first", &[20, 21], &[(0, 5), (0, 19)]), ["k19", "r20", "r21"]);
        // A new run of control's (cycle 4 after cycle 30): dropped.
        assert_eq!(order("rerun", &[29, 30], &[(2, 30), (2, 4)]), ["r29", "r30", "k30"]);
    }
}
