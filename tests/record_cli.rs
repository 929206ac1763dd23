//! `quadpipe record` on its own, beside a stand-in for control or with nothing running: what it
//! says when nothing was recorded, and that a terminal gone (stdout or stderr a closed pipe, a
//! SIGHUP) ends it with its own exit code and the file it promised.

mod common;

use common::{closed_pipe, instance, lines_of, quadpipe, quadpipe_bin, repo_root, KillOnDrop};
use quadpipe_shared::ipc::{self, Bus};
use quadpipe_shared::record::CycleRecord;
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("record-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn record_with_nothing_recorded_reports_no_file_and_why() {
    let inst = instance("recnone");
    let _residue = ipc::InstanceResidue(inst.clone());
    let dir = scratch("none");
    let file = dir.join("f.mcap");
    let out =
        quadpipe(&["record", "--out", &file.display().to_string(), "--instance", &inst, "--seconds", "0.3", "--json"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(!file.exists(), "a file that holds no record is left: {out:?}");
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((&v["records"], &v["file"], &v["bytes"]), (&0.into(), &Value::Null, &0.into()), "{v}");
    let why = v["no_file"].as_str().unwrap_or_default();
    assert!(why.starts_with("nothing recorded") && why.contains(&format!("{inst:?}")), "{v}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn record_with_stdout_or_stderr_gone_and_nothing_recorded_exits_1_and_leaves_no_file() {
    let inst = instance("recgone");
    let _residue = ipc::InstanceResidue(inst.clone());
    let dir = scratch("gone");
    let file = dir.join("f.mcap");
    for (gone, stdout, stderr) in [
        ("stderr", Stdio::null(), closed_pipe()),
        ("stdout", closed_pipe(), Stdio::null()),
        ("both", closed_pipe(), closed_pipe()),
    ] {
        let status = Command::new(quadpipe_bin())
            .args(["record", "--out", &file.display().to_string(), "--instance", &inst, "--seconds", "0.3", "--json"])
            .current_dir(repo_root())
            .stdout(stdout)
            .stderr(stderr)
            .status()
            .unwrap();
        assert_eq!(status.code(), Some(1), "{gone} gone: {status:?}");
        assert!(!file.exists(), "{gone} gone: a file that holds no record is left");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn record_hung_up_with_its_stderr_gone_finishes_the_file_and_exits_0() {
    let inst = instance("rechup");
    let _residue = ipc::InstanceResidue(inst.clone());
    let dir = scratch("hup");
    let file = dir.join("f.mcap");
    let mut child = Command::new(quadpipe_bin())
        .args(["record", "--out", &file.display().to_string(), "--instance", &inst, "--seconds", "60", "--json"])
        .current_dir(repo_root())
        .stdout(Stdio::piped())
        .stderr(closed_pipe())
        .spawn()
        .unwrap();
    let stdout = lines_of(child.stdout.take().unwrap());
    let mut record = KillOnDrop::new(child);
    // A stand-in for control (of a build that sends no configuration): cycle 0 once the recorder
    // takes it, then two more.
    let bus = Bus::open(&inst, "stand-in-control").unwrap();
    let records = bus.publisher(&ipc::RECORD).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while ipc::publish(&records, &CycleRecord { seq: 0, ..Default::default() }).unwrap() == 0 {
        assert!(Instant::now() < deadline, "the recorder did not subscribe within 20 s");
        std::thread::sleep(Duration::from_millis(10));
    }
    for seq in 1..3 {
        ipc::publish(&records, &CycleRecord { seq, ..Default::default() }).unwrap();
    }
    common::kill(record.id(), libc::SIGHUP);
    let status = record.wait_within(Duration::from_secs(20));
    drop((records, bus));
    assert_eq!(status.code(), Some(0), "{status:?}");
    let v: Value = serde_json::from_str(&stdout.recv_timeout(Duration::from_secs(5)).unwrap()).unwrap();
    assert_eq!(v["records"], 3, "{v}");
    assert_eq!(v["file"], file.display().to_string(), "{v}");
    let bytes = std::fs::read(&file).unwrap();
    assert_eq!(v["bytes"], bytes.len(), "the file is the one reported: {v}");
    assert!(bytes.ends_with(b"\x89MCAP0\r\n"), "the file has no footer: {v}");
    std::fs::remove_dir_all(&dir).unwrap();
}
