//! A configuration as the texts it was loaded from: what a recording holds, and what control
//! sends on `control/config` while recording, so that a recorder records the configuration
//! control flies rather than one it was given.

use super::Config;
use iceoryx2::prelude::ZeroCopySend;
use std::path::{Path, PathBuf};

/// The texts a configuration was loaded from.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigTexts {
    pub system_file: PathBuf,
    pub system_toml: String,
    pub profile_file: PathBuf,
    pub profile_toml: String,
}

impl ConfigTexts {
    /// Reads the two files `cfg` was loaded from (a file edited since then is caught by
    /// parsing the text back: it must give the same configuration). Their paths are kept
    /// absolute, so that a replay finds what lies beside them from any directory.
    pub fn of(cfg: &Config) -> Result<Self, String> {
        let read = |p: &Path| std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()));
        let absolute = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
        let texts = Self {
            system_file: absolute(&cfg.system_file),
            system_toml: read(&cfg.system_file)?,
            profile_file: absolute(&cfg.profile_file),
            profile_toml: read(&cfg.profile_file)?,
        };
        match texts.config() {
            Ok(again) if again.system == cfg.system && again.profile == cfg.profile => Ok(texts),
            _ => Err(format!(
                "{} or {} changed since the run loaded them; the recording would not replay",
                cfg.system_file.display(),
                cfg.profile_file.display()
            )),
        }
    }

    pub fn config(&self) -> Result<Config, super::ConfigError> {
        Config::from_texts(&self.system_file, &self.system_toml, &self.profile_file, &self.profile_toml)
    }

    /// The four texts in the order a [`ConfigSample`] holds them.
    fn parts(&self) -> [String; 4] {
        [
            self.system_file.display().to_string(),
            self.system_toml.clone(),
            self.profile_file.display().to_string(),
            self.profile_toml.clone(),
        ]
    }
}

/// Bytes of text a [`ConfigSample`] holds: the shipped system file and profile take about a
/// quarter of it.
pub const CONFIG_SAMPLE_BYTES: usize = 32 * 1024;

/// `control/config`: the configuration control's flight core was built from, as its texts
/// (the system file's path and text, then the profile's), one after another in `bytes`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ConfigSample {
    /// When control sent it.
    pub stamp_ns: u64,
    /// Bytes of each text in `bytes`: system file path, system text, profile path, profile text.
    pub lens: [u32; 4],
    pub bytes: [u8; CONFIG_SAMPLE_BYTES],
}

impl Default for ConfigSample {
    fn default() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

impl ConfigSample {
    /// `texts` in a sample, or why they do not fit.
    pub fn of(texts: &ConfigTexts) -> Result<Box<Self>, String> {
        let parts = texts.parts();
        let total: usize = parts.iter().map(String::len).sum();
        if total > CONFIG_SAMPLE_BYTES {
            return Err(format!(
                "the configuration's texts ({} and {}, with their paths) take {total} bytes, more than the \
                 {CONFIG_SAMPLE_BYTES} a control/config sample holds",
                texts.system_file.display(),
                texts.profile_file.display()
            ));
        }
        let mut sample: Box<Self> = Box::default();
        let mut at = 0;
        for (len, part) in sample.lens.iter_mut().zip(&parts) {
            *len = part.len() as u32;
            sample.bytes[at..at + part.len()].copy_from_slice(part.as_bytes());
            at += part.len();
        }
        Ok(sample)
    }

    /// The texts back, or what is wrong with the sample (it came over shared memory: lengths
    /// past the end, or text that is not UTF-8, are reported, not trusted).
    pub fn texts(&self) -> Result<ConfigTexts, String> {
        let mut at = 0usize;
        let mut parts = Vec::with_capacity(4);
        for (i, &len) in self.lens.iter().enumerate() {
            let end = at.checked_add(len as usize).filter(|end| *end <= CONFIG_SAMPLE_BYTES).ok_or_else(|| {
                format!("a control/config sample whose text {i} ends past its {CONFIG_SAMPLE_BYTES} bytes")
            })?;
            let text = std::str::from_utf8(&self.bytes[at..end])
                .map_err(|e| format!("a control/config sample whose text {i} is not UTF-8: {e}"))?;
            parts.push(text.to_string());
            at = end;
        }
        let mut parts = parts.into_iter();
        let mut next = || parts.next().unwrap_or_default();
        Ok(ConfigTexts {
            system_file: PathBuf::from(next()),
            system_toml: next(),
            profile_file: PathBuf::from(next()),
            profile_toml: next(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> ConfigTexts {
        ConfigTexts::of(&Config::load_default().unwrap()).unwrap()
    }

    #[test]
    fn a_sample_gives_back_the_texts_it_was_made_of() {
        let texts = shipped();
        let sample = ConfigSample::of(&texts).unwrap();
        assert_eq!(sample.texts().unwrap(), texts);
        assert_eq!(sample.texts().unwrap().config().unwrap(), Config::load_default().unwrap());
    }

    #[test]
    fn texts_too_long_for_a_sample_are_refused_with_the_sizes() {
        let mut texts = shipped();
        texts.system_toml.push_str(&"#".repeat(CONFIG_SAMPLE_BYTES));
        let said = ConfigSample::of(&texts).unwrap_err();
        assert!(said.contains("more than the 32768 a control/config sample holds"), "{said}");
    }

    #[test]
    fn a_damaged_sample_is_reported_not_trusted() {
        let mut sample = ConfigSample::of(&shipped()).unwrap();
        sample.lens[3] = u32::MAX;
        assert!(sample.texts().unwrap_err().contains("text 3 ends past"));
        let mut sample = ConfigSample::of(&shipped()).unwrap();
        sample.bytes[0] = 0xff;
        assert!(sample.texts().unwrap_err().contains("text 0 is not UTF-8"));
    }
}
