//! One PID loop producing a stick value in microseconds.
//!
//! The controller works in "effort": positive effort pushes the measured quantity up. The stick
//! is `base + sign·effort`, so an axis whose stick acts the other way round (roll, yaw) uses
//! `sign = −1` and keeps the same gains and anti-windup logic.

use crate::config::PidConfig;
use crate::msg::PidGains;

/// One update's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidInput {
    /// Set point minus measurement.
    pub error: f64,
    /// Value fed forward through `feedforward_us_per_mps` (the desired velocity).
    pub feedforward: f64,
    /// The measured value, for the derivative (derivative on the measurement, not the error).
    pub measurement: f64,
    /// Time since the previous measurement when a new one arrived this cycle; `None` when the
    /// measurement is the same sample as last cycle.
    pub new_measurement_dt: Option<f64>,
    /// Time since the previous update.
    pub dt: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pid {
    cfg: PidConfig,
    sign: f64,
    /// Integral contribution, µs of effort.
    integral: f64,
    last_measurement: Option<f64>,
    /// Rate of change of the measurement at the newest sample, through `derivative_filter_hz`.
    measurement_rate: f64,
    last_error: f64,
    last_output_us: f64,
    /// The part of a gain change's step that the integral did not take, bled off over
    /// [`RETUNE_BLEND_S`] so that the new gains take over as a ramp, not a bump.
    #[serde(default)]
    retune_offset_us: f64,
}

/// Time constant over which a retune's remaining offset fades: slower than the attitude's
/// response, so the change is flown as a ramp.
pub const RETUNE_BLEND_S: f64 = 1.0;

impl Pid {
    pub fn new(cfg: &PidConfig, sign: f64) -> Self {
        Self {
            cfg: *cfg,
            sign: if sign < 0.0 { -1.0 } else { 1.0 },
            integral: 0.0,
            last_measurement: None,
            measurement_rate: 0.0,
            last_error: 0.0,
            last_output_us: cfg.base_us,
            retune_offset_us: 0.0,
        }
    }

    pub fn config(&self) -> &PidConfig {
        &self.cfg
    }

    pub fn gains(&self) -> PidGains {
        PidGains {
            kp: self.cfg.kp,
            ki: self.cfg.ki,
            kd: self.cfg.kd,
            base_us: self.cfg.base_us,
            min_us: self.cfg.min_us,
            max_us: self.cfg.max_us,
        }
    }

    pub fn integral_us(&self) -> f64 {
        self.integral
    }

    pub fn last_output_us(&self) -> f64 {
        self.last_output_us
    }

    /// Forgets the integral and derivative history (on entering AUTO, after a failsafe).
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.last_measurement = None;
        self.measurement_rate = 0.0;
        self.last_error = 0.0;
        self.last_output_us = self.cfg.base_us;
        self.retune_offset_us = 0.0;
    }

    /// Effort limits that keep the stick inside `[min_us, max_us]`.
    fn effort_limits(&self) -> (f64, f64) {
        let lo = self.cfg.min_us - self.cfg.base_us;
        let hi = self.cfg.max_us - self.cfg.base_us;
        if self.sign > 0.0 {
            (lo, hi)
        } else {
            (-hi, -lo)
        }
    }

    /// One update; returns the stick in µs, always inside `[min_us, max_us]`. Non-finite inputs
    /// are treated as zero error so that a bad value can never reach the stick.
    pub fn update(&mut self, input: &PidInput) -> f64 {
        let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
        let error = finite(input.error);
        let dt = finite(input.dt).clamp(0.0, 0.1);
        if let Some(mdt) = input.new_measurement_dt {
            let m = input.measurement;
            if m.is_finite() {
                self.measurement_rate = match self.last_measurement {
                    Some(prev) if mdt.is_finite() && mdt > 1e-6 => self.filtered_rate((m - prev) / mdt, mdt),
                    // Two samples at one instant: no new rate, keep the filter's.
                    Some(_) => self.measurement_rate,
                    None => 0.0,
                };
                self.last_measurement = Some(m);
            }
        }
        self.retune_offset_us *= (-dt / RETUNE_BLEND_S).exp();
        let c = &self.cfg;
        let p = c.kp * error;
        let d = -c.kd * self.measurement_rate;
        let ff = c.feedforward_us_per_mps * finite(input.feedforward);
        let raw = p + self.integral + self.retune_offset_us + d + ff;
        let effort = raw + self.deadband_step(raw);
        let (lo, hi) = self.effort_limits();
        let clamped = super::clamp_within(effort, lo, hi);

        let pushing_further_into_limit = (effort >= hi && error > 0.0) || (effort <= lo && error < 0.0);
        if !pushing_further_into_limit {
            self.integral = super::clamp_within(self.integral + c.ki * error * dt, -c.i_limit_us, c.i_limit_us);
        }
        self.last_error = error;
        self.last_output_us = c.base_us + self.sign * clamped;
        self.last_output_us
    }

    /// The measurement's rate after a first-order low-pass at `derivative_filter_hz` (none at 0),
    /// stepped by the time between samples.
    /// A rate that is not finite (an overflowing difference) is dropped rather than kept in the
    /// filter, where it would stay for good.
    fn filtered_rate(&self, raw: f64, dt: f64) -> f64 {
        let hz = self.cfg.derivative_filter_hz;
        let rate = if hz <= 0.0 {
            raw
        } else {
            let time_constant = 1.0 / (std::f64::consts::TAU * hz);
            self.measurement_rate + dt / (time_constant + dt) * (raw - self.measurement_rate)
        };
        if rate.is_finite() {
            rate
        } else {
            0.0
        }
    }

    /// Steps over the flight controller's stick deadband, blending in over the first 0.5 µs so
    /// that a zero effort stays zero.
    fn deadband_step(&self, effort: f64) -> f64 {
        const BLEND_US: f64 = 0.5;
        self.cfg.deadband_compensation_us * (effort / BLEND_US).clamp(-1.0, 1.0)
    }

    /// Applies new gains and limits without a bump: the change of the proportional and
    /// derivative terms at the last error is taken up by the integral, as far as `i_limit_us`
    /// allows and only while the integral still acts (`ki` > 0; a frozen integral would keep it
    /// as a bias for good), and the rest by an offset that fades over [`RETUNE_BLEND_S`].
    pub fn set_gains(&mut self, kp: f64, ki: f64, kd: f64, min_us: f64, max_us: f64) {
        let dp = (self.cfg.kp - kp) * self.last_error;
        let dd = (kd - self.cfg.kd) * self.measurement_rate;
        self.cfg.kp = kp;
        self.cfg.ki = ki;
        self.cfg.kd = kd;
        self.cfg.min_us = min_us;
        self.cfg.max_us = max_us;
        let step = dp + dd;
        let absorbed = if ki > 0.0 {
            let limit = self.cfg.i_limit_us;
            super::clamp_within(self.integral + step, -limit, limit) - self.integral
        } else {
            0.0
        };
        self.integral += absorbed;
        self.retune_offset_us += step - absorbed;
        if !self.retune_offset_us.is_finite() {
            self.retune_offset_us = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> PidConfig {
        PidConfig {
            kp: 100.0,
            ki: 50.0,
            kd: 0.0,
            derivative_filter_hz: 0.0,
            base_us: 1500.0,
            min_us: 1400.0,
            max_us: 1600.0,
            i_limit_us: 80.0,
            feedforward_us_per_mps: 0.0,
            deadband_compensation_us: 0.0,
        }
    }

    fn input(error: f64) -> PidInput {
        PidInput { error, feedforward: 0.0, measurement: 0.0, new_measurement_dt: None, dt: 0.001 }
    }

    #[test]
    fn output_is_saturated_to_limits() {
        let mut pid = Pid::new(&cfg(), 1.0);
        assert_eq!(pid.update(&input(10.0)), 1600.0);
        assert_eq!(pid.update(&input(-10.0)), 1400.0);
        let mut roll = Pid::new(&cfg(), -1.0);
        assert_eq!(roll.update(&input(10.0)), 1400.0);
    }

    #[test]
    fn no_windup_while_saturated() {
        let mut pid = Pid::new(&cfg(), 1.0);
        for _ in 0..10_000 {
            pid.update(&input(10.0));
        }
        // Saturated the whole time: the integral must not have grown.
        assert_eq!(pid.integral_us(), 0.0);
    }

    #[test]
    fn integral_is_clamped() {
        let mut pid = Pid::new(&cfg(), 1.0);
        for _ in 0..100_000 {
            pid.update(&input(0.1)); // P + I = 10 + 80 us: never saturates
        }
        assert!((pid.integral_us() - 80.0).abs() < 1e-9);
    }

    #[test]
    fn recovers_from_saturation_within_one_cycle_of_the_error_reversing() {
        let mut pid = Pid::new(&cfg(), 1.0);
        for _ in 0..5000 {
            pid.update(&input(10.0));
        }
        let out = pid.update(&input(-0.2));
        assert!(out < 1500.0, "leaves saturation at once, got {out}");
    }

    #[test]
    fn derivative_acts_on_the_measurement_only_when_it_changes() {
        let mut c = cfg();
        c.kd = 10.0;
        c.ki = 0.0;
        let mut pid = Pid::new(&c, 1.0);
        let mut step = |m: f64, new: bool| {
            pid.update(&PidInput {
                error: 0.0,
                feedforward: 0.0,
                measurement: m,
                new_measurement_dt: new.then_some(0.01),
                dt: 0.001,
            })
        };
        assert_eq!(step(0.0, true), 1500.0);
        // measurement rises 0.1 in 10 ms: rate 10/s, D = -100 us
        assert!((step(0.1, true) - 1400.0).abs() < 1e-9);
        // held between samples, and no kick from a set-point change
        assert!((step(0.1, false) - 1400.0).abs() < 1e-9);
    }

    #[test]
    fn the_derivative_filter_passes_a_steady_rate_and_damps_alternating_noise() {
        let mut c = cfg();
        c.kd = 10.0;
        c.ki = 0.0;
        c.min_us = 1000.0;
        c.max_us = 2000.0;
        let run = |filter_hz: f64, measurement: &dyn Fn(usize) -> f64| {
            let mut pid = Pid::new(&PidConfig { derivative_filter_hz: filter_hz, ..c }, 1.0);
            let mut out = Vec::new();
            for k in 0..600 {
                out.push(pid.update(&PidInput {
                    error: 0.0,
                    feedforward: 0.0,
                    measurement: measurement(k),
                    new_measurement_dt: Some(0.01),
                    dt: 0.01,
                }));
            }
            out
        };
        // A measurement rising 1 per second: D = -10 us once the filter has settled (6 s is 75
        // time constants at 2 Hz).
        let ramp = |k: usize| k as f64 * 0.01;
        assert!((run(2.0, &ramp)[599] - 1490.0).abs() < 1e-6);
        // One step of the filter moves a fraction dt / (tau + dt) of the way.
        let tau = 1.0 / (std::f64::consts::TAU * 2.0);
        assert!((run(2.0, &ramp)[1] - (1500.0 - 10.0 * 0.01 / (tau + 0.01))).abs() < 1e-9);
        // Noise of +-1 mm alternating every sample: unfiltered it is a rate of +-0.2/s, D +-2 us.
        let noise = |k: usize| if k % 2 == 0 { 0.001 } else { -0.001 };
        let swing = |out: Vec<f64>| out[500..].iter().map(|u| (u - 1500.0).abs()).fold(0.0, f64::max);
        assert!((swing(run(0.0, &noise)) - 2.0).abs() < 1e-9);
        assert!(swing(run(2.0, &noise)) < 0.2, "filtered swing {}", swing(run(2.0, &noise)));
        // A difference that overflows is dropped, not kept in the filter.
        let huge = |k: usize| {
            if k == 300 {
                f64::MAX
            } else if k == 301 {
                -f64::MAX
            } else {
                0.0
            }
        };
        let out = run(2.0, &huge);
        assert!(out.iter().all(|u| u.is_finite()) && (out[599] - 1500.0).abs() < 1e-6, "{:?}", &out[299..305]);
    }

    #[test]
    fn gain_change_is_bumpless() {
        let mut pid = Pid::new(&cfg(), 1.0);
        for _ in 0..100 {
            pid.update(&input(0.3));
        }
        let before = pid.update(&input(0.3));
        pid.set_gains(150.0, 50.0, 0.0, 1400.0, 1600.0);
        let mut probe = pid;
        let after = probe.update(&PidInput { dt: 0.0, ..input(0.3) });
        assert!((after - before).abs() < 0.5, "before {before} after {after}");
    }

    /// Runs `pid` at a steady `error` for `seconds` of 1 ms updates; returns the last output.
    fn hold(pid: &mut Pid, error: f64, seconds: f64) -> f64 {
        let mut out = pid.last_output_us();
        for _ in 0..(seconds * 1000.0) as usize {
            out = pid.update(&input(error));
        }
        out
    }

    #[test]
    fn a_gain_change_the_integral_cannot_take_is_bumpless_and_then_fades_into_the_new_gains() {
        let kp_after = 150.0;
        // A PD loop (no integral room, as the paper's profile), and an integral that does not act.
        for (ki, i_limit_us) in [(50.0, 0.0), (0.0, 80.0)] {
            let mut pid = Pid::new(&PidConfig { ki, i_limit_us, ..cfg() }, 1.0);
            let before = hold(&mut pid, 0.3, 0.1);
            pid.set_gains(kp_after, ki, 0.0, 1400.0, 1600.0);
            let mut probe = pid;
            let after = probe.update(&PidInput { dt: 0.0, ..input(0.3) });
            assert!((after - before).abs() < 0.5, "ki {ki}: before {before} after {after}");
            let first_ms = pid.update(&input(0.3));
            assert!((first_ms - before).abs() < 0.5, "ki {ki}: a ramp, not a step: {before} then {first_ms}");
            let settled = hold(&mut pid, 0.3, 8.0 * RETUNE_BLEND_S);
            let new_gains_alone = 1500.0 + kp_after * 0.3;
            assert!((settled - new_gains_alone).abs() < 0.1, "ki {ki}: {settled}, no bias left: {new_gains_alone}");
        }
    }

    #[test]
    fn reset_forgets_a_retunes_offset() {
        let mut pid = Pid::new(&PidConfig { i_limit_us: 0.0, ..cfg() }, 1.0);
        hold(&mut pid, 0.3, 0.1);
        pid.set_gains(150.0, 50.0, 0.0, 1400.0, 1600.0);
        pid.reset();
        assert_eq!(pid.update(&PidInput { dt: 0.0, ..input(0.0) }), 1500.0);
    }

    #[test]
    fn nan_error_never_reaches_the_stick() {
        let mut pid = Pid::new(&cfg(), 1.0);
        let out = pid.update(&input(f64::NAN));
        assert_eq!(out, 1500.0);
        assert!(pid.integral_us().is_finite());
    }

    #[test]
    fn deadband_compensation_steps_over_the_deadband() {
        let mut c = cfg();
        c.deadband_compensation_us = 25.0;
        c.ki = 0.0;
        let mut pid = Pid::new(&c, 1.0);
        assert_eq!(pid.update(&input(0.0)), 1500.0);
        assert!((pid.update(&input(0.1)) - 1535.0).abs() < 1e-9);
        assert!((pid.update(&input(-0.1)) - 1465.0).abs() < 1e-9);
    }
}
