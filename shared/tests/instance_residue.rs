//! An instance's global segment is removed once no node of it is alive, and never while a node
//! is being created (the segment lock is held shared then).

use quadpipe_shared::ipc::{self, Bus, InstanceResidue, ResidueRemoval, SegmentLock, LOCK_WAIT};
use std::sync::mpsc;
use std::time::Duration;

#[test]
fn the_global_segment_stays_while_a_node_is_being_created_and_goes_after() {
    let instance = format!("r{}", std::process::id() % 100_000);
    let _on_failure = InstanceResidue(instance.clone());
    drop(Bus::open(&instance, "came-and-went").expect("the bus opens"));
    let left = ipc::residual_files(&instance);
    assert!(!left.is_empty(), "a closed node leaves the instance's global segment, so there is something to remove");

    let creating = SegmentLock::shared_within(LOCK_WAIT).expect("the segment lock opens");
    assert_eq!(ipc::remove_instance_residue_within(&instance, Duration::ZERO), ResidueRemoval::Busy);
    assert_eq!(ipc::residual_files(&instance), left, "the segment was touched during a node's creation");

    let alive = Bus::open(&instance, "alive").expect("a node is created while another creation holds the lock");
    drop(creating);
    assert_eq!(ipc::remove_instance_residue(&instance), ResidueRemoval::InUse);
    assert!(!ipc::residual_files(&instance).is_empty(), "the segment of a live node was removed");

    drop(alive);
    assert_eq!(ipc::remove_instance_residue(&instance), ResidueRemoval::Removed);
    assert_eq!(ipc::residual_files(&instance), Vec::<String>::new());
}

#[test]
fn a_node_is_not_created_while_a_segment_is_being_removed() {
    let instance = format!("w{}", std::process::id() % 100_000);
    let _on_failure = InstanceResidue(instance.clone());
    let removing = SegmentLock::exclusive_within(LOCK_WAIT * 5).expect("the segment lock is free within 10 s");
    let (opened_tx, opened) = mpsc::channel();
    let opener = {
        let instance = instance.clone();
        std::thread::spawn(move || {
            let bus = Bus::open(&instance, "waits");
            let _ = opened_tx.send(bus.is_ok());
            bus
        })
    };
    // Bus::open goes on unlocked only after LOCK_WAIT (2 s); a tenth of it is still held off.
    assert!(opened.recv_timeout(LOCK_WAIT / 10).is_err(), "a node was created during a removal");
    drop(removing);
    assert_eq!(opened.recv_timeout(LOCK_WAIT), Ok(true), "the node was not created once the removal ended");
    drop(opener.join().expect("the opener did not panic"));
}

/// What a process killed while it created the instance's `rc/input` service leaves: the static
/// part of the service, finished (`Killed::AfterStatic`, the dynamic part made after it never
/// made) or not (`Killed::InStatic`, empty and still writable), and no node that owns it.
#[derive(Clone, Copy, Debug)]
enum Killed {
    AfterStatic,
    InStatic,
    /// The static part finished, the dynamic part's segment made but never given its size.
    InDynamic,
}

fn leave_half_made(instance: &str, killed: Killed) -> String {
    use std::os::unix::fs::PermissionsExt;
    let bus = Bus::open(instance, "made-it").expect("the bus opens");
    let publisher = bus.publisher(&ipc::RC).expect("the service is made");
    let static_parts: Vec<String> =
        ipc::residual_files(instance).into_iter().filter(|f| f.starts_with("/tmp/iceoryx2/services/")).collect();
    assert_eq!(static_parts.len(), 1, "one service, one static part: {static_parts:?}");
    let path = static_parts[0].clone();
    let finished = std::fs::read(&path).expect("the static part reads");
    let dynamic_parts: Vec<String> =
        ipc::residual_files(instance).into_iter().filter(|f| f.ends_with(".dynamic")).collect();
    assert_eq!(dynamic_parts.len(), 1, "one service, one dynamic part: {dynamic_parts:?}");
    drop(publisher);
    drop(bus);
    assert!(!std::path::Path::new(&path).exists(), "the service went with its last node");
    let (content, mode) = match killed {
        Killed::AfterStatic | Killed::InDynamic => (finished, 0o400),
        Killed::InStatic => (Vec::new(), 0o600),
    };
    if let Killed::InDynamic = killed {
        std::fs::write(&dynamic_parts[0], []).expect("the empty dynamic part is made");
        std::fs::set_permissions(&dynamic_parts[0], std::fs::Permissions::from_mode(0o200)).expect("its mode is set");
    }
    std::fs::write(&path, content).expect("the static part is put back");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("its mode is set");
    assert!(ipc::node_census(instance).expect("the nodes list").alive.is_empty());
    path
}

/// A process that opens a service left half made (once iceoryx2 has waited its creation
/// timeout for it) removes it, makes it again, and samples flow through it.
fn opened_again(instance: &str, killed: Killed) {
    let _on_failure = InstanceResidue(instance.to_string());
    let path = leave_half_made(instance, killed);
    let bus = Bus::open(instance, "opens-it").expect("the bus opens");
    let publisher = within_20_s(killed, {
        let bus_instance = instance.to_string();
        move || Bus::open(&bus_instance, "tries-it").and_then(|bus| bus.publisher(&ipc::RC).map(drop))
    });
    assert!(publisher.is_ok(), "{killed:?}: not made again: {publisher:?}");
    let publisher = bus.publisher(&ipc::RC).unwrap_or_else(|e| panic!("{killed:?}: not made again: {e}"));
    let subscriber = bus.subscriber(&ipc::RC).expect("a subscriber opens the service made again");
    let sent = quadpipe_shared::msg::RcSample { seq: 7, ..Default::default() };
    ipc::publish(&publisher, &sent).expect("a sample is sent");
    let received = subscriber.receive().expect("the subscriber reads").expect("the sample arrived");
    assert_eq!(received.seq, 7);
    drop((received, subscriber, publisher, bus));
    assert!(!std::path::Path::new(&path).exists(), "{killed:?}: the service made again stayed");
    assert_eq!(ipc::remove_instance_residue(instance), ResidueRemoval::Removed);
    assert_eq!(ipc::residual_files(instance), Vec::<String>::new());
}

#[test]
fn a_service_left_finished_without_its_dynamic_part_is_made_again_by_the_next_to_open_it() {
    opened_again(&format!("a{}", std::process::id() % 100_000), Killed::AfterStatic);
}

#[test]
fn a_service_left_unfinished_is_made_again_by_the_next_to_open_it() {
    opened_again(&format!("u{}", std::process::id() % 100_000), Killed::InStatic);
}

/// `open` run on a thread of its own: iceoryx2 can hang for ever in what it does.
fn within_20_s<T: Send + 'static>(killed: Killed, open: impl FnOnce() -> T + Send + 'static) -> T {
    let (done, result) = std::sync::mpsc::channel();
    std::thread::spawn(move || drop(done.send(open())));
    result.recv_timeout(Duration::from_secs(20)).unwrap_or_else(|_| panic!("{killed:?}: hung for 20 s"))
}

#[test]
fn a_service_whose_dynamic_part_was_left_empty_is_made_again_by_the_next_to_open_it() {
    opened_again(&format!("d{}", std::process::id() % 100_000), Killed::InDynamic);
}

#[test]
fn with_no_node_alive_a_service_left_half_made_goes_with_the_instance_s_residue() {
    for (n, killed) in [Killed::AfterStatic, Killed::InStatic, Killed::InDynamic].into_iter().enumerate() {
        let instance = format!("g{n}{}", std::process::id() % 100_000);
        let _on_failure = InstanceResidue(instance.clone());
        let path = leave_half_made(&instance, killed);
        let removal = within_20_s(killed, {
            let instance = instance.clone();
            move || ipc::remove_instance_residue(&instance)
        });
        assert_eq!(removal, ResidueRemoval::Removed, "{killed:?}");
        assert_eq!(ipc::residual_files(&instance), Vec::<String>::new(), "{killed:?}: {path} or more stayed");
    }
}

/// Run as a child by the test below (`INSTANCE_RESIDUE_CHILD` names its instance): makes the
/// `rc/input` service, empties its dynamic part's segment and dies at once, as a process killed
/// while it made that segment leaves it, but with its node tagged on the service.
#[test]
fn child_that_dies_with_an_empty_dynamic_part() {
    let Ok(instance) = std::env::var("INSTANCE_RESIDUE_CHILD") else { return };
    let bus = Bus::open(&instance, "dies").expect("the bus opens");
    let _publisher = bus.publisher(&ipc::RC).expect("the service is made");
    for dynamic in ipc::residual_files(&instance).into_iter().filter(|f| f.ends_with(".dynamic")) {
        std::fs::OpenOptions::new().write(true).open(&dynamic).and_then(|f| f.set_len(0)).expect("it empties");
    }
    std::process::abort();
}

#[test]
fn a_dead_node_whose_service_was_left_with_an_empty_dynamic_part_is_cleaned_up_without_hanging() {
    let instance = format!("e{}", std::process::id() % 100_000);
    let _on_failure = InstanceResidue(instance.clone());
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_that_dies_with_an_empty_dynamic_part", "--nocapture"])
        .env("INSTANCE_RESIDUE_CHILD", &instance)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .expect("the child runs");
    assert!(!status.success(), "the child died");
    let cleanup = within_20_s(Killed::InDynamic, {
        let instance = instance.clone();
        move || ipc::cleanup_dead_nodes(&instance)
    });
    assert_eq!(cleanup.map(|c| c.removed), Ok(1), "the dead node is removed");
    let bus = Bus::open(&instance, "after").expect("the bus opens");
    drop(bus.publisher(&ipc::RC).expect("the service opens again"));
    drop(bus);
    assert_eq!(ipc::remove_instance_residue(&instance), ResidueRemoval::Removed);
    assert_eq!(ipc::residual_files(&instance), Vec::<String>::new());
}
