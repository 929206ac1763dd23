//! A process whose output is gone (the `up` that read a service's stderr killed, a terminal
//! closed, `quadpipe … | head` done reading) does its work and exits with its own code: no line
//! it writes makes it panic.

mod common;

use common::{closed_pipe, lines_of, lines_until, repo_root, KillOnDrop};
use quadpipe_shared::ipc::InstanceResidue;
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn control_with_its_stderr_gone_runs_its_whole_duration_and_exits_cleanly() {
    let inst = common::instance("errgone");
    let _residue = InstanceResidue(inst.clone());
    // Not quiet: the banner, a status line each second and the closing table all go to stderr.
    let mut child = Command::new(env!("CARGO_BIN_EXE_quadpipe-control"));
    child
        .args(["--no-rt", "--instance", &inst, "--duration", "2"])
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(closed_pipe());
    let mut control = child.spawn().expect("control starts");
    let stdout = lines_of(control.stdout.take().unwrap());
    let mut control = KillOnDrop::new(control);
    let seen = lines_until(&stdout, "READY", Duration::from_secs(20));
    assert!(seen.iter().any(|l| l == "READY"), "control did not get ready: {seen:?}");
    let status = control.wait_within(Duration::from_secs(30));
    assert!(status.success(), "control with its stderr gone: {status:?}");
}

/// Runs `quadpipe ARGS` with its stdout a pipe nobody reads; returns its exit code and stderr.
fn quadpipe_with_its_stdout_gone(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_quadpipe"))
        .args(args)
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(closed_pipe())
        .stderr(Stdio::piped())
        .output()
        .expect("quadpipe runs");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn a_one_shot_command_whose_reader_went_away_exits_with_its_own_code() {
    // A result line, a JSON line, a multi-line text, and a failure after nothing was printed.
    for (args, code) in [
        (&["kin", "fk", "0", "0", "0"][..], 0),
        (&["kin", "fk", "0", "0", "0", "--json"][..], 0),
        (&["inject", "--list"][..], 0),
        (&["kin", "fk", "3", "3", "3"][..], 1),
    ] {
        let (got, stderr) = quadpipe_with_its_stdout_gone(args);
        assert_eq!(got, Some(code), "quadpipe {args:?} with its stdout gone; stderr: {stderr}");
        assert!(!stderr.contains("panicked"), "quadpipe {args:?} panicked: {stderr}");
    }
}

#[test]
fn a_one_shot_command_whose_output_is_lost_to_a_full_disk_exits_1_saying_so() {
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full opens");
    let out = Command::new(env!("CARGO_BIN_EXE_quadpipe"))
        .args(["kin", "fk", "0", "0", "0", "--json"])
        .current_dir(repo_root())
        .stdin(Stdio::null())
        .stdout(full)
        .stderr(Stdio::piped())
        .output()
        .expect("kin runs");
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(said.contains("quadpipe: writing stdout failed (No space left on device"), "{said}");
}
