//! Children alive but stalled (control silent on the bus, a driver or the simulator not feeding
//! its watchdog) are killed; one still there after its SIGKILL is given up.

use super::{note, Run, Watch, WATCHED};
use quadpipe_shared::process;
use std::time::{Duration, Instant};

/// Control alive but silent: no telemetry for `silent_s`.
pub(super) struct ControlStall {
    pub(super) silent_s: f64,
    pub(super) process_state: &'static str,
    /// The stamp of its last telemetry (when it was last heard of), else when `up` saw the stall.
    pub(super) last_heard_ns: u64,
}

impl ControlStall {
    pub(super) fn describe(&self) -> String {
        format!("stalled: alive but no telemetry for {:.2} s, its process {}", self.silent_s, self.process_state)
    }
}

impl Run<'_> {
    /// Control is alive but has said nothing for `silent`: stopped, deadlocked or starved. The
    /// flight controller passed the RC through long ago (its PWM watchdog); a control that woke
    /// up again would take the sticks back from the pilot with its state of seconds ago, so it
    /// is killed, and its exit then counts as its death.
    pub(super) fn kill_stalled_control(&mut self, silent: Duration, watch: &mut Watch) {
        let Some(control) = self.children.get_mut("control") else { return };
        // One that has exited meanwhile died of something else (its exit is on its way).
        let Some(pid) = control.child.as_ref().map(|c| c.id()).filter(|_| !control.has_exited()) else { return };
        let stall = ControlStall {
            silent_s: silent.as_secs_f64(),
            process_state: process::describe_process_state(process::process_state(pid)),
            last_heard_ns: watch.telemetry_heard.map_or_else(process::monotonic_ns, |(_, stamp)| stamp),
        };
        note(&self.log, &format!("control {}: killing it, so that it cannot take the sticks back", stall.describe()));
        control.kill();
        if watch.first_passthrough.is_none() {
            watch.first_passthrough = watch.passthrough_since_control;
            if let Some(f) = &watch.first_passthrough {
                let after_ms = (f.stamp_ns as f64 - stall.last_heard_ns as f64) / 1e6;
                note(
                    &self.log,
                    &format!(
                        "the flight controller had switched to RC passthrough {after_ms:.1} ms after control's last \
                         telemetry (PWM {:.1} ms old)",
                        f.pwm_age_ns as f64 / 1e6
                    ),
                );
            }
        }
        self.control_stall = Some(stall);
    }

    /// A driver or the simulator alive but not feeding its watchdog for `driver_stall_s`
    /// (stopped, deadlocked, blocked on its device) is killed; its exit then restarts a driver
    /// as the policy allows, and fails the run for the simulator. One being restarted is the
    /// ready timeout's business.
    pub(super) fn kill_stalled_children(&mut self) {
        let stall = Duration::from_secs_f64(self.cfg.supervisor.driver_stall_s);
        let now = process::monotonic_ns();
        for name in WATCHED {
            if self.restarting.contains_key(name)
                || self.stalled_children.contains(name)
                || self.given_up.contains(name)
            {
                continue;
            }
            let Some(c) = self.children.get_mut(name) else { continue };
            let (Some(pid), Some(watchdog)) = (c.child.as_ref().map(|c| c.id()), c.watchdog.as_ref()) else { continue };
            let hungry = watchdog.hungry_for(now);
            // One that has exited meanwhile died of something else (its exit is on its way).
            if hungry < stall || c.has_exited() {
                continue;
            }
            let state = process::describe_process_state(process::process_state(pid));
            note(
                &self.log,
                &format!(
                    "{name} stalled: its loop has not fed its watchdog for {:.2} s, its process {state}: killing it",
                    hungry.as_secs_f64()
                ),
            );
            c.kill();
            self.stalled_children.insert(name.to_string());
            *self.stall_kills.entry(name.to_string()).or_default() += 1;
        }
    }

    /// A child still there `supervisor.stop_timeout_s` after `up` SIGKILLed it is stuck in the
    /// kernel (in uninterruptible sleep on a hung device, or frozen): nothing ends it, and a
    /// second one would fight it for its device and its services. It is given up: control counts
    /// as dead (its grace period begins), a driver is not restarted (the run fails at its end),
    /// the simulator ends the run. Returns the run's failure, if it is one.
    pub(super) fn give_up_on_the_unkillable(
        &mut self,
        control_death: &mut Option<(Instant, u64, String)>,
    ) -> Option<String> {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.stop_timeout_s);
        let stuck: Vec<(String, u32)> = self
            .children
            .iter_mut()
            .filter(|(name, _)| !self.given_up.contains(*name))
            .filter_map(|(name, c)| c.outlived_its_sigkill(timeout).map(|pid| (name.clone(), pid)))
            .collect();
        for (name, pid) in stuck {
            self.given_up.insert(name.clone());
            let state = process::describe_process_state(process::process_state(pid));
            let stuck = format!("not exited {timeout:?} after SIGKILL, its process (pid {pid}) {state}");
            match name.as_str() {
                "control" => {
                    note(&self.log, &format!("control {stuck}: it counts as dead"));
                    if control_death.is_none() {
                        let (last_heard, stall) = match &self.control_stall {
                            Some(s) => (s.last_heard_ns, format!("{}; then killed by up, ", s.describe())),
                            None => (process::monotonic_ns(), "killed by up, ".to_string()),
                        };
                        *control_death = Some((Instant::now(), last_heard, format!("{stall}{stuck}")));
                        self.note_control_dead();
                    }
                }
                "sim" => {
                    let failure = format!("the simulator was killed by up and {stuck}");
                    note(&self.log, &failure);
                    return Some(failure);
                }
                _ => {
                    self.restarting.remove(&name);
                    let ended = format!("{name} {stuck}: it cannot be restarted while it is there");
                    note(&self.log, &format!("{ended}; the rest fly on without it"));
                    self.not_restarted.push(ended);
                }
            }
        }
        None
    }

    pub(super) fn note_control_dead(&self) {
        let grace = Duration::from_secs_f64(self.cfg.supervisor.control_grace_s);
        note(
            &self.log,
            &format!("control is dead: the rest keep running {grace:?} for the flight controller's watchdog"),
        );
    }
}
