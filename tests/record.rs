//! `quadpipe up --record FILE`, `quadpipe replay FILE` and `quadpipe report FILE`: a live
//! flight, with every real process, replays bit for bit; a changed recording does not.

mod common;

use common::{instance, lines_of, lines_until, quadpipe, quadpipe_bin, repo_root, spawn_reading_lines, KillOnDrop};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::Duration;

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("record-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn replay(file: &Path) -> (Option<i32>, Value) {
    replay_with(file, &[])
}

/// [`replay`] with more arguments (`--profile tuned`, say).
fn replay_with(file: &Path, more: &[&str]) -> (Option<i32>, Value) {
    let file = file.display().to_string();
    let out = quadpipe(&[&["replay", file.as_str(), "--json"], more].concat());
    let json = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("no JSON ({e}); stderr:\n{}", String::from_utf8_lossy(&out.stderr)));
    (out.status.code(), json)
}

/// Where cycle `seq`'s message record starts in a file `quadpipe up --record` wrote (opcode
/// 0x05, u64 length, u16 channel id, u32 sequence; the file has one channel), and its length.
fn message_of_cycle(bytes: &[u8], seq: u32) -> (usize, usize) {
    (0..bytes.len() - 15)
        .find_map(|i| {
            let len = u64::from_le_bytes(bytes[i + 1..i + 9].try_into().unwrap());
            let is_it = bytes[i] == 0x05
                && (22..20_000).contains(&len)
                && bytes[i + 9..i + 11] == 1u16.to_le_bytes()
                && bytes[i + 11..i + 15] == seq.to_le_bytes();
            is_it.then_some((i, len as usize))
        })
        .expect("the cycle's message is in the file")
}

/// A copy of the recording `from` as a recorder that joined at cycle `join` writes it: the
/// configuration, the schemas and channels, and the messages of the cycles from `join` on, with
/// the keyframe of the cycle before.
fn joined_copy(from: &Path, to: &Path, join: u32) {
    copy_recording(from, to, join, None);
}

/// A copy of the recording `from` that holds shipped profile `profile` in its configuration, as
/// a recorder given that profile wrote it where control sent none.
fn copy_holding_profile(from: &Path, to: &Path, profile: &str) {
    copy_recording(from, to, 0, Some(profile));
}

fn copy_recording(from: &Path, to: &Path, join: u32, profile: Option<&str>) {
    use mcap::records::Record;
    let bytes = std::fs::read(from).unwrap();
    let out = std::io::BufWriter::new(std::fs::File::create(to).unwrap());
    let mut w = mcap::WriteOptions::new().use_chunks(false).compression(None).create(out).unwrap();
    let mut topics = std::collections::BTreeMap::new();
    for record in mcap::read::LinearReader::new(&bytes).unwrap() {
        match record.unwrap() {
            Record::Metadata(mut m) => {
                if let Some(profile) = profile.filter(|_| m.name == "quadpipe.config") {
                    let file = repo_root().join(format!("config/profiles/{profile}.toml")).canonicalize().unwrap();
                    let text = std::fs::read_to_string(&file).unwrap();
                    m.metadata.insert("profile_file".into(), file.display().to_string());
                    m.metadata.insert("profile_toml".into(), text);
                }
                w.write_metadata(&m).unwrap()
            }
            Record::Schema { header, data } => {
                w.add_schema_with_id(header.id, &header.name, &header.encoding, &data).unwrap();
            }
            Record::Channel(c) => {
                w.add_channel_with_id(c.id, c.schema_id, &c.topic, &c.message_encoding, &c.metadata).unwrap();
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                let seq = header.sequence;
                let keep = match topics.get(&header.channel_id).map(String::as_str) {
                    Some("control/record") => seq >= join,
                    Some("control/keyframe") => seq + 1 >= join,
                    _ => false,
                };
                if keep {
                    w.write_to_known_channel(&header, &data).unwrap();
                }
            }
            _ => {}
        }
    }
    w.finish().unwrap();
}

#[test]
fn a_live_pick_place_flight_with_injected_faults_replays_bit_for_bit_and_a_changed_one_does_not() {
    let _one = common::one_up_at_a_time();
    let inst = instance("record");
    let dir = scratch("flight");
    let file = dir.join("flight.mcap");
    let faults = repo_root().join("config/faults/samples.toml");
    let out = Command::new(quadpipe_bin())
        .args(["up", "--mission", "pick-place", "--duration", "10", "--json", "--quiet", "--instance", &inst])
        .args(["--run-dir", &dir.join("run").display().to_string()])
        .args(["--faults", &faults.display().to_string(), "--record", &file.display().to_string()])
        .current_dir(repo_root())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let up: Value = serde_json::from_slice(&out.stdout).unwrap();
    let rec = &up["record"];
    assert_eq!(rec["replayable"], true, "{rec}");
    let says_replay = format!("`quadpipe replay {}` checks them", file.display());
    assert!(rec["summary"].as_str().is_some_and(|s| s.ends_with(&says_replay)), "{rec}");
    assert_eq!(rec["first_seq"], 0);
    assert_eq!(rec["lost"], 0);
    // Every cycle control ran was published, and every record published reached the file.
    assert_eq!(rec["records"], up["cycles"], "{rec}");
    assert_eq!(up["services"]["control/record"]["published"], up["cycles"]);
    assert_eq!(up["cycle_record"]["count"], up["cycles"]);
    assert_eq!(up["leftover_resources"], json!([]), "the recorder's service outlived the run");
    // The injected faults reached the flight core (so the recording holds them too).
    assert!(up["rejected"].as_object().unwrap().values().any(|n| n.as_u64() > Some(0)), "{}", up["rejected"]);

    let (code, r) = replay(&file);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["identical"], true, "{r}");
    assert_eq!(r["cycles"], up["cycles"]);
    assert_eq!(r["file_complete"], true);
    // The replayed core's whole state equals the live one's at each keyframe control sent.
    // One after each 1000th cycle (a loaded host may run fewer cycles in the 10 s than 10 000).
    let keyframes = up["services"]["control/keyframe"]["published"].as_u64().unwrap_or_default();
    let cycles = up["cycles"].as_u64().unwrap_or_default();
    assert!(cycles > 6000, "the flight ran {cycles} cycles, too few to join at cycle 5000 below");
    assert_eq!(keyframes, cycles / 1000, "{}", up["services"]);
    assert_eq!((r["keyframes_checked"].as_u64(), rec["keyframes"].as_u64()), (Some(keyframes), Some(keyframes)));
    // The replayed core ends where the live one did.
    for key in ["quad", "arm", "failsafe", "picks", "releases"] {
        assert_eq!(r["final_state"][key], up["final_state"][key], "{key}: {r} against {}", up["final_state"]);
    }

    // The same flight as a recorder that joined at cycle 5000 writes it: it replays from the
    // keyframe after cycle 4999 to the same end, every output and keyframe identical.
    let joined = dir.join("joined.mcap");
    joined_copy(&file, &joined, 5000);
    let (code, j) = replay(&joined);
    assert_eq!(code, Some(0), "{j}");
    assert_eq!((j["starts_at_cycle"].as_u64(), j["from_keyframe"].as_u64()), (Some(5000), Some(4999)), "{j}");
    assert_eq!((j["identical"].as_bool(), j["skipped"].as_u64()), (Some(true), Some(0)), "{j}");
    assert_eq!(j["cycles"].as_u64(), up["cycles"].as_u64().map(|c| c - 5000), "{j}");
    assert_eq!(j["keyframes_checked"].as_u64(), Some(keyframes - 5), "{j}");
    assert_eq!(j["final_state"], r["final_state"]);

    // One bit of one cycle's recorded PWM changed: the replay names that cycle and output.
    let mut bytes = std::fs::read(&file).unwrap();
    let (at, len) = message_of_cycle(&bytes, 4321);
    let data = at + 9 + 2 + 4 + 8 + 8;
    let telemetry = std::mem::size_of::<quadpipe_shared::msg::Telemetry>();
    let goal = std::mem::size_of::<quadpipe_shared::msg::ServoGoal>();
    let pwm_thrust = at + 9 + len - telemetry - goal - std::mem::size_of::<quadpipe_shared::msg::PwmCommand>() + 24;
    assert!(pwm_thrust > data);
    bytes[pwm_thrust] ^= 1;
    let changed = dir.join("changed.mcap");
    std::fs::write(&changed, &bytes).unwrap();
    let (code, r) = replay(&changed);
    assert_eq!(code, Some(1), "{r}");
    assert_eq!(r["identical"], false);
    assert_eq!(r["divergence"]["kind"], "outputs");
    assert_eq!(r["divergence"]["cycle"], 4321);
    assert_eq!(r["divergence"]["outputs"], json!(["pwm"]));
    assert_eq!(r["divergence"]["fields"], json!({"pwm": ["thrust_us"]}), "the byte at offset 24 is thrust_us");
    assert_eq!(r["cycles"], 4321);

    // Cut off two thirds in, as when `up` dies: what is there still replays.
    let whole = std::fs::read(&file).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 2 / 3]).unwrap();
    let (code, r) = replay(&cut);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["file_complete"], false);
    let (n, all) = (r["cycles"].as_u64().unwrap(), up["cycles"].as_u64().unwrap());
    assert!(n > all / 2 && n < all, "{n} of {all}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn record_into_a_directory_that_does_not_exist_is_a_usage_error_and_starts_nothing() {
    let inst = instance("recordbad");
    let out = quadpipe(&["up", "--duration", "1", "--instance", &inst, "--record", "/nonexistent-dir/f.mcap"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent-dir"));
    assert!(quadpipe_shared::ipc::residual_files(&inst).is_empty());
}

#[test]
fn up_and_sim_never_record_over_an_existing_file() {
    let inst = instance("recordover");
    let dir = scratch("over");
    let file = dir.join("taken.mcap");
    std::fs::write(&file, b"an earlier recording").unwrap();
    let path = file.display().to_string();
    for args in [
        vec!["up", "--duration", "1", "--instance", &inst, "--record", &path],
        vec!["sim", "--mission", "hover", "--record", &path],
    ] {
        let out = quadpipe(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        let said = String::from_utf8_lossy(&out.stderr);
        assert!(said.contains(&format!("--record {path}: already exists")), "{args:?}: {said}");
        assert_eq!(std::fs::read(&file).unwrap(), b"an earlier recording", "{args:?} wrote over it");
    }
    assert!(quadpipe_shared::ipc::residual_files(&inst).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn replay_of_a_file_that_is_not_a_recording_exits_2_naming_it() {
    let dir = scratch("bad");
    let file = dir.join("notes.txt");
    std::fs::write(&file, "not a recording").unwrap();
    let out = quadpipe(&["replay", &file.display().to_string()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("notes.txt"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_lockstep_trial_recorded_by_sim_replays_identically_flies_as_without_the_recording_and_is_reported() {
    let dir = scratch("sim");
    let file = dir.join("sim.mcap");
    let sim = |extra: &[&str]| -> Value {
        let mut args = vec!["sim", "--mission", "pick-place", "--seed", "7", "--json"];
        args.extend_from_slice(extra);
        let out = quadpipe(&args);
        assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let recorded = sim(&["--record", &file.display().to_string()]);
    let plain = sim(&[]);
    for key in ["blocks_delivered", "sim_seconds", "success_rate", "grasp_failures"] {
        assert_eq!(recorded[key], plain[key], "{key}");
    }
    let steps = (recorded["sim_seconds"].as_f64().unwrap() * 1000.0).round() as u64;
    assert_eq!(recorded["record"]["records"], steps, "{}", recorded["record"]);
    assert!(recorded["blocks_delivered"].as_u64() > Some(0));

    let (code, r) = replay(&file);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["identical"], true);
    assert_eq!(r["cycles"], steps);
    assert_eq!(r["keyframes_checked"], steps / 1000, "a keyframe a second, as control writes them: {r}");
    // Every block delivered was picked by the replayed core too.
    assert!(r["final_state"]["picks"].as_u64() >= recorded["blocks_delivered"].as_u64(), "{r}");

    // The report of the same file: the states cover the flight, the plot is drawn.
    let svg = dir.join("sim.svg");
    let out = quadpipe(&["report", &file.display().to_string(), "--out", &svg.display().to_string(), "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rep["cycles"], steps);
    assert_eq!(rep["picks"], r["final_state"]["picks"]);
    let seconds = rep["seconds"].as_f64().unwrap();
    let in_states: f64 = rep["quad_state_seconds"].as_object().unwrap().values().filter_map(Value::as_f64).sum();
    assert!((in_states - seconds).abs() < 0.002, "{in_states} s in states over {seconds} s");
    assert!(rep["quad_state_seconds"]["move_with_block"].as_f64() > Some(1.0), "{}", rep["quad_state_seconds"]);
    let plot = std::fs::read_to_string(&svg).unwrap();
    assert!(plot.starts_with("<svg") && plot.matches("<polyline").count() >= 7, "{}", &plot[..200.min(plot.len())]);

    // While flying, every stick stayed inside its PID's limits, and pitch and roll did not chatter
    // on pose noise (with the derivative unfiltered this flight's pitch travelled ~11 000 µs/s,
    // roll ~14 000; with the tuned profile's 2 Hz filter ~2 200 and ~2 600).
    let sticks = &rep["stick_activity"];
    assert_eq!(sticks["cycles"], rep["setpoint_distance_m"]["cycles"], "{sticks}");
    for (name, lo, hi) in [("thrust", 1300, 1700), ("pitch", 1250, 1750), ("roll", 1250, 1750), ("yaw", 1350, 1650)] {
        let stick = &sticks["sticks"][name];
        let us = |k: &str| stick[k].as_u64().unwrap_or_else(|| panic!("{name} {k}: {stick}"));
        assert!(lo <= us("p1_us") && us("p1_us") <= us("p50_us") && us("p50_us") <= us("p99_us"), "{name}: {stick}");
        assert!(us("p99_us") <= hi, "{name}: {stick}");
    }
    for name in ["pitch", "roll"] {
        let travel = sticks["sticks"][name]["travel_us_per_s"].as_f64().unwrap();
        assert!(travel > 0.0 && travel < 5_000.0, "{name} travelled {travel} µs/s");
    }

    let out = quadpipe(&["sim", "--trials", "2", "--record", &file.display().to_string()]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `quadpipe record --out FILE --instance INST --seconds S --json` and its output lines.
fn start_recorder(file: &Path, inst: &str, seconds: &str) -> (KillOnDrop, Receiver<String>, Receiver<String>) {
    start_recorder_with(file, inst, seconds, &[])
}

/// [`start_recorder`] with more arguments (`--profile paper`, say).
fn start_recorder_with(
    file: &Path,
    inst: &str,
    seconds: &str,
    more: &[&str],
) -> (KillOnDrop, Receiver<String>, Receiver<String>) {
    spawn_reading_lines(
        Command::new(quadpipe_bin())
            .args(["record", "--out", &file.display().to_string(), "--instance", inst, "--seconds", seconds, "--json"])
            .args(more)
            .current_dir(repo_root()),
    )
}

/// Waits for the recorder to say it is subscribed.
fn subscribed(stderr: &Receiver<String>, inst: &str) {
    let lines = lines_until(stderr, "record: recording control/record", Duration::from_secs(10));
    assert!(lines.last().is_some_and(|l| l.contains(inst)), "the recorder did not subscribe: {lines:?}");
}

/// The recorder's `--json` summary, once it has exited.
fn recorder_summary(stdout: &Receiver<String>) -> Value {
    let line = lines_until(stdout, "{", Duration::from_secs(5)).concat();
    serde_json::from_str(&line).unwrap_or_else(|e| panic!("no summary ({e}): {line:?}"))
}

fn control_recording(inst: &str, duration_s: &str) -> Command {
    control_recording_with(inst, duration_s, &repo_root().join("config/default.toml"))
}

fn control_recording_with(inst: &str, duration_s: &str, config: &Path) -> Command {
    let mut control = Command::new(env!("CARGO_BIN_EXE_quadpipe-control"));
    control
        .args(["--instance", inst, "--no-rt", "--quiet", "--record", "--duration", duration_s, "--config"])
        .arg(config);
    control
}

/// Runs a control for `duration_s` and answers the cycles it ran (its summary's `cycles`).
fn run_control(inst: &str, duration_s: &str) -> u64 {
    let out = control_recording(inst, duration_s).output().unwrap();
    assert!(out.status.success(), "{out:?}");
    let summary = String::from_utf8_lossy(&out.stdout);
    let last: Value = serde_json::from_str(summary.lines().last().unwrap_or_default()).unwrap();
    last["cycles"].as_u64().unwrap_or_else(|| panic!("no cycles in control's summary: {last}"))
}

#[test]
fn quadpipe_record_started_before_control_writes_a_recording_that_replays_bit_for_bit() {
    let _one = common::one_up_at_a_time();
    let inst = instance("reccmd");
    let _on_failure = quadpipe_shared::ipc::InstanceResidue(inst.clone());
    let dir = scratch("cmd");
    let file = dir.join("control.mcap");
    let (mut recorder, stdout, stderr) = start_recorder(&file, &inst, "60");
    subscribed(&stderr, &inst);
    let cycles = run_control(&inst, "1");
    common::kill(recorder.id(), libc::SIGINT);
    assert!(recorder.wait_within(Duration::from_secs(10)).success());
    let summary = recorder_summary(&stdout);
    assert_eq!((summary["first_seq"].as_u64(), summary["lost"].as_u64()), (Some(0), Some(0)), "{summary}");
    assert_eq!(summary["replayable"], true, "{summary}");
    assert_eq!(summary["records"].as_u64(), Some(cycles), "every cycle control ran: {summary}");
    let (code, replayed) = replay(&file);
    assert_eq!(code, Some(0), "{replayed}");
    assert_eq!(replayed["cycles"].as_u64(), Some(cycles), "{replayed}");
    assert_eq!(quadpipe_shared::ipc::residual_files(&inst), Vec::<String>::new());

    // An existing file is never written over.
    let again = quadpipe(&["record", "--out", &file.display().to_string(), "--instance", &inst, "--seconds", "1"]);
    assert_eq!(again.status.code(), Some(2), "{again:?}");
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"), "{again:?}");
    assert_eq!(replay(&file).0, Some(0), "the recording was damaged");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recording_ends_with_the_run_of_control_it_began_with() {
    let _one = common::one_up_at_a_time();
    let inst = instance("recrerun");
    let _on_failure = quadpipe_shared::ipc::InstanceResidue(inst.clone());
    let dir = scratch("rerun");
    let file = dir.join("first-run.mcap");
    let (mut recorder, stdout, stderr) = start_recorder(&file, &inst, "60");
    subscribed(&stderr, &inst);
    let first = run_control(&inst, "0.5");
    // A second recorder is turned away while the first records, and leaves its file alone.
    let second = quadpipe(&["record", "--out", &dir.join("second.mcap").display().to_string(), "--instance", &inst]);
    assert_eq!(second.status.code(), Some(1), "{second:?}");
    assert!(String::from_utf8_lossy(&second.stderr).contains("already being recorded"), "{second:?}");
    // Control again: the recording ends with the first run, on its own.
    run_control(&inst, "0.5");
    assert!(recorder.wait_within(Duration::from_secs(10)).success());
    let summary = recorder_summary(&stdout);
    assert_eq!(summary["records"].as_u64(), Some(first), "{summary}");
    assert_eq!(summary["control_restarted_after"].as_u64(), Some(first - 1), "{summary}");
    assert_eq!(summary["replayable"], true, "{summary}");
    let said = lines_until(&stderr, "control started again", Duration::from_secs(5));
    assert!(said.last().is_some_and(|l| l.contains("start `quadpipe record` again")), "{said:?}");
    assert_eq!(replay(&file).0, Some(0));
    assert_eq!(quadpipe_shared::ipc::residual_files(&inst), Vec::<String>::new());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recorder_given_another_profile_than_control_records_controls_configuration() {
    let _one = common::one_up_at_a_time();
    let inst = instance("recprofile");
    let _on_failure = quadpipe_shared::ipc::InstanceResidue(inst.clone());
    let dir = scratch("profile");
    let file = dir.join("given-paper.mcap");
    let (mut recorder, stdout, stderr) = start_recorder_with(&file, &inst, "60", &["--profile", "paper"]);
    subscribed(&stderr, &inst);
    run_control(&inst, "0.3");
    common::kill(recorder.id(), libc::SIGINT);
    assert!(recorder.wait_within(Duration::from_secs(10)).success());
    let summary = recorder_summary(&stdout);
    assert_eq!((&summary["replayable"], &summary["config"]["from"]), (&Value::Bool(true), &Value::from("control")));
    assert!(summary["config"]["profile_file"].as_str().is_some_and(|f| f.ends_with("tuned.toml")), "{summary}");
    let said = lines_until(&stderr, "holds control's configuration", Duration::from_secs(5));
    assert!(said.last().is_some_and(|l| l.contains("profile tuned), not the one given")), "{said:?}");
    assert!(said.last().is_some_and(|l| l.contains("; they differ in ") && l.contains(" control's, ")), "{said:?}");
    let (code, json) = replay(&file);
    assert_eq!((code, &json["identical"], &json["profile"]), (Some(0), &Value::Bool(true), &Value::from("tuned")));
    assert_eq!(json["config_differences"], json!([]), "{json}");

    // A file holding another profile than control flew (as one from a recorder given it, where
    // control sent none) does not replay as it is; given control's profile, every cycle does.
    let paper = dir.join("paper.mcap");
    copy_holding_profile(&file, &paper, "paper");
    assert_eq!(replay(&paper).0, Some(1), "the copy holds control's configuration");
    let (code, json) = replay_with(&paper, &["--profile", "tuned"]);
    assert_eq!(code, Some(0), "{json}");
    assert_eq!((&json["identical"], &json["complete"]), (&Value::Bool(true), &Value::Bool(true)), "{json}");
    assert_eq!((json["profile"].as_str(), json["file_profile"].as_str()), (Some("tuned"), Some("paper")), "{json}");
    let thrust_kp = json!({ "file": "profile", "key": "pid.thrust.kp", "in_file": "1000.0", "given": "150.0" });
    let differences = json["config_differences"].as_array().cloned().unwrap_or_default();
    assert!(differences.contains(&thrust_kp), "{json}");
    assert!(differences.iter().all(|d| d["file"] == "profile" && d["key"] != "description"), "{json}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The shipped system file in `dir`, beside the shipped profiles and world, with a comment
/// longer than a `control/config` sample holds.
fn system_file_too_large_to_send(dir: &Path) -> PathBuf {
    for beside in ["profiles", "world"] {
        std::os::unix::fs::symlink(repo_root().join("config").join(beside), dir.join(beside)).unwrap();
    }
    let mut text = std::fs::read_to_string(repo_root().join("config/default.toml")).unwrap();
    let line = format!("# {}\n", "x".repeat(97));
    text.push_str(&line.repeat(quadpipe_shared::config::CONFIG_SAMPLE_BYTES / line.len() + 1));
    let path = dir.join("large.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_recorder_holds_the_configuration_given_when_control_sends_none_and_says_so() {
    let _one = common::one_up_at_a_time();
    let inst = instance("recnoconfig");
    let _on_failure = quadpipe_shared::ipc::InstanceResidue(inst.clone());
    let dir = scratch("noconfig");
    let config = system_file_too_large_to_send(&dir);
    let file = dir.join("given.mcap");
    let config_arg = config.display().to_string();
    let (mut recorder, stdout, stderr) = start_recorder_with(&file, &inst, "60", &["--config", &config_arg]);
    subscribed(&stderr, &inst);
    let control = control_recording_with(&inst, "0.5", &config).output().unwrap();
    assert!(control.status.success(), "{control:?}");
    let warned = String::from_utf8_lossy(&control.stderr);
    assert!(warned.contains("more than the 32768 a control/config sample holds"), "{warned}");
    let summary: Value =
        serde_json::from_str(String::from_utf8_lossy(&control.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["services"]["control/config"]["published"], 0, "{summary}");
    common::kill(recorder.id(), libc::SIGINT);
    assert!(recorder.wait_within(Duration::from_secs(10)).success());
    let summary = recorder_summary(&stdout);
    assert_eq!((&summary["replayable"], &summary["config"]["from"]), (&Value::Bool(true), &Value::from("given")));
    assert!(summary["config_not_from_control"].as_str().is_some_and(|why| !why.is_empty()), "{summary}");
    assert_eq!(summary["config"]["system_file"].as_str(), Some(config_arg.as_str()), "{summary}");
    let said = lines_until(&stderr, "the recording holds the configuration given", Duration::from_secs(5));
    assert!(said.last().is_some_and(|l| l.starts_with("record: warning: ")), "{said:?}");
    // The recorder was given control's configuration, so the file replays as it is.
    let (code, json) = replay(&file);
    assert_eq!(
        (code, &json["identical"], &json["complete"]),
        (Some(0), &Value::Bool(true), &Value::Bool(true)),
        "{json}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recording_that_joined_a_flight_under_way_replays_from_its_first_keyframe() {
    let _one = common::one_up_at_a_time();
    let inst = instance("recjoin");
    let _on_failure = quadpipe_shared::ipc::InstanceResidue(inst.clone());
    let dir = scratch("join");
    let file = dir.join("joined.mcap");
    let mut control = control_recording(&inst, "30").stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let control_out = lines_of(control.stdout.take().unwrap());
    let mut control = KillOnDrop::new(control);
    assert_eq!(lines_until(&control_out, "READY", Duration::from_secs(10)), ["READY"]);
    // Long enough to hold two of control's keyframes (one a second).
    let (mut recorder, stdout, _stderr) = start_recorder(&file, &inst, "2.5");
    assert!(recorder.wait_within(Duration::from_secs(10)).success());
    // Another recorder joins, given another profile than control's: control hands it its
    // configuration all the same, and its keyframes agree.
    let given_paper = dir.join("given-paper.mcap");
    let (mut other, other_stdout, _other_stderr) =
        start_recorder_with(&given_paper, &inst, "3", &["--profile", "paper"]);
    assert!(other.wait_within(Duration::from_secs(10)).success());
    let other_summary = recorder_summary(&other_stdout);
    assert!(other_summary["keyframes"].as_u64() >= Some(1), "no keyframe came to check: {other_summary}");
    assert_eq!(other_summary["config"]["from"], "control", "{other_summary}");
    assert_eq!(other_summary["replayable"], true, "{other_summary}");
    // A copy holding another profile: its keyframes say so, and name control's.
    let paper = dir.join("paper.mcap");
    copy_holding_profile(&given_paper, &paper, "paper");
    let out = quadpipe(&["replay", &paper.display().to_string()]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("built from another configuration") && said.contains("--profile tuned` replays"), "{said}");
    // Given another profile than control's, the refusal names the settings it changes.
    let out = quadpipe(&["replay", &given_paper.display().to_string(), "--profile", "paper"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("the one given differs from the one it holds in "), "{said}");
    assert!(said.contains(" in the file, ") && said.contains(" given; "), "{said}");
    // Given control's profile, as the message says, it replays from its first keyframe.
    let (code, json) = replay_with(&paper, &["--profile", "tuned"]);
    assert_eq!(code, Some(0), "{json}");
    assert_eq!((&json["identical"], &json["config_given"]), (&Value::Bool(true), &Value::Bool(true)), "{json}");
    assert_eq!((json["profile"].as_str(), json["file_profile"].as_str()), (Some("tuned"), Some("paper")), "{json}");
    assert!(json["from_keyframe"].as_u64().is_some() && json["cycles"].as_u64() > Some(0), "{json}");
    common::kill(control.id(), libc::SIGTERM);
    assert!(control.wait_within(Duration::from_secs(10)).success());
    let summary = recorder_summary(&stdout);
    let first = summary["first_seq"].as_u64().unwrap_or_else(|| panic!("nothing recorded: {summary}"));
    assert!(first > 0, "{summary}");
    let keyframe = summary["first_keyframe"].as_u64().unwrap_or_else(|| panic!("no keyframe: {summary}"));
    assert!(keyframe + 1 >= first && summary["keyframes"].as_u64() >= Some(2), "{summary}");
    assert_eq!(summary["replayable"], true, "{summary}");

    let (code, json) = replay(&file);
    assert_eq!(code, Some(0), "{json}");
    assert_eq!((json["starts_at_cycle"].as_u64(), json["from_keyframe"].as_u64()), (Some(first), Some(keyframe)));
    assert_eq!(json["identical"], true, "{json}");
    assert!(json["keyframes_checked"].as_u64() >= Some(1), "the state was checked at the next keyframe: {json}");
    let replayed = json["cycles"].as_u64().unwrap_or_default();
    let records = summary["records"].as_u64().unwrap_or_default();
    assert_eq!(replayed + json["skipped"].as_u64().unwrap_or_default(), records, "{json}\n{summary}");
    assert!(replayed > 500, "{json}");
    let out = quadpipe(&["replay", &file.display().to_string()]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains(&format!("replayed from its keyframe after cycle {keyframe}")), "{said}");
    let report = quadpipe(&["report", &file.display().to_string(), "--json"]);
    assert_eq!(report.status.code(), Some(0), "{report:?}");
    assert_eq!(quadpipe_shared::ipc::residual_files(&inst), Vec::<String>::new());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn quadpipe_record_with_no_control_recording_fails_and_leaves_no_file() {
    let inst = instance("recnone");
    let dir = scratch("none");
    let file = dir.join("nothing.mcap");
    let out = quadpipe(&["record", "--out", &file.display().to_string(), "--instance", &inst, "--seconds", "0.3"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing recorded"), "{out:?}");
    assert!(!file.exists(), "an empty recording was left at {}", file.display());
    for bad in [["--out", "/nonexistent-dir/f.mcap", "--seconds", "1"], ["--out", "/tmp", "--seconds", "1"]] {
        let out = quadpipe(&[&["record", "--instance", &inst][..], &bad[..]].concat());
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {out:?}");
    }
    let out = quadpipe(&["record", "--out", &file.display().to_string(), "--instance", &inst, "--seconds", "1e19"]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(!file.exists());
    assert_eq!(quadpipe_shared::ipc::residual_files(&inst), Vec::<String>::new());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `quadpipe report FILE --json` (the plot beside it): its exit code and JSON.
fn report_json(file: &Path) -> (Option<i32>, Value) {
    let svg = file.with_extension("svg").display().to_string();
    let out = quadpipe(&["report", &file.display().to_string(), "--out", &svg, "--json"]);
    let json = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (out.status.code(), json)
}

/// The report's figures without the names of the files.
fn figures(report: &Value) -> Value {
    let mut figures = report.clone();
    for key in ["file", "plot"] {
        figures.as_object_mut().unwrap().remove(key);
    }
    figures
}

/// A 20 s lockstep hover recorded by `quadpipe sim`: 20 000 cycles, a keyframe after each 1000th.
fn hover_recording(dir: &Path) -> PathBuf {
    let file = dir.join("hover.mcap");
    let out = quadpipe(&["sim", "--mission", "hover", "--duration", "20", "--record", &file.display().to_string()]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    file
}

/// The MCAP records (opcode, whole record) of `bytes` after the magic, up to the footer.
fn mcap_records(bytes: &[u8]) -> Vec<(u8, &[u8])> {
    let (mut at, mut records) = (8, Vec::new());
    while at < bytes.len() - 8 {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        records.push((bytes[at], &bytes[at..at + 9 + len]));
        at += 9 + len;
    }
    records
}

/// A copy of `bytes` with its schemas, channels and messages in one chunk of `compression` (as
/// `mcap filter` or Python's mcap.Writer write them; the records themselves not compressed), and
/// no summary.
fn chunked(bytes: &[u8], compression: &str) -> Vec<u8> {
    let (mut out, mut inner) = (bytes[..8].to_vec(), Vec::new());
    for (op, record) in mcap_records(bytes) {
        match op {
            0x03..=0x05 => inner.extend_from_slice(record),
            0x0f => break,
            _ => out.extend_from_slice(record),
        }
    }
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message start time
    chunk.extend_from_slice(&u64::MAX.to_le_bytes()); // message end time
    chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed CRC: not checked
    chunk.extend_from_slice(&(compression.len() as u32).to_le_bytes());
    chunk.extend_from_slice(compression.as_bytes());
    chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&inner);
    out.push(0x06);
    out.extend_from_slice(&(chunk.len() as u64).to_le_bytes());
    out.extend_from_slice(&chunk);
    // Data end (CRC 0: not checked), then a footer with no summary, then the magic.
    out.extend_from_slice(&[0x0f, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
    out.extend_from_slice(&[0x02, 20, 0, 0, 0, 0, 0, 0, 0]);
    out.extend_from_slice(&[0; 20]);
    out.extend_from_slice(&bytes[bytes.len() - 8..]);
    out
}

/// `bytes` with cycle `seq`'s record changed in one field, its sample count of poses, so that it
/// no longer decodes; the MCAP framing (the message record's length) intact.
fn with_cycle_damaged(bytes: &[u8], seq: u32) -> Vec<u8> {
    use quadpipe_shared::record::CycleRecord;
    let mut bytes = bytes.to_vec();
    let (at, _) = message_of_cycle(&bytes, seq);
    let data = at + 9 + 2 + 4 + 8 + 8;
    let field = |name: usize| data + name;
    let counts = field(std::mem::offset_of!(CycleRecord, counts));
    let left_out = field(std::mem::offset_of!(CycleRecord, left_out));
    let count = u32::from_le_bytes(bytes[counts..counts + 4].try_into().unwrap());
    let left = u32::from_le_bytes(bytes[left_out..left_out + 4].try_into().unwrap());
    // One pose more or fewer than the record holds.
    let changed = if count > left { left } else { left + 1 };
    bytes[counts..counts + 4].copy_from_slice(&changed.to_le_bytes());
    bytes
}

#[test]
fn a_damaged_cycle_record_is_passed_over_by_report_and_replay_resumes_at_the_next_keyframe() {
    let dir = scratch("damaged");
    let file = hover_recording(&dir);
    let whole = std::fs::read(&file).unwrap();
    let (code, full) = report_json(&file);
    assert_eq!((code, full["cycles"].as_u64(), full["damaged"].as_u64()), (Some(0), Some(20_000), Some(0)), "{full}");

    let damaged = dir.join("damaged-5000.mcap");
    std::fs::write(&damaged, with_cycle_damaged(&whole, 5000)).unwrap();
    let (code, rep) = report_json(&damaged);
    assert_eq!(code, Some(0), "{rep}");
    assert_eq!((rep["cycles"].as_u64(), rep["damaged"].as_u64()), (Some(19_999), Some(1)), "{rep}");
    assert_eq!((rep["file_complete"].as_bool(), rep["seconds"].as_f64()), (Some(true), full["seconds"].as_f64()));
    assert!(rep["first_damage"].as_str().is_some_and(|why| why.contains("cycle record 5000")), "{rep}");
    let text = quadpipe(&["report", &damaged.display().to_string(), "--out", &dir.join("t.svg").display().to_string()]);
    let said = String::from_utf8_lossy(&text.stdout);
    assert!(said.contains("1 damaged records passed over") && !said.contains("ends early"), "{said}");
    let (code, r) = replay(&damaged);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["gaps"], json!([{ "first": 5000, "last": 5000, "resumed_after_keyframe": 5999, "damaged": true }]));
    // 0..5000 and 6000..20 000 checked, 5001..6000 not (no state to step them from).
    assert_eq!((r["cycles"].as_u64(), r["skipped_after_gaps"].as_u64()), (Some(19_000), Some(999)), "{r}");
    assert_eq!((&r["identical"], &r["complete"], &r["damaged_records"]), (&json!(true), &json!(false), &json!(1)));
    assert_eq!(r["keyframes_checked"], 19, "{r}");

    // The first record damaged: the replay starts from the first keyframe, and says why.
    let damaged = dir.join("damaged-0.mcap");
    std::fs::write(&damaged, with_cycle_damaged(&whole, 0)).unwrap();
    let (code, rep) = report_json(&damaged);
    assert_eq!((code, rep["cycles"].as_u64(), rep["damaged"].as_u64()), (Some(0), Some(19_999), Some(1)), "{rep}");
    let (code, r) = replay(&damaged);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!((r["starts_at_cycle"].as_u64(), r["from_keyframe"].as_u64()), (Some(0), Some(999)), "{r}");
    assert_eq!((r["cycles"].as_u64(), r["gaps"][0]["damaged"].as_bool()), (Some(19_000), Some(true)), "{r}");

    // Cut off: what it holds replays, and is not said to be the whole flight.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 2 / 3]).unwrap();
    let (code, r) = replay(&cut);
    assert_eq!((code, &r["identical"], &r["complete"]), (Some(0), &json!(true), &json!(false)), "{r}");
    let out = quadpipe(&["replay", &cut.display().to_string()]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("ends early") && said.contains("checked (of what the file holds) identical"), "{said}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recording_rewritten_in_uncompressed_chunks_reads_as_the_original_and_a_compressed_one_is_refused() {
    let dir = scratch("chunked");
    let file = hover_recording(&dir);
    let whole = std::fs::read(&file).unwrap();
    let chunked_file = dir.join("chunked.mcap");
    std::fs::write(&chunked_file, chunked(&whole, "")).unwrap();
    let (code, rep) = report_json(&chunked_file);
    assert_eq!(code, Some(0), "{rep}");
    let (_, original) = report_json(&file);
    // A file without a summary reads as whole all the same: it ends with its footer.
    assert_eq!(figures(&rep), figures(&original));
    let (code, r) = replay(&chunked_file);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!((&r["identical"], &r["complete"]), (&json!(true), &json!(true)), "{r}");
    assert_eq!((r["cycles"].as_u64(), r["keyframes_checked"].as_u64()), (Some(20_000), Some(20)), "{r}");

    let zstd = dir.join("zstd.mcap");
    std::fs::write(&zstd, chunked(&whole, "zstd")).unwrap();
    for tool in ["replay", "report"] {
        let out = quadpipe(&[tool, &zstd.display().to_string()]);
        let said = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{tool}: {said}");
        assert!(said.contains("zstd.mcap") && said.contains("\"zstd\"") && said.contains("mcap convert"), "{said}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn report_and_replay_refuse_an_mcap_file_that_is_no_quadpipe_recording_alike() {
    let dir = scratch("foreign");
    let file = dir.join("foreign.mcap");
    let mut w =
        mcap::WriteOptions::new().create(std::io::BufWriter::new(std::fs::File::create(&file).unwrap())).unwrap();
    let channel = w.add_channel(0, "camera/image", "raw", &Default::default()).unwrap();
    let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: 1, publish_time: 1 };
    w.write_to_known_channel(&header, b"pixels").unwrap();
    w.finish().unwrap();
    drop(w);
    for tool in ["replay", "report"] {
        let out = quadpipe(&[tool, &file.display().to_string()]);
        let said = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{tool}: {said}");
        assert!(said.contains("foreign.mcap") && said.contains("not a quadpipe flight recording"), "{tool}: {said}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn report_refuses_to_plot_over_the_recording_it_reads_and_a_pipe_for_one() {
    let dir = scratch("plot-over");
    let file = dir.join("flight.svg");
    let out = quadpipe(&["sim", "--mission", "hover", "--duration", "2", "--record", &file.display().to_string()]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let recorded = std::fs::read(&file).unwrap();
    let link = dir.join("link.svg");
    std::os::unix::fs::symlink(&file, &link).unwrap();
    for args in
        [vec![file.display().to_string()], vec![file.display().to_string(), "--out".into(), link.display().to_string()]]
    {
        let args: Vec<&str> = std::iter::once("report").chain(args.iter().map(String::as_str)).collect();
        let out = quadpipe(&args);
        let said = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {said}");
        assert!(said.contains("is the recording itself"), "{args:?}: {said}");
        assert_eq!(std::fs::read(&file).unwrap(), recorded, "{args:?} changed the recording");
    }
    let fifo = dir.join("pipe.mcap");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let out = quadpipe(&["report", &fifo.display().to_string()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a regular file"), "{out:?}");
    assert!(!dir.join("pipe.svg").exists(), "a plot was claimed for a pipe");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn report_and_replay_stopped_by_ctrl_c_while_reading_exit_130_and_leave_no_plot() {
    let dir = scratch("interrupted");
    let file = dir.join("long.mcap");
    // 200 s of hover, ~170 MB: a few hundred ms of reading.
    let out = quadpipe(&["sim", "--mission", "hover", "--duration", "200", "--record", &file.display().to_string()]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let (file, svg) = (file.display().to_string(), dir.join("long.svg"));
    let plot = svg.display().to_string();
    let runs: [(&[&str], &str, Option<&str>); 2] = [
        (&["report", &file, "--out", &plot], "quadpipe: report: stopped by a signal while reading ", None),
        (
            &["replay", &file],
            "quadpipe: replay: stopped by a signal after ",
            Some("  stopped by a signal: every output of the "),
        ),
    ];
    for (args, says, prints) in runs {
        let mut command = Command::new(quadpipe_bin());
        command.args(args).stdin(Stdio::null());
        let (mut child, stdout, stderr) = spawn_reading_lines(&mut command);
        let pid = child.0.as_ref().expect("it runs").id();
        // Held still the moment its handler is in, signalled, then let go: the signal comes in
        // while it reads, however fast the machine reads.
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while !common::catches(pid, libc::SIGINT) {
            assert!(std::time::Instant::now() < deadline, "{args:?}: no Ctrl-C handler within 30 s");
        }
        for signal in [libc::SIGSTOP, libc::SIGINT, libc::SIGCONT] {
            common::kill(pid, signal);
        }
        let status = child.wait_within(Duration::from_secs(30));
        assert_eq!(status.code(), Some(130), "{args:?}: {status}");
        let said = lines_until(&stderr, "stopped by a signal", Duration::from_secs(5));
        assert!(said.last().is_some_and(|l| l.starts_with(says)), "{args:?}: {said:?}");
        if let Some(prints) = prints {
            let printed = lines_until(&stdout, "stopped by a signal", Duration::from_secs(5));
            assert!(printed.last().is_some_and(|l| l.starts_with(prints)), "{args:?}: {printed:?}");
        }
        assert!(!svg.exists(), "{args:?} left a plot");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
