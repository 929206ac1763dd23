//! `quadpipe up --faults FILE.toml`: a scripted schedule of injections (issue 6).
//!
//! ```toml
//! [[fault]]
//! name = "mocap-dropout"   # any name `quadpipe inject --list` prints
//! after_s = 5.0            # after every service is ready
//! for_s = 0.5              # optional: the fault's default otherwise
//! rate_hz = 120.0          # optional
//! param = 1                # optional: the servo index of servo faults
//! ```

use quadpipe_inject::injection::{MAX_AFTER_S, MAX_FOR_S, MAX_RATE_HZ};
use quadpipe_inject::{InjectError, Injection};
use quadpipe_shared::msg::SERVO_COUNT;
use quadpipe_shared::ConfigError;
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScheduleFile {
    fault: Vec<Entry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    name: String,
    after_s: f64,
    for_s: Option<f64>,
    rate_hz: Option<f64>,
    param: Option<u32>,
}

/// Reads and checks a schedule; an error names the file, the key of the entry that is wrong
/// (`fault[0].after_s`) and its value.
pub fn load(path: &Path) -> Result<Vec<Injection>, ConfigError> {
    let file: ScheduleFile = quadpipe_shared::config::read_toml(path).map_err(with_what_the_key_takes)?;
    file.fault.iter().enumerate().map(|(i, e)| injection(path, i, e)).collect()
}

/// A key of the wrong type, or a missing one, also told what it takes (serde says only the type).
fn with_what_the_key_takes(e: ConfigError) -> ConfigError {
    let ConfigError::Unfit { file, key, reason } = e else { return e };
    let takes = match key.rsplit_once('.').map_or(key.as_str(), |(_, k)| k) {
        "name" => "a fault's name, as `quadpipe inject --list` prints them".to_string(),
        "after_s" => format!("seconds after every service is ready, a number from 0 to {MAX_AFTER_S}"),
        "for_s" => format!("seconds the fault lasts, a number from 0 to {MAX_FOR_S} (optional)"),
        "rate_hz" => format!("samples per second, a number above 0, at most {MAX_RATE_HZ} (optional)"),
        "param" => format!("the servo of servo-error and servo-unplug, from 0 to {} (optional)", SERVO_COUNT - 1),
        _ => return ConfigError::Unfit { file, key, reason },
    };
    ConfigError::Unfit { file, key, reason: format!("{reason}\n    must be {takes}") }
}

/// The entry's injection. Its keys are checked in turn, each with those before it and the rest
/// at their defaults, so that the one named is the first that makes the entry wrong.
fn injection(path: &Path, i: usize, e: &Entry) -> Result<Injection, ConfigError> {
    let at = |key: &str, value: String| {
        let key = format!("fault[{i}].{key}");
        move |err: InjectError| ConfigError::Invalid { file: path.to_path_buf(), key, value, allowed: err.to_string() }
    };
    let (name, after) = (e.name.as_str(), Some(e.after_s));
    Injection::from_parts(name, None, None, None, None).map_err(at("name", format!("{name:?}")))?;
    Injection::from_parts(name, after, None, None, None).map_err(at("after_s", e.after_s.to_string()))?;
    Injection::from_parts(name, after, e.for_s, None, None).map_err(at("for_s", given(e.for_s)))?;
    Injection::from_parts(name, after, e.for_s, e.rate_hz, None).map_err(at("rate_hz", given(e.rate_hz)))?;
    Injection::from_parts(name, after, e.for_s, e.rate_hz, e.param).map_err(at("param", given(e.param)))
}

/// An optional key's value as the error shows it (one not given is never the one named).
fn given(value: Option<impl std::fmt::Display>) -> String {
    value.map(|v| v.to_string()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refusal(test: &str, entries: &str) -> (String, ConfigError) {
        let dir = std::env::temp_dir().join(format!("quadpipe-fault-schedule-{test}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a scratch directory");
        let path = dir.join("faults.toml");
        std::fs::write(&path, entries).expect("the schedule is written");
        let err = load(&path).expect_err("the schedule is refused");
        std::fs::remove_dir_all(&dir).expect("the scratch directory goes");
        (path.display().to_string(), err)
    }

    #[test]
    fn a_bad_entry_names_its_file_key_and_value() {
        let cases = [
            ("after", "[[fault]]\nname = \"pose-nan\"\nafter_s = -1\n", "fault[0].after_s", "-1"),
            (
                "for",
                "[[fault]]\nname = \"rc-loss\"\nafter_s = 1\n[[fault]]\nname = \"pose-nan\"\nafter_s = 2\nfor_s = 1e4\n",
                "fault[1].for_s",
                "10000",
            ),
            ("rate", "[[fault]]\nname = \"rc-loss\"\nafter_s = 1\nrate_hz = 50.0\n", "fault[0].rate_hz", "50"),
            ("param", "[[fault]]\nname = \"servo-unplug\"\nafter_s = 1\nparam = 9\n", "fault[0].param", "9"),
            ("name", "[[fault]]\nname = \"pose-nun\"\nafter_s = -1\n", "fault[0].name", "\"pose-nun\""),
        ];
        for (test, entries, key, value) in cases {
            let (file, err) = refusal(test, entries);
            let ConfigError::Invalid { key: named, value: shown, .. } = &err else { panic!("{test}: {err:?}") };
            assert_eq!((named.as_str(), shown.as_str()), (key, value), "{test}: {err}");
            assert!(err.to_string().starts_with(&format!("{file}: key `{key}` = {value}: ")), "{test}: {err}");
        }
    }

    #[test]
    fn a_key_of_the_wrong_type_or_missing_is_told_what_it_takes() {
        let cases = [
            ("type", "[[fault]]\nname = \"pose-nan\"\nafter_s = \"soon\"\n", "fault[0].after_s", "from 0 to 3600"),
            ("missing", "[[fault]]\nname = \"pose-nan\"\n", "fault[0].after_s", "from 0 to 3600"),
            ("servo", "[[fault]]\nname = \"servo-error\"\nafter_s = 1\nparam = -1\n", "fault[0].param", "from 0 to 3"),
        ];
        for (test, entries, key, takes) in cases {
            let (_, err) = refusal(test, entries);
            let said = err.to_string();
            assert!(said.contains(&format!("key `{key}`")) && said.contains(takes), "{test}: {said}");
        }
    }

    #[test]
    fn a_good_schedule_loads() {
        let dir = std::env::temp_dir().join(format!("quadpipe-fault-schedule-good-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a scratch directory");
        let path = dir.join("faults.toml");
        let text = "[[fault]]\nname = \"servo-unplug\"\nafter_s = 1.5\nfor_s = 0.5\nparam = 2\n";
        std::fs::write(&path, text).expect("the schedule is written");
        let loaded = load(&path);
        std::fs::remove_dir_all(&dir).expect("the scratch directory goes");
        let injections = loaded.expect("the schedule loads");
        assert_eq!(injections.len(), 1);
        assert_eq!((injections[0].after_s, injections[0].for_s, injections[0].param), (1.5, 0.5, 2));
    }
}
