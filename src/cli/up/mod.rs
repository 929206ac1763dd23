//! `quadpipe up`: the main job. Starts the simulated world and every driver and the control
//! loop, waits until each is ready, flies the mission in real time, supervises the children
//! (restarts drivers by policy; on control's death lets the flight controller's watchdog take
//! over for the grace period, then stops; a control alive but silent on the bus is killed and
//! counts as dead), and ends with the latency summary.

mod claim;
mod restart;
mod stalls;
mod start;
mod summary;
mod watch;

use super::supervise::{ChildEvent, Log, Supervised, INTERRUPTED};
use super::{CliError, ConfigArg};
use quadpipe_shared::config::Config;
use quadpipe_shared::cpus::{confine_this_process, cpus_allowed_now_except};
use quadpipe_shared::host_steal::{self, StealMeter};
use quadpipe_shared::ipc;
use quadpipe_shared::msg::Event;
use quadpipe_shared::process;
use quadpipe_shared::values::{self, Claimed, Number, UNTIL_STOPPED};
use restart::{EndedBy, Restarting};
use serde_json::{json, Value};
use stalls::ControlStall;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use summary::{collect_fault_reports, print_json, print_table, with_times_of_the_flight};
use watch::{status_line, Taps, Watch};

#[derive(clap::Args, Debug, Clone)]
pub struct UpArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Mission the pilot selects.
    #[arg(long, default_value = "pick-place", value_parser = ["hover", "transit", "pick-place", "chase"])]
    pub mission: String,
    /// Stop after flying this many seconds, counted once every service is ready, at most 86400
    /// [default: run until Ctrl-C, SIGTERM or SIGHUP].
    #[arg(long, value_parser = Number::run_seconds().hint(UNTIL_STOPPED))]
    pub duration: Option<f64>,
    /// Print the summary as one JSON object (logs still go to stderr and the run directory).
    #[arg(long)]
    pub json: bool,
    /// Controller profile (a name in config/profiles/ or a .toml path) [default: the one the
    /// system configuration names].
    #[arg(long)]
    pub profile: Option<String>,
    /// Seed of the simulated world.
    #[arg(long, default_value_t = 1, value_parser = values::seed())]
    pub seed: u64,
    /// iceoryx2 instance: two runs with different instances never share a service
    /// [default: $QUADPIPE_INSTANCE or main].
    #[arg(long)]
    pub instance: Option<String>,
    /// Where logs, histograms and summaries go [default: runs/<time>-<instance>].
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// Run control without pinning, SCHED_FIFO, mlockall, the zero CPU-latency request or
    /// keeping its CPU out of idle states (`control_loop.poll_control_cpu`), and
    /// `up` itself on any CPU (the other services still move off config control_loop.cpu, as
    /// they do however they are started).
    #[arg(long)]
    pub no_rt: bool,
    /// Do not echo the children's logs (they are still written to the run directory).
    #[arg(long)]
    pub quiet: bool,
    /// Inject the faults of this schedule (see config/faults/), timed from when every service
    /// is ready.
    #[arg(long, value_name = "FILE.toml")]
    pub faults: Option<PathBuf>,
    /// Record every control cycle's inputs and outputs, from the first, to this MCAP file, which
    /// must not exist yet (`quadpipe replay FILE` checks it replays bit for bit).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
}

impl Default for UpArgs {
    fn default() -> Self {
        Self {
            config: ConfigArg { config: None },
            mission: "pick-place".into(),
            duration: None,
            json: false,
            profile: None,
            seed: 1,
            instance: None,
            run_dir: None,
            no_rt: false,
            quiet: false,
            faults: None,
            record: None,
        }
    }
}

const DRIVERS: [&str; 4] = ["servo", "rc", "fc", "mocap"];
/// The children that feed a watchdog `up` gives them: the drivers and the simulator.
const WATCHED: [&str; 5] = ["servo", "rc", "fc", "mocap", "sim"];

pub fn run(args: &UpArgs) -> Result<(), CliError> {
    let cfg = args.config.load(args.profile.as_deref())?;
    // The simulator is the first to read the world; a bad one must stop `up` before anything starts.
    cfg.load_world()?;
    let mission =
        Event::from_name(&args.mission).ok_or_else(|| CliError::Usage(format!("unknown mission {}", args.mission)))?;
    // Created now, so that a path that cannot be written stops `up` before anything starts;
    // removed again if the run ends before its recorder starts.
    let record = args.record.as_deref().map(|path| Claimed::new_file("--record", path)).transpose();
    let record = record.map_err(CliError::Usage)?;
    let mut schedule = match &args.faults {
        Some(path) => super::fault_schedule::load(path)?,
        None => Vec::new(),
    };
    for (i, injection) in schedule.iter_mut().enumerate() {
        // A pose jump must break this flight's limits, not the shipped config's.
        injection.failsafe = Some(cfg.failsafe);
        if let (Some(path), Some(duration)) = (&args.faults, args.duration) {
            if injection.after_s >= duration {
                return Err(CliError::Usage(format!(
                    "--faults {}: fault[{i}].after_s = {}: starts after the flight ends (--duration {duration}); \
                     give after_s below the duration, or a longer --duration",
                    path.display(),
                    injection.after_s
                )));
            }
        }
    }
    let instance = args.instance.clone().unwrap_or_else(ipc::instance_from_env);
    ipc::validate_instance(&instance).map_err(|e| CliError::Usage(e.to_string()))?;
    let _claim = claim::InstanceClaim::take(&instance)?;
    let cleanup = ipc::cleanup_dead_nodes(&instance).map_err(|e| CliError::Failed(e.to_string()))?;
    let census = ipc::node_census(&instance).map_err(|e| CliError::Failed(e.to_string()))?;
    if !census.alive.is_empty() {
        return Err(CliError::Failed(format!(
            "instance {instance:?} is in use by live processes ({}){}; stop them or pass --instance NAME",
            census.alive.join(", "),
            stopped_services_of(&instance)
        )));
    }
    if census.inaccessible > 0 {
        return Err(CliError::Failed(format!(
            "instance {instance:?} has {} process(es) this user may not read (another user's flight, perhaps); pass --instance NAME, or run as that user",
            census.inaccessible
        )));
    }
    // Nothing of the instance runs: what is left of it (a service a killed process left half
    // made among it) goes now, before a child waits a second for that service to be finished.
    let residue = ipc::remove_instance_residue(&instance);
    let run_dir = args.run_dir.clone().unwrap_or_else(|| default_run_dir(&instance));
    std::fs::create_dir_all(&run_dir).map_err(|e| match args.run_dir {
        Some(_) => CliError::Usage(format!("--run-dir {}: cannot create it: {e}", run_dir.display())),
        None => CliError::Failed(format!("cannot create {}: {e}", run_dir.display())),
    })?;
    let log = Arc::new(Mutex::new(Log::new(&run_dir, !args.quiet)));
    if cleanup.removed > 0 {
        note(&log, &format!("removed the resources of {} dead node(s) of instance {instance}", cleanup.removed));
    }
    match (&residue, cleanup.failed) {
        (ipc::ResidueRemoval::Removed, 0) => {}
        (ipc::ResidueRemoval::Removed, failed) => note(
            &log,
            &format!(
                "removed what {failed} node(s) of instance {instance} left that iceoryx2 could not remove (processes \
                 killed while they set up, or while they cleaned up after another)"
            ),
        ),
        (ipc::ResidueRemoval::Failed(e), _) => {
            note(&log, &format!("warning: what instance {instance} left could not all be removed: {e}"))
        }
        (_, 0) => {}
        (_, failed) => note(
            &log,
            &format!(
                "warning: {failed} node(s) of instance {instance} could not be cleaned up, and what they left stays \
                 ({residue:?}: a process was creating its node meanwhile, or one of the instance started); if a service \
                 then fails to open, pass --instance NAME"
            ),
        ),
    }
    let stop = process::shutdown_flag();
    if let Some(cpus) = non_control_cpus(&cfg, args.no_rt) {
        if !confine_this_process(&cpus) {
            note(
                &log,
                &format!("warning: could not keep the supervisor on CPUs {cpus:?}; it may share control's core"),
            );
        }
    }
    put_back_idle_limits(&log);
    let mut run = Run::new(&cfg, args, mission, &instance, &run_dir, &log, Arc::clone(&stop));
    run.record_file = record;
    let outcome = run.fly(&stop, schedule);
    // Control puts its CPU's idle-state limit back as it stops, and its guard when it is killed;
    // this is for a control killed with its guard.
    put_back_idle_limits(&log);
    // The children's last lines before the summary; a terminal that stopped reading gets 1 s.
    let terminal_dropped = log.lock().map(|l| {
        l.flush_terminal(Duration::from_secs(1));
        l.terminal_dropped()
    });
    let leftovers = finish_instance(&instance);
    let mut summary = outcome.summary;
    summary["leftover_resources"] = json!(leftovers);
    summary["terminal_lines_dropped"] = json!(terminal_dropped.unwrap_or(0));
    let _ = std::fs::write(run_dir.join("up.json"), format!("{summary:#}\n"));
    if args.json {
        print_json(&summary);
    } else {
        print_table(&summary);
    }
    match outcome.failure {
        None => Ok(()),
        Some(reason) => Err(CliError::Failed(reason)),
    }
}

/// CPUs for everything but control: those `up` may use, less control's, when any are left.
fn non_control_cpus(cfg: &Config, no_rt: bool) -> Option<Vec<usize>> {
    let control = cfg.control_loop.cpu;
    let others = cpus_allowed_now_except(control);
    (!no_rt && !others.is_empty()).then_some(others)
}

/// Puts back what a dead control left of its CPU held out of idle states (before a flight, a
/// control of another run; after it, this run's, when it was killed).
fn put_back_idle_limits(log: &Arc<Mutex<Log>>) {
    for done in quadpipe_control::idle_hold::put_back_after_dead_holders() {
        match done {
            Ok(put_back) => note(log, &put_back.to_string()),
            Err(e) => note(log, &format!("warning: {e}")),
        }
    }
}

fn note(log: &Arc<Mutex<Log>>, line: &str) {
    if let Ok(mut l) = log.lock() {
        l.note(line);
    }
}

fn default_run_dir(instance: &str) -> PathBuf {
    // SAFETY: time(NULL) and localtime_r into a zeroed tm we own.
    let stamp = unsafe {
        let t = libc::time(std::ptr::null_mut());
        let mut tm: libc::tm = std::mem::zeroed();
        libc::localtime_r(&t, &mut tm);
        format!(
            "{:04}{:02}{:02}-{:02}{:02}{:02}",
            tm.tm_year + 1900,
            tm.tm_mon + 1,
            tm.tm_mday,
            tm.tm_hour,
            tm.tm_min,
            tm.tm_sec
        )
    };
    PathBuf::from("runs").join(format!("{stamp}-{instance}"))
}

/// After every child has exited: remove what dead nodes left, then the instance's global
/// management segment; returns the shared-memory and iceoryx2 files still there (none).
fn finish_instance(instance: &str) -> Vec<String> {
    let _ = ipc::cleanup_dead_nodes(instance);
    ipc::remove_instance_residue(instance);
    ipc::residual_files(instance)
}

struct Outcome {
    summary: Value,
    failure: Option<String>,
}

struct Run<'a> {
    cfg: &'a Config,
    args: &'a UpArgs,
    mission: Event,
    instance: String,
    run_dir: PathBuf,
    log: Arc<Mutex<Log>>,
    children: BTreeMap<String, Supervised>,
    summaries: BTreeMap<String, Value>,
    events: (mpsc::Sender<ChildEvent>, mpsc::Receiver<ChildEvent>),
    /// Events that arrived while waiting for a child to be ready: handled afterwards, in order.
    backlog: std::collections::VecDeque<ChildEvent>,
    /// Drivers being restarted: supervision goes on (the grace period, `--duration`, Ctrl-C,
    /// other children) while they start.
    restarting: BTreeMap<String, Restarting>,
    /// When each restarted driver was ready again, in seconds since the flight started.
    back_s: BTreeMap<String, Vec<f64>>,
    /// When the flight started (the clock of the failsafe events' `t_s`).
    flying_since: Option<Instant>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    /// The `--record` file, created before anything started, until its recorder starts.
    record_file: Option<Claimed>,
    /// The flight recorder, with `--record`.
    recorder: Option<super::record::Recorder>,
    record_report: Option<super::record::RecordReport>,
    /// Control found stalled, and killed for it.
    control_stall: Option<ControlStall>,
    /// What the watched children's socket names begin with (this run's own).
    watchdog_prefix: String,
    /// Children killed for a stall whose exit has not come yet.
    stalled_children: std::collections::BTreeSet<String>,
    /// How many times each child was killed for a stall.
    stall_kills: BTreeMap<String, u32>,
    /// Children still there `supervisor.stop_timeout_s` after `up` SIGKILLed them (stuck in
    /// the kernel): given up for the rest of the flight, not restarted even if they end at last.
    given_up: std::collections::BTreeSet<String>,
    /// Drivers that ended and were not restarted (`supervisor.restart`, or exit 2), each with
    /// why: the run goes on without them and fails at its end.
    not_restarted: Vec<String>,
    /// The flight is over: exits still queued are judged, but no driver is started again.
    ending: bool,
}

impl<'a> Run<'a> {
    fn new(
        cfg: &'a Config,
        args: &'a UpArgs,
        mission: Event,
        instance: &str,
        run_dir: &Path,
        log: &Arc<Mutex<Log>>,
        stop: Arc<std::sync::atomic::AtomicBool>,
    ) -> Self {
        Self {
            cfg,
            args,
            mission,
            instance: instance.to_string(),
            run_dir: run_dir.to_path_buf(),
            log: Arc::clone(log),
            children: BTreeMap::new(),
            summaries: BTreeMap::new(),
            events: mpsc::channel(),
            backlog: Default::default(),
            restarting: BTreeMap::new(),
            back_s: BTreeMap::new(),
            flying_since: None,
            stop,
            record_file: None,
            recorder: None,
            record_report: None,
            control_stall: None,
            watchdog_prefix: format!("quadpipe-up-{}-{}", std::process::id(), process::monotonic_ns()),
            stalled_children: Default::default(),
            stall_kills: BTreeMap::new(),
            given_up: Default::default(),
            not_restarted: Vec::new(),
            ending: false,
        }
    }

    /// What every child is given: the configuration `up` loaded and checked (its `--profile` too,
    /// so that none of them falls back on the one the system file names), and the instance.
    fn common_args(&self) -> Vec<String> {
        let mut args = vec![
            "--config".into(),
            self.cfg.system_file.display().to_string(),
            "--instance".into(),
            self.instance.clone(),
        ];
        if let Some(profile) = &self.args.profile {
            args.extend(["--profile".into(), profile.clone()]);
        }
        args
    }

    fn non_control_cpus(&self) -> Option<Vec<usize>> {
        non_control_cpus(self.cfg, self.args.no_rt)
    }

    /// Starts every service. Returns the run's failure, if one could not start, and whether
    /// start-up was interrupted (Ctrl-C).
    fn start_flight(&mut self, started: Instant) -> (Option<String>, bool) {
        match self.start_all() {
            Err(e) if e == INTERRUPTED => {
                note(&self.log, "interrupted while starting: stopping");
                (Some("interrupted while starting: nothing was flown".to_string()), true)
            }
            Err(e) => {
                note(&self.log, &e);
                (Some(e), false)
            }
            Ok(()) => {
                note(
                    &self.log,
                    &format!(
                        "all services ready in {:.2} s; flying {} (instance {}, logs in {})",
                        started.elapsed().as_secs_f64(),
                        self.mission.name(),
                        self.instance,
                        self.run_dir.display()
                    ),
                );
                process::notify_systemd_ready();
                (None, false)
            }
        }
    }

    fn fly(mut self, stop: &std::sync::atomic::AtomicBool, schedule: Vec<quadpipe_inject::Injection>) -> Outcome {
        let started = Instant::now();
        let started_ns = process::monotonic_ns();
        self.flying_since = Some(started);
        let mut control_death: Option<(Instant, u64, String)> = None;
        let mut watch = Watch::default();
        let mut taps = Taps::open(&self.instance);
        let (mut failure, interrupted) = self.start_flight(started);
        let injections_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let scheduled: Vec<String> = schedule.iter().map(|i| i.fault.name()).collect();
        let reports = if failure.is_none() && !interrupted {
            Some(self.start_injections(schedule, &injections_stop))
        } else {
            None
        };
        // The flight's length, from the moment every service was ready (not counting start-up).
        let end = self.args.duration.map(|d| Instant::now() + Duration::from_secs_f64(d));
        let grace = Duration::from_secs_f64(self.cfg.supervisor.control_grace_s);
        let stall_after = Duration::from_secs_f64(self.cfg.supervisor.control_stall_s);
        // Control's telemetry is its heartbeat, from the moment every service is ready.
        let heartbeat_since = (failure.is_none() && !interrupted && taps.telemetry.is_some()).then(Instant::now);
        for child in self.children.values() {
            if let Some(watchdog) = child.watchdog.as_ref() {
                watchdog.restart_count();
            }
        }
        if taps.telemetry.is_none() {
            note(&self.log, "warning: cannot read control's telemetry: a control that stalls would not be noticed");
        }
        let mut last_status = Instant::now();
        let mut host_steal = StealMeter::start();
        while failure.is_none() && !interrupted {
            if process::stopping(stop) {
                note(&self.log, "interrupted: stopping");
                break;
            }
            if end.is_some_and(|e| Instant::now() >= e) {
                break;
            }
            if let Some((at, _, desc)) = &control_death {
                if at.elapsed() >= grace {
                    failure = Some(format!("control died ({desc})"));
                    break;
                }
            }
            taps.take_into(&mut watch, started, control_death.is_some(), &self.log);
            if let Some(since) = heartbeat_since.filter(|_| control_death.is_none() && self.control_stall.is_none()) {
                let silent = watch.telemetry_heard.map_or(since, |(at, _)| at).elapsed();
                if silent >= stall_after {
                    self.kill_stalled_control(silent, &mut watch);
                }
            }
            if last_status.elapsed() >= Duration::from_secs(1) {
                last_status = Instant::now();
                self.note_status(started.elapsed(), &watch, host_steal.as_mut());
            }
            if let Some(e) = self.start_backed_off_restarts() {
                failure = Some(e);
                break;
            }
            self.kill_hung_restarts();
            self.kill_stalled_children();
            if let Some(e) = self.give_up_on_the_unkillable(&mut control_death) {
                failure = Some(e);
                break;
            }
            let event = match self.backlog.pop_front() {
                Some(e) => Ok(e),
                None => self.events.1.recv_timeout(Duration::from_millis(20)),
            };
            match event.ok().and_then(|e| self.on_event(e, &mut control_death)) {
                Some(EndedBy::Failure(e)) => failure = Some(e),
                Some(EndedBy::Stop) => {
                    note(&self.log, "interrupted: stopping");
                    break;
                }
                None => {}
            }
        }
        if failure.is_none() && !interrupted {
            failure = self.judge_queued_events(&mut control_death);
        }
        self.fail_pending_restarts();
        // Stopped (Ctrl-C, --duration) during control's grace period: still a failed run.
        if let (None, Some((_, _, desc))) = (&failure, &control_death) {
            failure = Some(format!("control died ({desc})"));
        }
        process::notify_stopping();
        injections_stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let mut fault_reports = reports.map(|rx| collect_fault_reports(&rx, &scheduled)).unwrap_or_default();
        self.stop_all();
        // Control has exited: what it sent is all in the recorder's buffer.
        self.record_report = self.recorder.take().map(|r| r.finish());
        if control_death.is_some() {
            taps.take_passthrough(&mut watch);
        }
        drop(taps);
        let flyaway = watch.truth.as_ref().is_some_and(|t| t.flyaway != 0);
        let failure = self.failure_at_the_end(failure, flyaway, &fault_reports);
        let mut summary = self.summary(started.elapsed(), &watch, control_death.as_ref(), failure.as_deref());
        if let Some(mut meter) = host_steal {
            meter.look(started.elapsed().as_secs_f64());
            summary["host_steal"] = meter.to_json();
            summary["host_steal"]["summary"] = json!(meter.describe());
        }
        if !scheduled.is_empty() {
            for report in &mut fault_reports {
                with_times_of_the_flight(report, started_ns);
            }
            summary["faults"] = Value::Array(fault_reports);
        }
        Outcome { summary, failure }
    }

    /// The once-a-second status line (also systemd's), and any burst of host steal since the last.
    fn note_status(&self, flying: Duration, watch: &Watch, host_steal: Option<&mut StealMeter>) {
        if let Some(t) = &watch.truth {
            let line = status_line(flying, t);
            note(&self.log, &line);
            process::notify_status(&line);
        }
        let bursts = host_steal.map(|m| m.look(flying.as_secs_f64())).unwrap_or_default();
        if let Some(line) = host_steal::burst_note(&bursts) {
            note(&self.log, &line);
        }
    }
}

/// Names the instance's service processes that SIGTERM will not end (stopped by a signal, or
/// stuck in the kernel), for a refusal.
fn stopped_services_of(instance: &str) -> String {
    let stopped = quadpipe_inject::kill::stopped_service_processes(instance);
    let stuck = quadpipe_inject::kill::stuck_service_processes(instance);
    let mut said = String::new();
    if !stopped.is_empty() {
        said += &format!(
            ", some stopped by a signal, which will not end on SIGTERM until continued: {} ({CONTINUE_OR_KILL})",
            stopped.join(", ")
        );
    }
    if !stuck.is_empty() {
        said += &format!(", some stuck in the kernel: {} ({STUCK})", stuck.join(", "));
    }
    said
}

/// What a process in uninterruptible sleep waits for.
pub(super) const STUCK: &str = "in uninterruptible sleep, which no signal ends until the kernel lets it go: free the \
                                device it waits on, or thaw its cgroup";

/// What to do with a stopped process.
pub(super) const CONTINUE_OR_KILL: &str = "`kill -CONT PID` lets it go on, `kill -KILL PID` ends it";

/// A `Run` for unit tests of its decisions: the default configuration, no process started,
/// each of `children` known as started once (no process behind it: its exit reads "unknown").
#[cfg(test)]
fn test_run(children: &[&str]) -> Run<'static> {
    let cfg: &'static Config = Box::leak(Box::new(Config::load_default().expect("the default config loads")));
    let args: &'static UpArgs = Box::leak(Box::default());
    let log = Arc::new(Mutex::new(Log::discarding()));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let hover = Event::from_name("hover").expect("hover is a mission");
    let mut run = Run::new(cfg, args, hover, "unit", Path::new("/nonexistent/quadpipe-unit-tests"), &log, stop);
    for name in children {
        let mut child = Supervised::new(name, Vec::new(), None);
        child.generation = 1;
        run.children.insert(name.to_string(), child);
    }
    run
}

/// The exit of `name`'s first process, as its stdout's reader reports it.
#[cfg(test)]
fn exited(name: &str) -> ChildEvent {
    ChildEvent::Exited { name: name.to_string(), generation: 1, at: Instant::now(), at_ns: process::monotonic_ns() }
}
