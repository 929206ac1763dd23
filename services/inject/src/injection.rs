//! One scheduled injection: which fault, when, for how long, how fast.

use crate::error::InjectError;
use crate::fault::{Fault, PROCESS_TARGETS};
use quadpipe_shared::config::FailsafeConfig;
use quadpipe_shared::msg::SERVO_COUNT;
use quadpipe_shared::Config;

/// Longest delay before an injection starts, seconds.
pub const MAX_AFTER_S: f64 = 3600.0;
/// Longest injection, seconds.
pub const MAX_FOR_S: f64 = 600.0;
/// Highest publishing rate, Hz.
pub const MAX_RATE_HZ: f64 = 100_000.0;
/// Servo index `servo-unplug` and `servo-error` act on when no parameter is given.
pub const DEFAULT_SERVO_PARAM: u32 = 1;

#[derive(Debug, Clone, PartialEq)]
pub struct Injection {
    pub fault: Fault,
    /// Seconds to wait before the first sample, from the start of the run ([`crate::inject`]
    /// opens the ports [`crate::OPEN_AHEAD_NS`] before this, [`crate::Injector::run`] has them open).
    pub after_s: f64,
    /// Seconds the fault lasts (0: a single sample, or a one-shot device command).
    pub for_s: f64,
    /// Publishing rate; `None`: the fault's default ([`Fault::default_rate_hz`]).
    pub rate_hz: Option<f64>,
    /// Servo index for `servo-unplug` / `servo-error`; passed on in other device commands.
    pub param: u32,
    /// The limits of the flight core under test, which `pose-jump` must break; `None`: the
    /// standard config's ([`Config::load_default`]), read when a `pose-jump` runs.
    pub failsafe: Option<FailsafeConfig>,
}

impl Injection {
    /// The fault with its defaults: now, for its default duration, at its default rate.
    pub fn new(fault: Fault) -> Self {
        let for_s = fault.default_for_s();
        Self { fault, after_s: 0.0, for_s, rate_hz: None, param: DEFAULT_SERVO_PARAM, failsafe: None }
    }

    /// [`Injection::failsafe`], or the standard config's.
    pub fn failsafe_limits(&self) -> Result<FailsafeConfig, InjectError> {
        match self.failsafe {
            Some(f) => Ok(f),
            None => Config::load_default().map(|c| c.failsafe).map_err(|e| InjectError::Invalid(e.to_string())),
        }
    }

    /// Builds and validates an injection from its command-line (or schedule-file) parts;
    /// `None` takes the default.
    pub fn from_parts(
        name: &str,
        after_s: Option<f64>,
        for_s: Option<f64>,
        rate_hz: Option<f64>,
        param: Option<u32>,
    ) -> Result<Self, InjectError> {
        let fault = Fault::parse(name).ok_or_else(|| InjectError::Invalid(unknown_fault(name)))?;
        // What the fault would not use is refused rather than passed over unsaid.
        let bad = |m: String| Err(InjectError::Invalid(format!("{fault}: {m}")));
        match (for_s, param) {
            (Some(f), _) if fault.is_one_shot() => {
                return bad(format!("--for (for_s) {f}: this fault happens at once and lasts no time"))
            }
            (_, Some(p)) if !fault.uses_servo() => {
                return bad(format!("--param (param) {p}: only servo-error and servo-unplug take a servo index"))
            }
            _ => {}
        }
        let mut injection = Injection::new(fault);
        if let Some(a) = after_s {
            injection.after_s = a;
        }
        if let Some(f) = for_s {
            injection.for_s = f;
        }
        injection.rate_hz = rate_hz;
        if let Some(p) = param {
            injection.param = p;
        }
        injection.validate()?;
        Ok(injection)
    }

    /// The rate samples go out at (`None` for device faults and kills).
    pub fn rate(&self) -> Option<f64> {
        self.rate_hz.or_else(|| self.fault.default_rate_hz())
    }

    /// Samples a rate fault publishes: one per period over `for_s`, at least one.
    pub fn sample_count(&self) -> u64 {
        let rate = self.rate().unwrap_or(0.0);
        ((self.for_s * rate).round() as u64).max(1)
    }

    /// Each problem names the command-line option and, in brackets, the schedule file's key.
    pub fn validate(&self) -> Result<(), InjectError> {
        let bad = |m: String| Err(InjectError::Invalid(format!("{}: {m}", self.fault)));
        if !(self.after_s.is_finite() && (0.0..=MAX_AFTER_S).contains(&self.after_s)) {
            return bad(format!("--after (after_s) {}: must be from 0 to {MAX_AFTER_S} s", self.after_s));
        }
        if !(self.for_s.is_finite() && (0.0..=MAX_FOR_S).contains(&self.for_s)) {
            return bad(format!("--for (for_s) {}: must be from 0 to {MAX_FOR_S} s", self.for_s));
        }
        if let Some(r) = self.rate_hz {
            if self.fault.default_rate_hz().is_none() {
                return bad(format!("--rate (rate_hz) {r}: this fault is not published at a rate"));
            }
            if !(r.is_finite() && r > 0.0 && r <= MAX_RATE_HZ) {
                return bad(format!("--rate (rate_hz) {r}: must be above 0 and at most {MAX_RATE_HZ} Hz"));
            }
        }
        if self.fault.uses_servo() && self.param as usize >= SERVO_COUNT {
            return bad(format!("--param (param) {}: servo index must be from 0 to {}", self.param, SERVO_COUNT - 1));
        }
        if let Fault::Kill(target) | Fault::Freeze(target) = &self.fault {
            if !PROCESS_TARGETS.contains(&target.as_str()) {
                let verb = if matches!(self.fault, Fault::Kill(_)) { "kill" } else { "freeze" };
                return bad(format!("cannot {verb} {target:?}; one of: {}", PROCESS_TARGETS.join(", ")));
            }
        }
        Ok(())
    }
}

/// Why `name` names no fault: a process fault without its process, or with one it cannot
/// take, says which processes it takes; anything else lists the faults.
fn unknown_fault(name: &str) -> String {
    let targets = PROCESS_TARGETS.join(", ");
    match name.split_whitespace().collect::<Vec<_>>().as_slice() {
        [verb @ ("kill" | "freeze")] => {
            format!("{verb} needs the process as a second word (`{verb} servo`); one of: {targets}")
        }
        [verb @ ("kill" | "freeze"), target] => format!("cannot {verb} {target:?}; one of: {targets}"),
        _ => format!("unknown fault {name:?}; one of: {}", Fault::all_names().join(", ")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadpipe_shared::msg::DeviceFault;

    #[test]
    fn defaults_follow_the_fault() {
        let jump = Injection::new(Fault::PoseJump);
        assert_eq!((jump.for_s, jump.rate(), jump.sample_count()), (0.0, Some(120.0), 1));
        let flood = Injection::new(Fault::PoseFlood);
        assert_eq!((flood.rate(), flood.sample_count()), (Some(10_000.0), 10_000));
        let tune = Injection::new(Fault::TuneBad);
        assert_eq!(tune.sample_count(), 12);
        assert_eq!(Injection::new(Fault::Device(DeviceFault::RcLoss)).rate(), None);
    }

    #[test]
    fn out_of_range_parts_are_refused_with_the_option_named() {
        type Case = (&'static str, Option<f64>, Option<f64>, Option<f64>, Option<u32>, &'static str);
        let cases: [Case; 13] = [
            ("pose-nan", Some(-1.0), None, None, None, "--after"),
            ("pose-nan", None, Some(f64::NAN), None, None, "--for"),
            ("pose-nan", None, Some(601.0), None, None, "--for"),
            ("pose-nan", None, None, Some(0.0), None, "--rate"),
            ("pose-nan", None, None, Some(1e6), None, "--rate"),
            ("rc-loss", None, None, Some(10.0), None, "--rate"),
            ("servo-unplug", None, None, None, Some(4), "--param"),
            ("pose-nope", None, None, None, None, "unknown fault"),
            (
                "kill",
                None,
                None,
                None,
                None,
                "kill needs the process as a second word (`kill servo`); one of: servo, rc",
            ),
            ("freeze init", None, None, None, None, "cannot freeze \"init\"; one of: servo, rc"),
            ("kill servo now", None, None, None, None, "unknown fault"),
            ("kill mocap", None, Some(1.0), None, None, "--for (for_s) 1: this fault happens at once"),
            ("pose-nan", None, None, None, Some(1), "--param (param) 1: only servo-error and servo-unplug"),
        ];
        for (name, after, dur, rate, param, what) in cases {
            match Injection::from_parts(name, after, dur, rate, param) {
                Err(e @ InjectError::Invalid(_)) => {
                    assert!(e.to_string().contains(what), "{name}: {e}");
                    assert_eq!(e.exit_code(), 2);
                }
                other => panic!("{name}: expected a refusal naming {what}, got {other:?}"),
            }
        }
        assert!(Injection::from_parts("kill mocap", None, None, None, None).is_ok());
        let bad_kill = Injection { fault: Fault::Kill("init".into()), ..Injection::new(Fault::PoseNan) };
        assert!(bad_kill.validate().is_err());
    }
}
