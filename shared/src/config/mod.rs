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
        let system: SystemFile = read_toml(path)?;
        validate::system(path, &system)?;
        let chosen = profile.unwrap_or(&system.profile).to_string();
        let profile_file = find_profile(path, profile, &chosen)?;
        let profile_cfg: ProfileConfig = read_toml(&profile_file)?;
        Self::assemble(path, system, profile_file, profile_cfg, chosen)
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
            Err(_) => find_profile(or_beside, Some(profile), profile).map_err(|_| ConfigError::Option {
                option: "--profile".into(),
                value: format!("{profile:?}"),
                allowed: format!(
                    "must be a profile name in {} or {} (shipped: {}) or the path of a .toml file",
                    profiles_dir(system_file).display(),
                    profiles_dir(or_beside).display(),
                    SHIPPED_PROFILES.join(", ")
                ),
            })?,
        };
        let profile_cfg: ProfileConfig = read_toml(&profile_file)?;
        Self::assemble(system_file, system, profile_file, profile_cfg, profile.to_string())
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
        let profile: ProfileConfig = parse_toml(profile_file, profile_text)?;
        let chosen = system.profile.clone();
        Self::assemble(system_file, system, profile_file.to_path_buf(), profile, chosen)
    }

    fn assemble(
        system_file: &Path,
        system: SystemFile,
        profile_file: PathBuf,
        profile: ProfileConfig,
        chosen: String,
    ) -> Result<Self, ConfigError> {
        validate::profile(&profile_file, &profile, &system)?;
        let profile_name = profile_file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or(chosen);
        Ok(Self { system, profile, profile_name, system_file: system_file.to_path_buf(), profile_file })
    }

    /// Loads the standard config (see [`default_config_path`]).
    pub fn load_default() -> Result<Self, ConfigError> {
        Self::load(&default_config_path())
    }

    /// Path of the simulated world named by the system file.
    pub fn world_file(&self) -> PathBuf {
        relative_to(&self.system_file, &self.system.world)
    }

    pub fn load_world(&self) -> Result<WorldConfig, ConfigError> {
        load_world(&self.world_file()).map_err(|e| match e {
            ConfigError::Unreadable { file, reason } => ConfigError::Unreadable {
                reason: format!("{reason} (the file named by `world` in {})", self.system_file.display()),
                file,
            },
            other => other,
        })
    }

    /// Control period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.system.control_loop.rate_hz).round() as u64
    }
}

/// Loads and validates a world file.
pub fn load_world(path: &Path) -> Result<WorldConfig, ConfigError> {
    let world: WorldConfig = read_toml(path)?;
    validate::world(path, &world)?;
    Ok(world)
}

/// Where the standard configuration lives: `$QUADPIPE_CONFIG`, else `config/default.toml` in
/// the working directory, else the one in the source tree this binary was built from.
pub fn default_config_path() -> PathBuf {
    if let Some(p) = std::env::var_os("QUADPIPE_CONFIG") {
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
    let system: SystemFile = parse_toml(system_file, system_text)?;
    validate::system(system_file, &system)?;
    Ok(system)
}

/// The file of profile `chosen`: given on the command line (`given`), or named by the system
/// file `path`, which it is found beside.
fn find_profile(path: &Path, given: Option<&str>, chosen: &str) -> Result<PathBuf, ConfigError> {
    let profile_file = match given {
        // A path on the command line is the working directory's, as any other there.
        Some(name) if name.ends_with(".toml") => PathBuf::from(name),
        _ => profile_path(path, chosen),
    };
    if profile_file.exists() {
        return Ok(profile_file);
    }
    let allowed = format!(
        "must be a profile name in {} (shipped: {}) or the path of a .toml file; {} does not exist",
        profiles_dir(path).display(),
        SHIPPED_PROFILES.join(", "),
        profile_file.display()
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

/// Reads and deserialises one TOML file; unknown keys and wrong types are errors.
pub fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError::Unreadable { file: path.to_path_buf(), reason: e.to_string() })?;
    parse_toml(path, &text)
}

/// Deserialises TOML text that came from `path` (used for error messages only).
///
/// Text that is not TOML at all is `Malformed`; TOML that does not fit the schema (a misspelt,
/// missing or extra key, a wrong type or length) is `Unfit`, naming the dotted key.
pub fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, ConfigError> {
    let indented = |e: &dyn std::fmt::Display| e.to_string().trim_end().replace('\n', "\n    ");
    if let Err(e) = text.parse::<toml::Table>() {
        return Err(ConfigError::Malformed { file: path.to_path_buf(), reason: indented(&e) });
    }
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| ConfigError::Unfit {
        file: path.to_path_buf(),
        key: e.path().to_string(),
        reason: in_plain_words(indented(e.inner()).trim_start_matches("TOML parse error ")),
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
        ("expected f64", "expected a number"),
        ("expected f32", "expected a number"),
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
}
