//! Issue 2: `Pipeline::step` allocates nothing, fed with changing inputs through every mission
//! state. The whole lockstep step (world, sample plumbing and the flight core) is counted, which
//! is the stronger claim. So does taking a keyframe of its state (control does, once a second,
//! while recording).

use quadpipe_shared::alloc_count::allocations_during;
use quadpipe_shared::config::Config;
use quadpipe_shared::fsm::QuadState;
use quadpipe_shared::keyframe::Keyframe;
use quadpipe_shared::msg::Event;
use quadpipe_sim::lockstep::Lockstep;
use std::collections::HashSet;

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;

#[test]
fn lockstep_steps_allocate_nothing_in_any_mission_state() {
    let cfg = Config::load_default().unwrap();
    let world = cfg.load_world().unwrap();
    let mut states = HashSet::new();
    let mut steps = 0u64;
    let mut allocations = 0u64;
    let mut keyframe = Keyframe::of_core_built_from(&cfg);
    for mission in [Event::Hover, Event::Transit, Event::PickPlace, Event::Chase] {
        let mut sim = Lockstep::new(&cfg, &world, mission, 5);
        let n = if matches!(mission, Event::PickPlace | Event::Chase) { 30_000 } else { 12_000 };
        for _ in 0..n {
            allocations += allocations_during(|| {
                sim.step();
            });
            if steps % 1000 == 999 {
                allocations += allocations_during(|| keyframe.capture(steps, &sim.pipeline).expect("it fits"));
            }
            states.insert(sim.pipeline.quad_state());
            steps += 1;
        }
    }
    assert_eq!(allocations, 0, "allocations in {steps} steps");
    for s in [
        QuadState::Idle,
        QuadState::Hover,
        QuadState::TransitStay,
        QuadState::Transit,
        QuadState::MoveWithoutBlock,
        QuadState::PickUpBlock,
        QuadState::MoveWithBlock,
        QuadState::DropOffBlock,
    ] {
        assert!(states.contains(&s), "never reached {s:?}: the test would not cover it");
    }
}
