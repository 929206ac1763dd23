//! A child's exit: control's death, the simulator's, and a driver brought back as the policy
//! allows, backing off.

use super::{note, Run};
use crate::cli::supervise::describe_status;
use quadpipe_shared::process;
use std::time::{Duration, Instant};

/// One driver's restart after a crash, until it says READY.
pub(super) struct Restarting {
    pub(super) stage: RestartStage,
    /// Attempts for this crash so far, this one included.
    pub(super) attempt: u32,
}

pub(super) enum RestartStage {
    /// Waiting out its back-off (`supervisor.restart_backoff_s`) until `starts_at`.
    BackingOff { starts_at: Instant },
    Starting {
        generation: u32,
        /// When it is given up as hung (then killed, which counts as dying before READY).
        ready_by: Option<Instant>,
    },
}

impl Run<'_> {
    /// A child exited: control starts its grace period, the simulator fails the run, a driver
    /// restarts (or fails the run when it may not). Returns the run's failure, if any.
    pub(super) fn on_exit(
        &mut self,
        name: &str,
        generation: u32,
        (at, at_ns): (Instant, u64),
        control_death: &mut Option<(Instant, u64, String)>,
    ) -> Option<String> {
        if self.children.get(name).map(|c| c.generation) != Some(generation) {
            return None;
        }
        let status = self.children.get_mut(name).and_then(|c| c.reap());
        let mut desc = status.as_ref().map(describe_status).unwrap_or_else(|| "unknown".into());
        if self.stalled_children.remove(name) {
            desc.push_str(", by up for its stall");
            if let Some(exit) = self.children.get_mut(name).and_then(|c| c.exits.last_mut()) {
                exit.clone_from(&desc);
            }
        }
        if self.given_up.contains(name) {
            note(&self.log, &format!("{name} exited at last: {desc}; given up already, it stays ended"));
            return None;
        }
        note(&self.log, &format!("{name} exited: {desc}"));
        match name {
            "control" => {
                *control_death = Some(match &self.control_stall {
                    Some(stall) => (at, stall.last_heard_ns, format!("{}; then {desc}, by up", stall.describe())),
                    None => (at, at_ns, desc),
                });
                self.note_control_dead();
                None
            }
            "sim" => Some(format!("the simulator died ({desc})")),
            _ => {
                use std::os::unix::process::ExitStatusExt;
                let (code, signal) = status.map_or((None, None), |s| (s.code(), s.signal()));
                let policy = self.cfg.supervisor.restart;
                if !policy.restarts(code, signal) {
                    self.restarting.remove(name);
                    let why = if code == Some(i32::from(process::EXIT_CONFIG)) {
                        "exit 2 is a bad argument or configuration, which a restart would not mend".to_string()
                    } else {
                        format!("supervisor.restart = {:?}", policy.name())
                    };
                    let ended = format!("{name} ended ({desc}) and was not restarted: {why}");
                    note(&self.log, &format!("{ended}; the rest fly on without it"));
                    self.not_restarted.push(ended);
                    return None;
                }
                let attempt = match self.restarting.remove(name) {
                    Some(r) => {
                        note(&self.log, &format!("{name} exited before it was ready (see its log)"));
                        r.attempt + 1
                    }
                    None => 1,
                };
                let restarted = self.restart(name, attempt);
                if let Err(e) = &restarted {
                    note(&self.log, e);
                }
                restarted.err()
            }
        }
    }

    /// Starts attempt `attempt` at bringing back a driver that died, as the policy allows;
    /// `fly` sees it through (`note_back`, `kill_hung_restarts`). An attempt that dies or hangs
    /// before READY counts as one more failure and is retried, at most `max_restarts` attempts
    /// per crash (so a driver that hangs each time is not retried for ever).
    fn restart(&mut self, name: &str, attempt: u32) -> Result<(), String> {
        let max = self.cfg.supervisor.max_restarts;
        let window = Duration::from_secs_f64(self.cfg.supervisor.restart_window_s);
        let gave_up = || format!("{name} failed more than {max} times in {window:?}: giving up");
        let child = self.children.get_mut(name).ok_or_else(|| format!("unknown child {name}"))?;
        if attempt > max || !child.may_restart(max, window) {
            return Err(gave_up());
        }
        let restarts = child.restarts.len();
        let delay = self.cfg.supervisor.restart_delay(restarts - 1);
        if delay.is_zero() {
            note(&self.log, &format!("restarting {name} (restart {restarts} within {window:?})"));
            return self.start_again(name, attempt);
        }
        note(
            &self.log,
            &format!(
                "restarting {name} in {:.2} s (restart {restarts} within {window:?}: backing off)",
                delay.as_secs_f64()
            ),
        );
        let stage = RestartStage::BackingOff { starts_at: Instant::now() + delay };
        self.restarting.insert(name.to_string(), Restarting { stage, attempt });
        Ok(())
    }

    /// Starts a driver again, now, as attempt `attempt` at bringing it back.
    fn start_again(&mut self, name: &str, attempt: u32) -> Result<(), String> {
        let child = self.children.get_mut(name).ok_or_else(|| format!("unknown child {name}"))?;
        child.spawn(&self.events.0, &self.log).map_err(|e| format!("cannot restart {name}: {e}"))?;
        let ready_by = Some(Instant::now() + Duration::from_secs_f64(self.cfg.supervisor.ready_timeout_s));
        let stage = RestartStage::Starting { generation: child.generation, ready_by };
        self.restarting.insert(name.to_string(), Restarting { stage, attempt });
        Ok(())
    }

    /// Starts the restarts whose back-off is over. Returns the run's failure, if one cannot be
    /// started.
    pub(super) fn start_backed_off_restarts(&mut self) -> Option<String> {
        let now = Instant::now();
        let due: Vec<(String, u32)> = self
            .restarting
            .iter()
            .filter(|(_, r)| matches!(r.stage, RestartStage::BackingOff { starts_at } if now >= starts_at))
            .map(|(name, r)| (name.clone(), r.attempt))
            .collect();
        for (name, attempt) in due {
            note(&self.log, &format!("starting {name} again"));
            if let Err(e) = self.start_again(&name, attempt) {
                self.restarting.remove(&name);
                note(&self.log, &e);
                return Some(e);
            }
        }
        None
    }

    pub(super) fn note_back(&mut self, name: &str, generation: u32) {
        if self
            .restarting
            .get(name)
            .is_some_and(|r| matches!(r.stage, RestartStage::Starting { generation: g, .. } if g == generation))
        {
            self.restarting.remove(name);
            if let Some(since) = self.flying_since {
                self.back_s.entry(name.to_string()).or_default().push(since.elapsed().as_secs_f64());
            }
            note(&self.log, &format!("{name} is back"));
            if let Some(watchdog) = self.children.get(name).and_then(|c| c.watchdog.as_ref()) {
                watchdog.restart_count();
            }
        }
    }

    /// A restart not ready in time is killed; its exit then counts as dying before READY.
    pub(super) fn kill_hung_restarts(&mut self) {
        let timeout = self.cfg.supervisor.ready_timeout_s;
        let now = Instant::now();
        for (name, r) in &mut self.restarting {
            let RestartStage::Starting { ready_by, .. } = &mut r.stage else { continue };
            if ready_by.is_some_and(|t| now >= t) {
                *ready_by = None;
                note(&self.log, &format!("{name} was not ready within {timeout} s: killing it"));
                if let Some(child) = self.children.get_mut(name) {
                    child.kill();
                }
            }
        }
    }
}
