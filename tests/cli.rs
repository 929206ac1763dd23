//! The command-line contract of SPEC §9 that needs no running services: `kin`, configuration
//! errors, and `sim`'s determinism.

mod common;

use common::{quadpipe, temp_config_dir};
use serde_json::Value;

#[test]
fn kin_ik_of_the_home_point_is_minus_0_2666_rad_on_every_leg() {
    let out = quadpipe(&["kin", "ik", "0", "0", "-0.1", "--json"]);
    assert!(out.status.success(), "{out:?}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let theta = v["theta_rad"].as_array().unwrap();
    assert_eq!(theta.len(), 3);
    for t in theta {
        assert!((t.as_f64().unwrap() + 0.2666).abs() < 1e-3, "{v}");
    }
}

#[test]
fn kin_ik_of_an_unreachable_point_exits_1_saying_unreachable() {
    let out = quadpipe(&["kin", "ik", "0", "0", "-0.05"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unreachable"), "{out:?}");
}

#[test]
fn kin_fk_inverts_ik() {
    let out = quadpipe(&["kin", "fk", "-0.26657", "-0.26657", "-0.26657", "--json"]);
    assert!(out.status.success(), "{out:?}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let p: Vec<f64> = v["position_m"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert!(p[0].abs() < 1e-6 && p[1].abs() < 1e-6 && (p[2] + 0.1).abs() < 1e-4, "{v}");
}

#[test]
fn a_bad_config_value_names_file_key_value_and_range_and_exits_2() {
    let dir = temp_config_dir("badvalue");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap().replace("pose_timeout_s = 0.05", "pose_timeout_s = -3.0");
    std::fs::write(&file, text).unwrap();
    let out = quadpipe(&["kin", "ik", "0", "0", "-0.1", "--config", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in ["default.toml", "failsafe.pose_timeout_s", "-3", "from 0.001 to 10"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
}

#[test]
fn malformed_toml_names_the_file_and_exits_2() {
    let dir = temp_config_dir("malformed");
    let file = dir.join("profiles/tuned.toml");
    std::fs::write(&file, "this is = = not toml\n").unwrap();
    let cfg = dir.join("default.toml");
    let out = quadpipe(&["sim", "--mission", "hover", "--duration", "2", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("tuned.toml") && err.contains("malformed TOML"), "{err}");
}

#[test]
fn an_unknown_key_is_an_error_not_ignored() {
    let dir = temp_config_dir("unknownkey");
    let file = dir.join("world/standard.toml");
    let text = std::fs::read_to_string(&file).unwrap().replace("[gust]\n", "[gust]\nsigma_xx_mps2 = 1.0\n");
    std::fs::write(&file, text).unwrap();
    let cfg = dir.join("default.toml");
    let out = quadpipe(&["sim", "--mission", "hover", "--duration", "2", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("sigma_xx_mps2"), "{out:?}");
}

#[test]
fn bad_arguments_exit_2() {
    assert_eq!(quadpipe(&["sim", "--mission", "loop-the-loop"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["sim", "--trials", "0"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["kin", "ik", "0", "zero", "-0.1"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["sim", "--profile", "nonesuch"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["kin", "fk", "nan", "0", "0"]).status.code(), Some(2));
    let bad_run_dir = ["up", "--instance", "tbadrundir", "--run-dir", "/proc/no-such-dir/run"];
    assert_eq!(quadpipe(&bad_run_dir).status.code(), Some(2));
    assert_eq!(quadpipe(&["report", "no-such.mcap", "--out", "plot.png"]).status.code(), Some(2), "the plot is SVG");
}

#[test]
fn a_negative_number_after_a_space_is_checked_as_the_options_value() {
    for args in [&["sim", "--duration", "-5"][..], &["up", "--duration", "-5"], &["service", "sim", "--duration", "-1"]]
    {
        let out = quadpipe(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("--duration -") && (err.contains("more than 0") || err.contains("positive")),
            "{args:?}: {err}"
        );
    }
    let out = quadpipe(&["service", "sim", "--duration", "0"]);
    assert_eq!(out.status.code(), Some(2), "the simulator alone checks it too: {out:?}");
    let out = quadpipe(&["up", "--duration", "1e30"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("until Ctrl-C"), "says what to do instead: {out:?}");
}

#[test]
fn a_profile_path_on_the_command_line_is_the_working_directorys() {
    // The configuration elsewhere: the profile path is still read from where the command runs.
    let dir = temp_config_dir("profilepath");
    let cfg = dir.join("default.toml");
    let args = ["sim", "--mission", "hover", "--duration", "1", "--json", "--config", cfg.to_str().unwrap()];
    let out = quadpipe(&[&args[..], &["--profile", "config/profiles/paper.toml"]].concat());
    assert!(out.status.success(), "{out:?}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["profile"], "paper", "{v}");
    let out = quadpipe(&[&args[..], &["--profile", "no/such/profile.toml"]].concat());
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("quadpipe: --profile \"no/such/profile.toml\"") && err.contains("does not exist"), "{err}");
}

#[test]
fn the_mocap_drivers_priority_must_stay_below_controls() {
    let dir = temp_config_dir("mocapprio");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("\npriority = 60\n"), "the shipped mocap.priority");
    std::fs::write(&file, text.replace("\npriority = 60\n", "\npriority = 80\n")).unwrap();
    let out = quadpipe(&["kin", "ik", "0", "0", "-0.1", "--config", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in ["default.toml", "mocap.priority", "80", "below control_loop.priority (80)"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
}

fn sim_json(args: &[&str]) -> Value {
    let mut all = vec!["sim", "--json"];
    all.extend_from_slice(args);
    let out = quadpipe(&all);
    assert!(out.status.success(), "{out:?}");
    let mut v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let obj = v.as_object_mut().unwrap();
    obj.remove("wall_seconds");
    obj.remove("realtime_factor");
    v
}

#[test]
fn sim_is_deterministic_whatever_the_thread_count_and_seeds_differ() {
    let args = ["--mission", "pick-place", "--trials", "4", "--seed", "11", "--duration", "20"];
    let one = sim_json(&[&args[..], &["--threads", "1"]].concat());
    let two = sim_json(&[&args[..], &["--threads", "2"]].concat());
    assert_eq!(one, two);
    let other = sim_json(&["--mission", "pick-place", "--trials", "4", "--seed", "12", "--duration", "20"]);
    assert_ne!(one["trials_detail"], other["trials_detail"]);
}
