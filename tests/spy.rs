//! `quadpipe spy` against a publisher of the test's own: what it counts, the gaps it finds, the
//! topics it leaves alone, that it stops cleanly when its reader goes away, and that an instance
//! with nothing running, or an echoed topic that never appeared, is a failure.

mod common;

use common::{closed_pipe, instance, quadpipe, quadpipe_bin};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::msg::PoseSample;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Seq numbers skipped once the spy is subscribed.
const SKIPPED: u64 = 5;

/// Publishes poses at 200 Hz until `stop` (at most 20 s). Once a send reaches a subscriber,
/// 50 more are sent and then `SKIPPED` sequence numbers are left out. Counts in `sent_seen`
/// the sends that reached a subscriber.
fn publish_poses(inst: &str, stop: &AtomicBool, sent_seen: &AtomicU64) {
    let bus = Bus::open(inst, "spy-test-pub").unwrap();
    let publisher = bus.publisher(&ipc::POSE).unwrap();
    let give_up = Instant::now() + Duration::from_secs(20);
    let mut seq = 0;
    let mut seen = 0u64;
    while !stop.load(Ordering::Acquire) && Instant::now() < give_up {
        seq += 1;
        if seen == 50 {
            seq += SKIPPED;
        }
        let pose = PoseSample { seq, stamp_ns: quadpipe_shared::process::monotonic_ns(), ..PoseSample::default() };
        if ipc::publish(&publisher, &pose).unwrap() > 0 {
            seen += 1;
            sent_seen.store(seen, Ordering::Release);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Runs `body` while [`publish_poses`] publishes on `inst`; returns what `body` returned and how
/// many sends reached a subscriber, counted once the publisher has stopped.
fn with_pose_publisher<R>(inst: &str, body: impl FnOnce() -> R) -> (R, u64) {
    let stop = AtomicBool::new(false);
    let seen = AtomicU64::new(0);
    std::thread::scope(|scope| {
        let publisher = scope.spawn(|| publish_poses(inst, &stop, &seen));
        let result = body();
        stop.store(true, Ordering::Release);
        publisher.join().unwrap();
        (result, seen.load(Ordering::Acquire))
    })
}

/// Runs `body` once [`publish_poses`]'s topic exists on `inst` (so that a spy started then finds
/// it at its first look).
fn once_poses_published<R>(inst: &str, body: impl FnOnce() -> R) -> R {
    let (result, _) = with_pose_publisher(inst, || {
        common::until("the pose topic exists", Duration::from_secs(10), || {
            ipc::services(inst).is_ok_and(|services| !services.is_empty())
        });
        body()
    });
    result
}

/// Removes what the instance left, waiting out other tests' node creations (which hold the lock
/// the removal takes) and the last process's exit.
fn remove_residue(inst: &str) {
    common::until("the instance's residue is removed", Duration::from_secs(10), || {
        ipc::remove_instance_residue(inst) == ipc::ResidueRemoval::Removed
    });
}

#[test]
fn spy_counts_a_topic_finds_its_gaps_and_leaves_absent_topics_alone() {
    let inst = instance("spy");
    // When the spy is gone no later send reaches a subscriber, so `seen` is what reached it.
    let (out, seen) =
        with_pose_publisher(&inst, || quadpipe(&["spy", "--instance", &inst, "--seconds", "2", "--json"]));
    assert!(out.status.success(), "{out:?}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let pose = &v["topics"]["mocap/pose"];
    assert_eq!(pose["open"], true, "{v}");
    assert_eq!(pose["publishers"], 1, "{v}");
    assert_eq!(pose["subscribers"], 0, "the spy's own subscriber is not counted: {v}");
    assert_eq!(pose["gaps"], SKIPPED, "{v}");
    let received = pose["received"].as_u64().unwrap();
    assert!(seen > 150, "the publisher reached the spy only {seen} times in 2 s");
    // Everything sent to the spy was taken (and the one sample of history it found on
    // subscribing), bar the last few sent while it was shutting down.
    let history = ipc::POSE.history as u64;
    assert!(
        received <= seen + history && received + 5 >= seen,
        "received {received} of {seen} (+{history} of history): {v}"
    );
    let rate = pose["rate_hz"].as_f64().unwrap();
    let watched_s = pose["watched_s"].as_f64().unwrap();
    // It stops when its --seconds are up (give or take a loaded machine's late wake-up).
    assert!(watched_s > 0.5 && watched_s <= 2.5, "{v}");
    assert!((rate * watched_s - received as f64).abs() < 1.0, "rate {rate} Hz over {watched_s} s: {v}");
    let age = pose["newest_age_ns"].as_u64().unwrap();
    // Stamped on the spy's clock, and recent: the publisher ran until the spy ended.
    assert!(age < 1_000_000_000, "newest pose {age} ns old: {v}");
    for absent in ["rc/input", "control/pwm", "sim/truth"] {
        assert_eq!(v["topics"][absent]["open"], false, "{absent} was created or opened: {v}");
    }
    let services = ipc::services(&inst).unwrap();
    assert!(services.is_empty(), "spy left services behind: {services:?}");
    remove_residue(&inst);
    let residue = ipc::residual_files(&inst);
    assert!(residue.is_empty(), "files left: {residue:?}");
}

#[test]
fn spy_echoes_one_topic_and_stops_cleanly_when_its_reader_goes_away() {
    let inst = instance("spyecho");
    let ((echoed, status), _) = with_pose_publisher(&inst, || {
        let mut spy = Command::new(quadpipe_bin())
            .args(["spy", "--instance", &inst, "--echo", "mocap/pose", "--seconds", "20"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(spy.stdout.take().unwrap()).lines();
        let mut echoed = Vec::new();
        while echoed.len() < 3 {
            match lines.next() {
                Some(Ok(line)) if line.starts_with("mocap/pose ") => echoed.push(line),
                Some(Ok(_)) => {}
                other => panic!("spy's output ended after {echoed:?}: {other:?}"),
            }
        }
        drop(lines);
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            if let Some(status) = spy.try_wait().unwrap() {
                break (echoed, status);
            }
            if Instant::now() > deadline {
                let _ = spy.kill();
                panic!("spy kept running after its reader went away");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    assert!(echoed.iter().all(|l| l.contains("PoseSample {") && l.contains("seq: ")), "{echoed:?}");
    assert!(status.success(), "{status:?}");
    remove_residue(&inst);
}

#[test]
fn spy_of_an_instance_with_nothing_running_fails_naming_it() {
    let inst = instance("spynone");
    for format in [&[][..], &["--json"]] {
        let out = quadpipe(&[&["spy", "--instance", &inst, "--seconds", "0.3"][..], format].concat());
        assert_eq!(out.status.code(), Some(1), "{format:?}: {out:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("no topic of instance {inst:?} appeared")), "{format:?}: {err}");
        if !format.is_empty() {
            // What it found is still reported.
            let v: Value = serde_json::from_slice(&out.stdout).unwrap();
            assert!(v["topics"].as_object().unwrap().values().all(|t| t["open"] == false), "{v}");
        }
    }
    remove_residue(&inst);
}

#[test]
fn spy_with_its_stderr_gone_ends_with_its_own_exit_code() {
    let inst = instance("spygone");
    let status = once_poses_published(&inst, || {
        Command::new(quadpipe_bin())
            .args(["spy", "--instance", &inst, "--seconds", "0.3"])
            .stdout(Stdio::null())
            .stderr(closed_pipe())
            .status()
            .unwrap()
    });
    assert_eq!(status.code(), Some(0), "{status:?}");
    remove_residue(&inst);
}

#[test]
fn spy_asked_to_echo_a_topic_that_never_appeared_fails_naming_it() {
    let inst = instance("spyabsent");
    let out = once_poses_published(&inst, || {
        quadpipe(&["spy", "--instance", &inst, "--echo", "control/pwm", "--seconds", "0.3"])
    });
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--echo control/pwm: the topic did not appear"), "{err}");
    let echoed = once_poses_published(&inst, || {
        quadpipe(&["spy", "--instance", &inst, "--echo", "mocap/pose", "--seconds", "0.3"])
    });
    assert_eq!(echoed.status.code(), Some(0), "the topic there: {echoed:?}");
    remove_residue(&inst);
}

#[test]
fn spy_names_the_topics_when_asked_to_echo_an_unknown_one() {
    let out = quadpipe(&["spy", "--echo", "pose", "--seconds", "1"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--echo pose") && err.contains("mocap/pose") && err.contains("sim/fault"), "{err}");
}

#[test]
fn spy_keeps_off_the_control_loops_cpu_of_its_configuration() {
    let dir = common::temp_config_dir("spycpu");
    let system = dir.join("default.toml");
    let text = std::fs::read_to_string(&system).unwrap();
    // Control on the first and on the last CPU this test may use (the spy may use them too).
    let allowed = quadpipe_shared::cpus::cpus_allowed_now();
    let (first, last) = (allowed[0], allowed[allowed.len() - 1]);
    for control_cpu in [first, last] {
        let edited = text.replace("\ncpu = 1\n", &format!("\ncpu = {control_cpu}\n"));
        assert!(edited.contains(&format!("\ncpu = {control_cpu}\n")), "no control_loop.cpu line to edit");
        std::fs::write(&system, edited).unwrap();
        let inst = instance(&format!("spycpu{control_cpu}"));
        let out = once_poses_published(&inst, || {
            quadpipe(&["spy", "--instance", &inst, "--seconds", "0.2", "--json", "--config", &system.to_string_lossy()])
        });
        assert!(out.status.success(), "{out:?}");
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        let cpus: Vec<usize> = serde_json::from_value(v["cpus"].clone()).unwrap();
        assert_eq!(cpus, common::cpus_off(control_cpu), "control's CPU is {control_cpu}: {v}");
        remove_residue(&inst);
    }
    let missing = dir.join("missing.toml");
    let out = quadpipe(&["spy", "--seconds", "0.2", "--config", &missing.to_string_lossy()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.toml"), "{out:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
