//! A keyframe holds the whole of the flight core's state: a core read back from one taken in
//! any mission state goes on exactly as the live one, bit for bit, through the rest of the
//! mission, and its state matches every later keyframe.

use proptest::prelude::*;
use quadpipe_shared::config::Config;
use quadpipe_shared::fsm::QuadState;
use quadpipe_shared::keyframe::Keyframe;
use quadpipe_shared::msg::Event;
use quadpipe_shared::record::{CycleRecord, Replay};
use quadpipe_sim::lockstep::Lockstep;
use std::collections::HashSet;
use std::sync::OnceLock;

/// A keyframe every this many steps (as control at 1 kHz: once a second).
const EVERY: u64 = 1000;

#[test]
fn a_core_read_back_from_a_keyframe_in_any_mission_state_flies_on_bit_for_bit() {
    let cfg = Config::load_default().unwrap();
    let world = cfg.load_world().unwrap();
    let mut restored_in = HashSet::new();
    for mission in [Event::Hover, Event::Transit, Event::PickPlace, Event::Chase] {
        let mut sim = Lockstep::new(&cfg, &world, mission, 7);
        sim.record_steps();
        let steps = if matches!(mission, Event::PickPlace | Event::Chase) { 40_000 } else { 12_000 };
        // Cores read back from keyframes, each stepped beside the live one from then on.
        let mut replays: Vec<(u64, Replay)> = Vec::new();
        let mut keyframe = Keyframe::of_core_built_from(&cfg);
        for _ in 0..steps {
            sim.step();
            let record = sim.last_record().expect("recording");
            for (from, replay) in &mut replays {
                replay.step(record).unwrap_or_else(|d| panic!("{mission:?}, from the keyframe of cycle {from}: {d}"));
            }
            if (record.seq + 1) % EVERY == 0 {
                keyframe.capture(record.seq, &sim.pipeline).unwrap();
                for (from, replay) in &mut replays {
                    assert_eq!(replay.check_keyframe(&keyframe), Ok(true), "{mission:?}, from cycle {from}");
                }
                // Every fifth keyframe starts a new core (more would only repeat the work).
                if (record.seq + 1) % (5 * EVERY) == 0 || record.seq + 1 == EVERY {
                    replays.push((record.seq, Replay::from_keyframe(&keyframe, &cfg).unwrap()));
                    restored_in.insert(sim.pipeline.quad_state());
                }
            }
        }
        assert!(!replays.is_empty());
        for (from, replay) in &replays {
            assert_eq!(replay.cycles(), steps - from - 1, "{mission:?}, from cycle {from}");
            assert_eq!(replay.pipeline().outputs(), sim.pipeline.outputs(), "{mission:?}, from cycle {from}");
        }
    }
    // The keyframes were taken in the mission's busy states, not only in a hover.
    for s in [
        QuadState::Hover,
        QuadState::TransitStay,
        QuadState::MoveWithoutBlock,
        QuadState::PickUpBlock,
        QuadState::MoveWithBlock,
        QuadState::DropOffBlock,
    ] {
        assert!(
            restored_in.contains(&s),
            "no keyframe was read back in {s:?} (only {restored_in:?}): the test would not cover it"
        );
    }
}

/// Keyframes of a pick-place flight in its busy states, each with the records that follow it.
fn pick_place_keyframes() -> &'static (Vec<Keyframe>, Vec<Vec<CycleRecord>>) {
    static FLIGHT: OnceLock<(Vec<Keyframe>, Vec<Vec<CycleRecord>>)> = OnceLock::new();
    FLIGHT.get_or_init(|| {
        let cfg = Config::load_default().unwrap();
        let world = cfg.load_world().unwrap();
        let mut sim = Lockstep::new(&cfg, &world, Event::PickPlace, 7);
        sim.record_steps();
        let (mut keyframes, mut after) = (Vec::new(), Vec::<Vec<CycleRecord>>::new());
        let mut keyframe = Keyframe::of_core_built_from(&cfg);
        for _ in 0..36_000 {
            sim.step();
            let record = *sim.last_record().expect("recording");
            if let Some(records) = after.last_mut().filter(|r| r.len() < 300) {
                records.push(record);
            }
            if (record.seq + 1) % 4000 == 0 {
                keyframe.capture(record.seq, &sim.pipeline).unwrap();
                keyframes.push(*keyframe);
                after.push(Vec::new());
            }
        }
        (keyframes, after)
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// A keyframe whose state was damaged after it was taken is refused by its checksum. One
    /// whose state was crafted, or damaged before its checksum was taken (its build and
    /// configuration still this one's), either does not read back, or gives a core that steps
    /// on without panicking: the core's state is not trusted to be one a configuration check
    /// passed.
    #[test]
    fn a_damaged_keyframe_is_refused_or_steps_on_without_panicking(
        which in any::<prop::sample::Index>(),
        damage in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..32),
    ) {
        let (keyframes, after) = pick_place_keyframes();
        let which = which.index(keyframes.len());
        let mut keyframe = keyframes[which];
        let len = keyframe.state_bytes().len();
        for (at, byte) in damage {
            keyframe.state[at.index(len)] = byte;
        }
        if keyframe.state != keyframes[which].state {
            let refused = keyframe.pipeline().err().map(|e| e.to_string()).unwrap_or_default();
            prop_assert!(refused.contains("its checksum"), "{}", refused);
        }
        keyframe.checksum = keyframe.content_checksum();
        if let Ok(mut pipeline) = keyframe.pipeline() {
            for record in &after[which] {
                let inputs = record.inputs().expect("every sample recorded");
                let _ = pipeline.step(record.now_ns, &inputs);
            }
        }
    }
}
