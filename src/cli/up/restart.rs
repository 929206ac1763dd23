//! A child's exit: control's death, the simulator's, and a driver brought back as the policy
//! allows, backing off.

use super::{note, Run};
use crate::cli::supervise::{describe_status, ChildEvent};
use quadpipe_shared::process;
use std::time::{Duration, Instant};

/// How long the end of a flight waits for the exit of a child found exited to be queued.
const UNQUEUED_EXIT_WAIT: Duration = Duration::from_millis(250);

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
        /// When it is given up as hung (then killed, which counts as dying before READY); `None`
        /// once it was killed for that, when a READY it sent meanwhile no longer counts.
        ready_by: Option<Instant>,
    },
}

/// Why the flight ends on a child's event.
pub(super) enum EndedBy {
    /// The run failed.
    Failure(String),
    /// A child exited once a shutdown was requested: the shutdown's doing, not judged.
    Stop,
}

impl Run<'_> {
    /// One event of the flight (or one queued when it ended): an exit is judged (`on_exit`),
    /// unless a shutdown was requested meanwhile. The children may get the signal together with
    /// `up` (a systemd stop signals the whole unit, `up` and its children), and a child's exit
    /// then is the stop's: `stop_all` reaps it and records its status.
    pub(super) fn on_event(
        &mut self,
        event: ChildEvent,
        control_death: &mut Option<(Instant, u64, String)>,
    ) -> Option<EndedBy> {
        match event {
            ChildEvent::Exited { .. } if process::stopping(&self.stop) => Some(EndedBy::Stop),
            ChildEvent::Exited { name, generation, at, at_ns } => {
                self.on_exit(&name, generation, (at, at_ns), control_death).map(EndedBy::Failure)
            }
            ChildEvent::Ready { name, generation } => {
                self.note_back(&name, generation);
                None
            }
            e => {
                self.handle_bookkeeping(e);
                None
            }
        }
    }

    /// Once the flight is over (`--duration`), before `stop_all` signals anyone: the events
    /// already queued, in order. Their exits came before the stop began (a crash of control or
    /// the simulator in the flight's last milliseconds), and are judged as during the flight,
    /// except that a driver is not started again only to be stopped: its restart stays due,
    /// which fails the run (`fail_pending_restarts`). Returns the run's failure, if any.
    ///
    /// A child found exited whose exit is not queued yet (it ended in the last moment, and its
    /// stdout's reader has not seen the pipe close) is waited for, up to `UNQUEUED_EXIT_WAIT`,
    /// and then judged as exited there and then (a process it started may hold the pipe open).
    pub(super) fn judge_queued_events(&mut self, control_death: &mut Option<(Instant, u64, String)>) -> Option<String> {
        self.ending = true;
        let give_up_at = Instant::now() + UNQUEUED_EXIT_WAIT;
        loop {
            let event = match self.backlog.pop_front().or_else(|| self.events.1.try_recv().ok()) {
                Some(event) => event,
                None => {
                    let unqueued = self.exited_unjudged();
                    if unqueued.is_empty() {
                        return None;
                    }
                    let left = give_up_at.saturating_duration_since(Instant::now());
                    match self.events.1.recv_timeout(left) {
                        Ok(event) => event,
                        Err(_) => {
                            let (name, generation) = unqueued[0].clone();
                            note(
                                &self.log,
                                &format!(
                                    "{name} has exited, and its output did not close within {UNQUEUED_EXIT_WAIT:?}"
                                ),
                            );
                            let (at, at_ns) = (Instant::now(), process::monotonic_ns());
                            ChildEvent::Exited { name, generation, at, at_ns }
                        }
                    }
                }
            };
            match self.on_event(event, control_death) {
                Some(EndedBy::Failure(failure)) => return Some(failure),
                Some(EndedBy::Stop) => return None,
                None => {}
            }
        }
    }

    /// Children whose process has exited but has not been reaped (its exit not judged yet),
    /// with the generation that exited.
    fn exited_unjudged(&self) -> Vec<(String, u32)> {
        self.children
            .iter()
            .filter(|(_, c)| c.child.is_some() && c.has_exited())
            .map(|(name, c)| (name.clone(), c.generation))
            .collect()
    }

    /// At the end: a driver whose restart had not started yet (its back-off not over, or due
    /// as the run ended) is a driver left ended, which fails the run, naming it. One started
    /// again but not ready yet is only logged.
    pub(super) fn fail_pending_restarts(&mut self) {
        for (name, r) in &self.restarting {
            note(&self.log, &format!("stopping while {name} was still restarting"));
            if matches!(r.stage, RestartStage::BackingOff { .. }) {
                let exit = self.children.get(name).and_then(|c| c.exits.last()).map_or("unknown", String::as_str);
                let ended = format!("{name} ended ({exit}) and its restart had not started when the run ended");
                note(&self.log, &ended);
                self.not_restarted.push(ended);
            }
        }
    }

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
        let child = self.children.get_mut(name).ok_or_else(|| format!("unknown child {name}"))?;
        if attempt > max {
            let tries = attempt - 1;
            return Err(format!(
                "{name} failed more than {max} times in a row: it crashed, and each of the {tries} restarts since died \
                 or hung before it was ready: giving up"
            ));
        }
        if !child.may_restart(max, window) {
            return Err(format!("{name} failed more than {max} times in {window:?}: giving up"));
        }
        let restarts = child.restarts.len();
        let delay = self.cfg.supervisor.restart_delay(restarts - 1);
        if self.ending {
            note(&self.log, &format!("{name} is not restarted: the run is ending"));
            let stage = RestartStage::BackingOff { starts_at: Instant::now() + delay };
            self.restarting.insert(name.to_string(), Restarting { stage, attempt });
            return Ok(());
        }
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
        // Not one killed for its ready timeout, whose READY came too late (its exit is on its
        // way, and counts as one more failure of this crash).
        if self.restarting.get(name).is_some_and(
            |r| matches!(r.stage, RestartStage::Starting { generation: g, ready_by: Some(_) } if g == generation),
        ) {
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

#[cfg(test)]
mod tests {
    use super::{EndedBy, RestartStage, Restarting};
    use crate::cli::supervise::ChildEvent;
    use crate::cli::up::{exited, test_run};
    use std::sync::atomic::Ordering;
    use std::time::{Duration, Instant};

    fn backing_off(attempt: u32) -> Restarting {
        Restarting { stage: RestartStage::BackingOff { starts_at: Instant::now() + Duration::from_secs(1) }, attempt }
    }

    #[test]
    fn an_exit_once_a_shutdown_was_requested_is_the_stops_and_not_judged() {
        let mut run = test_run(&["sim", "control", "mocap"]);
        run.stop.store(true, Ordering::Relaxed);
        let mut control_death = None;
        for name in ["mocap", "control", "sim"] {
            assert!(matches!(run.on_event(exited(name), &mut control_death), Some(EndedBy::Stop)), "{name}");
        }
        assert!(control_death.is_none(), "control's exit is not its death");
        assert!(run.not_restarted.is_empty() && run.restarting.is_empty(), "{:?}", run.not_restarted);
        // Not reaped: `stop_all` does that, and records how each ended.
        assert!(run.children.values().all(|c| c.exits.is_empty()));
    }

    #[test]
    fn exits_queued_when_the_flight_ends_are_judged_before_the_stop() {
        let mut run = test_run(&["sim", "control", "mocap"]);
        run.events.0.send(ChildEvent::Summary { name: "mocap".into(), json: serde_json::json!({}) }).unwrap();
        run.events.0.send(exited("sim")).unwrap();
        let failure = run.judge_queued_events(&mut None);
        assert!(failure.as_deref().is_some_and(|f| f.starts_with("the simulator died")), "{failure:?}");
        assert!(run.summaries.contains_key("mocap"), "the events before it were handled in order");

        let mut run = test_run(&["sim", "control", "mocap"]);
        run.backlog.push_back(exited("control"));
        let mut control_death = None;
        assert_eq!(run.judge_queued_events(&mut control_death), None);
        assert!(control_death.is_some(), "control's exit counts as its death (which fails the run)");

        // A driver is not started again only to be stopped: its restart stays due.
        let mut run = test_run(&["mocap"]);
        run.events.0.send(exited("mocap")).unwrap();
        assert_eq!(run.judge_queued_events(&mut None), None);
        assert_eq!(run.children["mocap"].generation, 1, "not started again");
        assert!(matches!(run.restarting["mocap"].stage, RestartStage::BackingOff { .. }));
        run.fail_pending_restarts();
        assert!(run.not_restarted.first().is_some_and(|f| f.starts_with("mocap ended (unknown)")));

        // Once a shutdown was requested, exits are the stop's.
        let mut run = test_run(&["sim"]);
        run.events.0.send(exited("sim")).unwrap();
        run.stop.store(true, Ordering::Relaxed);
        assert_eq!(run.judge_queued_events(&mut None), None);
    }

    #[test]
    fn an_exit_in_the_flights_last_moment_not_queued_yet_is_still_judged() {
        let spawn = |script: &str| std::process::Command::new("sh").args(["-c", script]).spawn().expect("sh starts");
        let mut run = test_run(&["sim", "mocap"]);
        run.children.get_mut("sim").unwrap().child = Some(spawn("exit 3"));
        run.children.get_mut("mocap").unwrap().child = Some(spawn("sleep 30"));
        let deadline = Instant::now() + Duration::from_secs(10);
        while !run.children["sim"].has_exited() {
            assert!(Instant::now() < deadline, "sh -c 'exit 3' did not end");
            std::thread::sleep(Duration::from_millis(1));
        }
        // No reader thread: its exit never comes as an event.
        let failure = run.judge_queued_events(&mut None);
        assert_eq!(failure.as_deref(), Some("the simulator died (exit code 3)"));
        assert!(run.children["sim"].child.is_none(), "reaped");
        assert!(run.children["mocap"].child.is_some(), "one still running is left to the stop");
        run.children.get_mut("mocap").unwrap().kill();
        assert!(run.children.get_mut("mocap").unwrap().reap().is_some());
    }

    #[test]
    fn a_restart_not_started_at_the_end_fails_the_run_naming_it_and_one_under_way_does_not() {
        let mut run = test_run(&["mocap", "rc"]);
        run.children.get_mut("mocap").unwrap().exits.push("exit code 1".into());
        run.restarting.insert("mocap".into(), backing_off(1));
        let ready_by = Some(Instant::now() + Duration::from_secs(60));
        run.restarting
            .insert("rc".into(), Restarting { stage: RestartStage::Starting { generation: 2, ready_by }, attempt: 1 });
        run.fail_pending_restarts();
        assert_eq!(run.not_restarted.len(), 1, "{:?}", run.not_restarted);
        assert!(run.not_restarted[0].starts_with("mocap ended (exit code 1) and its restart had not started"));
    }

    #[test]
    fn a_restart_killed_for_its_ready_timeout_is_not_taken_back_by_a_ready_that_came_too_late() {
        let mut run = test_run(&["mocap", "rc"]);
        run.flying_since = Some(Instant::now());
        let starting = |ready_by| Restarting { stage: RestartStage::Starting { generation: 1, ready_by }, attempt: 3 };
        run.restarting.insert("mocap".into(), starting(Some(Instant::now())));
        run.restarting.insert("rc".into(), starting(Some(Instant::now() + Duration::from_secs(60))));
        run.kill_hung_restarts();
        run.note_back("mocap", 1);
        run.note_back("rc", 1);
        assert!(run.restarting.contains_key("mocap"), "killed for its timeout: not back");
        assert!(!run.back_s.contains_key("mocap"));
        assert!(!run.restarting.contains_key("rc") && run.back_s["rc"].len() == 1, "ready in time: back");
        // Its exit then is one more failure of the same crash, which here uses up the attempts.
        let failure = run.on_exit("mocap", 1, (Instant::now(), 0), &mut None);
        assert!(failure.as_deref().is_some_and(|f| f.contains("failed more than 3 times in a row")), "{failure:?}");
    }

    #[test]
    fn each_restart_cap_says_which_it_was() {
        let mut run = test_run(&["mocap"]);
        let in_a_row = run.restart("mocap", 4).unwrap_err();
        let says = "mocap failed more than 3 times in a row: it crashed, and each of the 3 restarts since died or hung";
        assert!(in_a_row.starts_with(says), "{in_a_row}");
        assert!(!in_a_row.contains("10s"), "{in_a_row}");
        run.children.get_mut("mocap").unwrap().restarts = vec![Instant::now(); 3];
        let in_window = run.restart("mocap", 1).unwrap_err();
        assert_eq!(in_window, "mocap failed more than 3 times in 10s: giving up");
    }
}
