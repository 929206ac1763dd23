use std::fmt;
use std::path::{Path, PathBuf};

/// A configuration problem a person can act on: which file, which key, which value, what is
/// allowed. Every binary exits with code 2 on one of these.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("{}: cannot read: {reason}", file.display())]
    Unreadable { file: PathBuf, reason: String },
    #[error("{}: malformed TOML: {reason}", file.display())]
    Malformed { file: PathBuf, reason: String },
    #[error("{}: key `{key}`: {reason}", file.display())]
    Unfit { file: PathBuf, key: String, reason: String },
    #[error("{}: key `{key}` = {value}: {allowed}", file.display())]
    Invalid { file: PathBuf, key: String, value: String, allowed: String },
    /// A command-line option that selects configuration (`--profile`).
    #[error("{option} {value}: {allowed}")]
    Option { option: String, value: String, allowed: String },
}

impl ConfigError {
    /// Exit code for command-line tools: 2 for bad arguments or configuration.
    pub const EXIT_CODE: u8 = 2;
}

/// Collects range checks for one file, stopping at the first failure.
pub(crate) struct Checker<'a> {
    pub file: &'a Path,
    pub prefix: &'a str,
}

impl Checker<'_> {
    fn key(&self, key: &str) -> String {
        if self.prefix.is_empty() {
            key.to_string()
        } else {
            format!("{}.{}", self.prefix, key)
        }
    }

    pub fn invalid(&self, key: &str, value: impl fmt::Display, allowed: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_path_buf(),
            key: self.key(key),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// `value` must be finite and within `[min, max]`.
    pub fn range(&self, key: &str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
        if value.is_finite() && value >= min && value <= max {
            Ok(())
        } else {
            Err(self.invalid(key, value, format!("must be a number from {min} to {max}")))
        }
    }

    pub fn vec3(&self, key: &str, value: [f64; 3], min: f64, max: f64) -> Result<(), ConfigError> {
        for (i, v) in value.iter().enumerate() {
            if !(v.is_finite() && *v >= min && *v <= max) {
                return Err(self.invalid(
                    key,
                    format!("{value:?}"),
                    format!("element {i} must be a number from {min} to {max}"),
                ));
            }
        }
        Ok(())
    }

    /// `low` must not exceed `high` (two keys that form an interval).
    pub fn ordered(&self, low_key: &str, low: f64, high_key: &str, high: f64) -> Result<(), ConfigError> {
        if low <= high {
            Ok(())
        } else {
            Err(self.invalid(low_key, low, format!("must not exceed `{}` ({high})", self.key(high_key))))
        }
    }

    /// Keys that must each name a different thing (a channel, an id): the first key that repeats
    /// an earlier one's value is named, with the earlier key; `why` says what each needs its own of.
    pub fn distinct(&self, keys: &[(&str, u64)], why: &str) -> Result<(), ConfigError> {
        for (j, (key, value)) in keys.iter().enumerate() {
            if let Some((earlier, _)) = keys[..j].iter().find(|(_, v)| v == value) {
                let allowed = format!("must differ from {} ({value}): {why}", self.key(earlier));
                return Err(self.invalid(key, value, allowed));
            }
        }
        Ok(())
    }

    /// The elements of the list `key` must differ; `names` names each element's use.
    pub fn distinct_elements(&self, key: &str, values: &[u64], names: &[&str], why: &str) -> Result<(), ConfigError> {
        for (j, value) in values.iter().enumerate() {
            if let Some(i) = values[..j].iter().position(|v| v == value) {
                let name = |k: usize| names.get(k).map(|n| format!(" ({n})")).unwrap_or_default();
                let allowed =
                    format!("element {j}{} must differ from element {i}{} ({value}): {why}", name(j), name(i));
                return Err(self.invalid(key, format!("{values:?}"), allowed));
            }
        }
        Ok(())
    }
}
