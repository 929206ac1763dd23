//! `quadpipe up`: the main job. Starts the simulated world and every driver and the control
//! loop, waits until each is ready, flies the mission in real time, supervises the children
//! (restarts drivers by policy; on control's death lets the flight controller's watchdog take
//! over for the grace period, then stops; a control alive but silent on the bus is killed and
//! counts as dead), and ends with the latency summary.

use super::supervise::{describe_status, wait_ready, ChildEvent, Log, Supervised, INTERRUPTED};
use super::{print_json, CliError, ConfigArg};
use quadpipe_shared::config::Config;
use quadpipe_shared::cpus::{confine_this_process, cpus_allowed_now_except};
use quadpipe_shared::host_steal::{self, StealMeter};
use quadpipe_shared::ipc::{self, Bus, TopicSubscriber};
use quadpipe_shared::msg::{Event, FcOutput, FcSource, SimTruth, Telemetry};
use quadpipe_shared::process;
use quadpipe_shared::values::{self, Claimed, Number, UNTIL_STOPPED};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug, Clone)]
pub struct UpArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Mission the pilot selects.
    #[arg(long, default_value = "pick-place", value_parser = ["hover", "transit", "pick-place", "chase"])]
    pub mission: String,
    /// Stop after flying this many seconds, counted once every service is ready, at most 86400
    /// [default: run until Ctrl-C].
    #[arg(long, value_parser = Number::run_seconds().hint(UNTIL_STOPPED))]
    pub duration: Option<f64>,
    /// Print the summary as one JSON object (logs still go to stderr and the run directory).
    #[arg(long)]
    pub json: bool,
    /// Controller profile (a name in config/profiles/ or a .toml path).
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
    /// Run control without pinning, SCHED_FIFO, mlockall or the zero CPU-latency request, and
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
    /// Record every control cycle's inputs and outputs, from the first, to this MCAP file
    /// (`quadpipe replay FILE` checks it replays bit for bit).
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

/// Adds to an injection's report when it acted first and last (`started_s`, `ended_s`) in
/// seconds since the flight started, the clock of `failsafe_events`' `t_s`, so that a reader can
/// tell which failsafe event followed which injection.
fn with_times_of_the_flight(report: &mut Value, flight_started_ns: u64) {
    for (from, to) in [("started_ns", "started_s"), ("ended_ns", "ended_s")] {
        if let Some(ns) = report[from].as_u64().filter(|ns| *ns > 0) {
            report[to] = json!(ns.saturating_sub(flight_started_ns) as f64 * 1e-9);
        }
    }
}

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
    for injection in &mut schedule {
        // A pose jump must break this flight's limits, not the shipped config's.
        injection.failsafe = Some(cfg.failsafe);
    }
    let instance = args.instance.clone().unwrap_or_else(ipc::instance_from_env);
    ipc::validate_instance(&instance).map_err(|e| CliError::Usage(e.to_string()))?;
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
}

/// Control alive but silent: no telemetry for `silent_s`.
struct ControlStall {
    silent_s: f64,
    process_state: &'static str,
    /// The stamp of its last telemetry (when it was last heard of), else when `up` saw the stall.
    last_heard_ns: u64,
}

impl ControlStall {
    fn describe(&self) -> String {
        format!("stalled: alive but no telemetry for {:.2} s, its process {}", self.silent_s, self.process_state)
    }
}

/// One driver's restart after a crash, until it says READY.
struct Restarting {
    stage: RestartStage,
    /// Attempts for this crash so far, this one included.
    attempt: u32,
}

enum RestartStage {
    /// Waiting out its back-off (`supervisor.restart_backoff_s`) until `starts_at`.
    BackingOff { starts_at: Instant },
    Starting {
        generation: u32,
        /// When it is given up as hung (then killed, which counts as dying before READY).
        ready_by: Option<Instant>,
    },
}

/// Most failsafe transitions `up` keeps for its summary.
const MAX_EVENTS: usize = 256;

/// What `up` watches on the bus while flying.
#[derive(Default)]
struct Watch {
    /// Changes of the failsafe state and fault bits in control's telemetry: (seconds since
    /// start, failsafe state, fault names).
    events: Vec<(f64, &'static str, Vec<&'static str>)>,
    last_failsafe: Option<(u8, u16)>,
    truth: Option<SimTruth>,
    last_control_fc: Option<FcOutput>,
    first_passthrough: Option<FcOutput>,
    /// The first passthrough frame since the flight controller last sent control's PWM.
    passthrough_since_control: Option<FcOutput>,
    fc_frames: u64,
    /// When `up` last took a telemetry sample off the bus (after a drain, so a stall of `up`
    /// itself does not look like control's), and that sample's stamp.
    telemetry_heard: Option<(Instant, u64)>,
}

impl Watch {
    fn note_telemetry(&mut self, t: &quadpipe_shared::msg::Telemetry, at_s: f64) {
        use quadpipe_shared::failsafe::{FailsafeState, FaultBit};
        let key = (t.failsafe, t.faults);
        if self.last_failsafe == Some(key) || self.events.len() >= MAX_EVENTS {
            return;
        }
        self.last_failsafe = Some(key);
        let state = FailsafeState::from_u8(t.failsafe).map_or("unknown", |f| f.name());
        let faults = FaultBit::ALL.iter().filter(|b| t.faults & b.mask() != 0).map(|b| b.name()).collect();
        self.events.push((at_s, state, faults));
    }
}

/// `up`'s own subscriptions to the flight: the simulator's truth, control's telemetry and the
/// flight controller's frames. Each is optional: a flight runs without them.
struct Taps {
    truth: Option<TopicSubscriber<SimTruth>>,
    telemetry: Option<TopicSubscriber<Telemetry>>,
    fc: Option<TopicSubscriber<FcOutput>>,
    truth_buf: [SimTruth; 16],
    telemetry_buf: [Telemetry; 64],
    fc_buf: [FcOutput; 64],
    // Declared after the subscribers: it drops after them.
    _bus: Option<Bus>,
}

impl Taps {
    fn open(instance: &str) -> Self {
        let bus = Bus::open(instance, "quadpipe-up").ok();
        Taps {
            truth: bus.as_ref().and_then(|b| b.subscriber(&ipc::SIM_TRUTH).ok()),
            telemetry: bus.as_ref().and_then(|b| b.subscriber(&ipc::TELEMETRY).ok()),
            fc: bus.as_ref().and_then(|b| b.subscriber(&ipc::FC_OUTPUT).ok()),
            truth_buf: [SimTruth::default(); 16],
            telemetry_buf: [Telemetry::default(); 64],
            fc_buf: [FcOutput::default(); 64],
            _bus: bus,
        }
    }

    /// Takes what arrived into `watch`; once control is dead, the first passthrough frame is
    /// logged as it comes.
    fn take_into(&mut self, watch: &mut Watch, started: Instant, control_dead: bool, log: &Arc<Mutex<Log>>) {
        if let Some(sub) = &self.truth {
            let (n, _) = ipc::drain(sub, &mut self.truth_buf, 64);
            if n > 0 {
                watch.truth = Some(self.truth_buf[n - 1]);
            }
        }
        if let Some(sub) = &self.telemetry {
            let (n, _) = ipc::drain(sub, &mut self.telemetry_buf, 256);
            for t in &self.telemetry_buf[..n] {
                watch.note_telemetry(t, started.elapsed().as_secs_f64());
            }
            if n > 0 {
                watch.telemetry_heard = Some((Instant::now(), self.telemetry_buf[n - 1].stamp_ns));
            }
        }
        if let Some(sub) = &self.fc {
            let (n, _) = ipc::drain(sub, &mut self.fc_buf, 128);
            for f in &self.fc_buf[..n] {
                watch.fc_frames += 1;
                match FcSource::from_u8(f.source) {
                    Some(FcSource::Control) => {
                        watch.last_control_fc = Some(*f);
                        watch.passthrough_since_control = None;
                    }
                    Some(FcSource::RcPassthrough) => {
                        watch.passthrough_since_control.get_or_insert(*f);
                        if control_dead && watch.first_passthrough.is_none() {
                            watch.first_passthrough = Some(*f);
                            let age_ms = f.pwm_age_ns as f64 / 1e6;
                            note(
                                log,
                                &format!("flight controller switched to RC passthrough (PWM {age_ms:.1} ms old)"),
                            );
                        }
                    }
                    _ => {}
                }
            }
        }
    }

    /// After everything stopped: a passthrough frame that came after the loop's last look.
    fn take_passthrough(&mut self, watch: &mut Watch) {
        let Some(sub) = &self.fc else { return };
        let (n, _) = ipc::drain(sub, &mut self.fc_buf, 128);
        if watch.first_passthrough.is_none() {
            watch.first_passthrough =
                self.fc_buf[..n].iter().find(|f| f.source == FcSource::RcPassthrough as u8).copied();
        }
    }
}

/// The once-a-second line of where the quad is and what it delivered.
fn status_line(elapsed: Duration, t: &SimTruth) -> String {
    format!(
        "t={:.0}s pos=({:.2},{:.2},{:.2}) blocks delivered {} attempts {}{}",
        elapsed.as_secs_f64(),
        t.position_m[0],
        t.position_m[1],
        t.position_m[2],
        t.blocks_delivered,
        t.grasp_attempts,
        if t.flyaway != 0 { " FLYAWAY" } else { "" }
    )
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
        }
    }

    fn common_args(&self) -> Vec<String> {
        vec!["--config".into(), self.cfg.system_file.display().to_string(), "--instance".into(), self.instance.clone()]
    }

    fn non_control_cpus(&self) -> Option<Vec<usize>> {
        non_control_cpus(self.cfg, self.args.no_rt)
    }

    fn start(&mut self, name: &str, args: Vec<String>, cpus: Option<Vec<usize>>) -> Result<(), String> {
        let mut child = Supervised::new(name, args, cpus);
        if WATCHED.contains(&name) {
            let every = Duration::from_secs_f64(self.cfg.supervisor.driver_stall_s);
            child.watchdog_every = Some((self.watchdog_prefix.clone(), every));
        }
        child.spawn(&self.events.0, &self.log).map_err(|e| format!("cannot start {name}: {e}"))?;
        let generation = child.generation;
        self.children.insert(name.to_string(), child);
        self.await_ready(name, generation)
    }

    fn await_ready(&mut self, name: &str, generation: u32) -> Result<(), String> {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.ready_timeout_s);
        let mut early = Vec::new();
        let r = wait_ready(&self.events.1, name, generation, timeout, &self.stop, &mut |e| early.push(e));
        for e in early {
            match e {
                ChildEvent::Summary { .. } => self.handle_bookkeeping(e),
                other => self.backlog.push_back(other),
            }
        }
        r
    }

    fn handle_bookkeeping(&mut self, e: ChildEvent) {
        if let ChildEvent::Summary { name, json } = e {
            self.summaries.insert(name, json);
        }
    }

    fn start_all(&mut self) -> Result<(), String> {
        let devices_file = self.run_dir.join("devices.json");
        let _ = std::fs::remove_file(&devices_file);
        let cpus = self.non_control_cpus();
        let mut sim_args = self.common_args();
        sim_args.extend([
            "--mission".into(),
            self.mission.name().into(),
            "--seed".into(),
            self.args.seed.to_string(),
            "--devices-file".into(),
            devices_file.display().to_string(),
            "--natnet-source".into(),
            "127.0.0.1:0".into(),
            "--natnet-dest".into(),
            "127.0.0.1:0".into(),
        ]);
        self.start("sim", sim_args, cpus.clone())?;
        let devices: Value = std::fs::read_to_string(&devices_file)
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok())
            .ok_or_else(|| format!("the simulator did not write {}", devices_file.display()))?;
        let get = |k: &str| devices.get(k).and_then(Value::as_str).unwrap_or_default().to_string();
        for driver in DRIVERS {
            let mut a = self.common_args();
            match driver {
                "servo" => a.extend(["--port".into(), get("servo_port")]),
                "rc" => a.extend(["--port".into(), get("rc_port")]),
                "fc" => a.extend(["--port".into(), get("fc_port")]),
                _ => a.extend(["--listen".into(), get("natnet_destination"), "--server".into(), get("natnet_source")]),
            }
            self.start(driver, a, cpus.clone())?;
        }
        let mut control_args = self.common_args();
        control_args.extend(["--run-dir".into(), self.run_dir.display().to_string(), "--quiet".into()]);
        if let Some(p) = &self.args.profile {
            control_args.extend(["--profile".into(), p.clone()]);
        }
        if self.args.no_rt {
            control_args.push("--no-rt".into());
        }
        if let Some(file) = self.record_file.take() {
            let path = file.path().display().to_string();
            self.recorder = Some(super::record::Recorder::start(&self.instance, file, self.cfg)?);
            note(&self.log, &format!("recording every control cycle to {path}"));
            control_args.push("--record".into());
        }
        // Born on its own core (it pins itself there too), not on the supervisor's.
        let control_cpu = cpus.is_some().then(|| vec![self.cfg.control_loop.cpu]);
        self.start("control", control_args, control_cpu)
    }

    /// Starts one thread per scheduled injection (each opens its own iceoryx2 node); their
    /// reports come back on the channel.
    fn start_injections(
        &self,
        schedule: Vec<quadpipe_inject::Injection>,
        stop: &Arc<std::sync::atomic::AtomicBool>,
    ) -> mpsc::Receiver<Value> {
        let (tx, rx) = mpsc::channel();
        for injection in schedule {
            let (tx, stop, instance, log) =
                (tx.clone(), Arc::clone(stop), self.instance.clone(), Arc::clone(&self.log));
            std::thread::spawn(move || {
                let report = match quadpipe_inject::inject(&instance, &injection, &stop) {
                    Ok(r) => {
                        note(&log, &format!("injected {}", r.summary_line()));
                        r.to_json()
                    }
                    Err(e) => {
                        note(&log, &format!("injecting {} failed: {e}", injection.fault.name()));
                        json!({ "fault": injection.fault.name(), "error": e.to_string() })
                    }
                };
                let _ = tx.send(report);
            });
        }
        rx
    }

    /// A child exited: control starts its grace period, the simulator fails the run, a driver
    /// restarts (or fails the run when it may not). Returns the run's failure, if any.
    fn on_exit(
        &mut self,
        name: &str,
        generation: u32,
        (at, at_ns): (Instant, u64),
        control_death: &mut Option<(Instant, u64, String)>,
    ) -> Option<String> {
        if self.children.get(name).map(|c| c.generation) != Some(generation) {
            return None;
        }
        let status = self.children.get_mut(name).and_then(|c| c.reap());
        let mut desc = status.as_ref().map(describe_status).unwrap_or_else(|| "unknown".into());
        if self.stalled_children.remove(name) {
            desc.push_str(", by up for its stall");
            if let Some(exit) = self.children.get_mut(name).and_then(|c| c.exits.last_mut()) {
                exit.clone_from(&desc);
            }
        }
        if self.given_up.contains(name) {
            note(&self.log, &format!("{name} exited at last: {desc}; given up already, it stays ended"));
            return None;
        }
        note(&self.log, &format!("{name} exited: {desc}"));
        match name {
            "control" => {
                *control_death = Some(match &self.control_stall {
                    Some(stall) => (at, stall.last_heard_ns, format!("{}; then {desc}, by up", stall.describe())),
                    None => (at, at_ns, desc),
                });
                self.note_control_dead();
                None
            }
            "sim" => Some(format!("the simulator died ({desc})")),
            _ => {
                use std::os::unix::process::ExitStatusExt;
                let (code, signal) = status.map_or((None, None), |s| (s.code(), s.signal()));
                let policy = self.cfg.supervisor.restart;
                if !policy.restarts(code, signal) {
                    self.restarting.remove(name);
                    let why = if code == Some(i32::from(process::EXIT_CONFIG)) {
                        "exit 2 is a bad argument or configuration, which a restart would not mend".to_string()
                    } else {
                        format!("supervisor.restart = {:?}", policy.name())
                    };
                    let ended = format!("{name} ended ({desc}) and was not restarted: {why}");
                    note(&self.log, &format!("{ended}; the rest fly on without it"));
                    self.not_restarted.push(ended);
                    return None;
                }
                let attempt = match self.restarting.remove(name) {
                    Some(r) => {
                        note(&self.log, &format!("{name} exited before it was ready (see its log)"));
                        r.attempt + 1
                    }
                    None => 1,
                };
                let restarted = self.restart(name, attempt);
                if let Err(e) = &restarted {
                    note(&self.log, e);
                }
                restarted.err()
            }
        }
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
        let scheduled = schedule.len();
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
            match event {
                Ok(ChildEvent::Exited { name, generation, at, at_ns }) => {
                    failure = self.on_exit(&name, generation, (at, at_ns), &mut control_death);
                }
                Ok(ChildEvent::Ready { name, generation }) => self.note_back(&name, generation),
                Ok(e) => self.handle_bookkeeping(e),
                Err(_) => {}
            }
        }
        for name in self.restarting.keys() {
            note(&self.log, &format!("stopping while {name} was still restarting"));
        }
        // Stopped (Ctrl-C, --duration) during control's grace period: still a failed run.
        if let (None, Some((_, _, desc))) = (&failure, &control_death) {
            failure = Some(format!("control died ({desc})"));
        }
        process::notify_stopping();
        injections_stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let mut fault_reports = reports.map(|rx| collect_fault_reports(&rx, scheduled)).unwrap_or_default();
        self.stop_all();
        // Control has exited: what it sent is all in the recorder's buffer.
        self.record_report = self.recorder.take().map(|r| r.finish());
        if control_death.is_some() {
            taps.take_passthrough(&mut watch);
        }
        drop(taps);
        let flyaway = watch.truth.as_ref().is_some_and(|t| t.flyaway != 0);
        let failure = run_failure(failure, flyaway, self.not_restarted.first().map(String::as_str));
        // One that outlived its SIGKILL is still there, and its services with it.
        let failure = failure
            .or_else(|| self.children.iter().find_map(|(name, c)| Some(format!("{name} {}", c.left_behind.as_ref()?))));
        let mut summary = self.summary(started.elapsed(), &watch, control_death.as_ref(), failure.as_deref());
        if let Some(mut meter) = host_steal {
            meter.look(started.elapsed().as_secs_f64());
            summary["host_steal"] = meter.to_json();
            summary["host_steal"]["summary"] = json!(meter.describe());
        }
        if scheduled > 0 {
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

    /// Control is alive but has said nothing for `silent`: stopped, deadlocked or starved. The
    /// flight controller passed the RC through long ago (its PWM watchdog); a control that woke
    /// up again would take the sticks back from the pilot with its state of seconds ago, so it
    /// is killed, and its exit then counts as its death.
    fn kill_stalled_control(&mut self, silent: Duration, watch: &mut Watch) {
        let Some(control) = self.children.get_mut("control") else { return };
        let Some(child) = control.child.as_mut() else { return };
        // One that has exited meanwhile died of something else (its exit is on its way).
        if !matches!(child.try_wait(), Ok(None)) {
            return;
        }
        let stall = ControlStall {
            silent_s: silent.as_secs_f64(),
            process_state: process::describe_process_state(process::process_state(child.id())),
            last_heard_ns: watch.telemetry_heard.map_or_else(process::monotonic_ns, |(_, stamp)| stamp),
        };
        note(&self.log, &format!("control {}: killing it, so that it cannot take the sticks back", stall.describe()));
        control.kill();
        if watch.first_passthrough.is_none() {
            watch.first_passthrough = watch.passthrough_since_control;
            if let Some(f) = &watch.first_passthrough {
                let after_ms = (f.stamp_ns as f64 - stall.last_heard_ns as f64) / 1e6;
                note(
                    &self.log,
                    &format!(
                        "the flight controller had switched to RC passthrough {after_ms:.1} ms after control's last \
                         telemetry (PWM {:.1} ms old)",
                        f.pwm_age_ns as f64 / 1e6
                    ),
                );
            }
        }
        self.control_stall = Some(stall);
    }

    /// Starts attempt `attempt` at bringing back a driver that died, as the policy allows;
    /// `fly` sees it through (`note_back`, `kill_hung_restarts`). An attempt that dies or hangs
    /// before READY counts as one more failure and is retried, at most `max_restarts` attempts
    /// per crash (so a driver that hangs each time is not retried for ever).
    fn restart(&mut self, name: &str, attempt: u32) -> Result<(), String> {
        let max = self.cfg.supervisor.max_restarts;
        let window = Duration::from_secs_f64(self.cfg.supervisor.restart_window_s);
        let gave_up = || format!("{name} failed more than {max} times in {window:?}: giving up");
        let child = self.children.get_mut(name).ok_or_else(|| format!("unknown child {name}"))?;
        if attempt > max || !child.may_restart(max, window) {
            return Err(gave_up());
        }
        let restarts = child.restarts.len();
        let delay = self.cfg.supervisor.restart_delay(restarts - 1);
        if delay.is_zero() {
            note(&self.log, &format!("restarting {name} (restart {restarts} within {window:?})"));
            return self.start_again(name, attempt);
        }
        note(
            &self.log,
            &format!(
                "restarting {name} in {:.2} s (restart {restarts} within {window:?}: backing off)",
                delay.as_secs_f64()
            ),
        );
        let stage = RestartStage::BackingOff { starts_at: Instant::now() + delay };
        self.restarting.insert(name.to_string(), Restarting { stage, attempt });
        Ok(())
    }

    /// Starts a driver again, now, as attempt `attempt` at bringing it back.
    fn start_again(&mut self, name: &str, attempt: u32) -> Result<(), String> {
        let child = self.children.get_mut(name).ok_or_else(|| format!("unknown child {name}"))?;
        child.spawn(&self.events.0, &self.log).map_err(|e| format!("cannot restart {name}: {e}"))?;
        let ready_by = Some(Instant::now() + Duration::from_secs_f64(self.cfg.supervisor.ready_timeout_s));
        let stage = RestartStage::Starting { generation: child.generation, ready_by };
        self.restarting.insert(name.to_string(), Restarting { stage, attempt });
        Ok(())
    }

    /// Starts the restarts whose back-off is over. Returns the run's failure, if one cannot be
    /// started.
    fn start_backed_off_restarts(&mut self) -> Option<String> {
        let now = Instant::now();
        let due: Vec<(String, u32)> = self
            .restarting
            .iter()
            .filter(|(_, r)| matches!(r.stage, RestartStage::BackingOff { starts_at } if now >= starts_at))
            .map(|(name, r)| (name.clone(), r.attempt))
            .collect();
        for (name, attempt) in due {
            note(&self.log, &format!("starting {name} again"));
            if let Err(e) = self.start_again(&name, attempt) {
                self.restarting.remove(&name);
                note(&self.log, &e);
                return Some(e);
            }
        }
        None
    }

    fn note_back(&mut self, name: &str, generation: u32) {
        if self
            .restarting
            .get(name)
            .is_some_and(|r| matches!(r.stage, RestartStage::Starting { generation: g, .. } if g == generation))
        {
            self.restarting.remove(name);
            if let Some(since) = self.flying_since {
                self.back_s.entry(name.to_string()).or_default().push(since.elapsed().as_secs_f64());
            }
            note(&self.log, &format!("{name} is back"));
            if let Some(watchdog) = self.children.get(name).and_then(|c| c.watchdog.as_ref()) {
                watchdog.restart_count();
            }
        }
    }

    /// A driver or the simulator alive but not feeding its watchdog for `driver_stall_s`
    /// (stopped, deadlocked, blocked on its device) is killed; its exit then restarts a driver
    /// as the policy allows, and fails the run for the simulator. One being restarted is the
    /// ready timeout's business.
    fn kill_stalled_children(&mut self) {
        let stall = Duration::from_secs_f64(self.cfg.supervisor.driver_stall_s);
        let now = process::monotonic_ns();
        for name in WATCHED {
            if self.restarting.contains_key(name)
                || self.stalled_children.contains(name)
                || self.given_up.contains(name)
            {
                continue;
            }
            let Some(c) = self.children.get_mut(name) else { continue };
            let (Some(child), Some(watchdog)) = (c.child.as_mut(), c.watchdog.as_ref()) else { continue };
            let hungry = watchdog.hungry_for(now);
            // One that has exited meanwhile died of something else (its exit is on its way).
            if hungry < stall || !matches!(child.try_wait(), Ok(None)) {
                continue;
            }
            let state = process::describe_process_state(process::process_state(child.id()));
            note(
                &self.log,
                &format!(
                    "{name} stalled: its loop has not fed its watchdog for {:.2} s, its process {state}: killing it",
                    hungry.as_secs_f64()
                ),
            );
            c.kill();
            self.stalled_children.insert(name.to_string());
            *self.stall_kills.entry(name.to_string()).or_default() += 1;
        }
    }

    /// A child still there `supervisor.stop_timeout_s` after `up` SIGKILLed it is stuck in the
    /// kernel (in uninterruptible sleep on a hung device, or frozen): nothing ends it, and a
    /// second one would fight it for its device and its services. It is given up: control counts
    /// as dead (its grace period begins), a driver is not restarted (the run fails at its end),
    /// the simulator ends the run. Returns the run's failure, if it is one.
    fn give_up_on_the_unkillable(&mut self, control_death: &mut Option<(Instant, u64, String)>) -> Option<String> {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.stop_timeout_s);
        let stuck: Vec<(String, u32)> = self
            .children
            .iter_mut()
            .filter(|(name, _)| !self.given_up.contains(*name))
            .filter_map(|(name, c)| c.outlived_its_sigkill(timeout).map(|pid| (name.clone(), pid)))
            .collect();
        for (name, pid) in stuck {
            self.given_up.insert(name.clone());
            let state = process::describe_process_state(process::process_state(pid));
            let stuck = format!("not exited {timeout:?} after SIGKILL, its process (pid {pid}) {state}");
            match name.as_str() {
                "control" => {
                    note(&self.log, &format!("control {stuck}: it counts as dead"));
                    if control_death.is_none() {
                        let (last_heard, stall) = match &self.control_stall {
                            Some(s) => (s.last_heard_ns, format!("{}; then killed by up, ", s.describe())),
                            None => (process::monotonic_ns(), "killed by up, ".to_string()),
                        };
                        *control_death = Some((Instant::now(), last_heard, format!("{stall}{stuck}")));
                        self.note_control_dead();
                    }
                }
                "sim" => {
                    let failure = format!("the simulator was killed by up and {stuck}");
                    note(&self.log, &failure);
                    return Some(failure);
                }
                _ => {
                    self.restarting.remove(&name);
                    let ended = format!("{name} {stuck}: it cannot be restarted while it is there");
                    note(&self.log, &format!("{ended}; the rest fly on without it"));
                    self.not_restarted.push(ended);
                }
            }
        }
        None
    }

    fn note_control_dead(&self) {
        let grace = Duration::from_secs_f64(self.cfg.supervisor.control_grace_s);
        note(
            &self.log,
            &format!("control is dead: the rest keep running {grace:?} for the flight controller's watchdog"),
        );
    }

    /// A restart not ready in time is killed; its exit then counts as dying before READY.
    fn kill_hung_restarts(&mut self) {
        let timeout = self.cfg.supervisor.ready_timeout_s;
        let now = Instant::now();
        for (name, r) in &mut self.restarting {
            let RestartStage::Starting { ready_by, .. } = &mut r.stage else { continue };
            if ready_by.is_some_and(|t| now >= t) {
                *ready_by = None;
                note(&self.log, &format!("{name} was not ready within {timeout} s: killing it"));
                if let Some(child) = self.children.get_mut(name) {
                    child.kill();
                }
            }
        }
    }

    /// Control first (it writes its summary), then the drivers, then the world.
    fn stop_all(&mut self) {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.stop_timeout_s);
        let order = ["control", "fc", "servo", "rc", "mocap", "sim"];
        for name in order {
            if let Some(child) = self.children.get_mut(name) {
                child.stop(timeout);
                if let Some(why) = &child.left_behind {
                    note(&self.log, &format!("{name} {why}"));
                }
            }
        }
        // Collect the summaries the children printed on their way out.
        while let Ok(e) = self.events.1.recv_timeout(Duration::from_millis(200)) {
            self.handle_bookkeeping(e);
        }
    }

    fn summary(
        &self,
        elapsed: Duration,
        watch: &Watch,
        death: Option<&(Instant, u64, String)>,
        failure: Option<&str>,
    ) -> Value {
        let mut out = serde_json::Map::new();
        out.insert("mission".into(), json!(self.mission.name()));
        out.insert("profile".into(), json!(self.args.profile.clone().unwrap_or_else(|| self.cfg.profile_name.clone())));
        out.insert("instance".into(), json!(self.instance));
        out.insert("run_dir".into(), json!(self.run_dir.display().to_string()));
        out.insert("run_seconds".into(), json!(elapsed.as_secs_f64()));
        if let Some(Value::Object(control)) = self.summaries.get("control") {
            for (k, v) in control {
                let key = if k == "run_seconds" { "control_seconds".to_string() } else { k.clone() };
                out.insert(key, v.clone());
            }
        }
        let mut services = out.remove("services").and_then(|v| v.as_object().cloned()).unwrap_or_default();
        // What each driver's last run counted (a driver killed with SIGKILL prints nothing, so
        // after a restart these cover the last run only).
        let driver_counts = [
            ("mocap", "published", ipc::POSE.name, "published"),
            ("rc", "published", ipc::RC.name, "published"),
            ("servo", "published", ipc::SERVO_STATUS.name, "published"),
            ("fc", "pwm_received", ipc::PWM.name, "received_by_fc"),
            ("fc", "pwm_lost", ipc::PWM.name, "lost_by_fc"),
            ("fc", "frames_sent", ipc::FC_OUTPUT.name, "published"),
        ];
        for (driver, field, topic, key) in driver_counts {
            let Some(n) = self.summaries.get(driver).and_then(|s| s[driver].get(field)) else { continue };
            let restarted = self.children.get(driver).is_some_and(|c| c.generation > 1);
            let key = if restarted { format!("{key}_last_run") } else { key.to_string() };
            let entry = services.entry(topic.to_string()).or_insert_with(|| json!({}));
            entry[key] = n.clone();
        }
        out.insert("services".into(), Value::Object(services));
        let drivers: serde_json::Map<String, Value> = self
            .summaries
            .iter()
            .filter(|(n, _)| n.as_str() != "control")
            .map(|(n, s)| (n.clone(), s.clone()))
            .collect();
        out.insert("drivers".into(), Value::Object(drivers));
        let processes: serde_json::Map<String, Value> = self
            .children
            .iter()
            .map(|(n, c)| {
                let restarting = self.restarting.contains_key(n);
                let back_s = self.back_s.get(n).cloned().unwrap_or_default();
                let stalled = self.stall_kills.get(n).copied().unwrap_or(0);
                let p = json!({ "starts": c.generation, "exits": c.exits, "restarting": restarting, "back_s": back_s,
                                "killed_for_stalls": stalled, "left_behind": c.left_behind });
                (n.clone(), p)
            })
            .collect();
        out.insert("processes".into(), Value::Object(processes));
        if let Some(t) = &watch.truth {
            out.insert(
                "mission_result".into(),
                json!({
                    "blocks_delivered": t.blocks_delivered,
                    "grasp_attempts": t.grasp_attempts,
                    "pole_base": t.pole_base,
                    "miss": t.miss,
                    "slip": t.slip,
                    "drops_missed": t.drops_missed,
                    "flyaway": t.flyaway != 0,
                    "final_position_m": t.position_m,
                }),
            );
        }
        if let Some((_, died_ns, status)) = death {
            let switch = watch.first_passthrough.map(|f| {
                json!({
                    "pwm_age_at_switch_ms": f.pwm_age_ns as f64 / 1e6,
                    "after_death_ms": (f.stamp_ns as f64 - *died_ns as f64) / 1e6,
                    "after_last_pwm_frame_ms": watch.last_control_fc.map(|l| (f.stamp_ns as f64 - l.stamp_ns as f64) / 1e6),
                })
            });
            let stalled = self
                .control_stall
                .as_ref()
                .map(|s| json!({ "silent_s": s.silent_s, "process_state": s.process_state }));
            out.insert("control_died".into(), json!({ "status": status, "stalled": stalled, "passthrough": switch }));
        }
        if let Some(r) = &self.record_report {
            let mut record = r.to_json();
            record["summary"] = json!(r.describe());
            out.insert("record".into(), record);
        }
        out.insert("fc_frames_seen".into(), json!(watch.fc_frames));
        let events: Vec<Value> = watch
            .events
            .iter()
            .map(|(t, state, faults)| json!({ "t_s": t, "failsafe": state, "faults": faults }))
            .collect();
        out.insert("failsafe_events".into(), Value::Array(events));
        out.insert("result".into(), json!(failure.unwrap_or("ok")));
        Value::Object(out)
    }
}

/// The reports of the `scheduled` injections, told to stop: each reports at once, and all of
/// them are waited for 5 s in all, not each.
fn collect_fault_reports(reports: &mpsc::Receiver<Value>, scheduled: usize) -> Vec<Value> {
    let give_up = Instant::now() + Duration::from_secs(5);
    let mut got = Vec::new();
    while got.len() < scheduled {
        match reports.recv_timeout(give_up.saturating_duration_since(Instant::now())) {
            Ok(r) => got.push(r),
            Err(_) => break,
        }
    }
    got
}

/// The run's failure: what ended it (a child's death, control's, a driver given up on, an
/// interrupted start-up), or else a driver left ended and a flyaway, both when both (the first is
/// then likely the cause: a pose stream gone, say).
fn run_failure(ended_by: Option<String>, flyaway: bool, not_restarted: Option<&str>) -> Option<String> {
    const FLYAWAY: &str =
        "flyaway: in AUTO the vehicle left the geofence, or climbed or sank faster than failsafe.max_vertical_speed_mps";
    ended_by.or(match (not_restarted, flyaway) {
        (Some(ended), true) => Some(format!("{ended}; {FLYAWAY}")),
        (Some(ended), false) => Some(ended.to_string()),
        (None, true) => Some(FLYAWAY.to_string()),
        (None, false) => None,
    })
}

/// Names the instance's service processes stopped by a signal, for a refusal.
fn stopped_services_of(instance: &str) -> String {
    let stopped = quadpipe_inject::kill::stopped_service_processes(instance);
    if stopped.is_empty() {
        return String::new();
    }
    format!(
        ", some stopped by a signal, which will not end on SIGTERM until continued: {} ({CONTINUE_OR_KILL})",
        stopped.join(", ")
    )
}

/// What to do with a stopped process.
pub(super) const CONTINUE_OR_KILL: &str = "`kill -CONT PID` lets it go on, `kill -KILL PID` ends it";

fn print_table(s: &Value) {
    println!(
        "quadpipe up: {} ({}), {:.1} s, result: {}",
        s["mission"].as_str().unwrap_or("?"),
        s["profile"].as_str().unwrap_or("?"),
        s["run_seconds"].as_f64().unwrap_or(0.0),
        s["result"].as_str().unwrap_or("?")
    );
    if s["cycles"].is_null() {
        let why = match s["control_died"]["status"].as_str() {
            Some(status) => format!("it ended: {status}"),
            None => "it did not start, or did not get to its end".to_string(),
        };
        println!("  control printed no summary ({why}): its latency histograms are lost");
    } else {
        print_latency_table(s);
    }
    if let Some(services) = s["services"].as_object() {
        for (name, v) in services {
            println!("  {name:<20} {v}");
        }
    }
    if let Some(m) = s.get("mission_result") {
        println!("  mission: {m}");
    }
    if let Some(d) = s.get("control_died") {
        println!("  control died: {d}");
    }
    if let Some(summary) = s.get("record").and_then(|r| r["summary"].as_str()) {
        println!("  recorded {summary}");
    }
    for (name, p) in s["processes"].as_object().into_iter().flatten() {
        let starts = p["starts"].as_u64().unwrap_or(0);
        if starts > 1 || p["restarting"] == true {
            let end = if p["restarting"] == true { ", still restarting at the end" } else { "" };
            println!("  {name}: started {starts} times{end}; exits {}", p["exits"]);
        }
    }
    if let Some(line) = s["host_steal"]["summary"].as_str() {
        println!("  {line}");
    }
    println!("  logs, histograms and summaries: {}", s["run_dir"].as_str().unwrap_or("?"));
}

fn print_latency_table(s: &Value) {
    println!(
        "  {:<14} {:>8} {:>10} {:>10} {:>10} {:>10} {:>10} {:>7}",
        "stage", "count", "p50 us", "p99 us", "p99.9 us", "max us", "deadline", "misses"
    );
    for stage in ["wake_lateness", "compute", "cycle", "pose_age", "end_to_end"] {
        let h = &s[stage];
        let us = |k: &str| h[k].as_f64().unwrap_or(0.0) / 1000.0;
        println!(
            "  {:<14} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>7}",
            stage,
            h["count"],
            us("p50_ns"),
            us("p99_ns"),
            us("p999_ns"),
            us("max_ns"),
            us("deadline_ns"),
            h["deadline_misses"]
        );
    }
    println!("  cycles {}, cycles with a missed deadline {}", s["cycles"], s["deadline_misses"]);
}

#[cfg(test)]
mod tests {
    use super::run_failure;

    #[test]
    fn a_flyaway_fails_the_run_beside_a_driver_left_ended_and_what_ended_the_run_is_told_alone() {
        assert_eq!(run_failure(None, false, None), None, "a clean run");
        assert!(run_failure(None, true, None).is_some_and(|f| f.starts_with("flyaway")));
        let both = run_failure(None, true, Some("mocap ended")).unwrap();
        assert!(both.starts_with("mocap ended; flyaway"), "{both}");
        assert_eq!(run_failure(None, false, Some("mocap ended")).as_deref(), Some("mocap ended"));
        let died = run_failure(Some("control died (SIGKILL)".into()), true, Some("mocap ended"));
        assert_eq!(died.as_deref(), Some("control died (SIGKILL)"));
    }
}
