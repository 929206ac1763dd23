//! The command-line contract of SPEC §9 that needs no running services: `kin`, configuration
//! errors, and `sim`'s determinism.

mod common;

use common::{quadpipe, quadpipe_within, temp_config_dir};
use serde_json::Value;
use std::time::{Duration, Instant};

/// How long a command refused before anything starts may take: were the refusal gone, the
/// command would start its services for as long as it was asked (for ever, or 1e30 s), and
/// the test fails at this instead.
const REFUSED_WITHIN: Duration = Duration::from_secs(30);

/// What a command given the configuration `file` says as it refuses it (exit 2).
fn refused_config(file: &std::path::Path) -> String {
    let out = quadpipe(&["kin", "ik", "0", "0", "-0.1", "--config", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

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
fn kin_fk_of_an_angle_outside_the_joint_limits_exits_1_naming_it() {
    let out = quadpipe(&["kin", "fk", "0", "1.57", "0"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("T2 = 1.57") && err.contains("outside the joint limits"), "{err}");
    assert!(out.stdout.is_empty(), "no position for it: {out:?}");
}

#[test]
fn a_bad_config_value_names_file_key_value_and_range_and_exits_2() {
    let dir = temp_config_dir("badvalue");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap().replace("pose_timeout_s = 0.05", "pose_timeout_s = -3.0");
    std::fs::write(&file, text).unwrap();
    let err = refused_config(&file);
    for needle in ["default.toml", "failsafe.pose_timeout_s", "-3", "from 0.001 to 10"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
}

#[test]
fn a_driver_stall_timeout_the_servo_drivers_own_cycle_could_reach_is_refused() {
    let dir = temp_config_dir("servostall");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("reply_timeout_ms = 3.0") && text.contains("driver_stall_s = 1.0"), "mend this test");
    let text = text.replace("reply_timeout_ms = 3.0", "reply_timeout_ms = 100.0");
    std::fs::write(&file, text.replace("driver_stall_s = 1.0", "driver_stall_s = 0.3")).unwrap();
    let err = refused_config(&file);
    // 1/100 Hz + (1 retry + 1) × 100 ms.
    for needle in ["supervisor.driver_stall_s", "0.3", "servo.reply_timeout_ms", "0.210 s"] {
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
fn a_misspelt_key_or_a_wrong_type_names_the_dotted_key_and_exits_2() {
    let dir = temp_config_dir("unfit");
    let file = dir.join("default.toml");
    let shipped = std::fs::read_to_string(&file).unwrap();
    for (from, to, needles) in [
        ("\npose_timeout_s =", "\npose_timeot_s =", ["failsafe.pose_timeot_s", "unknown field", "line"]),
        ("\ncpu = 1\n", "\ncpu = \"one\"\n", ["control_loop.cpu", "expected a whole number", "line"]),
    ] {
        assert!(shipped.contains(from), "the shipped config has {from:?}");
        std::fs::write(&file, shipped.replace(from, to)).unwrap();
        let err = refused_config(&file);
        assert!(!err.contains("malformed"), "the file is TOML: {err}");
        for needle in needles {
            assert!(err.contains(needle), "missing {needle:?} in {err}");
        }
    }
}

#[test]
fn up_with_a_missing_world_file_exits_2_before_anything_starts() {
    let dir = temp_config_dir("noworld");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    let (line, _) = text.lines().map(|l| (l, l.starts_with("world ="))).find(|(_, w)| *w).expect("a world key");
    std::fs::write(&file, text.replace(line, "world = \"world/no-such.toml\"")).unwrap();
    let run_dir = dir.join("run");
    let out = quadpipe(&[
        "up",
        "--config",
        file.to_str().unwrap(),
        "--instance",
        &common::instance("noworld"),
        "--duration",
        "1",
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in ["no-such.toml", "cannot read", "`world`", "default.toml"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
    assert!(!run_dir.exists(), "nothing started, no run directory");
}

#[test]
fn bad_arguments_exit_2() {
    assert_eq!(quadpipe(&["sim", "--mission", "loop-the-loop"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["sim", "--trials", "0"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["kin", "ik", "0", "zero", "-0.1"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["sim", "--profile", "nonesuch"]).status.code(), Some(2));
    assert_eq!(quadpipe(&["kin", "fk", "nan", "0", "0"]).status.code(), Some(2));
    let instance = common::instance("badrundir");
    let bad_run_dir = ["up", "--instance", &instance, "--duration", "1", "--run-dir", "/proc/no-such-dir/run"];
    assert_eq!(quadpipe(&bad_run_dir).status.code(), Some(2));
    // A fault the flight would end before: refused, not reported as injected with 0 samples.
    let late = temp_config_dir("latefault").join("late.toml");
    std::fs::write(&late, "[[fault]]\nname = \"pose-nan\"\nafter_s = 100\n").unwrap();
    let out = quadpipe(&["up", "--instance", &instance, "--duration", "5", "--faults", late.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("fault[0].after_s = 100: starts after the flight ends (--duration 5)"), "{said}");
    assert_eq!(quadpipe(&["report", "no-such.mcap", "--out", "plot.png"]).status.code(), Some(2), "the plot is SVG");
    let out = quadpipe(&["report", "no-such.mcap"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read no-such.mcap"), "the input first: {out:?}");
    let recording = temp_config_dir("bad-plot").join("flight.mcap");
    let recording = recording.to_str().unwrap();
    assert!(quadpipe(&["sim", "--mission", "hover", "--duration", "1", "--record", recording]).status.success());
    let out = quadpipe(&["report", recording, "--out", "/proc/no-such-dir/plot.svg"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("directory /proc/no-such-dir does not exist"), "{out:?}");
}

#[test]
fn a_negative_number_after_a_space_is_checked_as_the_options_value() {
    let instance = common::instance("negduration");
    let _residue = quadpipe_shared::ipc::InstanceResidue(instance.clone());
    let on_its_own = ["--instance", &instance];
    for args in [
        &["sim", "--duration", "-5"][..],
        &["up", "--duration", "-5", "--instance", &instance],
        &["service", "sim", "--duration", "-1", "--instance", &instance],
    ] {
        let out = quadpipe_within(args, REFUSED_WITHIN);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("--duration -") && (err.contains("more than 0") || err.contains("positive")),
            "{args:?}: {err}"
        );
    }
    let out = quadpipe_within(&[&["service", "sim", "--duration", "0"][..], &on_its_own[..]].concat(), REFUSED_WITHIN);
    assert_eq!(out.status.code(), Some(2), "the simulator alone checks it too: {out:?}");
    let out = quadpipe_within(&[&["up", "--duration", "1e30"][..], &on_its_own[..]].concat(), REFUSED_WITHIN);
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
    // A name reaching out of profiles/ would read the system file beside it as a profile.
    let out = quadpipe(&[&args[..], &["--profile", "../default"]].concat());
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("quadpipe: --profile \"../default\"") && err.contains("without a '/'"), "{err}");
}

#[test]
fn the_mocap_drivers_priority_must_stay_below_controls() {
    let dir = temp_config_dir("mocapprio");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("\npriority = 60\n"), "the shipped mocap.priority");
    std::fs::write(&file, text.replace("\npriority = 60\n", "\npriority = 80\n")).unwrap();
    let err = refused_config(&file);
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

#[test]
fn tune_inject_and_spy_with_nothing_running_leave_nothing_in_shared_memory() {
    let instance = common::instance("idle");
    for args in [
        &["tune", "--pid", "thrust", "--kp", "1", "--timeout", "0.2"][..],
        &["inject", "pose-nan", "--for", "0.1"],
        &["spy", "--seconds", "0.1"],
    ] {
        let out = quadpipe(&[args, &["--instance", &instance]].concat());
        assert!(!out.stderr.is_empty(), "{args:?} says what it found: {out:?}");
        assert_eq!(quadpipe_shared::ipc::residual_files(&instance), Vec::<String>::new(), "after {args:?}");
    }
}

#[test]
fn tune_and_inject_keep_off_the_control_loops_cpu() {
    let instance = common::instance("offcpu");
    let _residue = quadpipe_shared::ipc::InstanceResidue(instance.clone());
    // Control on the first CPU this test may use, so that a tool that stays put is seen.
    let control_cpu = quadpipe_shared::cpus::cpus_allowed_now()[0];
    let dir = temp_config_dir("offcpu");
    let system = dir.join("default.toml");
    let text = std::fs::read_to_string(&system).unwrap();
    let edited = text.replace("\ncpu = 1\n", &format!("\ncpu = {control_cpu}\n"));
    assert!(edited.contains(&format!("\ncpu = {control_cpu}\n")), "no control_loop.cpu line to edit");
    std::fs::write(&system, edited).unwrap();
    let expected = common::cpus_off(control_cpu);
    if expected.contains(&control_cpu) {
        eprintln!("only CPU {control_cpu} may be used here: nothing to keep off");
    }
    let system = system.to_string_lossy().into_owned();
    for args in [&["tune", "--pid", "thrust", "--kp", "1", "--timeout", "5"][..], &["inject", "pose-nan", "--for", "5"]]
    {
        let child = std::process::Command::new(common::quadpipe_bin())
            .args([args, &["--instance", &instance, "--config", &system]].concat())
            .current_dir(common::repo_root())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let mut child = common::KillOnDrop::new(child);
        // It moves itself as it starts: every thread on the other CPUs within a few seconds.
        let give_up = std::time::Instant::now() + std::time::Duration::from_secs(4);
        let placed = |threads: &[(u32, Vec<usize>)]| !threads.is_empty() && threads.iter().all(|(_, c)| *c == expected);
        let mut seen = common::cpus_of_each_thread(child.id());
        while !placed(&seen) && std::time::Instant::now() < give_up {
            std::thread::sleep(std::time::Duration::from_millis(5));
            seen = common::cpus_of_each_thread(child.id());
        }
        assert!(placed(&seen), "{args:?}: control's CPU is {control_cpu}, threads {seen:?}");
        common::kill(child.id(), libc::SIGKILL);
        let _ = child.wait_within(std::time::Duration::from_secs(5));
    }
    // Killed as they started, perhaps while creating their node or a service: nothing stays.
    assert_eq!(quadpipe_shared::ipc::remove_instance_residue(&instance), quadpipe_shared::ipc::ResidueRemoval::Removed);
    assert_eq!(quadpipe_shared::ipc::residual_files(&instance), Vec::<String>::new());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_sim_run_that_ends_before_its_measuring_window_measures_nothing_and_fails() {
    let v = sim_json(&["--mission", "hover", "--duration", "5"]);
    assert_eq!(v["success_rate"], 0.0, "{v}");
    assert!(v["hover_std_m"].is_null() && v["max_error_m"].is_null(), "not measured is not 0: {v}");
    assert!(v["trials_detail"][0]["hover"].is_null(), "nor in the trial's detail: {v}");
    let v = sim_json(&["--mission", "transit", "--duration", "3"]);
    assert!(v["settle_time_s"].is_null() && v["overshoot_m"].is_null(), "{v}");
}

#[test]
fn one_trial_of_a_batch_flies_again_alone_the_same() {
    let batch = sim_json(&["--mission", "hover", "--trials", "3", "--seed", "7"]);
    let alone = sim_json(&["--mission", "hover", "--trial", "2", "--seed", "7"]);
    assert_eq!(alone["trials_detail"].as_array().map(Vec::len), Some(1), "{alone}");
    assert_eq!(alone["trials_detail"][0], batch["trials_detail"][2], "trial 2 alone and in the batch");
    assert_eq!(alone["trials_detail"][0]["trial"], 2);
}

#[test]
fn huge_durations_and_unwritable_outputs_exit_2_before_anything_starts() {
    let instance = common::instance("huge");
    let _residue = quadpipe_shared::ipc::InstanceResidue(instance.clone());
    for args in [
        &["service", "sim", "--duration", "1e12", "--instance", &instance][..],
        &["service", "control", "--duration", "1e300", "--instance", &instance],
        &["spy", "--seconds", "1e30", "--instance", &instance],
    ] {
        let out = quadpipe_within(args, REFUSED_WITHIN);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("at most 86400"), "{args:?}: {out:?}");
    }
    for args in [
        &["up", "--record", "/proc/x.mcap", "--duration", "1", "--instance", &instance][..],
        &["sim", "--record", "/proc/x.mcap"],
        &["service", "control", "--run-dir", "/proc/x", "--duration", "1", "--instance", &instance],
    ] {
        let out = quadpipe_within(args, REFUSED_WITHIN);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("cannot create it"), "{args:?}: {out:?}");
    }
    assert!(quadpipe_shared::ipc::residual_files(&instance).is_empty(), "up started something");
    let out = quadpipe(&["sim", "--seed", "-1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(err.contains("--seed -1: must be a whole number from 0 to"), "{err}");
}

#[test]
fn a_restart_policy_not_known_is_refused_naming_the_ones_that_are() {
    let dir = temp_config_dir("restartpolicy");
    let file = dir.join("default.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("\nrestart = \"on-failure\"\n"), "the shipped supervisor.restart");
    std::fs::write(&file, text.replace("\nrestart = \"on-failure\"\n", "\nrestart = \"sometimes\"\n")).unwrap();
    let err = refused_config(&file);
    for needle in ["default.toml", "supervisor.restart", "sometimes", "on-failure", "always", "never"] {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
}

#[test]
fn bad_gains_limits_and_coordinates_exit_2_saying_what_is_allowed() {
    let gain = "must be a finite number, 0 or more (control checks it against config [tune] kp_max)";
    let pwm = "must be a number of µs from 1000 to 2000";
    for (args, said) in [
        (&["tune", "--pid", "thrust", "--kp", "abc"][..], format!("--kp abc: {gain}")),
        (&["tune", "--pid", "thrust", "--kp", "NaN"], format!("--kp NaN: {gain}")),
        (&["tune", "--pid", "thrust", "--kp", "-1"], format!("--kp -1: {gain}")),
        (&["tune", "--pid", "yaw", "--ki", "inf"], "--ki inf: must be a finite number, 0 or more".into()),
        (&["tune", "--pid", "roll", "--kd", "-0.5"], "--kd -0.5: must be a finite number, 0 or more".into()),
        (&["tune", "--pid", "pitch", "--min", "999"], format!("--min 999: {pwm}")),
        (&["tune", "--pid", "pitch", "--max", "2000.5"], format!("--max 2000.5: {pwm}")),
        (&["kin", "ik", "abc", "0", "0"], "X abc: must be a finite number of metres".into()),
        (&["kin", "ik", "0", "0", "nan"], "Z nan: must be a finite number of metres".into()),
        (&["kin", "fk", "0", "inf", "0"], "T2 inf: must be a finite number of radians".into()),
    ] {
        let out = quadpipe(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&said), "{args:?}: missing {said:?} in {err}");
        assert!(!err.contains("invalid float literal"), "{args:?}: {err}");
    }
    let out = quadpipe(&["kin", "fk", "-0.26657", "-0.26657", "-0.26657"]);
    assert!(out.status.success(), "a negative angle is an angle: {out:?}");
}

#[test]
fn tune_refuses_an_instance_name_iceoryx2_cannot_take_as_the_other_commands_do() {
    let said_by = |out: &std::process::Output| String::from_utf8_lossy(&out.stderr).into_owned();
    let spy = quadpipe(&["spy", "--instance", "a b", "--seconds", "1"]);
    assert_eq!(spy.status.code(), Some(2), "{spy:?}");
    let refusal = said_by(&spy);
    assert!(refusal.contains("instance name \"a b\""), "{refusal}");
    let tune = quadpipe(&["tune", "--pid", "thrust", "--kp", "1", "--timeout", "0.2", "--instance", "a b"]);
    assert_eq!(tune.status.code(), Some(2), "{tune:?}");
    assert_eq!(said_by(&tune), refusal, "the message spy gives");
    let from_env = common::output_within(
        std::process::Command::new(common::quadpipe_bin())
            .args(["tune", "--pid", "thrust", "--kp", "1", "--timeout", "0.2"])
            .env("QUADPIPE_INSTANCE", "a b")
            .current_dir(common::repo_root()),
        REFUSED_WITHIN,
    );
    assert_eq!(from_env.status.code(), Some(2), "{from_env:?}");
    assert_eq!(said_by(&from_env), refusal, "the message spy gives");
}

#[test]
fn bench_loop_refuses_a_rate_at_which_the_configs_spin_would_fill_half_the_period() {
    let cfg = quadpipe_shared::Config::load_default().unwrap();
    assert_eq!(cfg.control_loop.spin_us, 500.0, "the shipped spin");
    let out = quadpipe(&["bench", "loop", "--rate", "10000", "--seconds", "1", "--no-rt"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in
        ["--rate 10000", "control_loop.spin_us", "= 500", "from 0 to 50 ", "from 10 to 1000 Hz", "default.toml"]
    {
        assert!(err.contains(needle), "missing {needle:?} in {err}");
    }
    assert!(!err.contains("cycles of each loop"), "refused before it measured anything: {err}");
}

/// The message a closure panicked with.
fn panic_message(run: impl FnOnce() + std::panic::UnwindSafe) -> String {
    let payload = std::panic::catch_unwind(run).expect_err("it panics");
    payload.downcast_ref::<String>().cloned().or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string())).unwrap()
}

/// Whether a process whose command line holds `needle` runs.
fn running_with(needle: &str) -> bool {
    std::fs::read_dir("/proc").into_iter().flatten().flatten().any(|entry| {
        let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
        entry.file_name().to_str().is_some_and(|pid| pid.parse::<u32>().is_ok())
            && String::from_utf8_lossy(&cmdline).replace('\0', " ").contains(needle)
    })
}

#[test]
fn a_command_past_its_deadline_is_killed_and_fails_the_test_naming_it() {
    let instance = common::instance("deadline");
    let _residue = quadpipe_shared::ipc::InstanceResidue(instance.clone());
    let started = Instant::now();
    let said = panic_message(|| {
        quadpipe_within(&["spy", "--seconds", "60", "--instance", &instance], Duration::from_millis(500));
    });
    assert!(started.elapsed() < Duration::from_secs(10), "given up at its deadline: {:?}", started.elapsed());
    assert!(
        said.contains(&format!("`quadpipe spy --seconds 60 --instance {instance}` did not finish within 0.5 s")),
        "{said}"
    );
    assert!(!running_with(&instance), "spy was killed");

    // And so is what it started.
    let marker = format!("{}.{}", 59, std::process::id());
    let said = panic_message(|| {
        let script = format!("sleep {marker} & sleep {marker}; wait");
        common::output_within(std::process::Command::new("sh").args(["-c", &script]), Duration::from_millis(300));
    });
    assert!(said.contains("did not finish within 0.3 s"), "{said}");
    common::until("the shell's sleeps killed", Duration::from_secs(5), || !running_with(&format!("sleep {marker}")));
}

/// Starts `quadpipe ARGS`, sends it SIGINT (as Ctrl-C does) once it handles it, and hands back
/// its stderr lines to the one that says it stopped early, and the JSON it printed; fails unless
/// it exits 0.
fn interrupted(args: &[&str]) -> (Vec<String>, Value) {
    let mut command = std::process::Command::new(common::quadpipe_bin());
    command.args(args).current_dir(common::repo_root()).stdin(std::process::Stdio::null());
    let (mut child, stdout, stderr) = common::spawn_reading_lines(&mut command);
    let pid = child.0.as_ref().expect("it runs").id();
    common::until("its Ctrl-C handler", Duration::from_secs(30), || common::catches(pid, libc::SIGINT));
    common::kill(pid, libc::SIGINT);
    let status = child.wait_within(Duration::from_secs(30));
    assert_eq!(status.code(), Some(0), "{args:?}: {status}");
    let said = common::lines_until(&stderr, "stopped early", Duration::from_secs(5));
    let printed = stdout.recv_timeout(Duration::from_secs(5)).unwrap_or_else(|_| panic!("{args:?} printed nothing"));
    (said, serde_json::from_str(&printed).unwrap())
}

#[test]
fn long_runs_stopped_by_ctrl_c_report_what_they_did_before() {
    let runs: [(&[&str], &str); 2] = [
        (&["sim", "--mission", "pick-place", "--trials", "100000", "--threads", "1", "--json"], "sim"),
        (&["faults", "campaign", "--seeds", "10000", "--threads", "1", "--json"], "faults campaign"),
    ];
    for (args, what) in runs {
        let (said, summary) = interrupted(args);
        assert!(said.iter().any(|l| l.starts_with(&format!("{what}: stopped early after "))), "{what}: {said:?}");
        assert_eq!(summary["stopped_early"], true, "{what}: {summary}");
        let (flown, asked) = (summary["trials"].as_u64().unwrap(), summary["trials_asked"].as_u64().unwrap());
        assert!(flown < asked, "{what}: {flown} of {asked} trials");
        // A fault nothing was injected for measured nothing: no fractions rather than 0.
        for row in summary["faults"].as_array().into_iter().flatten().filter(|r| r["injected"] == 0) {
            assert!(row["detected"].is_null() && row["completed"].is_null(), "{row}");
        }
    }
    let (said, noise) = interrupted(&["bench", "noise", "--seconds", "600", "--no-rt", "--json"]);
    assert!(said.iter().any(|l| l == "bench noise: stopped early; the figures are of the time spun"), "{said:?}");
    assert_eq!(noise["stopped_early"], true, "{noise}");

    // One long trial ends at the step the signal comes in, not at its end (a minute away here),
    // and is not counted: it flew part of its mission only.
    let (said, one) = interrupted(&["sim", "--mission", "hover", "--duration", "86400", "--json"]);
    assert!(said.iter().any(|l| l == "sim: stopped early after 0 of 1 trials; the figures are of those"), "{said:?}");
    assert_eq!((one["trials"].as_u64(), one["stopped_early"].as_bool()), (Some(0), Some(true)), "{one}");
    assert!(one["success_rate"].is_null(), "no trial, no rate: {one}");
    let flown = one["sim_seconds"].as_f64().unwrap();
    assert!(flown == 0.0 && flown.is_sign_positive(), "0 s flown, not -0: {one}");

    // A recorded one is finished where it stopped, so that it replays.
    let recording = temp_config_dir("interrupted-record").join("flight.mcap");
    let recording = recording.to_str().unwrap();
    let (said, recorded) =
        interrupted(&["sim", "--mission", "hover", "--duration", "3600", "--record", recording, "--json"]);
    assert!(said.iter().any(|l| l.starts_with("sim: stopped early after ")), "{said:?}");
    assert_eq!(recorded["stopped_early"], true, "{recorded}");
    let flown = recorded["sim_seconds"].as_f64().unwrap();
    assert!(flown < 3600.0, "flew its whole duration: {recorded}");
    let steps = recorded["record"]["records"].as_u64().unwrap();
    let replayed = quadpipe(&["replay", recording, "--json"]);
    assert!(replayed.status.success(), "{replayed:?}");
    let replayed: Value = serde_json::from_slice(&replayed.stdout).unwrap();
    assert_eq!((replayed["cycles"].as_u64(), replayed["complete"].as_bool()), (Some(steps), Some(true)), "{replayed}");
}

#[test]
fn a_user_iceoryx2s_directory_is_closed_to_is_told_whose_it_is_and_what_to_do() {
    use std::os::unix::fs::MetadataExt;
    // iceoryx2's directory, made by root (as every other test run as root makes it) and closed
    // to others, read by another user.
    let closed = std::fs::metadata("/tmp/iceoryx2").is_ok_and(|m| m.uid() == 0 && m.mode() & 0o005 != 0o005);
    let setpriv = std::process::Command::new("setpriv").arg("--version").output().is_ok_and(|o| o.status.success());
    // SAFETY: getuid cannot fail.
    if unsafe { libc::getuid() } != 0 || !closed || !setpriv {
        eprintln!("skipped: needs root, setpriv, and /tmp/iceoryx2 made by root and closed to others");
        return;
    }
    let out = std::process::Command::new("setpriv")
        .args(["--reuid", "65534", "--regid", "65534", "--clear-groups", common::quadpipe_bin()])
        .args(["spy", "--seconds", "1", "--instance", &common::instance("closeddir")])
        .current_dir(common::repo_root())
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(said.contains("this user (uid 65534) may not read iceoryx2's directory /tmp/iceoryx2/nodes"), "{said}");
    assert!(said.contains("(/tmp/iceoryx2/ is owned by uid 0 with mode "), "{said}");
}
