//! Which settings two configurations disagree on, by key: what a replay given another
//! configuration than the recording's, or a recorder given another than control's, names.

use super::Config;
use std::fmt;
use toml::Value;

/// Which of a configuration's two files a setting is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigPart {
    System,
    Profile,
}

impl ConfigPart {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::System => "system",
            Self::Profile => "profile",
        }
    }
}

/// One setting two configurations disagree on. A value is `None` where that configuration has
/// no such key (a table of another kind, such as the profile's ramp).
#[derive(Debug, Clone, PartialEq)]
pub struct SettingDifference {
    pub part: ConfigPart,
    /// Dotted, as in the file: `pid.thrust.kp`.
    pub key: String,
    pub ours: Option<String>,
    pub theirs: Option<String>,
}

impl fmt::Display for SettingDifference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let show = |v: &Option<String>| v.clone().unwrap_or_else(|| "not set".into());
        write!(f, "{} {} {} against {}", self.part.as_str(), self.key, show(&self.ours), show(&self.theirs))
    }
}

/// The settings `ours` and `theirs` disagree on, system file first, each in key order. The
/// profile's description is left out: it changes nothing the core does.
pub fn differences(ours: &Config, theirs: &Config) -> Vec<SettingDifference> {
    let mut found = Vec::new();
    let as_value = |v: Result<Value, toml::ser::Error>| v.unwrap_or(Value::Table(Default::default()));
    for (part, a, b) in [
        (ConfigPart::System, as_value(Value::try_from(&ours.system)), as_value(Value::try_from(&theirs.system))),
        (ConfigPart::Profile, as_value(Value::try_from(&ours.profile)), as_value(Value::try_from(&theirs.profile))),
    ] {
        compare(part, "", Some(&a), Some(&b), &mut found);
    }
    found.retain(|d| !(d.part == ConfigPart::Profile && d.key == "description"));
    found
}

fn compare(part: ConfigPart, key: &str, a: Option<&Value>, b: Option<&Value>, found: &mut Vec<SettingDifference>) {
    match (a, b) {
        (Some(Value::Table(a)), Some(Value::Table(b))) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let child = if key.is_empty() { k.clone() } else { format!("{key}.{k}") };
                compare(part, &child, a.get(k), b.get(k), found);
            }
        }
        (a, b) if a == b => {}
        (a, b) => found.push(SettingDifference {
            part,
            key: key.to_string(),
            ours: a.map(ToString::to_string),
            theirs: b.map(ToString::to_string),
        }),
    }
}

/// The first `shown` of `differences` in one line, each value followed by whose it is
/// (`labels`: ours, theirs), with how many more there are.
pub fn describe_differences(differences: &[SettingDifference], labels: (&str, &str), shown: usize) -> String {
    let show = |v: &Option<String>, label: &str| format!("{} {label}", v.as_deref().unwrap_or("not set"));
    let mut said = differences
        .iter()
        .take(shown)
        .map(|d| format!("{} {}: {}, {}", d.part.as_str(), d.key, show(&d.ours, labels.0), show(&d.theirs, labels.1)))
        .collect::<Vec<_>>()
        .join("; ");
    if differences.len() > shown {
        said.push_str(&format!("; and {} more", differences.len() - shown));
    }
    said
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn shipped(profile: &str) -> Config {
        let system = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
        Config::load_with_profile(&system, Some(profile)).expect("the shipped configuration loads")
    }

    #[test]
    fn a_configuration_differs_from_itself_in_nothing() {
        assert_eq!(differences(&shipped("tuned"), &shipped("tuned")), vec![]);
    }

    #[test]
    fn one_changed_gain_is_named_by_its_key_with_both_values() {
        let ours = shipped("tuned");
        let mut theirs = ours.clone();
        theirs.profile.pid.thrust.kp += 10.0;
        theirs.system.control_loop.cpu += 1;
        let found = differences(&ours, &theirs);
        let keys: Vec<_> = found.iter().map(|d| (d.part, d.key.as_str())).collect();
        assert_eq!(keys, [(ConfigPart::System, "control_loop.cpu"), (ConfigPart::Profile, "pid.thrust.kp")]);
        let kp = &found[1];
        assert_eq!((kp.ours.as_deref(), kp.theirs.as_deref()), (Some("150.0"), Some("160.0")));
        assert_eq!(kp.to_string(), "profile pid.thrust.kp 150.0 against 160.0");
    }

    #[test]
    fn a_ramp_of_another_kind_shows_the_keys_only_one_side_has_and_the_description_is_left_out() {
        let found = differences(&shipped("paper"), &shipped("tuned"));
        let of = |key: &str| found.iter().find(|d| d.key == key);
        assert_eq!(
            of("ramp.kind").map(|d| (d.ours.as_deref(), d.theirs.as_deref())),
            Some((Some("\"paper\""), Some("\"continuous\"")))
        );
        assert_eq!(of("ramp.deadband_m").map(|d| d.theirs.is_none()), Some(true));
        assert_eq!(of("ramp.gain_per_s").map(|d| d.ours.is_none()), Some(true));
        assert!(of("description").is_none());
        assert!(found.iter().all(|d| d.part == ConfigPart::Profile), "the system file is the same: {found:?}");
        let said = describe_differences(&found, ("paper's", "tuned's"), 2);
        assert!(said.starts_with("profile gripper."), "{said}");
        assert!(said.ends_with(&format!("; and {} more", found.len() - 2)), "{said}");
        assert_eq!(said.matches(" tuned's").count(), 2, "{said}");
    }
}
