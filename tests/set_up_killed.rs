//! A process killed at any moment of its set-up (creating its iceoryx2 node and services, or
//! cleaning up after one killed before it) leaves nothing the next run cannot clear: the next to
//! open a service it left half made makes it again, and once nothing of the instance runs, what
//! is left of it goes, all of it.

mod common;

use common::KillOnDrop;
use quadpipe_shared::ipc::{self, InstanceResidue, ResidueRemoval};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn control(instance: &str) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_quadpipe-control"));
    command
        .args(["--no-rt", "--quiet", "--instance", instance, "--duration", "30"])
        .current_dir(common::repo_root())
        .stdin(Stdio::null())
        .stderr(Stdio::null());
    command
}

/// Starts control and waits for its READY: how long its set-up took, and control still running.
fn started(instance: &str) -> (Duration, KillOnDrop, std::sync::mpsc::Receiver<String>) {
    let start = Instant::now();
    let (child, lines, _errors) = common::spawn_reading_lines(&mut control(instance));
    let seen = common::lines_until(&lines, "READY", Duration::from_secs(20));
    assert!(seen.iter().any(|l| l.contains("READY")), "control did not get ready: {seen:?}");
    (start.elapsed(), child, lines)
}

#[test]
fn controls_killed_at_every_moment_of_their_set_up_leave_nothing_the_next_cannot_clear() {
    let instance = common::instance("setupkilled");
    let _residue = InstanceResidue(instance.clone());
    let (set_up, mut first, _) = started(&instance);
    common::kill(first.id(), libc::SIGKILL);
    first.wait_within(Duration::from_secs(5));

    // Kills spread evenly over the set-up, from its first instant to just after READY.
    const KILLS: u32 = 40;
    for k in 0..KILLS {
        let mut child = KillOnDrop::new(control(&instance).stdout(Stdio::null()).spawn().expect("control starts"));
        std::thread::sleep(set_up * k / (KILLS - 4));
        common::kill(child.id(), libc::SIGKILL);
        child.wait_within(Duration::from_secs(5));
    }

    let (_, mut last, _) = started(&instance);
    let bus = ipc::Bus::open(&instance, "beside-the-last").expect("a node opens beside it");
    let publisher = bus.publisher(&ipc::POSE).expect("control's pose topic opens");
    let subscriber = bus.subscriber(&ipc::PWM).expect("control's PWM topic opens");
    drop((subscriber, publisher, bus));
    common::kill(last.id(), libc::SIGTERM);
    assert!(last.wait_within(Duration::from_secs(10)).success(), "control stops cleanly on SIGTERM");
    assert_eq!(ipc::remove_instance_residue(&instance), ResidueRemoval::Removed);
    assert_eq!(ipc::residual_files(&instance), Vec::<String>::new(), "{KILLS} kills in a set-up of {set_up:?}");
}
