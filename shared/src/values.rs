//! What a command-line value may be, checked as it is parsed, for `quadpipe` and for every
//! service binary: one parser per kind of value, each refusing a value with the flag, the value
//! and what is allowed (`--duration 1e30: must be a number of seconds, more than 0 and at most
//! 86400 (leave it out to run until Ctrl-C or SIGTERM)`), which clap prints before exiting 2
//! (SPEC §8: bad arguments, nothing starts). And output paths, claimed before anything starts.

use clap::builder::TypedValueParser;
use clap::error::ErrorKind;
use std::ffi::OsStr;
use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

/// The longest time any seconds-like flag asks for, a day: a run to last longer leaves its
/// `--duration` out. (The nanosecond clock plus u64 nanoseconds of the value must not wrap.)
pub const MAX_RUN_S: f64 = 86_400.0;

/// What `--duration`'s message says of a command that, without it, runs until stopped.
pub const UNTIL_STOPPED: &str = "leave it out to run until Ctrl-C or SIGTERM";

/// A real number in a unit, within bounds: seconds, Hz, …
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Number {
    unit: &'static str,
    min: f64,
    /// Whether `min` itself is allowed (`from 0 to 600`) or only what is above it (`more than 0`).
    min_allowed: bool,
    max: f64,
    /// Said after the range, in brackets: what to do instead.
    hint: Option<&'static str>,
}

impl Number {
    /// More than 0 and at most `max` seconds.
    pub const fn seconds(max: f64) -> Self {
        Self { unit: "seconds", min: 0.0, min_allowed: false, max, hint: None }
    }

    /// A run's length: more than 0 and at most [`MAX_RUN_S`] seconds.
    pub const fn run_seconds() -> Self {
        Self::seconds(MAX_RUN_S)
    }

    /// From 0 to `max` seconds.
    pub const fn seconds_or_zero(max: f64) -> Self {
        Self { unit: "seconds", min: 0.0, min_allowed: true, max, hint: None }
    }

    /// More than 0 and at most `max` Hz.
    pub const fn hz(max: f64) -> Self {
        Self { unit: "Hz", min: 0.0, min_allowed: false, max, hint: None }
    }

    /// From `min` to `max` in `unit`.
    pub const fn from_to(unit: &'static str, min: f64, max: f64) -> Self {
        Self { unit, min, min_allowed: true, max, hint: None }
    }

    /// Any finite number from 0 up, of no unit (a gain).
    pub const fn non_negative() -> Self {
        Self::from_to("", 0.0, f64::INFINITY)
    }

    /// Any finite number in `unit` (a coordinate, an angle).
    pub const fn finite(unit: &'static str) -> Self {
        Self::from_to(unit, f64::NEG_INFINITY, f64::INFINITY)
    }

    /// The same, with `hint` after the range in the message.
    pub const fn hint(self, hint: &'static str) -> Self {
        Self { hint: Some(hint), ..self }
    }

    /// What is allowed, as the message says it after "must be".
    pub fn allowed(&self) -> String {
        let of_unit = if self.unit.is_empty() { String::new() } else { format!(" of {}", self.unit) };
        let (finite, range) = if self.max < f64::INFINITY {
            let range = if self.min_allowed {
                format!(" from {} to {}", self.min, self.max)
            } else {
                format!(", more than {} and at most {}", self.min, self.max)
            };
            ("", range)
        } else if self.min > f64::NEG_INFINITY {
            ("finite ", format!(", {} or more", self.min))
        } else {
            ("finite ", String::new())
        };
        let hint = self.hint.map(|h| format!(" ({h})")).unwrap_or_default();
        format!("a {finite}number{of_unit}{range}{hint}")
    }

    /// `text` as a number within the bounds, or what is allowed.
    pub fn check(&self, text: &str) -> Result<f64, String> {
        let above_min = |v: f64| if self.min_allowed { v >= self.min } else { v > self.min };
        match text.trim().parse::<f64>() {
            Ok(v) if v.is_finite() && above_min(v) && v <= self.max => Ok(v),
            _ => Err(self.allowed()),
        }
    }
}

impl TypedValueParser for Number {
    type Value = f64;

    fn parse_ref(&self, cmd: &clap::Command, arg: Option<&clap::Arg>, value: &OsStr) -> Result<f64, clap::Error> {
        let text = value.to_string_lossy();
        self.check(&text).map_err(|allowed| refused(cmd, arg, &text, &allowed))
    }
}

/// A whole number from `min` to `max`, as `T` (`u64`, `u32`, `usize`, …).
#[derive(Debug)]
pub struct Whole<T> {
    min: u64,
    max: u64,
    hint: Option<&'static str>,
    of: std::marker::PhantomData<fn() -> T>,
}

impl<T> Clone for Whole<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for Whole<T> {}

impl<T> Whole<T> {
    /// From `min` to `max` (both allowed); `max` must fit in `T`.
    pub const fn range(min: u64, max: u64) -> Self {
        Self { min, max, hint: None, of: std::marker::PhantomData }
    }

    /// The same, with `hint` after the range in the message.
    pub const fn hint(self, hint: &'static str) -> Self {
        Self { hint: Some(hint), ..self }
    }

    /// What is allowed, as the message says it after "must be".
    pub fn allowed(&self) -> String {
        let hint = self.hint.map(|h| format!(" ({h})")).unwrap_or_default();
        format!("a whole number from {} to {}{hint}", self.min, self.max)
    }
}

impl<T: TryFrom<u64>> Whole<T> {
    /// `text` as a whole number within the bounds, or what is allowed.
    pub fn check(&self, text: &str) -> Result<T, String> {
        match text.trim().parse::<u64>() {
            Ok(v) if (self.min..=self.max).contains(&v) => T::try_from(v).map_err(|_| self.allowed()),
            _ => Err(self.allowed()),
        }
    }
}

/// Any `u64`: a seed.
pub const fn seed() -> Whole<u64> {
    Whole::range(0, u64::MAX)
}

/// What a socket address must look like, for messages.
pub const SOCKET_ADDRESS_FORM: &str = "an IP address and port, like \"127.0.0.1:1511\"";

/// Parses a socket address, saying what one must look like when `text` is not one (also a
/// clap value parser).
pub fn socket_address(text: &str) -> Result<std::net::SocketAddr, String> {
    text.parse().map_err(|_| format!("{text:?}: not {SOCKET_ADDRESS_FORM}"))
}

/// Parses the address datagrams are to come from (the NatNet server's): one a sender can have,
/// so neither port 0 nor an unspecified IP such as 0.0.0.0, from which no datagram ever comes.
pub fn source_address(text: &str) -> Result<std::net::SocketAddr, String> {
    let address = socket_address(text)?;
    match not_a_source(&address) {
        Some(why) => Err(format!("{text:?}: {why}")),
        None => Ok(address),
    }
}

/// Why no datagram can come from `address`, if none can.
pub fn not_a_source(address: &std::net::SocketAddr) -> Option<String> {
    let never = if address.port() == 0 {
        "port 0"
    } else if address.ip().is_unspecified() {
        "an unspecified address"
    } else {
        return None;
    };
    Some(format!("no datagram comes from {never}: give the sender's own address and port, like \"127.0.0.1:1510\""))
}

/// Worker threads, 0 for one per core.
pub const fn threads() -> Whole<usize> {
    Whole::range(0, 1024).hint("0: one per core")
}

impl<T: TryFrom<u64> + Clone + Send + Sync + 'static> TypedValueParser for Whole<T> {
    type Value = T;

    fn parse_ref(&self, cmd: &clap::Command, arg: Option<&clap::Arg>, value: &OsStr) -> Result<T, clap::Error> {
        let text = value.to_string_lossy();
        self.check(&text).map_err(|allowed| refused(cmd, arg, &text, &allowed))
    }
}

/// The flag as typed (`--duration`), or a positional value's name (`FILE`).
fn flag_name(arg: Option<&clap::Arg>) -> String {
    match arg {
        Some(a) => match a.get_long() {
            Some(long) => format!("--{long}"),
            None => {
                a.get_value_names().and_then(|n| n.first()).map_or_else(|| a.get_id().to_string(), |n| n.to_string())
            }
        },
        None => "the value".into(),
    }
}

/// `--flag value: must be <allowed>`, as clap prints it (`error: …`, then where `--help` is).
fn refused(cmd: &clap::Command, arg: Option<&clap::Arg>, text: &str, allowed: &str) -> clap::Error {
    let message = format!("{} {text}: must be {allowed}\n", flag_name(arg));
    clap::Error::raw(ErrorKind::ValueValidation, message).with_cmd(cmd)
}

/// An output file created before anything starts, so that a path that cannot be written is a
/// bad argument (exit 2) rather than a failure once the run is under way; removed again when
/// dropped before [`keep`](Self::keep), unless it was there before.
#[derive(Debug)]
pub struct Claimed {
    file: Option<File>,
    path: PathBuf,
    /// Created by the claim (removed with it), not one that was there.
    created: bool,
}

impl Claimed {
    /// Creates `path` for `flag`; one already there is refused (a recording is never written over).
    pub fn new_file(flag: &str, path: &Path) -> Result<Self, String> {
        Self::open(flag, path, OpenOptions::new().write(true).create_new(true), true)
    }

    /// Opens `path` for `flag` for writing, creating it if need be, without truncating it
    /// (whoever writes it later does).
    pub fn file(flag: &str, path: &Path) -> Result<Self, String> {
        let created = !path.exists();
        Self::open(flag, path, OpenOptions::new().write(true).create(true).truncate(false), created)
    }

    fn open(flag: &str, path: &Path, options: &OpenOptions, created: bool) -> Result<Self, String> {
        directory_of(flag, path)?;
        match options.open(path) {
            Ok(file) => Ok(Self { file: Some(file), path: path.to_path_buf(), created }),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Err(format!(
                "{flag} {}: already exists; a recording is never written over (remove it, or name another)",
                path.display()
            )),
            Err(e) => Err(format!("{flag} {}: cannot create it: {e}", path.display())),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file, to be written: no longer removed on drop.
    pub fn keep(mut self) -> (File, PathBuf) {
        let file = self.file.take().expect("a claimed file is kept once");
        (file, std::mem::take(&mut self.path))
    }
}

impl Drop for Claimed {
    fn drop(&mut self) {
        if self.file.take().is_some() && self.created {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// `path`'s directory exists (a path with none is in the working directory).
fn directory_of(flag: &str, path: &Path) -> Result<(), String> {
    match path.parent().filter(|d| !d.as_os_str().is_empty() && !d.is_dir()) {
        Some(dir) => Err(format!("{flag} {}: directory {} does not exist", path.display(), dir.display())),
        None => Ok(()),
    }
}

/// Whether `path`, written later by way of `probe` beside it (a temporary file renamed onto
/// it), can be: `probe` is created and removed at once.
pub fn creatable(flag: &str, path: &Path, probe: &Path) -> Result<(), String> {
    directory_of(flag, path)?;
    match OpenOptions::new().write(true).create_new(true).open(probe) {
        Ok(_) => std::fs::remove_file(probe)
            .map_err(|e| format!("{flag} {}: cannot remove {}: {e}", path.display(), probe.display())),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(format!("{flag} {}: cannot create it: {e}", path.display())),
    }
}

/// A directory for `flag`, created (with its parents) before anything starts.
pub fn create_dir(flag: &str, dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{flag} {}: cannot create it: {e}", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Cli {
        #[arg(long, value_parser = Number::run_seconds().hint(UNTIL_STOPPED))]
        duration: Option<f64>,
        #[arg(long = "for", value_parser = Number::seconds_or_zero(600.0))]
        for_s: Option<f64>,
        #[arg(long, value_parser = Number::hz(100_000.0))]
        rate: Option<f64>,
        #[arg(long, default_value_t = 1, value_parser = seed())]
        seed: u64,
        #[arg(long, value_parser = threads())]
        threads: Option<usize>,
        #[arg(long, default_value_t = 1, value_parser = Whole::<u32>::range(1, 100_000))]
        trials: u32,
    }

    fn parse(args: &[&str]) -> Result<Cli, String> {
        let argv = std::iter::once("t").chain(args.iter().copied());
        let cmd = <Cli as clap::CommandFactory>::command();
        let cmd = cmd.mut_args(|a| if a.get_action().takes_values() { a.allow_negative_numbers(true) } else { a });
        cmd.try_get_matches_from(argv)
            .and_then(|m| <Cli as clap::FromArgMatches>::from_arg_matches(&m))
            .map_err(|e| e.to_string())
    }

    #[test]
    fn a_huge_duration_is_refused_with_the_range_not_wrapped_into_none() {
        for huge in ["1e12", "1e30", "1e300", "inf", "86400.001"] {
            let err = parse(&["--duration", huge]).unwrap_err();
            let said = format!(
                "--duration {huge}: must be a number of seconds, more than 0 and at most 86400 (leave it out to run \
                 until Ctrl-C or SIGTERM)"
            );
            assert!(err.contains(&said), "{err}");
        }
        assert_eq!(parse(&["--duration", "86400"]).unwrap().duration, Some(86_400.0));
        assert_eq!(parse(&["--duration", "0.25"]).unwrap().duration, Some(0.25));
        // The longest run, added to a monotonic stamp in nanoseconds, never wraps.
        assert!((MAX_RUN_S * 1e9) < (u64::MAX / 2) as f64);
    }

    #[test]
    fn a_duration_that_is_no_positive_number_says_what_is_allowed() {
        for bad in ["abc", "-1", "0", "nan", "", "1s"] {
            let err = parse(&["--duration", bad]).unwrap_err();
            assert!(err.contains(&format!("--duration {bad}: must be a number of seconds, more than 0")), "{err}");
            assert!(!err.contains("invalid float literal"), "{err}");
        }
    }

    #[test]
    fn a_span_from_zero_and_a_rate_say_their_bounds() {
        assert_eq!(parse(&["--for", "0"]).unwrap().for_s, Some(0.0));
        let err = parse(&["--for", "1e9"]).unwrap_err();
        assert!(err.contains("--for 1e9: must be a number of seconds from 0 to 600"), "{err}");
        let err = parse(&["--rate", "abc"]).unwrap_err();
        assert!(err.contains("--rate abc: must be a number of Hz, more than 0 and at most 100000"), "{err}");
        assert_eq!(parse(&["--rate", "120"]).unwrap().rate, Some(120.0));
    }

    #[test]
    fn a_coordinate_is_any_finite_number_and_a_gain_has_no_unit() {
        let metres = Number::finite("metres");
        assert_eq!(metres.check("-0.1"), Ok(-0.1));
        assert_eq!(metres.check("-1e300"), Ok(-1e300));
        for bad in ["abc", "nan", "NaN", "inf", "-inf", "1e309"] {
            assert_eq!(metres.check(bad), Err("a finite number of metres".into()), "{bad}");
        }
        let gain = Number::non_negative();
        assert_eq!(gain.check("0"), Ok(0.0));
        assert_eq!(gain.check("1e9"), Ok(1e9));
        for bad in ["-1", "-0.001", "inf", "nan"] {
            assert_eq!(gain.check(bad), Err("a finite number, 0 or more".into()), "{bad}");
        }
    }

    #[test]
    fn whole_numbers_say_their_range() {
        for bad in ["-1", "abc", "1.5", "18446744073709551616"] {
            let err = parse(&["--seed", bad]).unwrap_err();
            assert!(
                err.contains(&format!("--seed {bad}: must be a whole number from 0 to 18446744073709551615")),
                "{err}"
            );
            assert!(!err.contains("invalid digit"), "{err}");
        }
        assert_eq!(parse(&["--seed", "18446744073709551615"]).unwrap().seed, u64::MAX);
        let err = parse(&["--threads", "-1"]).unwrap_err();
        assert!(err.contains("--threads -1: must be a whole number from 0 to 1024 (0: one per core)"), "{err}");
        assert_eq!(parse(&["--threads", "0"]).unwrap().threads, Some(0));
        let err = parse(&["--trials", "0"]).unwrap_err();
        assert!(err.contains("--trials 0: must be a whole number from 1 to 100000"), "{err}");
        assert_eq!(parse(&[]).unwrap().trials, 1);
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quadpipe-values-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn an_output_file_that_cannot_be_created_is_refused_naming_the_flag_path_and_error() {
        let err = Claimed::new_file("--record", Path::new("/proc/x.mcap")).unwrap_err();
        assert!(err.starts_with("--record /proc/x.mcap: cannot create it: "), "{err}");
        assert!(err.contains("os error"), "the OS's error: {err}");
        let err = Claimed::new_file("--record", Path::new("/nonexistent-dir/f.mcap")).unwrap_err();
        assert_eq!(err, "--record /nonexistent-dir/f.mcap: directory /nonexistent-dir does not exist");
        let err = Claimed::file("--out", Path::new("/proc/x.svg")).unwrap_err();
        assert!(err.starts_with("--out /proc/x.svg: cannot create it: "), "{err}");
    }

    #[test]
    fn a_claimed_file_is_removed_unless_kept_and_one_there_is_never_taken() {
        let dir = scratch("claim");
        let path = dir.join("f.mcap");
        drop(Claimed::new_file("--record", &path).unwrap());
        assert!(!path.exists(), "a claim dropped before the run leaves no file");
        let (_file, kept) = Claimed::new_file("--record", &path).unwrap().keep();
        assert_eq!(kept, path);
        assert!(path.exists());
        let err = Claimed::new_file("--record", &path).unwrap_err();
        assert!(err.contains(&format!("--record {}: already exists", path.display())), "{err}");
        std::fs::write(&path, b"before").unwrap();
        drop(Claimed::file("--out", &path).unwrap());
        assert_eq!(std::fs::read(&path).unwrap(), b"before", "a file that was there stays, untouched");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_directory_or_a_file_beside_one_that_cannot_be_made_is_refused() {
        let err = create_dir("--run-dir", Path::new("/proc/x")).unwrap_err();
        assert!(err.starts_with("--run-dir /proc/x: cannot create it: "), "{err}");
        let dir = scratch("dir");
        create_dir("--run-dir", &dir.join("a/b")).unwrap();
        assert!(dir.join("a/b").is_dir());
        let wanted = dir.join("devices.json");
        creatable("--devices-file", &wanted, &wanted.with_extension("tmp")).unwrap();
        assert!(!wanted.with_extension("tmp").exists(), "the probe is removed");
        let err = creatable("--devices-file", Path::new("/proc/d.json"), Path::new("/proc/d.tmp")).unwrap_err();
        assert!(err.starts_with("--devices-file /proc/d.json: cannot create it: "), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_source_address_must_be_one_a_datagram_can_come_from() {
        assert_eq!(source_address("127.0.0.1:1510"), Ok("127.0.0.1:1510".parse().unwrap()));
        for (text, why) in [
            ("127.0.0.1:0", "port 0"),
            ("0.0.0.0:1510", "an unspecified address"),
            ("[::]:1510", "an unspecified address"),
        ] {
            let err = source_address(text).unwrap_err();
            assert!(err.starts_with(&format!("{text:?}: no datagram comes from {why}: ")), "{err}");
        }
        assert!(source_address("localhost").unwrap_err().contains("not an IP address and port"));
    }
}
