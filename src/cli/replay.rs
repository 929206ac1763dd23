//! `quadpipe replay FILE`: steps a fresh flight core, built from the configuration the
//! recording holds, through every recorded cycle, and checks that each cycle's outputs are the
//! recorded ones, bit for bit (SPEC §1), and the state at each keyframe. A file that starts
//! after cycle 0 (a recorder that joined a flight) is replayed from its first keyframe, and
//! after records missing, from the next keyframe. Exit 0: every cycle checked identical (the
//! summary says which were not checked: `complete`); 1: they diverged, or the file has no
//! replayable cycle; 2: the file cannot be read as a recording, or `--config`/`--profile` do
//! not load. Given `--config` or `--profile`, the core is built from the configuration they
//! load instead (a recorder given another configuration than control's; or, from cycle 0, the
//! first cycle a changed setting changes the outputs: keyframes of another configuration's core
//! are then not checked).

use super::flight_file::{ConfigTexts, Cut, FlightFile, Item};
use super::{print_json, CliError};
use quadpipe_shared::config::{self, default_config_path, SHIPPED_PROFILES};
use quadpipe_shared::keyframe::{self, Keyframe, KeyframeError};
use quadpipe_shared::pipeline::mission_state_json;
use quadpipe_shared::record::{CycleRecord, Divergence, Replay};
use quadpipe_shared::stdout_line;
use quadpipe_shared::Config;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A recording made by `quadpipe up --record FILE`, `quadpipe record --out FILE` or `quadpipe sim --record FILE`.
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// Replay with the configuration this system file loads (with its profile, or --profile's),
    /// as `up --config` loads it, not the one the recording holds.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Replay with this controller profile, not the recording's: the path of a .toml file, or a
    /// name in profiles/ beside the system file (the recording's: beside the path it was
    /// recorded from, else beside the default configuration's), read on this machine. With the
    /// recording's system configuration unless --config is given. Either option names the
    /// settings where what it loads differs from the recording's.
    #[arg(long, value_name = "NAME")]
    profile: Option<String>,
    /// Print the result as one JSON object.
    #[arg(long)]
    json: bool,
}

/// The system configuration a replay pairs a profile with: the file `--config` names, or the
/// one the recording holds.
#[derive(Clone, Copy)]
pub enum SystemConfig<'a> {
    File(&'a Path),
    Held(&'a ConfigTexts),
}

impl SystemConfig<'_> {
    /// The configuration with `profile` (its own when None), as `replay --profile` builds it.
    pub fn with_profile(self, profile: Option<&str>) -> Result<Config, quadpipe_shared::ConfigError> {
        match (self, profile) {
            (Self::File(path), _) => Config::load_with_profile(path, profile),
            (Self::Held(texts), None) => texts.config(),
            (Self::Held(texts), Some(name)) => Config::from_system_text_with_profile(
                &texts.system_file,
                &texts.system_toml,
                name,
                &default_config_path(),
            ),
        }
    }

    /// The options of `quadpipe replay FILE` that give it this system configuration.
    fn options(self) -> String {
        match self {
            Self::File(path) => format!(" --config {}", path.display()),
            Self::Held(_) => String::new(),
        }
    }
}

/// The shipped profile that, with `system`, builds the flight core keyframes of `core_config`
/// ([`keyframe::core_config_hash`]) were taken from, if one does.
pub fn shipped_profile_building(system: SystemConfig, core_config: u64) -> Option<&'static str> {
    SHIPPED_PROFILES
        .into_iter()
        .find(|name| system.with_profile(Some(name)).is_ok_and(|cfg| keyframe::core_config_hash(&cfg) == core_config))
}

/// `quadpipe replay FILE` with the options that replay it with `system` and shipped profile `name`.
pub fn replay_command(file: &Path, system: SystemConfig, name: &str) -> String {
    format!("quadpipe replay {}{} --profile {name}", file.display(), system.options())
}

/// How a recording replayed.
pub struct Replayed {
    /// The core as the replay left it; `None`: it never started (the file starts after cycle 0
    /// and holds no usable keyframe).
    pub replay: Option<Replay>,
    pub divergence: Option<Divergence>,
    pub cut: Cut,
    /// The cycle of the file's first record.
    pub first_seq: Option<u64>,
    /// The keyframe the replay started from (`None`: from cycle 0, or it never started).
    pub from_keyframe: Option<u64>,
    /// Records found identical, and keyframes found identical to the replayed state.
    pub cycles: u64,
    pub keyframes_checked: u64,
    /// Records not checked before the first cycle replayed (a recording that joined a flight
    /// under way), and after gaps, each until the next keyframe.
    pub skipped: u64,
    pub skipped_after_gaps: u64,
    /// Records the file lacks (a recorder that fell behind) or holds damaged, each gap where the
    /// replay resumed.
    pub gaps: Vec<Gap>,
    /// Records passed over as damaged, and why the first was.
    pub damaged: u64,
    pub first_damage: Option<String>,
    /// The file's first keyframe was written by another build of quadpipe: how the builds
    /// differ (outputs that diverge are then the builds', not the flight's).
    pub other_build: Option<String>,
    /// Why the first keyframe that could not be used was refused.
    pub keyframe_error: Option<String>,
    /// The first keyframe refused was refused because its core was built from another
    /// configuration than the replay's (the file's: the recorder was not given control's; or the
    /// one given): the keyframe's [`keyframe::core_config_hash`], and the replay's.
    pub keyframe_of_other_config: Option<(u64, u64)>,
    /// The recorded times (`now_ns`) of the first and last records replayed.
    pub span_ns: Option<(u64, u64)>,
}

/// Cycles `first..=last` are not in the file; the replay went on from the keyframe after
/// cycle `resumed_after`, if one came.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    pub first: u64,
    pub last: u64,
    pub resumed_after: Option<u64>,
    /// A damaged record came where these were: they are damaged rather than missing.
    pub damaged: bool,
}

/// Which configuration a replay's core is built from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Built {
    /// The one the file holds: a keyframe of another configuration's core is a divergence.
    FromFile,
    /// One given instead (`--config`, `--profile`): a keyframe of another configuration's core is
    /// not checked (its state differs in the settings, whatever the outputs).
    Given,
}

/// Replays `file` with a core built from `cfg`: from cycle 0 when the file starts there, else
/// from its first keyframe; passing a keyframe checks the state; after records missing, from
/// the next keyframe. Stops at a divergence, or after `max_cycles`.
pub fn replay_file(file: &FlightFile, cfg: &Config, max_cycles: Option<u64>) -> Result<Replayed, String> {
    replay_file_built(file, cfg, Built::FromFile, max_cycles, &AtomicBool::new(false))
}

/// [`replay_file`], saying where `cfg` came from; setting `stop` (Ctrl-C) ends it after the
/// record in hand.
pub fn replay_file_built(
    file: &FlightFile,
    cfg: &Config,
    built: Built,
    max_cycles: Option<u64>,
    stop: &AtomicBool,
) -> Result<Replayed, String> {
    let mut replayer = Replayer {
        cfg,
        unchecked_config: match built {
            Built::FromFile => None,
            Built::Given => Some(keyframe::core_config_hash(cfg)),
        },
        max_cycles,
        waiting: true,
        next_record: None,
        out: Replayed {
            replay: None,
            divergence: None,
            cut: Cut::End,
            first_seq: None,
            from_keyframe: None,
            cycles: 0,
            keyframes_checked: 0,
            skipped: 0,
            skipped_after_gaps: 0,
            gaps: Vec::new(),
            damaged: 0,
            first_damage: None,
            other_build: first_keyframe_of_other_build(file)?,
            keyframe_of_other_config: None,
            keyframe_error: None,
            span_ns: None,
        },
        damage_pending: false,
    };
    let cut = file.for_each(|item| {
        let go_on = match item {
            Item::Cycle(record) => replayer.record(record),
            Item::Keyframe(keyframe) => replayer.keyframe(keyframe),
            Item::UnreadableKeyframe(why) => {
                replayer.out.keyframe_error.get_or_insert(why);
                true
            }
            Item::Damaged { cycle, why } => replayer.damaged(cycle, why),
        };
        go_on && !stop.load(Ordering::Relaxed)
    })?;
    replayer.out.cut = cut;
    Ok(replayer.out)
}

/// Cycle records read at most for the first keyframe (one comes a second).
const FIRST_KEYFRAME_WITHIN: u64 = 100_000;

/// How the build that wrote the file's first keyframe differs from this one, if it does: a core
/// replayed from cycle 0 meets no keyframe before its first divergence, which may be the builds'.
fn first_keyframe_of_other_build(file: &FlightFile) -> Result<Option<String>, String> {
    let (mut records, mut other_build) = (0, None);
    file.for_each(|item| match item {
        Item::Keyframe(keyframe) => {
            if let Err(KeyframeError::OtherBuild(how)) = keyframe.verify() {
                other_build = Some(how);
            }
            false
        }
        Item::Cycle(_) => {
            records += 1;
            records < FIRST_KEYFRAME_WITHIN
        }
        Item::UnreadableKeyframe(_) | Item::Damaged { .. } => true,
    })?;
    Ok(other_build)
}

struct Replayer<'a> {
    cfg: &'a Config,
    /// Given a configuration: its core's hash, so that keyframes of another are not checked.
    unchecked_config: Option<u64>,
    max_cycles: Option<u64>,
    out: Replayed,
    /// No core to step the next record with: not started yet, or records went missing.
    waiting: bool,
    /// The cycle the file's next record should be (after the last record, or a keyframe that
    /// showed records missing).
    next_record: Option<u64>,
    /// A damaged record came since the last record: the next gap is of damaged records.
    damage_pending: bool,
}

impl Replayer<'_> {
    /// Takes the next record; answers whether to go on.
    fn record(&mut self, record: &CycleRecord) -> bool {
        self.out.first_seq.get_or_insert(record.seq);
        match self.next_record {
            Some(next) if record.seq < next => {
                // A cycle again, or out of order: not a file the recorder writes.
                self.out.divergence = Some(Divergence::OutOfOrder { expected_seq: next, got_seq: record.seq });
                return false;
            }
            Some(next) if record.seq > next => self.gap(next, record.seq - 1),
            _ => {}
        }
        self.next_record = Some(record.seq.saturating_add(1));
        if self.waiting && self.out.replay.is_none() && record.seq == 0 {
            self.out.replay = Some(Replay::new(self.cfg));
            self.waiting = false;
        }
        let Some(replay) = self.out.replay.as_mut().filter(|_| !self.waiting) else {
            self.skip();
            return true;
        };
        if replay.cycles() == 0 && record.seq != replay.next_seq() {
            if record.seq > replay.next_seq() {
                // Its keyframe came before the file's first record, of a cycle before it: wait
                // for the next keyframe.
                self.out.replay = None;
                self.out.from_keyframe = None;
                self.waiting = true;
            }
            self.skip();
            return true;
        }
        match replay.step(record) {
            Ok(()) => {
                self.out.cycles += 1;
                let span = self.out.span_ns.get_or_insert((record.now_ns, record.now_ns));
                span.1 = record.now_ns;
                self.max_cycles.is_none_or(|max| self.out.cycles < max)
            }
            Err(d) => {
                self.out.divergence = Some(d);
                false
            }
        }
    }

    /// Takes the next keyframe: checks the state against it, or starts from it.
    fn keyframe(&mut self, keyframe: &Keyframe) -> bool {
        // Damaged: even its cycle is not to be trusted, so it places nothing.
        if let Err(e) = keyframe.intact() {
            self.out
                .keyframe_error
                .get_or_insert(format!("keyframe (said to be after cycle {}) not checked: {e}", keyframe.seq));
            return true;
        }
        match self.next_record {
            // Written where its cycle's record was lost: the records up to it are missing.
            Some(next) if keyframe.seq >= next => {
                self.gap(next, keyframe.seq);
                self.next_record = Some(keyframe.seq.saturating_add(1));
            }
            // Of cycles the file has passed.
            Some(next) if keyframe.seq.saturating_add(1) < next => return true,
            _ => {}
        }
        if let Some(replay) = self.out.replay.as_mut().filter(|r| !self.waiting && r.cycles() > 0) {
            // Another build's, or damaged since it was taken: nothing to check the replay by.
            if let Err(e) = keyframe.verify() {
                self.out
                    .keyframe_error
                    .get_or_insert(format!("keyframe after cycle {} not checked: {e}", keyframe.seq));
                return true;
            }
            if self.unchecked_config.is_some_and(|given| given != keyframe.core_config) {
                self.out.keyframe_error.get_or_insert(format!(
                    "keyframe after cycle {} not checked: its core was built from another configuration than the one given",
                    keyframe.seq
                ));
                return true;
            }
            return match replay.check_keyframe(keyframe) {
                Ok(checked) => {
                    self.out.keyframes_checked += u64::from(checked);
                    true
                }
                Err(d) => {
                    self.out.divergence = Some(d);
                    false
                }
            };
        }
        // Waiting, or started from a keyframe with no record after it yet: start from this one.
        match Replay::from_keyframe(keyframe, self.cfg) {
            Ok(replay) => {
                self.out.replay = Some(replay);
                self.waiting = false;
                if self.out.cycles == 0 {
                    self.out.from_keyframe = Some(keyframe.seq);
                }
                for gap in self.out.gaps.iter_mut().rev().take_while(|g| g.resumed_after.is_none()) {
                    gap.resumed_after = Some(keyframe.seq);
                }
            }
            Err(e) => {
                if self.out.keyframe_error.is_none() {
                    if let KeyframeError::OtherConfig { keyframe, given } = e {
                        self.out.keyframe_of_other_config = Some((keyframe, given));
                    }
                    self.out.keyframe_error = Some(format!("keyframe after cycle {}: {e}", keyframe.seq));
                }
            }
        }
        true
    }

    fn gap(&mut self, first: u64, last: u64) {
        let resumed_in_vain = !self.waiting && self.out.replay.as_ref().is_some_and(|r| r.cycles() == 0);
        let damaged = std::mem::take(&mut self.damage_pending);
        match self.out.gaps.last_mut() {
            // Resumed from a keyframe, and the records after it are missing too: one gap.
            Some(gap) if resumed_in_vain && gap.last.checked_add(1) == Some(first) => {
                gap.last = last;
                gap.resumed_after = None;
                gap.damaged |= damaged;
            }
            _ => self.out.gaps.push(Gap { first, last, resumed_after: None, damaged }),
        }
        self.waiting = true;
    }

    /// Takes a record that could not be read: a cycle record lost shows as a gap at the next
    /// record (from its cycle, when it is the file's first), and the replay resumes at the next
    /// keyframe as after any gap.
    fn damaged(&mut self, cycle: Option<u32>, why: String) -> bool {
        self.out.damaged += 1;
        self.out.first_damage.get_or_insert(why);
        if let Some(cycle) = cycle {
            self.damage_pending = true;
            if self.next_record.is_none() {
                self.next_record = Some(u64::from(cycle));
                self.out.first_seq = Some(u64::from(cycle));
            }
        }
        true
    }

    /// Counts a record not checked.
    fn skip(&mut self) {
        if self.out.cycles == 0 {
            self.out.skipped += 1;
        } else {
            self.out.skipped_after_gaps += 1;
        }
    }
}

pub fn run(args: &ReplayArgs) -> Result<(), CliError> {
    let file = FlightFile::open(&args.file).map_err(CliError::Usage)?;
    let texts = file.config().map_err(CliError::Usage)?;
    let given = args.config.is_some() || args.profile.is_some();
    // The file's own configuration, which need not load when another is given (an older schema).
    let held = match texts.config() {
        Ok(held) => Some(held),
        Err(_) if given => None,
        Err(e) => {
            return Err(CliError::Usage(format!(
                "{}: the configuration it holds (recorded from {}) does not load: {e} (`--config` replays it \
                 with another)",
                args.file.display(),
                texts.system_file.display()
            )))
        }
    };
    let held_profile = match &held {
        Some(held) => held.profile_name.clone(),
        None => format!("{} (which does not load)", texts.profile_file.display()),
    };
    // Absolute, as a suggested command names it, so that it means the same from any directory.
    let config_file = args.config.as_ref().map(|c| std::fs::canonicalize(c).unwrap_or_else(|_| c.clone()));
    let system = match &config_file {
        Some(path) => SystemConfig::File(path),
        None => SystemConfig::Held(&texts),
    };
    // `None`: given another configuration while the file's does not load, so none to compare.
    let (cfg, built, compared) = match held {
        Some(held) if !given => (held, Built::FromFile, Some(vec![])),
        held => {
            let cfg = system.with_profile(args.profile.as_deref())?;
            let compared = held.map(|held| config::differences(&held, &cfg));
            (cfg, Built::Given, compared)
        }
    };
    let differences = compared.as_deref().unwrap_or_default();
    let differ = || config::describe_differences(differences, ("in the file", "given"), SETTINGS_SHOWN);
    let started = Instant::now();
    let stop = quadpipe_shared::process::shutdown_flag();
    let replayed = replay_file_built(&file, &cfg, built, None, &stop).map_err(CliError::Usage)?;
    let replay_s = started.elapsed().as_secs_f64();
    // Only a replay the signal cut short: one that came after the last record checked it all.
    let stopped = stop.load(Ordering::Relaxed) && replayed.divergence.is_none() && replayed.cut == Cut::Stopped;
    if stopped && replayed.replay.is_none() {
        return Err(CliError::Interrupted(format!(
            "replay: stopped by a signal while looking for where to start in {}; nothing checked",
            args.file.display()
        )));
    }
    if let (None, Some(d)) = (&replayed.replay, &replayed.divergence) {
        return Err(CliError::Failed(format!("{}: {d}", args.file.display())));
    }
    let damage = replayed.first_damage.as_deref().map(|why| match replayed.damaged {
        1 => format!("1 damaged record passed over ({why})"),
        n => format!("{n} damaged records passed over (the first: {why})"),
    });
    let Some(replay) = &replayed.replay else {
        let first = replayed.first_seq;
        // The shipped profile whose core the keyframes are of, with the system file replay would load.
        let matching =
            replayed.keyframe_of_other_config.and_then(|(theirs, _)| shipped_profile_building(system, theirs));
        if args.json {
            print_json(&json!({
                "file": args.file.display().to_string(),
                "starts_at_cycle": first,
                "keyframe_error": replayed.keyframe_error,
                "keyframe_of_other_config": replayed.keyframe_of_other_config.is_some(),
                "keyframes_match_profile": matching,
                "config_given": given,
                "config_differences": compared.as_deref().map(differences_json),
                "damaged": replayed.damaged,
                "first_damage": replayed.first_damage,
                "replayed": false,
            }));
        }
        let Some(first) = first else {
            return Err(CliError::Failed(match damage {
                Some(damage) => format!("{}: no cycle record could be read: {damage}", args.file.display()),
                None => format!("{}: no cycle records to replay", args.file.display()),
            }));
        };
        let why = match (&replayed.keyframe_error, replayed.keyframe_of_other_config) {
            (_, Some((theirs, ours))) => {
                let remedy = match matching {
                    Some(name) => {
                        format!(
                            "they are of profile {name}'s: `{}` replays it",
                            replay_command(&args.file, system, name)
                        )
                    }
                    None => "give `quadpipe replay` control's --config and --profile".into(),
                };
                let settings = match differences.is_empty() {
                    true => String::new(),
                    false => format!("; the one given differs from the one it holds in {}", differ()),
                };
                format!(
                    "its keyframes are of a flight core built from another configuration than {} ({} with profile \
                     {}: core configuration {ours:016x}, the keyframes' {theirs:016x}{}{settings}); {remedy}",
                    if given { "the one given" } else { "the one it holds" },
                    cfg.system_file.display(),
                    cfg.profile_name,
                    if given { "" } else { "; the recorder was not given control's --config and --profile" },
                )
            }
            (Some(e), None) => format!("holds no keyframe this build can start from ({e})"),
            (None, None) => "holds no keyframe to start from (control sends one a second while recording)".into(),
        };
        // Started at cycle 0 unless that record could not be read.
        let start = match (first, &damage) {
            (0, Some(damage)) => format!("its record of cycle 0 cannot be read ({damage})"),
            _ => format!(
                "it starts at cycle {first}, not 0 (a recorder started after control, or one that lost the first \
                 records)"
            ),
        };
        return Err(CliError::Failed(format!(
            "{}: {start}, and {why}, so it cannot be replayed (`quadpipe report` reads it)",
            args.file.display()
        )));
    };
    let flown_s = replayed.span_ns.map_or(0.0, |(first, last)| last.saturating_sub(first) as f64 / 1e9);
    let held_profile = given.then_some(held_profile.as_str());
    let mut summary = summary(&args.file, &cfg.profile_name, held_profile, &replayed, replay, flown_s, replay_s);
    summary["config_differences"] = json!(compared.as_deref().map(differences_json));
    summary["stopped_early"] = stopped.into();
    let divergence = replayed.divergence.as_ref();
    if args.json {
        print_json(&summary);
    } else {
        let settings = (!differences.is_empty()).then(|| (differences.len(), differ()));
        print_text(&summary, divergence, settings);
    }
    match (divergence, replayed.cycles) {
        (Some(d), _) => Err(CliError::Failed(divergence_message(d, replayed.other_build.as_deref()))),
        (None, n) if stopped => Err(CliError::Interrupted(format!(
            "replay: stopped by a signal after {n} cycles of {}; the rest not checked",
            args.file.display()
        ))),
        (None, _) if matches!(replayed.cut, Cut::Damaged(_)) => {
            Err(CliError::Failed(format!("{}: a damaged record ends the replay", args.file.display())))
        }
        (None, 0) => Err(CliError::Failed(match replayed.from_keyframe {
            Some(k) => {
                format!("{}: no cycle records after its keyframe (after cycle {k}) to replay", args.file.display())
            }
            None => format!("{}: no cycle records to replay", args.file.display()),
        })),
        (None, _) => Ok(()),
    }
}

/// What `replay` says of a divergence: the build's doing, when another build wrote the file.
fn divergence_message(d: &Divergence, other_build: Option<&str>) -> String {
    match other_build {
        Some(how) => format!(
            "replay diverged: {d}; the recording was made by another build of quadpipe ({how}), so the \
             builds may differ here rather than the flight: replay it with the build that recorded it"
        ),
        None => format!("replay diverged: {d}"),
    }
}

/// Settings a replay's message names where the configuration given differs from the file's.
const SETTINGS_SHOWN: usize = 6;

/// The settings where the configuration given differs from the file's, for the JSON.
fn differences_json(differences: &[config::SettingDifference]) -> Value {
    differences
        .iter()
        .map(|d| json!({ "file": d.part.as_str(), "key": d.key, "in_file": d.ours, "given": d.theirs }))
        .collect()
}

/// `held_profile`: the profile of the configuration the file holds, when the replay was given
/// another configuration.
fn summary(
    file: &Path,
    profile: &str,
    held_profile: Option<&str>,
    replayed: &Replayed,
    replay: &Replay,
    flown_s: f64,
    replay_s: f64,
) -> Value {
    let tel = replay.pipeline().outputs().telemetry;
    let cut = &replayed.cut;
    let divergence = replayed.divergence.as_ref().map(|d| {
        let (kind, cycle, outputs) = match d {
            Divergence::OutOfOrder { got_seq, .. } => ("out_of_order", *got_seq, vec![]),
            Divergence::Gap { expected_seq, .. } => ("gap", *expected_seq, vec![]),
            Divergence::NotRecorded { seq, .. } => ("not_recorded", *seq, vec![]),
            Divergence::Outputs { seq, outputs, .. } => ("outputs", *seq, outputs.clone()),
            Divergence::State { seq } => ("state", *seq, vec![]),
        };
        let fields: serde_json::Map<String, Value> = match d {
            Divergence::Outputs { outputs, recorded, replayed, .. } => outputs
                .iter()
                .map(|name| {
                    let (a, b) = output_texts(name, recorded, replayed);
                    (name.to_string(), json!(differing_fields(&a, &b)))
                })
                .collect(),
            _ => serde_json::Map::new(),
        };
        json!({ "kind": kind, "cycle": cycle, "outputs": outputs, "fields": fields, "message": d.to_string() })
    });
    json!({
        "file": file.display().to_string(),
        "profile": profile,
        // Replayed with the configuration `--config`/`--profile` loaded, not the file's.
        "config_given": held_profile.is_some(),
        "file_profile": held_profile.unwrap_or(profile),
        "cycles": replayed.cycles,
        "starts_at_cycle": replayed.first_seq,
        // The keyframe the replay began from, when the file starts after cycle 0.
        "from_keyframe": replayed.from_keyframe,
        "skipped": replayed.skipped,
        "skipped_after_gaps": replayed.skipped_after_gaps,
        "keyframes_checked": replayed.keyframes_checked,
        // Records the file lacks, and the keyframe the replay went on from after each.
        "gaps": replayed.gaps.iter().map(|g| json!({
            "first": g.first, "last": g.last, "resumed_after_keyframe": g.resumed_after, "damaged": g.damaged,
        })).collect::<Vec<_>>(),
        "keyframe_error": replayed.keyframe_error,
        // Records passed over because they could not be read, and why the first could not.
        "damaged_records": replayed.damaged,
        "first_damage": replayed.first_damage,
        // The build that wrote the file's keyframes, where it is not this one.
        "other_build": replayed.other_build,
        // Every record of the whole flight checked: none before a start from a keyframe, none
        // missing or damaged, and the file not cut off.
        "complete": replayed.skipped == 0 && replayed.gaps.is_empty() && replayed.damaged == 0 && *cut == Cut::End,
        "identical": divergence.is_none() && replayed.cycles > 0 && !matches!(cut, Cut::Damaged(_)),
        "divergence": divergence,
        // Unknown when the replay stopped at a divergence, before the end.
        "file_complete": match cut { Cut::End => Some(true), Cut::Stopped => None, _ => Some(false) },
        "truncated": match cut { Cut::Truncated(why) => Some(why.as_str()), _ => None },
        "damaged": match cut { Cut::Damaged(why) => Some(why.as_str()), _ => None },
        "flown_seconds": flown_s,
        "replay_seconds": replay_s,
        "faster_than_real_time": if replay_s > 0.0 { flown_s / replay_s } else { 0.0 },
        "final_state": mission_state_json(&tel),
    })
}

/// `settings`: how many settings the configuration given differs from the file's in, and which.
fn print_text(s: &Value, divergence: Option<&Divergence>, settings: Option<(usize, String)>) {
    let profile = s["profile"].as_str().unwrap_or_default();
    stdout_line!(
        "quadpipe replay: {} (profile {profile}{}): {} cycles, {:.1} s of flight replayed in {:.2} s",
        s["file"].as_str().unwrap_or_default(),
        match s["config_given"] == true {
            true => format!(", given; the file holds profile {}", s["file_profile"].as_str().unwrap_or_default()),
            false => String::new(),
        },
        s["cycles"],
        s["flown_seconds"].as_f64().unwrap_or(0.0),
        s["replay_seconds"].as_f64().unwrap_or(0.0),
    );
    if let Some((count, which)) = settings {
        let settings = if count == 1 { "setting" } else { "settings" };
        stdout_line!("  the configuration given differs from the file's in {count} {settings}: {which}");
    }
    if let Some(k) = s["from_keyframe"].as_u64() {
        stdout_line!(
            "  the file starts at cycle {}: replayed from its keyframe after cycle {k} ({} records before it not checked)",
            s["starts_at_cycle"], s["skipped"]
        );
    }
    match s["keyframes_checked"].as_u64() {
        Some(0) | None => {}
        Some(n) => stdout_line!("  the flight core's state identical to {n} recorded keyframes"),
    }
    for gap in s["gaps"].as_array().into_iter().flatten() {
        let resumed = match gap["resumed_after_keyframe"].as_u64() {
            Some(k) => format!("resumed from the keyframe after cycle {k}"),
            None => "no keyframe after them: the rest not checked".into(),
        };
        let lost = match gap["damaged"] == true {
            true => "are damaged (not read)",
            false => "are missing (the recorder lost them)",
        };
        stdout_line!("  records of cycles {}-{} {lost}: {resumed}", gap["first"], gap["last"]);
    }
    if s["skipped_after_gaps"].as_u64() > Some(0) {
        stdout_line!("  {} records after missing ones not checked", s["skipped_after_gaps"]);
    }
    if let Some(why) = s["keyframe_error"].as_str() {
        stdout_line!("  a keyframe could not be used: {why}");
    }
    if let Some(why) = s["first_damage"].as_str() {
        stdout_line!("  {} damaged records passed over (the first: {why})", s["damaged_records"]);
    }
    if let Some(how) = s["other_build"].as_str() {
        stdout_line!("  the recording was made by another build of quadpipe ({how})");
    }
    if let Some(why) = s["truncated"].as_str() {
        stdout_line!("  the file ends early ({why}): replayed what it holds");
    }
    if let Some(why) = s["damaged"].as_str() {
        stdout_line!("  DAMAGED: {why}; replayed the cycles before it");
    }
    match divergence {
        None if s["stopped_early"] == true => stdout_line!(
            "  stopped by a signal: every output of the {} cycles replayed identical to the recording, the rest not \
             checked",
            s["cycles"]
        ),
        None if s["identical"] == true && s["complete"] == true => {
            stdout_line!("  every output identical to the recording, bit for bit")
        }
        None if s["identical"] == true => stdout_line!(
            "  every output of the {} cycles checked (of what the file holds) identical to the recording, bit for bit",
            s["cycles"]
        ),
        None => {}
        Some(d) => {
            stdout_line!("  DIVERGED: {d}");
            if let Divergence::Outputs { recorded, replayed, outputs, .. } = d {
                for name in outputs {
                    let (a, b) = output_texts(name, recorded, replayed);
                    stdout_line!("  {name} differs in: {}", differing_fields(&a, &b).join(", "));
                    stdout_line!("  {name} recorded: {a}\n  {name} replayed: {b}");
                }
            }
        }
    }
    let f = &s["final_state"];
    stdout_line!(
        "  final state: quad {} arm {} failsafe {}, picks {} releases {}",
        f["quad"],
        f["arm"],
        f["failsafe"],
        f["picks"],
        f["releases"]
    );
}

/// The recorded and the replayed value of the output `name` (pwm, servo_goal, telemetry), as
/// Rust prints them.
fn output_texts(
    name: &str,
    recorded: &quadpipe_shared::Outputs,
    replayed: &quadpipe_shared::Outputs,
) -> (String, String) {
    match name {
        "pwm" => (format!("{:?}", recorded.pwm), format!("{:?}", replayed.pwm)),
        "servo_goal" => (format!("{:?}", recorded.servo_goal), format!("{:?}", replayed.servo_goal)),
        _ => (format!("{:?}", recorded.telemetry), format!("{:?}", replayed.telemetry)),
    }
}

/// The names of the fields whose values differ between two structs as `{:?}` prints them
/// (`Name { a: 1, b: [2, 3] }`), so that a divergence names what differs rather than leaving
/// two long lines to compare.
fn differing_fields(recorded: &str, replayed: &str) -> Vec<String> {
    let (a, b) = (top_level_fields(recorded), top_level_fields(replayed));
    let mut names: Vec<String> = a.iter().filter(|f| !b.contains(f)).map(|(name, _)| name.clone()).collect();
    names.extend(b.iter().filter(|(name, _)| !a.iter().any(|(n, _)| n == name)).map(|(name, _)| name.clone()));
    names
}

/// `Name { a: 1, b: [2, 3] }` → [("a", "1"), ("b", "[2, 3]")]: the fields at the outermost
/// braces, split at the commas outside any nested bracket.
fn top_level_fields(text: &str) -> Vec<(String, String)> {
    let Some(inner) = text.split_once('{').and_then(|(_, rest)| rest.trim_end().strip_suffix('}')) else {
        return Vec::new();
    };
    let mut fields = Vec::new();
    let (mut depth, mut start) = (0i32, 0);
    let mut push = |part: &str| {
        if let Some((name, value)) = part.split_once(':') {
            fields.push((name.trim().to_string(), value.trim().to_string()));
        }
    };
    for (i, c) in inner.char_indices() {
        match c {
            '[' | '(' | '{' => depth += 1,
            ']' | ')' | '}' => depth -= 1,
            ',' if depth == 0 => {
                push(&inner[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    push(&inner[start..]);
    fields
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::flight_file::{ConfigTexts, FlightWriter};
    use quadpipe_shared::msg::Event;
    use quadpipe_sim::lockstep::Lockstep;

    #[test]
    fn a_divergence_names_the_fields_that_differ() {
        let recorded =
            "Telemetry { stamp_ns: 5, position_m: [1.0, 2.0, 3.0], nested: Sticks { a: 1, b: 2 }, picks: 0 }";
        let replayed =
            "Telemetry { stamp_ns: 5, position_m: [1.0, 2.5, 3.0], nested: Sticks { a: 1, b: 3 }, picks: 0 }";
        assert_eq!(differing_fields(recorded, replayed), ["position_m", "nested"]);
        assert!(differing_fields(recorded, recorded).is_empty());
        assert_eq!(top_level_fields("Pwm { thrust_us: 1500 }"), [("thrust_us".to_string(), "1500".to_string())]);
    }

    /// A lockstep hover of `steps` cycles: every record, and a keyframe after each 1000th cycle.
    fn flight(cfg: &Config, steps: u64) -> (Vec<CycleRecord>, Vec<Keyframe>) {
        let world = cfg.load_world().unwrap();
        let mut sim = Lockstep::new(cfg, &world, Event::Hover, 3);
        sim.record_steps();
        let (mut records, mut keyframes) = (Vec::new(), Vec::new());
        let empty = Keyframe::of_core_built_from(cfg);
        for _ in 0..steps {
            sim.step();
            let record = *sim.last_record().unwrap();
            if (record.seq + 1) % 1000 == 0 {
                let mut k = Keyframe { stamp_ns: record.stamp_ns, ..*empty };
                k.capture(record.seq, &sim.pipeline).unwrap();
                keyframes.push(k);
            }
            records.push(record);
        }
        (records, keyframes)
    }

    /// Writes `records` and, each after the record of its cycle (or, where that is not there,
    /// before the next), `keyframes`.
    fn write(test: &str, cfg: &Config, records: &[CycleRecord], keyframes: &[Keyframe]) -> FlightFile {
        write_placed(test, cfg, records, keyframes, |k| k.seq)
    }

    /// [`write`], each keyframe after the record of cycle `after(keyframe)` rather than its own.
    fn write_placed(
        test: &str,
        cfg: &Config,
        records: &[CycleRecord],
        keyframes: &[Keyframe],
        after: impl Fn(&Keyframe) -> u64,
    ) -> FlightFile {
        let dir = std::env::temp_dir().join(format!("quadpipe-replay-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("flight.mcap");
        let _ = std::fs::remove_file(&path);
        let mut w = FlightWriter::create(&path, &ConfigTexts::of(cfg).unwrap()).unwrap();
        // As the recorder does, but the first record gets every keyframe before it.
        let mut before = 0;
        for r in records {
            for k in keyframes.iter().filter(|k| (before..r.seq).contains(&after(k))) {
                w.write_keyframe(k).unwrap();
            }
            w.write(r).unwrap();
            for k in keyframes.iter().filter(|k| after(k) == r.seq) {
                w.write_keyframe(k).unwrap();
            }
            before = r.seq + 1;
        }
        w.finish().unwrap();
        FlightFile::open(&path).unwrap()
    }

    #[test]
    fn a_file_joined_under_way_replays_from_its_first_keyframe_and_checks_the_next() {
        let cfg = Config::load_default().unwrap();
        let (records, keyframes) = flight(&cfg, 3500);
        let file = write("joined", &cfg, &records[1200..], &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!((r.first_seq, r.from_keyframe, r.skipped), (Some(1200), Some(1999), 800));
        assert_eq!((r.cycles, r.keyframes_checked), (1500, 1));
        assert_eq!(r.cut, Cut::End);
        // The first keyframe may come before the first record (a recorder that joined between them).
        let file = write("joined-at", &cfg, &records[2000..], &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert_eq!((r.from_keyframe, r.skipped, r.cycles), (Some(1999), 0, 1500));
    }

    #[test]
    fn a_joined_file_without_a_usable_keyframe_is_not_replayed_and_says_why() {
        let cfg = Config::load_default().unwrap();
        let (records, keyframes) = flight(&cfg, 1900);
        let file = write("no-keyframe", &cfg, &records[1200..], &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.replay.is_none() && r.keyframe_error.is_none());
        assert_eq!((r.first_seq, r.skipped), (Some(1200), 700));

        let mut other = keyframes[0];
        other.fingerprint[0] ^= 0xff;
        other.checksum = other.content_checksum();
        let file = write("other-build", &cfg, &records[500..], &[other]);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.replay.is_none());
        let why = r.keyframe_error.unwrap_or_default();
        assert!(why.starts_with("keyframe after cycle 999: ") && why.contains("another build"), "{why}");
        assert!(r.keyframe_of_other_config.is_none());

        // A file that says control had another configuration than its keyframes' core had.
        let paper = Config::load_with_profile(&quadpipe_shared::config::default_config_path(), Some("paper")).unwrap();
        let file = write("other-config", &paper, &records[500..], &keyframes);
        let r = replay_file(&file, &paper, None).unwrap();
        assert!(r.replay.is_none(), "{:?}", r.keyframe_error);
        let hashes = (keyframe::core_config_hash(&cfg), keyframe::core_config_hash(&paper));
        assert_eq!(r.keyframe_of_other_config, Some(hashes));
        assert!(r.keyframe_error.is_some_and(|e| e.contains("another configuration")));
        // Given the configuration the core had, the same records and keyframe replay.
        let file = write("same-config", &cfg, &records[500..], &keyframes);
        assert_eq!(replay_file(&file, &cfg, None).unwrap().from_keyframe, Some(999));
    }

    #[test]
    fn a_keyframe_damaged_since_it_was_taken_is_neither_checked_against_nor_started_from() {
        let cfg = Config::load_default().unwrap();
        let (records, mut keyframes) = flight(&cfg, 2500);
        keyframes[0].state[10] ^= 0x01;
        // From cycle 0: not a divergence of the core's; the next keyframe is checked.
        let file = write("damaged", &cfg, &records, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!((r.cycles, r.keyframes_checked), (2500, 1));
        let said = "keyframe (said to be after cycle 999) not checked: ";
        let why = r.keyframe_error.unwrap_or_default();
        assert!(why.starts_with(said) && why.contains("checksum"), "{why}");
        // Joined before it: the replay starts from the next keyframe instead.
        let file = write("damaged-joined", &cfg, &records[500..], &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!((r.from_keyframe, r.cycles), (Some(1999), 500));
        assert!(r.keyframe_error.is_some_and(|e| e.starts_with(said) && e.contains("checksum")));
        // Damaged in its cycle: placed nowhere (no gap, no records passed over), only refused.
        let (_, mut keyframes) = flight(&cfg, 2500);
        keyframes[0].seq = 1500;
        let file =
            write_placed("damaged-cycle", &cfg, &records, &keyframes, |k| if k.seq == 1500 { 999 } else { k.seq });
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!((r.cycles, r.keyframes_checked, r.gaps.len()), (2500, 1, 0));
        assert!(r.keyframe_error.is_some_and(|e| e.contains("checksum")));
    }

    #[test]
    fn given_another_configuration_the_outputs_are_checked_and_keyframes_of_the_recorded_one_are_not() {
        let cfg = Config::load_default().unwrap();
        let (records, keyframes) = flight(&cfg, 2500);
        let file = write("given", &cfg, &records, &keyframes);
        // A setting a hover never uses: the outputs are the same, the core's state is not.
        let mut other = cfg.clone();
        other.profile.release.dwell_s += 0.5;
        let r = replay_file(&file, &other, None).unwrap();
        assert_eq!(r.divergence, Some(Divergence::State { seq: 999 }));
        let r = replay_file_built(&file, &other, Built::Given, None, &AtomicBool::new(false)).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!((r.cycles, r.keyframes_checked), (2500, 0));
        let why = r.keyframe_error.unwrap_or_default();
        assert!(why.contains("after cycle 999 not checked") && why.contains("than the one given"), "{why}");
        // Given the recorded configuration itself, every keyframe is checked.
        let r = replay_file_built(&file, &cfg, Built::Given, None, &AtomicBool::new(false)).unwrap();
        assert_eq!((r.cycles, r.keyframes_checked, r.keyframe_error), (2500, 2, None));
    }

    #[test]
    fn the_shipped_profile_whose_core_a_keyframe_is_of_is_found() {
        let path = quadpipe_shared::config::default_config_path();
        let texts = ConfigTexts::of(&Config::load_default().unwrap()).unwrap();
        for system in [SystemConfig::File(&path), SystemConfig::Held(&texts)] {
            for name in SHIPPED_PROFILES {
                let cfg = Config::load_with_profile(&path, Some(name)).unwrap();
                assert_eq!(shipped_profile_building(system, keyframe::core_config_hash(&cfg)), Some(name));
            }
            let mut changed = Config::load_default().unwrap();
            changed.profile.pid.thrust.kp += 1.0;
            assert_eq!(shipped_profile_building(system, keyframe::core_config_hash(&changed)), None);
        }
        let file = Path::new("f.mcap");
        assert_eq!(replay_command(file, SystemConfig::Held(&texts), "paper"), "quadpipe replay f.mcap --profile paper");
    }

    #[test]
    fn a_profile_alone_is_paired_with_the_system_configuration_the_recording_holds() {
        let cfg = Config::load_default().unwrap();
        let mut texts = ConfigTexts::of(&cfg).unwrap();
        // Recorded from a system file with another rate, on a machine where it no longer is.
        texts.system_toml = texts.system_toml.replace("rate_hz = 1000.0", "rate_hz = 500.0");
        assert_ne!(texts.system_toml, ConfigTexts::of(&cfg).unwrap().system_toml, "no rate_hz line to edit");
        texts.system_file = std::env::temp_dir().join("quadpipe-nowhere/default.toml");
        let paper = SystemConfig::Held(&texts).with_profile(Some("paper")).unwrap();
        assert_eq!((paper.profile_name.as_str(), paper.system.control_loop.rate_hz), ("paper", 500.0));
        let err = SystemConfig::Held(&texts).with_profile(Some("nope")).unwrap_err().to_string();
        assert!(err.contains("--profile") && err.contains("nope") && err.contains("quadpipe-nowhere"), "{err}");
    }

    #[test]
    fn a_file_from_cycle_0_checks_every_keyframe_and_a_changed_one_diverges() {
        let cfg = Config::load_default().unwrap();
        let (records, mut keyframes) = flight(&cfg, 2500);
        let file = write("from-0", &cfg, &records, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none() && r.from_keyframe.is_none() && r.gaps.is_empty());
        assert_eq!((r.cycles, r.keyframes_checked), (2500, 2));

        // A state control had that the replay does not reach (its checksum taken with it).
        keyframes[1].state[7] ^= 0x10;
        keyframes[1].checksum = keyframes[1].content_checksum();
        let file = write("changed-keyframe", &cfg, &records, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert_eq!(r.divergence, Some(Divergence::State { seq: 1999 }));
        assert_eq!(r.cycles, 2000);
    }

    #[test]
    fn after_records_missing_the_replay_goes_on_from_the_next_keyframe() {
        let cfg = Config::load_default().unwrap();
        let (records, keyframes) = flight(&cfg, 3500);
        let kept: Vec<_> = records.iter().filter(|r| !(1500..1700).contains(&r.seq)).copied().collect();
        let file = write("gap", &cfg, &kept, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!(r.gaps, [Gap { first: 1500, last: 1699, resumed_after: Some(1999), damaged: false }]);
        // 0..1500 and 2000..3500 checked, 1700..2000 not; the keyframes after 999 and 2999 checked.
        assert_eq!((r.cycles, r.skipped, r.skipped_after_gaps, r.keyframes_checked), (3000, 0, 300, 2));

        // Missing records with no keyframe after them: the rest is not checked.
        let kept: Vec<_> = records.iter().filter(|r| !(3100..3200).contains(&r.seq)).copied().collect();
        let file = write("gap-at-end", &cfg, &kept, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none());
        assert_eq!(r.gaps, [Gap { first: 3100, last: 3199, resumed_after: None, damaged: false }]);
        assert_eq!((r.cycles, r.skipped_after_gaps, r.keyframes_checked), (3100, 300, 3));

        // The keyframe's own record lost too: it shows the gap, and the replay goes on at once.
        let kept: Vec<_> = records.iter().filter(|r| !(1500..2000).contains(&r.seq)).copied().collect();
        let file = write("gap-keyframe", &cfg, &kept, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none());
        assert_eq!(r.gaps, [Gap { first: 1500, last: 1999, resumed_after: Some(1999), damaged: false }]);
        assert_eq!((r.cycles, r.skipped_after_gaps, r.keyframes_checked), (3000, 0, 2));

        // Two gaps, the second before the first was resumed: both are named.
        let kept: Vec<_> =
            records.iter().filter(|r| !(1500..1600).contains(&r.seq) && r.seq != 1800).copied().collect();
        let file = write("two-gaps", &cfg, &kept, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        let expected = [
            Gap { first: 1500, last: 1599, resumed_after: Some(1999), damaged: false },
            Gap { first: 1800, last: 1800, resumed_after: Some(1999), damaged: false },
        ];
        assert_eq!(r.gaps, expected);

        // A long stall: the keyframe written where its record was lost has no record after it
        // either, so it is one gap, resumed at the next keyframe.
        let kept: Vec<_> = records.iter().filter(|r| !(500..=1500).contains(&r.seq)).copied().collect();
        let file = write("stall", &cfg, &kept, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert_eq!(r.gaps, [Gap { first: 500, last: 1500, resumed_after: Some(1999), damaged: false }]);
        assert_eq!((r.cycles, r.skipped_after_gaps), (2000, 499));

        // Records lost before a joined file's first start: it still starts from its keyframe.
        let kept: Vec<_> = records[1200..].iter().filter(|r| !(1300..1400).contains(&r.seq)).copied().collect();
        let file = write("joined-gap", &cfg, &kept, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert_eq!((r.from_keyframe, r.skipped, r.skipped_after_gaps, r.cycles), (Some(1999), 700, 0, 1500));
    }

    #[test]
    fn a_record_out_of_order_ends_the_replay_naming_it() {
        let cfg = Config::load_default().unwrap();
        let (mut records, keyframes) = flight(&cfg, 1200);
        records.insert(1001, records[1000]);
        let file = write("again", &cfg, &records, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        let said = r.divergence.map(|d| d.to_string()).unwrap_or_default();
        assert_eq!(said, "the record of cycle 1000 comes again after cycle 1000");
        assert_eq!(r.cycles, 1001);
    }

    #[test]
    fn a_keyframe_this_build_cannot_hold_is_named_and_the_reading_goes_on() {
        let cfg = Config::load_default().unwrap();
        let (records, mut keyframes) = flight(&cfg, 2500);
        keyframes[0].len = 0;
        let file = write("unreadable", &cfg, &records, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.keyframe_error.is_some_and(|e| e.contains("not a keyframe this build can hold")));
        assert_eq!((r.cycles, r.keyframes_checked, r.cut), (2500, 1, Cut::End));
    }

    #[test]
    fn a_divergence_before_the_first_keyframe_of_a_file_from_another_build_names_the_build() {
        let cfg = Config::load_default().unwrap();
        let (mut records, keyframes) = flight(&cfg, 1500);
        // As a core built from other sources would have sent it.
        records[500].pwm.thrust_us ^= 1;
        let file = write("same-build-diverges", &cfg, &records, &keyframes);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(matches!(r.divergence, Some(Divergence::Outputs { seq: 500, .. })), "{:?}", r.divergence);
        assert_eq!(r.other_build, None);
        assert_eq!(
            divergence_message(r.divergence.as_ref().unwrap(), None),
            "replay diverged: cycle 500: pwm differs from the recording"
        );

        let mut theirs = keyframes;
        for k in &mut theirs {
            k.fingerprint[31] ^= 0x01;
            k.checksum = k.content_checksum();
        }
        let file = write("other-build-diverges", &cfg, &records, &theirs);
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(matches!(r.divergence, Some(Divergence::Outputs { seq: 500, .. })), "{:?}", r.divergence);
        let how = r.other_build.clone().unwrap_or_default();
        assert!(how.contains("this is"), "{how}");
        let said = divergence_message(r.divergence.as_ref().unwrap(), r.other_build.as_deref());
        assert!(said.starts_with("replay diverged: cycle 500: ") && said.contains("made by another build"), "{said}");
    }

    #[test]
    fn a_damaged_cycle_record_is_a_gap_the_replay_resumes_after_at_the_next_keyframe() {
        let cfg = Config::load_default().unwrap();
        let (records, keyframes) = flight(&cfg, 2500);
        let file = write("damaged-record", &cfg, &records, &keyframes);
        let mut bytes = std::fs::read(&file.path).unwrap();
        // Cycle 1500's record one byte short of its samples, its MCAP length intact.
        let mut encoded = Vec::new();
        crate::cli::flight_file::encode(&records[1500], &mut encoded);
        let at = bytes.windows(encoded.len()).position(|w| w == encoded.as_slice()).unwrap();
        let counts = at + std::mem::offset_of!(CycleRecord, counts);
        bytes[counts] = bytes[counts].wrapping_add(1);
        std::fs::write(&file.path, &bytes).unwrap();
        let r = replay_file(&file, &cfg, None).unwrap();
        assert!(r.divergence.is_none(), "{:?}", r.divergence.map(|d| d.to_string()));
        assert_eq!(r.gaps, [Gap { first: 1500, last: 1500, resumed_after: Some(1999), damaged: true }]);
        assert_eq!((r.cycles, r.skipped_after_gaps, r.damaged, r.cut), (2000, 499, 1, Cut::End));
        assert!(r.first_damage.is_some_and(|why| why.contains("cycle record 1500")));
    }
}
