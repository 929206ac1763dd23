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
