//! Issue 5: live gain tuning against the running control loop.

mod common;

use common::{instance, quadpipe, quadpipe_bin, repo_root};
use serde_json::Value;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn tune_applies_good_gains_and_rejects_bad_ones_with_the_reason() {
    let _one = common::one_up_at_a_time();
    let inst = instance("tune");
    let run_dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("run-{inst}"));
    let up = Command::new(quadpipe_bin())
        .args(["up", "--mission", "hover", "--duration", "8", "--json", "--quiet", "--instance", &inst, "--run-dir"])
        .arg(&run_dir)
        .current_dir(repo_root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !std::fs::read_to_string(run_dir.join("up.log")).is_ok_and(|s| s.contains("all services ready")) {
        assert!(Instant::now() < deadline, "up never became ready");
        std::thread::sleep(Duration::from_millis(20));
    }
    let good = quadpipe(&["tune", "--pid", "pitch", "--kp", "600", "--ki", "200", "--instance", &inst, "--json"]);
    assert!(good.status.success(), "{good:?}");
    let v: Value = serde_json::from_slice(&good.stdout).unwrap();
    assert_eq!(v["applied"], true);
    assert!(v["rejected"].is_null() && v["request_id"].is_u64(), "{v}");
    assert_eq!(v["gains"]["kp"], 600.0);
    assert_eq!(v["gains"]["ki"], 200.0);

    let bad = quadpipe(&["tune", "--pid", "roll", "--kp", "1e9", "--instance", &inst, "--json"]);
    assert_eq!(bad.status.code(), Some(1));
    let v: Value = serde_json::from_slice(&bad.stdout).unwrap();
    assert_eq!(v["applied"], false);
    assert!(v["result"].as_str().unwrap().contains("outside the bounds"), "{v}");
    let rejected = &v["rejected"];
    assert_eq!(
        (&rejected["field"], &rejected["value"], &rejected["bound"]),
        (&"kp".into(), &1e9.into(), &"config [tune] kp_max".into()),
        "{v}"
    );
    assert_eq!(rejected["bound_value"], 5000.0, "the shipped kp_max: {v}");

    let inverted =
        quadpipe(&["tune", "--pid", "thrust", "--min", "1900", "--max", "1100", "--instance", &inst, "--json"]);
    assert_eq!(inverted.status.code(), Some(1));
    let v: Value = serde_json::from_slice(&inverted.stdout).unwrap();
    assert_eq!(v["result"], "rejected: min_us 1900 is above max_us 1100", "{v}");

    // Inside [tune]'s 1000..2000, but above the thrust PID's base.
    let above_base = quadpipe(&["tune", "--pid", "thrust", "--min", "1600", "--instance", &inst, "--json"]);
    assert_eq!(above_base.status.code(), Some(1));
    let v: Value = serde_json::from_slice(&above_base.stdout).unwrap();
    let reason = v["result"].as_str().unwrap();
    assert!(reason.contains("min_us 1600 is above the thrust PID's base"), "{v}");
    assert!(!reason.contains("outside the bounds"), "{v}");

    // Several at once, some landing in the same control cycle: each hears its own answer.
    let concurrent: Vec<_> = ["pitch", "roll"]
        .iter()
        .cycle()
        .take(8)
        .enumerate()
        .map(|(i, pid)| {
            let (gain, value) = if i % 4 < 2 { ("--kp", "600") } else { ("--ki", "200") };
            Command::new(quadpipe_bin())
                .args(["tune", "--pid", pid, gain, value, "--instance", &inst])
                .current_dir(repo_root())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for child in concurrent {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{out:?}");
        assert!(String::from_utf8_lossy(&out.stdout).contains(": applied;"), "{out:?}");
    }

    let out = up.wait_with_output().unwrap();
    assert!(out.status.success());
    let s: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["rejected"]["tune_invalid"], 3, "{}", s["rejected"]);
    assert_eq!(s["mission_result"]["flyaway"], false);
}
