//! A service whose stderr is gone (the `up` that read it killed, a terminal closed) flies and
//! stops as it would have: no log line makes it panic.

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
