//! Starting the children in order, each once the one before is ready, and stopping them.

use super::{note, Run, DRIVERS, WATCHED};
use crate::cli::supervise::{wait_ready, ChildEvent, Supervised};
use serde_json::{json, Value};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

impl Run<'_> {
    fn start(&mut self, name: &str, args: Vec<String>, cpus: Option<Vec<usize>>) -> Result<(), String> {
        let mut child = Supervised::new(name, args, cpus);
        if WATCHED.contains(&name) {
            let every = Duration::from_secs_f64(self.cfg.supervisor.driver_stall_s);
            child.watchdog_every = Some((self.watchdog_prefix.clone(), every));
        }
        child.spawn(&self.events.0, &self.log).map_err(|e| format!("cannot start {name}: {e}"))?;
        let generation = child.generation;
        self.children.insert(name.to_string(), child);
        self.await_ready(name, generation)
    }

    /// Waits for `name`'s READY. The exit of a child started before it fails the start at once,
    /// naming that child (rather than waiting out the ready timeout and blaming `name`).
    fn await_ready(&mut self, name: &str, generation: u32) -> Result<(), String> {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.ready_timeout_s);
        let mut early = Vec::new();
        let children = &self.children;
        let r = wait_ready(&self.events.1, name, generation, timeout, &self.stop, &mut |e| {
            if let ChildEvent::Exited { name: n, generation: g, .. } = &e {
                if n != name && children.get(n).is_some_and(|c| c.generation == *g) {
                    return Some(format!("{n} exited while {name} was starting (see its log)"));
                }
            }
            early.push(e);
            None
        });
        for e in early {
            match e {
                ChildEvent::Summary { .. } => self.handle_bookkeeping(e),
                other => self.backlog.push_back(other),
            }
        }
        r
    }

    pub(super) fn handle_bookkeeping(&mut self, e: ChildEvent) {
        if let ChildEvent::Summary { name, json } = e {
            self.summaries.insert(name, json);
        }
    }

    pub(super) fn start_all(&mut self) -> Result<(), String> {
        let devices_file = self.run_dir.join("devices.json");
        let _ = std::fs::remove_file(&devices_file);
        let cpus = self.non_control_cpus();
        let mut sim_args = self.common_args();
        sim_args.extend([
            "--mission".into(),
            self.mission.name().into(),
            "--seed".into(),
            self.args.seed.to_string(),
            "--devices-file".into(),
            devices_file.display().to_string(),
            "--natnet-source".into(),
            "127.0.0.1:0".into(),
            "--natnet-dest".into(),
            "127.0.0.1:0".into(),
        ]);
        self.start("sim", sim_args, cpus.clone())?;
        let devices: Value = std::fs::read_to_string(&devices_file)
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok())
            .ok_or_else(|| format!("the simulator did not write {}", devices_file.display()))?;
        let get = |k: &str| devices.get(k).and_then(Value::as_str).unwrap_or_default().to_string();
        for driver in DRIVERS {
            let mut a = self.common_args();
            match driver {
                "servo" => a.extend(["--port".into(), get("servo_port")]),
                "rc" => a.extend(["--port".into(), get("rc_port")]),
                "fc" => a.extend(["--port".into(), get("fc_port")]),
                _ => a.extend(["--listen".into(), get("natnet_destination"), "--server".into(), get("natnet_source")]),
            }
            self.start(driver, a, cpus.clone())?;
        }
        let mut control_args = self.common_args();
        control_args.extend(["--run-dir".into(), self.run_dir.display().to_string(), "--quiet".into()]);
        if self.args.no_rt {
            control_args.push("--no-rt".into());
        }
        if let Some(file) = self.record_file.take() {
            let path = file.path().display().to_string();
            self.recorder = Some(crate::cli::record::Recorder::start(&self.instance, file, self.cfg)?);
            note(&self.log, &format!("recording every control cycle to {path}"));
            control_args.push("--record".into());
        }
        // Born on its own core (it pins itself there too), not on the supervisor's.
        let control_cpu = cpus.is_some().then(|| vec![self.cfg.control_loop.cpu]);
        self.start("control", control_args, control_cpu)
    }

    /// Starts one thread per scheduled injection (each opens its own iceoryx2 node shortly
    /// before it is due); their reports come back on the channel, with their place in the schedule.
    pub(super) fn start_injections(
        &self,
        schedule: Vec<quadpipe_inject::Injection>,
        stop: &Arc<std::sync::atomic::AtomicBool>,
    ) -> mpsc::Receiver<(usize, Value)> {
        let (tx, rx) = mpsc::channel();
        for (index, injection) in schedule.into_iter().enumerate() {
            let (tx, stop, instance, log) =
                (tx.clone(), Arc::clone(stop), self.instance.clone(), Arc::clone(&self.log));
            std::thread::spawn(move || {
                let report = match quadpipe_inject::inject(&instance, &injection, &stop) {
                    Ok(r) => {
                        note(&log, &format!("injected {}", r.summary_line()));
                        r.to_json()
                    }
                    Err(e) => {
                        note(&log, &format!("injecting {} failed: {e}", injection.fault.name()));
                        json!({ "fault": injection.fault.name(), "error": e.to_string() })
                    }
                };
                let _ = tx.send((index, report));
            });
        }
        rx
    }

    /// Control first (it writes its summary), then the drivers, then the world.
    pub(super) fn stop_all(&mut self) {
        let timeout = Duration::from_secs_f64(self.cfg.supervisor.stop_timeout_s);
        let order = ["control", "fc", "servo", "rc", "mocap", "sim"];
        for name in order {
            if let Some(child) = self.children.get_mut(name) {
                child.stop(timeout);
                if let Some(why) = &child.left_behind {
                    note(&self.log, &format!("{name} {why}"));
                }
            }
        }
        // Collect the summaries the children printed on their way out.
        while let Ok(e) = self.events.1.recv_timeout(Duration::from_millis(200)) {
            self.handle_bookkeeping(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::cli::supervise::INTERRUPTED;
    use crate::cli::up::{exited, test_run};
    use std::time::{Duration, Instant};

    #[test]
    fn the_exit_of_a_child_started_before_fails_the_start_at_once_naming_it() {
        let mut run = test_run(&["sim", "mocap"]);
        run.events.0.send(exited("sim")).unwrap();
        let began = Instant::now();
        let failed = run.await_ready("mocap", 1).unwrap_err();
        assert_eq!(failed, "sim exited while mocap was starting (see its log)");
        assert!(began.elapsed() < Duration::from_secs(2), "not after the ready timeout: {:?}", began.elapsed());
    }

    #[test]
    fn an_exit_once_a_shutdown_was_requested_interrupts_the_start() {
        for name in ["mocap", "sim"] {
            let mut run = test_run(&["sim", "mocap"]);
            run.events.0.send(exited(name)).unwrap();
            run.stop.store(true, std::sync::atomic::Ordering::Relaxed);
            assert_eq!(run.await_ready("mocap", 1).unwrap_err(), INTERRUPTED, "{name}");
        }
    }
}
