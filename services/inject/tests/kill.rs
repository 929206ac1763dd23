//! `kill NAME`: finds the service's process on the instance by its command line and
//! SIGKILLs it; `freeze NAME` stops it for a while and lets it go on; a service that is not
//! running is a clear error.

mod common;

use common::*;
use quadpipe_inject::kill::find_service_processes;
use quadpipe_inject::{inject, Fault, InjectError, Injection};
use quadpipe_shared::process::process_state;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

const HELPER_ENV: &str = "QUADPIPE_INJECT_TEST_HELPER";

/// Not a test: the process the kill and freeze tests start (this test binary, renamed
/// `quadpipe-NAME`). It sleeps at most 10 s.
#[test]
#[ignore = "run by kill_fc_sigkills_the_process_of_the_service_on_this_instance and the freeze tests"]
fn helper_sleeper() {
    if std::env::var_os(HELPER_ENV).is_some() {
        std::thread::sleep(Duration::from_secs(10));
    }
}

#[test]
fn a_kill_or_freeze_of_a_service_that_is_not_running_names_what_it_searched() {
    let inst = instance("killnone");
    let stop = AtomicBool::new(false);
    for fault in ["kill servo", "kill control", "freeze rc"] {
        let target = fault.split(' ').nth(1).unwrap();
        let injection = Injection::from_parts(fault, None, None, None, None).expect("valid");
        let err = inject(&inst, &injection, &stop).expect_err("nothing to signal");
        assert!(matches!(err, InjectError::ProcessNotFound { .. }), "{err:?}");
        let msg = err.to_string();
        let needles = [fault.to_string(), format!("quadpipe-{target}"), format!("quadpipe service {target}")];
        for needle in needles.into_iter().chain([format!("--instance {inst}")]) {
            assert!(msg.contains(&needle), "{msg:?} lacks {needle:?}");
        }
        assert_eq!(err.exit_code(), 1);
    }
}

/// Starts the helper as service `name` of `inst` and waits (bounded) until the search finds it.
fn helper_as(name: &str, inst: &str) -> Child {
    let exe = std::env::current_exe().expect("test binary");
    let child = Command::new(exe)
        .arg0(format!("quadpipe-{name}"))
        .args(["--ignored", "--exact", "helper_sleeper", "--", "--instance", inst])
        .env(HELPER_ENV, "1")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn the helper");
    let deadline = Instant::now() + PATIENCE;
    while !find_service_processes(name, inst).expect("search /proc").contains(&child.id()) {
        assert!(Instant::now() < deadline, "the helper never showed up in /proc");
        std::thread::sleep(Duration::from_millis(5));
    }
    child
}

/// Waits (bounded) until `pid` is stopped (state `T`), or, with `stopped` false, is not.
fn wait_for_state(pid: u32, stopped: bool) {
    let deadline = Instant::now() + PATIENCE;
    while (process_state(pid) == Some('T')) != stopped {
        assert!(Instant::now() < deadline, "pid {pid} stopped {}, wanted {stopped}", !stopped);
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn freeze_servo_stops_its_process_for_the_time_asked_then_lets_it_go_on() {
    let inst = instance("freeze");
    let mut child = helper_as("servo", &inst);
    let pid = child.id();
    let injection = Injection::from_parts("freeze servo", None, Some(0.3), None, None).expect("valid");
    let injector = std::thread::spawn(move || run(&inst, &injection));
    wait_for_state(pid, true);
    let report = injector.join().expect("the injector");
    assert_eq!(process_state(pid).map(|s| s != 'T'), Some(true), "alive and going on again");
    assert_eq!(report.frozen_pids, [pid]);
    assert!(report.gone_when_resumed.is_empty() && report.ok(), "{report:?}");
    let held_s = (report.ended_ns - report.started_ns) as f64 / 1e9;
    assert!((0.3..5.0).contains(&held_s), "stopped for {held_s} s");
    let _ = child.kill();
    let _ = child.wait();
}

#[test]
fn a_freeze_ended_early_lets_the_process_go_on_and_one_whose_process_died_says_so() {
    let inst = instance("freezestop");
    let mut child = helper_as("mocap", &inst);
    let pid = child.id();
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let injection = Injection::from_parts("freeze mocap", None, Some(60.0), None, None).expect("valid");
    let (inst2, stop2) = (inst.clone(), std::sync::Arc::clone(&stop));
    let injector = std::thread::spawn(move || inject(&inst2, &injection, &stop2).expect("runs"));
    wait_for_state(pid, true);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let report = injector.join().expect("the injector");
    assert!(report.stopped, "{report:?}");
    assert_eq!(process_state(pid).map(|s| s != 'T'), Some(true), "going on again after the early end");

    let injection = Injection::from_parts("freeze mocap", None, Some(60.0), None, None).expect("valid");
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let stop2 = std::sync::Arc::clone(&stop);
    let injector = std::thread::spawn(move || inject(&inst, &injection, &stop2).expect("runs"));
    wait_for_state(pid, true);
    let _ = child.kill();
    let _ = child.wait();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let report = injector.join().expect("the injector");
    assert_eq!(report.gone_when_resumed, [pid], "{report:?}");
    assert!(report.ok(), "a process gone while frozen is not the injector's problem: {report:?}");
}

#[test]
fn kill_fc_sigkills_the_process_of_the_service_on_this_instance() {
    let inst = instance("killfc");
    let mut child = helper_as("fc", &inst);
    let pid = child.id();
    let deadline = Instant::now() + PATIENCE;
    assert!(find_service_processes("fc", &format!("{inst}x")).expect("search").is_empty(), "other instance");
    assert!(find_service_processes("rc", &inst).expect("search").is_empty(), "other service");

    let report = run(&inst, &Injection::new(Fault::Kill("fc".into())));
    assert_eq!(report.killed_pids, [pid]);
    assert!(report.ok(), "{:?}", report.problems);
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the helper survived the kill");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(status.signal(), Some(libc::SIGKILL), "{status:?}");
}
