//! Configuration: TOML files read with serde, then range-checked. A bad value is reported as a
//! [`ConfigError`] naming the file, the key, the value and what is allowed.
//!
//! Layout: a system file (`config/default.toml`) names a controller profile
//! (`config/profiles/<name>.toml`) and a simulated world (`config/world/standard.toml`), both
//! found relative to the system file's directory.

mod differences;
mod error;
mod schema;
mod texts;
mod validate;

pub use differences::{describe_differences, differences, ConfigPart, SettingDifference};
pub use error::ConfigError;
pub use schema::*;
pub use texts::{ConfigSample, ConfigTexts, CONFIG_SAMPLE_BYTES};

use std::ops::Deref;
use std::path::{Path, PathBuf};

/// The fastest `control_loop.rate_hz` a configuration may ask for.
pub const MAX_LOOP_RATE_HZ: f64 = 10_000.0;

/// The most `control_loop.spin_us` may be at `rate_hz`: half the period, so that a SCHED_FIFO
/// loop never spins through every period (the config's rule, and `bench loop --rate`'s).
pub fn max_spin_us(rate_hz: f64) -> f64 {
    0.5e6 / rate_hz
}

/// Names of the controller profiles that ship in `config/profiles/`.
pub const SHIPPED_PROFILES: [&str; 2] = ["paper", "tuned"];

/// A loaded, validated configuration: the system file plus its controller profile.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub system: SystemFile,
    pub profile: ProfileConfig,
    /// Name of the profile in force (file stem in `profiles/`).
    pub profile_name: String,
    pub system_file: PathBuf,
    pub profile_file: PathBuf,
}

impl Deref for Config {
    type Target = SystemFile;
    fn deref(&self) -> &SystemFile {
        &self.system
    }
}

impl Config {
    /// Loads the system file at `path` with the profile it names.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::load_with_profile(path, None)
    }

    /// Loads the system file at `path`; `profile` (a name in `profiles/` or a path to a
    /// `.toml` file) overrides the one the file names.
    pub fn load_with_profile(path: &Path, profile: Option<&str>) -> Result<Self, ConfigError> {
        let system: SystemFile = read_checked(path, &|s| validate::system(path, s))?;
        let chosen = profile.unwrap_or(&system.profile).to_string();
        let profile_file = find_profile(path, profile, &chosen)?;
        let profile_cfg = read_profile(&profile_file, &system)?;
        Ok(Self::assemble(path, system, profile_file, profile_cfg, chosen))
    }

    /// The system configuration in `system_text` (a flight recording's, from `system_file`) with
    /// the profile `profile`, as `--profile` gives it: the path of a `.toml` file, or a name in the
    /// profiles/ beside `system_file` (where it was recorded) or else beside `or_beside`.
    pub fn from_system_text_with_profile(
        system_file: &Path,
        system_text: &str,
        profile: &str,
        or_beside: &Path,
    ) -> Result<Self, ConfigError> {
        let system = parse_system(system_file, system_text)?;
        let profile_file = match find_profile(system_file, Some(profile), profile) {
            Ok(found) => found,
            Err(e) if profile.ends_with(".toml") => return Err(e),
            Err(_) => find_profile(or_beside, Some(profile), profile).map_err(|_| {
                let (recorded, beside) = (profiles_dir(system_file), profiles_dir(or_beside));
                let dirs = if recorded == beside {
                    recorded.display().to_string()
                } else {
                    format!("{} or {}", recorded.display(), beside.display())
                };
                ConfigError::Option {
                    option: "--profile".into(),
                    value: format!("{profile:?}"),
                    allowed: format!(
                        "must be a profile name in {dirs} (shipped: {}) or the path of a .toml file",
                        SHIPPED_PROFILES.join(", ")
                    ),
                }
            })?,
        };
        let profile_cfg = read_profile(&profile_file, &system)?;
        Ok(Self::assemble(system_file, system, profile_file, profile_cfg, profile.to_string()))
    }

    /// Builds a configuration from the texts of its two files, as a flight recording keeps
    /// them; the paths name the files in error messages and locate the world file.
    pub fn from_texts(
        system_file: &Path,
        system_text: &str,
        profile_file: &Path,
        profile_text: &str,
    ) -> Result<Self, ConfigError> {
        let system = parse_system(system_file, system_text)?;
        let profile = parse_checked(profile_file, profile_text, &|p| validate::profile(profile_file, p, &system))?;
        let chosen = system.profile.clone();
        Ok(Self::assemble(system_file, system, profile_file.to_path_buf(), profile, chosen))
    }

    fn assemble(
        system_file: &Path,
        system: SystemFile,
        profile_file: PathBuf,
        profile: ProfileConfig,
        chosen: String,
    ) -> Self {
        let profile_name = profile_file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or(chosen);
        Self { system, profile, profile_name, system_file: system_file.to_path_buf(), profile_file }
    }

    /// Loads the standard config (see [`default_config_path`]).
    pub fn load_default() -> Result<Self, ConfigError> {
        Self::load(&default_config_path())
    }

    /// Path of the simulated world named by the system file.
    pub fn world_file(&self) -> PathBuf {
        relative_to(&self.system_file, &self.system.world)
    }

    /// Loads the world the system file names, checked on its own and against the system file.
    pub fn load_world(&self) -> Result<WorldConfig, ConfigError> {
        let file = self.world_file();
        let world = load_world(&file).map_err(|e| match e {
            ConfigError::Unreadable { file, reason } => ConfigError::Unreadable {
                reason: format!("{reason} (the file named by `world` in {})", self.system_file.display()),
                file,
            },
            other => other,
        })?;
        validate::world_of_system(
            &file,
            &world,
            (&self.system_file, &self.system),
            (&self.profile_file, &self.profile),
        )?;
        Ok(world)
    }

    /// Control period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.system.control_loop.rate_hz).round() as u64
    }
}

/// Loads and validates a world file.
pub fn load_world(path: &Path) -> Result<WorldConfig, ConfigError> {
    read_checked(path, &|w| validate::world(path, w))
}

/// Where the standard configuration lives: `$QUADPIPE_CONFIG`, else `config/default.toml` in
/// the working directory, else the one in the source tree this binary was built from.
pub fn default_config_path() -> PathBuf {
    // Set but empty is unset, as a shell's `QUADPIPE_CONFIG= cmd` means.
    if let Some(p) = std::env::var_os("QUADPIPE_CONFIG").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let local = PathBuf::from("config/default.toml");
    if local.exists() {
        return local;
    }
    source_tree_config_path()
}

/// `config/default.toml` of the workspace this binary was built from, named without `..` so
/// that messages show a path a person can use.
fn source_tree_config_path() -> PathBuf {
    let shared_crate = Path::new(env!("CARGO_MANIFEST_DIR"));
    shared_crate.parent().unwrap_or(shared_crate).join("config/default.toml")
}

/// A system file's text (a flight recording's), parsed and checked.
fn parse_system(system_file: &Path, system_text: &str) -> Result<SystemFile, ConfigError> {
    parse_checked(system_file, system_text, &|s| validate::system(system_file, s))
}

/// The file of profile `chosen`: given on the command line (`given`), or named by the system
/// file `path`, which it is found beside.
fn find_profile(path: &Path, given: Option<&str>, chosen: &str) -> Result<PathBuf, ConfigError> {
    let profile_file = match given {
        // A path on the command line is the working directory's, as any other there.
        Some(name) if name.ends_with(".toml") => PathBuf::from(name),
        _ => profile_path(path, chosen),
    };
    let a_name = chosen.ends_with(".toml") || !(chosen.contains('/') || chosen == "." || chosen == "..");
    if a_name && profile_file.exists() {
        return Ok(profile_file);
    }
    let why = match a_name {
        true => format!("{} does not exist", profile_file.display()),
        // `../default` would name the system file beside profiles/, read as a profile.
        false => "a name is a file's name in that directory, without a '/'".into(),
    };
    let allowed = format!(
        "must be a profile name in {} (shipped: {}) or the path of a .toml file; {why}",
        profiles_dir(path).display(),
        SHIPPED_PROFILES.join(", "),
    );
    Err(match given {
        Some(_) => ConfigError::Option { option: "--profile".into(), value: format!("{chosen:?}"), allowed },
        None => ConfigError::Invalid {
            file: path.to_path_buf(),
            key: "profile".into(),
            value: format!("{chosen:?}"),
            allowed,
        },
    })
}

fn profiles_dir(system_file: &Path) -> PathBuf {
    system_file.parent().unwrap_or_else(|| Path::new(".")).join("profiles")
}

fn profile_path(system_file: &Path, name: &str) -> PathBuf {
    if name.ends_with(".toml") {
        relative_to(system_file, name)
    } else {
        profiles_dir(system_file).join(format!("{name}.toml"))
    }
}

fn relative_to(file: &Path, rel: &str) -> PathBuf {
    let rel = Path::new(rel);
    if rel.is_absolute() {
        rel.to_path_buf()
    } else {
        file.parent().unwrap_or_else(|| Path::new(".")).join(rel)
    }
}

/// A profile file, read and checked against the system file it goes with.
fn read_profile(profile_file: &Path, system: &SystemFile) -> Result<ProfileConfig, ConfigError> {
    read_checked(profile_file, &|p| validate::profile(profile_file, p, system))
}

/// The checks of one file's values (its ranges), as `validate` has them.
type Check<'a, T> = &'a dyn Fn(&T) -> Result<(), ConfigError>;

/// The text of one configuration file; bytes that are not UTF-8 are said to be, with their line.
fn read_text(path: &Path) -> Result<String, ConfigError> {
    let unreadable = |reason: String| ConfigError::Unreadable { file: path.to_path_buf(), reason };
    let bytes = std::fs::read(path).map_err(|e| unreadable(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| {
        let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = good.iter().filter(|b| **b == b'\n').count() + 1;
        let column = good.len() - good.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1) + 1;
        unreadable(format!("not UTF-8 text: line {line}, column {column} (byte {}) is not", good.len()))
    })
}

/// Reads, deserialises and checks one TOML file (see [`parse_checked`]).
fn read_checked<T: serde::de::DeserializeOwned>(path: &Path, check: Check<T>) -> Result<T, ConfigError> {
    let text = read_text(path)?;
    parse_checked(path, &text, check)
}

/// Deserialises TOML text from `path` (as [`parse_toml`]) and checks its values with `check`.
/// A number key of the wrong type, or missing, is also told what it allows: the rule `check`
/// gives for NaN put there (so each range is written once, in `validate`).
fn parse_checked<T: serde::de::DeserializeOwned>(path: &Path, text: &str, check: Check<T>) -> Result<T, ConfigError> {
    let parsed = parse_toml::<T>(path, text).map_err(|e| match e {
        ConfigError::Unfit { file, key, reason } if validate::allowed_whole(&key).is_none() => {
            match allowed_for_nan(text, &key, check).or_else(|| wrong_number_in_table(text, &key, check)) {
                Some((key, allowed)) => ConfigError::Unfit { file, key, reason: format!("{reason}\n    {allowed}") },
                None => ConfigError::Unfit { file, key, reason },
            }
        }
        other => other,
    })?;
    check(&parsed)?;
    Ok(parsed)
}

/// What `check` says of the file `text` with NaN at `key` (dotted, as serde names it:
/// `vehicle.marker_offset_m[1]` for an element), if it refuses that key: its rule, when the
/// key is a number. `None` when the key is not one (NaN does not fit it either).
fn allowed_for_nan<T: serde::de::DeserializeOwned>(text: &str, key: &str, check: Check<T>) -> Option<(String, String)> {
    let mut table: toml::Table = text.parse().ok()?;
    *value_at(&mut table, key)? = toml::Value::Float(f64::NAN);
    let probe: T = toml::Value::Table(table).try_into().ok()?;
    let base = key.split('[').next()?;
    match check(&probe) {
        Err(ConfigError::Invalid { key: refused, allowed, .. }) if refused == base => Some((key.to_string(), allowed)),
        _ => None,
    }
}

/// serde names only the table (`ramp`) when a value in one it reads whole (a tagged enum's)
/// has the wrong type: the key among its entries that is not a number but must be one, with
/// its rule (as [`allowed_for_nan`]).
fn wrong_number_in_table<T: serde::de::DeserializeOwned>(
    text: &str,
    table_key: &str,
    check: Check<T>,
) -> Option<(String, String)> {
    let mut table: toml::Table = text.parse().ok()?;
    let entries = value_at(&mut table, table_key)?.as_table()?.clone();
    entries
        .iter()
        .filter(|(_, v)| !matches!(v, toml::Value::Float(_) | toml::Value::Integer(_) | toml::Value::Table(_)))
        .find_map(|(name, _)| allowed_for_nan(text, &format!("{table_key}.{name}"), check))
}

/// The value at the dotted `key` (`a.b`, `a.b[2]`), made (as 0) if its table lacks it.
fn value_at<'a>(table: &'a mut toml::Table, key: &str) -> Option<&'a mut toml::Value> {
    let (tables, last) = key.rsplit_once('.').map_or(("", key), |(t, l)| (t, l));
    let mut at = table;
    for part in tables.split('.').filter(|p| !p.is_empty()) {
        at = at.get_mut(part)?.as_table_mut()?;
    }
    let (name, index) = match last.strip_suffix(']').and_then(|l| l.split_once('[')) {
        Some((name, index)) => (name, Some(index.parse::<usize>().ok()?)),
        None => (last, None),
    };
    let value = at.entry(name).or_insert(toml::Value::Float(0.0));
    match index {
        Some(i) => value.as_array_mut()?.get_mut(i),
        None => Some(value),
    }
}

/// Reads and deserialises one TOML file; unknown keys and wrong types are errors.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = read_text(path)?;
    parse_toml(path, &text)
}

/// Deserialises TOML text that came from `path` (used for error messages only).
///
/// Text that is not TOML at all is `Malformed`; TOML that does not fit the schema (a misspelt,
/// missing or extra key, a wrong type or length) is `Unfit`, naming the dotted key, and for a
/// whole-number key what it allows (a value outside its type's range never reaches the checks).
pub fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, ConfigError> {
    let indented = |e: &dyn std::fmt::Display| e.to_string().trim_end().replace('\n', "\n    ");
    let table = match text.parse::<toml::Table>() {
        Ok(table) => table,
        Err(e) => {
            return Err(ConfigError::Malformed { file: path.to_path_buf(), reason: in_plain_words(&indented(&e)) })
        }
    };
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
        let at = e.path().to_string();
        // serde names the table a missing key belongs in ("." for the top level).
        let missing = e.inner().message().strip_prefix("missing field `").and_then(|m| m.strip_suffix('`'));
        let key = match missing {
            Some(field) if at == "." => field.to_string(),
            Some(field) => format!("{at}.{field}"),
            None => at,
        };
        let reason = if missing.is_some() && table.is_empty() {
            "missing: the file is empty (no keys at all), and every key is required".to_string()
        } else {
            let said = in_plain_words(indented(e.inner()).trim_start_matches("TOML parse error "));
            match validate::allowed_whole(&key).or_else(|| validate::allowed_word(&key)) {
                Some(allowed) => format!("{said}\n    {allowed}"),
                None => said,
            }
        };
        ConfigError::Unfit { file: path.to_path_buf(), key, reason }
    })
}

/// serde names Rust's types in a wrong-type message; a person editing a file wants the kind.
fn in_plain_words(reason: &str) -> String {
    [
        ("expected usize", "expected a whole number, 0 or more"),
        ("expected u64", "expected a whole number, 0 or more"),
        ("expected u32", "expected a whole number, 0 or more"),
        ("expected u16", "expected a whole number, 0 or more"),
        ("expected u8", "expected a whole number, 0 or more"),
        ("expected i64", "expected a whole number"),
        ("expected i32", "expected a whole number"),
        ("expected f64", "expected a number (like 1.5)"),
        ("expected f32", "expected a number (like 1.5)"),
        (
            "number too large to fit in target type",
            "a whole number beyond what TOML holds (−9223372036854775808 to 9223372036854775807)",
        ),
    ]
    .iter()
    .fold(reason.to_string(), |r, (rust, plain)| r.replace(rust, plain))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_source_tree_config_is_named_without_parent_steps_and_exists() {
        let path = source_tree_config_path();
        assert!(
            !path.components().any(|c| c == std::path::Component::ParentDir),
            "{} has a `..` in it",
            path.display()
        );
        assert!(path.is_file(), "{} is not the shipped config", path.display());
    }

    #[test]
    fn the_first_restart_in_the_window_is_at_once_and_each_later_one_waits_twice_as_long() {
        let mut supervisor = Config::load(&source_tree_config_path()).unwrap().system.supervisor;
        supervisor.restart_backoff_s = 0.5;
        supervisor.restart_window_s = 10.0;
        let delays: Vec<f64> = (0..6).map(|earlier| supervisor.restart_delay(earlier).as_secs_f64()).collect();
        assert_eq!(delays, [0.0, 0.5, 1.0, 2.0, 4.0, 8.0]);
        assert_eq!(supervisor.restart_delay(7).as_secs_f64(), 10.0, "at most the window");
        assert_eq!(supervisor.restart_delay(usize::MAX).as_secs_f64(), 10.0);
        supervisor.restart_backoff_s = 0.0;
        assert_eq!(supervisor.restart_delay(3), std::time::Duration::ZERO, "no back-off");
    }

    /// The shipped system file's path and text.
    fn shipped_system() -> (PathBuf, String) {
        let path = source_tree_config_path();
        let text = std::fs::read_to_string(&path).unwrap();
        (path, text)
    }

    /// What loading the shipped configuration with `edits` (each `from` → `to`, once, in the
    /// system file) says as it refuses it.
    fn refusal(edits: &[(&str, &str)]) -> String {
        refusal_with(edits, "tuned", &[])
    }

    /// `text` with each `from` → `to`, each `from` found there once.
    fn edited(mut text: String, edits: &[(&str, &str)]) -> String {
        for (from, to) in edits {
            assert_eq!(text.matches(from).count(), 1, "the shipped file has {from:?} once");
            text = text.replacen(from, to, 1);
        }
        text
    }

    /// The shipped system file with `edits` and the shipped profile `profile` with
    /// `profile_edits`, loaded.
    fn load_edited(
        edits: &[(&str, &str)],
        profile: &str,
        profile_edits: &[(&str, &str)],
    ) -> Result<Config, ConfigError> {
        let (path, text) = shipped_system();
        let profile_file = profile_path(&path, profile);
        let profile_text = edited(std::fs::read_to_string(&profile_file).unwrap(), profile_edits);
        Config::from_texts(&path, &edited(text, edits), &profile_file, &profile_text)
    }

    /// What loading as [`load_edited`] says as it refuses it.
    fn refusal_with(edits: &[(&str, &str)], profile: &str, profile_edits: &[(&str, &str)]) -> String {
        match load_edited(edits, profile, profile_edits) {
            Ok(_) => panic!("{edits:?} with {profile} and {profile_edits:?} was accepted"),
            Err(e) => e.to_string(),
        }
    }

    fn assert_says(said: &str, needles: &[&str]) {
        for needle in needles {
            assert!(said.contains(needle), "missing {needle:?} in {said}");
        }
    }

    const MOCAP_PRIORITY: &str = "\npriority = 60\n";
    const LOOP_PRIORITY: &str = "\npriority = 80\n";

    #[test]
    fn a_bad_control_loop_priority_is_named_itself_with_its_value_as_written() {
        for bad in ["-5", "0", "100"] {
            let said = refusal(&[(LOOP_PRIORITY, &format!("\npriority = {bad}\n"))]);
            let named = format!("key `control_loop.priority` = {bad}: must be a whole number from 1 to 99");
            assert_says(&said, &[&named]);
            assert!(!said.contains("mocap.priority"), "{said}");
        }
        let said = refusal(&[(MOCAP_PRIORITY, "\npriority = 0\n"), (LOOP_PRIORITY, "\npriority = -5\n")]);
        assert_says(&said, &["key `control_loop.priority` = -5: must be a whole number from 1 to 99"]);
    }

    #[test]
    fn a_mocap_priority_at_or_above_controls_is_named_with_both_values_as_written() {
        let said = refusal(&[(LOOP_PRIORITY, "\npriority = 50\n")]);
        assert_says(
            &said,
            &["key `mocap.priority` = 60: must be 0 (normal scheduling) or from 1 to 49, below \
             control_loop.priority (50)"],
        );
        let said = refusal(&[(LOOP_PRIORITY, "\npriority = 1\n")]);
        assert_says(&said, &["key `mocap.priority` = 60: must be 0", "control_loop.priority (1)"]);
        let said = refusal(&[(MOCAP_PRIORITY, "\npriority = -1\n")]);
        assert_says(&said, &["key `mocap.priority` = -1: must be a whole number from 0 to 98"]);
        assert!(refusal(&[(MOCAP_PRIORITY, "\npriority = 0\n"), (LOOP_PRIORITY, "\npriority = 0\n")])
            .contains("key `control_loop.priority` = 0"));
    }

    #[test]
    fn two_functions_on_one_rc_channel_are_refused_naming_both_keys() {
        let said = refusal(&[("roll_channel = 1", "roll_channel = 0")]);
        assert_says(&said, &["key `rc.roll_channel` = 0: must differ from rc.thrust_channel (0)"]);
        let said = refusal(&[("event_channel = 5", "event_channel = 4")]);
        assert_says(&said, &["key `rc.event_channel` = 4: must differ from rc.mode_channel (4)"]);
    }

    #[test]
    fn two_sticks_on_one_sbus_channel_are_refused_naming_the_elements() {
        let said = refusal(&[("channels = [0, 1, 2, 3]", "channels = [0, 0, 0, 0]")]);
        assert_says(
            &said,
            &["key `fc.channels` = [0, 0, 0, 0]: element 1 (roll) must differ from element 0 (thrust) (0)"],
        );
        let said = refusal(&[("channels = [0, 1, 2, 3]", "channels = [0, 1, 2, 16]")]);
        assert_says(&said, &["key `fc.channels` = [0, 1, 2, 16]: element 3 must be a whole number from 0 to 15"]);
    }

    #[test]
    fn two_servos_or_rigid_bodies_with_one_id_are_refused_naming_which() {
        let said = refusal(&[("ids = [1, 2, 3, 4]", "ids = [1, 2, 3, 2]")]);
        assert_says(
            &said,
            &["key `servo.ids` = [1, 2, 3, 2]: element 3 (gripper) must differ from element 1 (joint 2) (2)"],
        );
        let said = refusal(&[("dropoff_id = 3", "dropoff_id = 2")]);
        assert_says(&said, &["key `mocap.dropoff_id` = 2: must differ from mocap.pickup_id (2)"]);
    }

    #[test]
    fn event_bounds_outside_the_pwm_range_or_out_of_order_are_refused() {
        let shipped = "event_upper_us = [1250, 1500, 1750]";
        let said = refusal(&[(shipped, "event_upper_us = [1250, 1500, 60000]")]);
        assert_says(
            &said,
            &["key `rc.event_upper_us` = [1250, 1500, 60000]: element 2 must be a whole number from \
             1000 to 1999"],
        );
        let said = refusal(&[(shipped, "event_upper_us = [999, 1500, 1750]")]);
        assert_says(&said, &["element 0 must be a whole number from 1000 to 1999"]);
        let said = refusal(&[(shipped, "event_upper_us = [1500, 1250, 1750]")]);
        assert_says(&said, &["key `rc.event_upper_us` = [1500, 1250, 1750]: must be strictly increasing"]);
    }

    #[test]
    fn an_auto_threshold_no_pwm_channel_can_exceed_is_refused() {
        let said = refusal(&[("auto_above_us = 1700", "auto_above_us = 2000")]);
        assert_says(
            &said,
            &[
                "key `rc.auto_above_us` = 2000: must be a whole number from 1000 to 1999",
                "AUTO is above it, so at 2000 it could never be selected",
            ],
        );
        let said = refusal(&[("auto_above_us = 1700", "auto_above_us = 999")]);
        assert_says(&said, &["key `rc.auto_above_us` = 999: must be a whole number from 1000 to 1999"]);
    }

    #[test]
    fn a_control_stall_timeout_not_above_the_pwm_watchdog_is_refused_naming_both() {
        for watchdog in ["0.5", "0.8"] {
            let said = refusal(&[("pwm_watchdog_s = 0.05", &format!("pwm_watchdog_s = {watchdog}"))]);
            let named = format!(
                "key `supervisor.control_stall_s` = 0.5: must be above `failsafe.pwm_watchdog_s` ({watchdog} s)"
            );
            assert_says(&said, &["default.toml", &named]);
        }
    }

    const FC_RATE: &str = "channels = [0, 1, 2, 3]\nrate_hz = 100.0";
    const SERVO_RATE: &str = "rate_hz = 100.0\nreply_timeout_ms";

    #[test]
    fn an_sbus_rate_whose_frames_would_not_fit_their_period_is_refused_saying_why() {
        for bad in ["301.0", "333.0", "500.0"] {
            let said = refusal(&[(FC_RATE, &format!("channels = [0, 1, 2, 3]\nrate_hz = {bad}"))]);
            let named = format!("key `fc.rate_hz` = {}: must be a number from 10 to 300:", bad.trim_end_matches(".0"));
            assert_says(&said, &["default.toml", &named, "25 bytes at 100000 baud 8E2", "3.0 ms on the line"]);
        }
        assert!(load_edited(&[(FC_RATE, "channels = [0, 1, 2, 3]\nrate_hz = 300.0")], "tuned", &[]).is_ok());
    }

    #[test]
    fn a_servo_baud_too_slow_for_one_cycles_packets_is_refused_naming_the_rates_that_fit() {
        let said = refusal(&[("baud = 1000000", "baud = 9600")]);
        assert_says(
            &said,
            &[
                "default.toml",
                "key `servo.baud` = 9600: must carry a cycle's 112 bytes (the goal write 26, the readings' sync \
                 read 18, the servos' replies 68) within 95% of a period of `servo.rate_hz` (9.50 ms at 100 Hz), \
                 but takes 116.67 ms",
                "fitting: 1000000 (or a lower `servo.rate_hz`)",
            ],
        );
        // 112 bytes at 115200 baud are 9.72 ms.
        let said = refusal(&[("baud = 1000000", "baud = 115200")]);
        assert_says(&said, &["key `servo.baud` = 115200", "takes 9.72 ms"]);
    }

    #[test]
    fn a_servo_reply_timeout_that_does_not_fit_the_period_is_refused_with_the_most_that_does() {
        let said = refusal(&[("reply_timeout_ms = 3.0", "reply_timeout_ms = 9.0")]);
        // 9.5 ms of bus time less 112 bytes at 1 Mbaud (1.12 ms).
        assert_says(
            &said,
            &["default.toml", "key `servo.reply_timeout_ms` = 9: must be at most 8.38 ms", "(9.50 ms at 100 Hz)"],
        );
        assert!(load_edited(&[("reply_timeout_ms = 3.0", "reply_timeout_ms = 8.3")], "tuned", &[]).is_ok());
    }

    #[test]
    fn a_servo_rate_too_slow_for_the_servo_timeout_is_refused() {
        let said = refusal(&[(SERVO_RATE, "rate_hz = 15.0\nreply_timeout_ms")]);
        assert_says(
            &said,
            &["key `servo.rate_hz` = 15: must be at least 2 / `failsafe.servo_timeout_s` (0.1 s) = 20 Hz"],
        );
        let said = refusal(&[("servo_timeout_s = 0.1", "servo_timeout_s = 0.01")]);
        assert_says(
            &said,
            &["key `servo.rate_hz` = 100: must be at least 2 / `failsafe.servo_timeout_s` (0.01 s) = 200 Hz"],
        );
    }

    #[test]
    fn a_close_angle_whose_reached_tolerance_covers_the_block_window_is_refused() {
        let said = refusal(&[("gripper_close_deg = 55.0", "gripper_close_deg = 46.0")]);
        assert_says(
            &said,
            &[
                "tuned.toml",
                "key `gripper.block_window_deg` = [31.0, 44.0]: must end at most 43, \
                 `gripper.reached_tolerance_deg` (3) below `servo.gripper_close_deg` (46)",
            ],
        );
        let said = refusal(&[("gripper_close_deg = 55.0", "gripper_close_deg = 28.0")]);
        assert_says(&said, &["key `gripper.block_window_deg` = [31.0, 44.0]: must end at most 25"]);
        let window = "block_window_deg = [0.0, 52.0]";
        let said = refusal_with(&[], "paper", &[(window, "block_window_deg = [0.0, 360.0]")]);
        assert_says(&said, &["paper.toml", "key `gripper.block_window_deg` = [0.0, 360.0]: must end at most 52"]);
        assert!(load_edited(&[("gripper_close_deg = 55.0", "gripper_close_deg = 47.0")], "tuned", &[]).is_ok());
    }

    #[test]
    fn an_open_angle_not_on_the_open_side_of_the_close_one_is_refused() {
        for open in ["55.0", "60.0"] {
            let said = refusal(&[("gripper_open_deg = 0.0", &format!("gripper_open_deg = {open}"))]);
            let named = format!(
                "key `servo.gripper_open_deg` = {}: must be below `servo.gripper_close_deg` (55)",
                open.trim_end_matches(".0")
            );
            assert_says(&said, &["default.toml", &named]);
        }
        let said = refusal(&[("gripper_open_deg = 0.0", "gripper_open_deg = 53.0")]);
        assert_says(
            &said,
            &[
                "tuned.toml",
                "key `gripper.reached_tolerance_deg` = 3: must not exceed `servo.gripper_close_deg` − \
              `servo.gripper_open_deg` (55 − 53)",
            ],
        );
    }

    #[test]
    fn an_angle_the_servo_calibration_takes_outside_the_position_counts_is_refused() {
        let said = refusal(&[("gripper_close_deg = 55.0", "gripper_close_deg = 150.0")]);
        assert_says(
            &said,
            &[
                "default.toml",
                "key `servo.gripper_close_deg` = 150: must map to a position count from 0 to 1023, but \
                 `servo.zero_counts[3]` (512) and `servo.direction[3]` (1) of the gripper servo take it to 1024; \
                 through them counts 0 to 1023 are -150.0° to 149.7°",
            ],
        );
        let zeros = "zero_counts = [512.0, 512.0, 512.0, 512.0]";
        let said = refusal(&[(zeros, "zero_counts = [512.0, 512.0, 512.0, 900.0]")]);
        assert_says(&said, &["key `servo.gripper_close_deg` = 55", "`servo.zero_counts[3]` (900)", "take it to 1088"]);
        let said = refusal(&[(zeros, "zero_counts = [512.0, 512.0, 900.0, 512.0]")]);
        assert_says(
            &said,
            &["key `arm.joint_max_deg` = 85", "`servo.zero_counts[2]` (900)", "joint 3 servo take it to 1190"],
        );
        let said = refusal(&[
            ("direction = [1.0, 1.0, 1.0, 1.0]", "direction = [-1.0, 1.0, 1.0, 1.0]"),
            (zeros, "zero_counts = [200.0, 512.0, 512.0, 512.0]"),
        ]);
        assert_says(&said, &["key `arm.joint_max_deg` = 85", "joint 1 servo take it to -90"]);
    }

    #[test]
    fn a_home_or_grasp_point_the_arm_cannot_reach_is_refused() {
        let said = refusal(&[("home_m = [0.0, 0.0, -0.1]", "home_m = [0.0, 0.0, -0.5]")]);
        assert_says(
            &said,
            &[
                "default.toml",
                "key `arm.home_m` = [0.0, 0.0, -0.5]: must be a point the arm can reach (unreachable",
                "straight below its base it reaches z from",
            ],
        );
        let said = refusal(&[("home_m = [0.0, 0.0, -0.1]", "home_m = [0.3, 0.0, -0.1]")]);
        assert_says(&said, &["key `arm.home_m` = [0.3, 0.0, -0.1]: must be a point the arm can reach"]);
        for profile in SHIPPED_PROFILES {
            let said = refusal_with(&[], profile, &[("grasp_depth_m = -0.2", "grasp_depth_m = -0.5")]);
            let file = format!("{profile}.toml");
            assert_says(&said, &[&file, "key `pick.grasp_depth_m` = -0.5: must put the grasp point", "(unreachable"]);
        }
    }

    #[test]
    fn the_reach_named_in_a_refusal_is_what_the_arm_reaches() {
        let cfg = Config::load_default().unwrap();
        let geometry = crate::kinematics::DeltaGeometry::from_config(&cfg.arm);
        let said = validate::axis_reach(&geometry);
        let (low, high) = said.split_once(" from ").unwrap().1.trim_end_matches(" m").split_once(" to ").unwrap();
        let (low, high): (f64, f64) = (low.parse().unwrap(), high.parse().unwrap());
        assert!(low < -0.2 && -0.1 < high && high < 0.0, "{said}");
        for z in [low, high, (low + high) / 2.0] {
            assert!(geometry.is_reachable(nalgebra::Vector3::new(0.0, 0.0, z)), "{z} in {said}");
        }
        for z in [low - 0.002, high + 0.002] {
            assert!(!geometry.is_reachable(nalgebra::Vector3::new(0.0, 0.0, z)), "{z} in {said}");
        }
    }

    #[test]
    fn a_world_whose_physics_rate_is_not_the_control_rate_is_refused_naming_both_files() {
        for profile in SHIPPED_PROFILES {
            assert!(load_edited(&[], profile, &[]).unwrap().load_world().is_ok(), "{profile}");
        }
        let cfg = load_edited(&[("\nrate_hz = 1000.0\n", "\nrate_hz = 500.0\n")], "tuned", &[]).unwrap();
        let said = cfg.load_world().unwrap_err().to_string();
        assert_says(
            &said,
            &[
                "standard.toml: key `physics_rate_hz` = 1000: must equal `control_loop.rate_hz` (500) of ",
                "default.toml: the simulator runs one control cycle a physics tick",
            ],
        );
    }

    /// What checking the shipped world with `world_edits`, against the shipped system file with
    /// `edits`, says as it refuses it (the checks of [`Config::load_world`], on the edited text).
    fn world_refusal(edits: &[(&str, &str)], world_edits: &[(&str, &str)]) -> String {
        let cfg = load_edited(edits, "tuned", &[]).unwrap();
        let file = cfg.world_file();
        let text = edited(std::fs::read_to_string(&file).unwrap(), world_edits);
        let world = parse_checked::<WorldConfig>(&file, &text, &|w| validate::world(&file, w)).unwrap();
        match validate::world_of_system(
            &file,
            &world,
            (&cfg.system_file, &cfg.system),
            (&cfg.profile_file, &cfg.profile),
        ) {
            Ok(()) => panic!("{world_edits:?} in the world with {edits:?} was accepted"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_world_whose_servos_answer_slower_than_twice_a_servo_timeout_is_refused_naming_both_files() {
        let said = world_refusal(&[], &[("status_rate_hz = 100.0", "status_rate_hz = 15.0")]);
        assert_says(
            &said,
            &[
                "standard.toml: key `servo.status_rate_hz` = 15: must be at least 2 / `failsafe.servo_timeout_s` \
                 (0.1 s) of ",
                "default.toml = 20 Hz: the flight core counts a servo missing",
            ],
        );
        let said = world_refusal(
            &[("servo_timeout_s = 0.1", "servo_timeout_s = 0.05")],
            &[("status_rate_hz = 100.0", "status_rate_hz = 30.0")],
        );
        assert_says(
            &said,
            &["key `servo.status_rate_hz` = 30: must be at least 2 / `failsafe.servo_timeout_s` (0.05 s)", "= 40 Hz"],
        );
    }

    #[test]
    fn a_world_whose_mocap_is_slower_than_twice_a_pose_timeout_is_refused_naming_both_files() {
        let said = world_refusal(&[], &[("\nrate_hz = 120.0\n", "\nrate_hz = 30.0\n")]);
        assert_says(
            &said,
            &[
                "standard.toml: key `mocap.rate_hz` = 30: must be at least 2 / `failsafe.pose_timeout_s` (0.05 s) of ",
                "default.toml = 40 Hz: the flight core counts the pose missing",
            ],
        );
        let said = world_refusal(&[("pose_timeout_s = 0.05", "pose_timeout_s = 0.01")], &[]);
        assert_says(&said, &["key `mocap.rate_hz` = 120: must be at least 2 / `failsafe.pose_timeout_s` (0.01 s)"]);
    }

    #[test]
    fn a_world_whose_rc_frames_are_slower_than_twice_an_rc_timeout_is_refused_naming_both_files() {
        let said = world_refusal(&[], &[("\nrate_hz = 50.0\n", "\nrate_hz = 15.0\n")]);
        assert_says(
            &said,
            &[
                "standard.toml: key `rc_script.rate_hz` = 15: must be at least 2 / `failsafe.rc_timeout_s` (0.1 s) of ",
                "default.toml = 20 Hz: the flight core counts the RC missing",
            ],
        );
    }

    #[test]
    fn a_number_key_of_the_wrong_type_names_the_file_the_dotted_key_and_a_number() {
        let said = refusal(&[("\nrate_hz = 1000.0\n", "\nrate_hz = \"fast\"\n")]);
        assert_says(&said, &["default.toml", "key `control_loop.rate_hz`", "line", "expected a number (like 1.5)"]);
    }

    #[test]
    fn a_rigid_body_id_the_wire_cannot_carry_is_refused_with_the_range() {
        let said = refusal(&[("quad_id = 1", "quad_id = 4000000000")]);
        assert_says(&said, &["key `mocap.quad_id` = 4000000000: must be a whole number from 0 to 2147483647"]);
        let said = refusal(&[("quad_id = 1", "quad_id = -1")]);
        assert_says(&said, &["key `mocap.quad_id`", "must be a whole number from 0 to 2147483647"]);
    }

    #[test]
    fn a_whole_number_outside_its_type_is_refused_with_the_keys_range() {
        let said = refusal(&[("ids = [1, 2, 3, 4]", "ids = [1, 2, 3, 300]")]);
        assert_says(&said, &["key `servo.ids[3]`", "line 29", "element 3 must be a whole number from 0 to 252"]);
        let said = refusal(&[("baud = 1000000", "baud = \"fast\"")]);
        assert_says(&said, &["key `servo.baud`", "must be one of 9600, 57600, 115200, 1000000"]);
        let said = refusal(&[("cpu = 1\n", "cpu = -1\n")]);
        assert_says(
            &said,
            &["key `control_loop.cpu`", "expected a whole number", "must be a whole number from 0 to 1023"],
        );
    }

    #[test]
    fn a_list_with_more_or_fewer_values_than_its_key_takes_is_refused_with_the_count() {
        let said = refusal(&[("ids = [1, 2, 3, 4]", "ids = [1, 2, 3, 4, 5]")]);
        assert_says(&said, &["key `servo.ids`", "line 29", "invalid length 5, expected exactly 4 values"]);
        let said = refusal(&[("ids = [1, 2, 3, 4]", "ids = [1, 2]")]);
        assert_says(&said, &["key `servo.ids`", "invalid length 2, expected exactly 4 values"]);
        let said = world_text_refusal(&[("quad_start_m = [", "quad_start_m = [9.0, ")]);
        assert_says(
            &said,
            &["standard.toml", "key `places.quad_start_m`", "invalid length 4, expected exactly 3 values"],
        );
    }

    #[test]
    fn failsafe_settings_that_could_not_work_are_refused_naming_what_they_break() {
        let said = refusal(&[("land_thrust_us = 1440.0", "land_thrust_us = 1500.0")]);
        assert_says(&said, &["key `failsafe.land_thrust_us` = 1500: must be below 1500 (the neutral stick)"]);
        let said = refusal(&[("rc_timeout_s = 0.1", "rc_timeout_s = 0.03")]);
        assert_says(&said, &["key `failsafe.rc_timeout_s` = 0.03: must be at least 2 × 22 ms = 0.044 s"]);
        let said = refusal(&[("pose_max_jump_m = 0.3", "pose_max_jump_m = 0.05")]);
        assert_says(
            &said,
            &["key `failsafe.pose_max_jump_m` = 0.05: must be more than `failsafe.max_vertical_speed_mps` (1.5)"],
        );
        let said = refusal(&[("pwm_watchdog_s = 0.05", "pwm_watchdog_s = 0.002")]);
        assert_says(
            &said,
            &["key `failsafe.pwm_watchdog_s` = 0.002: must be at least 3 / `control_loop.rate_hz` (1000) = 0.003 s"],
        );
    }

    #[test]
    fn an_approach_point_the_arm_cannot_reach_is_refused() {
        let said = refusal_with(&[], "tuned", &[("approach_above_m = 0.03", "approach_above_m = 0.15")]);
        assert_says(&said, &["tuned.toml", "key `pick.approach_above_m` = 0.15: must put the approach point"]);
    }

    #[test]
    fn a_world_whose_servos_are_not_xl320s_is_refused() {
        let said = world_text_refusal(&[("counts = 1024.0", "counts = 256.0")]);
        assert_says(&said, &["standard.toml", "key `servo.counts` = 256: must be the XL-320's: counts = 1024"]);
    }

    /// What reading the shipped world with `world_edits` says as it refuses it (its own checks).
    fn world_text_refusal(world_edits: &[(&str, &str)]) -> String {
        let file = load_edited(&[], "tuned", &[]).unwrap().world_file();
        let text = edited(std::fs::read_to_string(&file).unwrap(), world_edits);
        match parse_checked::<WorldConfig>(&file, &text, &|w| validate::world(&file, w)) {
            Ok(_) => panic!("{world_edits:?} in the world was accepted"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_ramp_key_of_the_wrong_type_or_missing_is_named_inside_the_ramp() {
        let said = refusal_with(&[], "paper", &[("max_mps = 0.5", "max_mps = \"fast\"")]);
        assert_says(&said, &["paper.toml: key `ramp.max_mps`", "expected a number (like 1.5)"]);
        let said = refusal_with(&[], "paper", &[("max_mps = 0.5\n", "")]);
        assert_says(&said, &["paper.toml: key `ramp.max_mps`", "missing field `max_mps`"]);
        let said = refusal_with(&[], "tuned", &[("gain_per_s = 1.8", "gain_per_s = 1.8\nmax_mps = 0.5")]);
        assert_says(
            &said,
            &["tuned.toml: key `ramp`", "`max_mps` is not a key of kind = \"continuous\", which takes `gain_per_s`"],
        );
        let said = refusal_with(&[], "tuned", &[("gain_per_s = 1.8", "gain_per_s = 1.8\nfast = true")]);
        assert_says(&said, &["tuned.toml: key `ramp", "unknown field `fast`"]);
        let said = refusal_with(&[], "tuned", &[("kind = \"continuous\"", "kind = \"steep\"")]);
        assert_says(&said, &["key `ramp.kind`", "must be \"paper\" (the paper's ramp"]);
    }

    #[test]
    fn a_mocap_address_no_frame_can_come_from_or_be_sent_to_is_refused() {
        let said = refusal(&[("listen = \"127.0.0.1:1511\"", "listen = \"127.0.0.1:0\"")]);
        assert_says(&said, &["key `mocap.listen` = \"127.0.0.1:0\": must give a port"]);
        for server in ["127.0.0.1:0", "0.0.0.0:1510"] {
            let said = refusal(&[("server = \"127.0.0.1:1510\"", &format!("server = \"{server}\""))]);
            assert_says(
                &said,
                &[&format!("key `mocap.server` = \"{server}\": must be the NatNet server's: no datagram comes from")],
            );
        }
        let every_interface =
            load_edited(&[("listen = \"127.0.0.1:1511\"", "listen = \"0.0.0.0:1511\"")], "tuned", &[]);
        assert!(every_interface.is_ok(), "listening on every interface is refused: {every_interface:?}");
    }

    #[test]
    fn a_whole_number_beyond_what_toml_holds_is_said_so_with_its_line() {
        let said = refusal(&[(LOOP_PRIORITY, "\npriority = 99999999999999999999\n")]);
        assert_says(
            &said,
            &["malformed TOML", "| priority = 99999999999999999999", "a whole number beyond what TOML holds"],
        );
    }

    #[test]
    fn a_place_below_the_floor_is_refused() {
        let said = refusal(&[("transit_target_m = [1.5, 0.0, 1.0]", "transit_target_m = [1.5, 0.0, -1.0]")]);
        assert_says(&said, &["key `mission.transit_target_m` = [1.5, 0.0, -1.0]: element 2 (z) must be 0 or more"]);
        let said = world_text_refusal(&[("dropoff_m = [-0.5, 1.0, 0.0]", "dropoff_m = [-0.5, 1.0, -0.2]")]);
        assert_says(&said, &["standard.toml", "key `places.dropoff_m` = [-0.5, 1.0, -0.2]: element 2 (z) must be 0"]);
    }

    #[test]
    fn a_bucket_rim_at_or_above_where_the_profile_lets_go_is_refused_naming_the_profile() {
        let said = world_refusal(&[], &[("rim_height_m = 0.30", "rim_height_m = 0.45")]);
        assert_says(
            &said,
            &[
                "standard.toml: key `bucket.rim_height_m` = 0.45: must be below the height the profile lets the block \
                 go at, `release.rim_height_m` + `release.above_rim_m` (0.3 + 0.1) of ",
                "tuned.toml",
            ],
        );
    }

    #[test]
    fn a_file_that_is_not_utf8_is_refused_with_the_line_of_the_first_bad_byte() {
        let file = std::env::temp_dir().join(format!("quadpipe-not-utf8-{}.toml", std::process::id()));
        std::fs::write(&file, b"profile = \"tuned\"\nworld = \"w\xff\"\n").unwrap();
        let said = read_text(&file).unwrap_err().to_string();
        std::fs::remove_file(&file).unwrap();
        assert_says(&said, &["quadpipe-not-utf8-", "not UTF-8 text: line 2, column 11 (byte 28) is not"]);
    }

    #[test]
    fn a_gain_or_output_limit_beyond_the_tuning_bounds_names_where_they_are_set() {
        let said = refusal_with(&[("kp_max = ", "kp_max = 1.0 # ")], "tuned", &[]);
        assert_says(&said, &["tuned.toml", "must be a number from 0 to 1 (the most: `tune.kp_max` of the system"]);
    }

    #[test]
    fn a_ramp_without_its_kind_is_told_the_kinds() {
        let said = refusal_with(&[], "tuned", &[("kind = \"continuous\"", "")]);
        assert_says(&said, &["key `ramp.kind`", "must be \"paper\" (the paper's ramp"]);
    }

    #[test]
    fn a_missing_key_is_named_by_its_dotted_key() {
        let said = refusal(&[("pose_timeout_s = 0.05\n", "")]);
        assert_says(&said, &["key `failsafe.pose_timeout_s`", "missing field `pose_timeout_s`"]);
        let said = refusal(&[("wake_lateness_us = 200.0\n", "")]);
        assert_says(&said, &["key `control_loop.deadlines.wake_lateness_us`"]);
        let said = refusal(&[("profile = \"tuned\"\n", "")]);
        assert_says(&said, &["key `profile`: "]);
        let said = refusal(&[("retries = 1\n", "")]);
        assert_says(&said, &["key `servo.retries`", "must be a whole number from 0 to 10"]);
    }

    #[test]
    fn an_empty_file_is_said_to_be_empty_naming_the_first_key_it_lacks() {
        for text in ["", "\n# nothing but a comment\n"] {
            let said = parse_toml::<SystemFile>(Path::new("empty.toml"), text).unwrap_err().to_string();
            assert_says(&said, &["empty.toml: key `profile`: missing: the file is empty"]);
            assert!(!said.contains("key `.`"), "{said}");
        }
    }

    /// Every integer in the shipped files, by dotted key (a list's by its key).
    fn whole_number_keys(table: &toml::Table, prefix: &str, found: &mut Vec<String>) {
        for (key, value) in table {
            let key = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
            match value {
                toml::Value::Integer(_) => found.push(key),
                toml::Value::Array(a) if a.iter().all(toml::Value::is_integer) && !a.is_empty() => found.push(key),
                toml::Value::Table(t) => whole_number_keys(t, &key, found),
                _ => {}
            }
        }
    }

    /// `table` with the integer at `key` (the first element, for a list) set to `value`.
    fn with_whole(table: &toml::Table, key: &str, value: i64) -> String {
        let mut table = table.clone();
        match value_at(&mut table, key).unwrap() {
            toml::Value::Array(a) => a[0] = toml::Value::Integer(value),
            v => *v = toml::Value::Integer(value),
        }
        toml::to_string(&table).unwrap()
    }

    /// Every float in the shipped files, by dotted key (a list's elements as `key[i]`).
    fn number_keys(table: &toml::Table, prefix: &str, found: &mut Vec<String>) {
        for (key, value) in table {
            let key = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
            match value {
                toml::Value::Float(_) => found.push(key),
                toml::Value::Array(a) => {
                    found.extend(a.iter().enumerate().filter(|(_, v)| v.is_float()).map(|(i, _)| format!("{key}[{i}]")))
                }
                toml::Value::Table(t) => number_keys(t, &key, found),
                _ => {}
            }
        }
    }

    /// Loading one file's text: parse and check.
    type Load<'a> = Box<dyn Fn(&Path, &str) -> Result<(), ConfigError> + 'a>;

    /// The shipped files, each with how its text is loaded.
    fn shipped_files(system: &SystemFile) -> Vec<(PathBuf, Load<'_>)> {
        let (system_file, _) = shipped_system();
        let dir = system_file.parent().unwrap().to_path_buf();
        let profile = |name: &str| {
            let check = move |p: &Path, t: &str| {
                parse_checked::<ProfileConfig>(p, t, &|c| validate::profile(p, c, system)).map(|_| ())
            };
            (dir.join(format!("profiles/{name}.toml")), Box::new(check) as Load)
        };
        vec![
            (system_file.clone(), Box::new(|p, t| parse_system(p, t).map(|_| ()))),
            profile("tuned"),
            profile("paper"),
            (
                dir.join("world/standard.toml"),
                Box::new(|p, t| parse_checked::<WorldConfig>(p, t, &|w| validate::world(p, w)).map(|_| ())),
            ),
        ]
    }

    /// NaN reaches the flight core through no key (TOML writes it `nan`), and a number key of
    /// the wrong type or missing says what it allows, as one out of range does.
    #[test]
    fn every_number_key_refuses_nan_and_when_of_the_wrong_type_or_missing_says_what_it_allows() {
        let (system_file, system_text) = shipped_system();
        let system: SystemFile = parse_toml(&system_file, &system_text).unwrap();
        let mut checked = 0;
        for (file, check) in shipped_files(&system) {
            let table: toml::Table = std::fs::read_to_string(&file).unwrap().parse().unwrap();
            let mut keys = Vec::new();
            number_keys(&table, "", &mut keys);
            for key in keys {
                let with = |value: Option<toml::Value>| {
                    let mut table = table.clone();
                    match value {
                        Some(v) => *value_at(&mut table, &key).unwrap() = v,
                        None => {
                            let (tables, last) = key.rsplit_once('.').unwrap_or(("", &key));
                            let mut at = &mut table;
                            for part in tables.split('.').filter(|p| !p.is_empty()) {
                                at = at[part].as_table_mut().unwrap();
                            }
                            at.remove(last);
                        }
                    }
                    check(&file, &toml::to_string(&table).unwrap()).unwrap_err()
                };
                let refused = with(Some(toml::Value::Float(f64::NAN)));
                let ConfigError::Invalid { key: named, allowed, .. } = &refused else {
                    panic!("`{key}` = nan in {}: {refused}", file.display())
                };
                assert_eq!(named, key.split('[').next().unwrap(), "{refused}");
                let wrong_type = with(Some(toml::Value::String("fast".into()))).to_string();
                assert_says(&wrong_type, &[&format!("key `{key}`"), "expected a number (like 1.5)", allowed]);
                if !key.contains('[') {
                    assert_says(&with(None).to_string(), &[&format!("key `{key}`"), "missing", allowed]);
                }
                checked += 1;
            }
        }
        assert!(checked > 150, "only {checked} number keys");
    }

    #[test]
    fn every_whole_number_key_refused_says_what_it_allows() {
        let (system_file, system_text) = shipped_system();
        let system: SystemFile = parse_toml(&system_file, &system_text).unwrap();
        let mut checked = 0;
        for (file, check) in &shipped_files(&system) {
            let table: toml::Table = std::fs::read_to_string(file).unwrap().parse().unwrap();
            let mut keys = Vec::new();
            whole_number_keys(&table, "", &mut keys);
            for key in keys {
                let allowed = validate::allowed_whole(&key).unwrap_or_else(|| panic!("`{key}` has no range"));
                for bad in [-1, 1 << 40] {
                    let said = check(file, &with_whole(&table, &key, bad)).unwrap_err().to_string();
                    let allowed = allowed.split(" (").next().unwrap();
                    assert_says(&said, &[&format!("key `{key}"), allowed]);
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 2 * 24, "every whole-number key of the four files (the profiles have one each), twice");
    }
}
