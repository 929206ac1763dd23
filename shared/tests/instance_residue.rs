//! An instance's global segment is removed once no node of it is alive, and never while a node
//! is being created (the segment lock is held shared then).

use quadpipe_shared::ipc::{self, Bus, ResidueRemoval, SegmentLock, LOCK_WAIT};
use std::time::Duration;

#[test]
fn the_global_segment_stays_while_a_node_is_being_created_and_goes_after() {
    let instance = format!("r{}", std::process::id() % 100_000);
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
