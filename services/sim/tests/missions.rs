//! Issue 3: one short trial of each mission succeeds with the `tuned` profile, and the `paper`
//! profile is measurably worse where the paper says it was.

use quadpipe_shared::config::Config;
use quadpipe_shared::msg::Event;
use quadpipe_sim::trial::{default_duration_s, run_trial, TrialSpec};

fn trial(profile: &str, mission: Event, seed: u64) -> quadpipe_sim::trial::TrialReport {
    let cfg = Config::load_with_profile(&quadpipe_shared::config::default_config_path(), Some(profile)).unwrap();
    let world = cfg.load_world().unwrap();
    run_trial(&cfg, &world, &TrialSpec { mission, seed, duration_s: default_duration_s(mission) })
}

#[test]
fn tuned_hovers_inside_the_target() {
    let r = trial("tuned", Event::Hover, 21);
    assert!(r.success && !r.flyaway, "{r:?}");
    let h = r.hover.unwrap();
    assert!(h.std_m[0] < 0.03 && h.std_m[1] < 0.03 && h.std_m[2] < 0.015, "{h:?}");
}

#[test]
fn tuned_completes_three_transit_legs() {
    let r = trial("tuned", Event::Transit, 22);
    assert!(r.success && !r.flyaway, "{r:?}");
    assert!(r.transit.unwrap().legs >= 3);
}

#[test]
fn tuned_delivers_three_blocks_in_pick_place() {
    let r = trial("tuned", Event::PickPlace, 23);
    assert!(r.success && !r.flyaway, "{r:?}");
    assert!(r.blocks.unwrap().delivered >= 3);
}

#[test]
fn tuned_delivers_three_blocks_into_the_moving_bucket() {
    let r = trial("tuned", Event::Chase, 24);
    assert!(r.success && !r.flyaway, "{r:?}");
}

#[test]
fn paper_profile_hovers_worse_than_tuned() {
    let paper = trial("paper", Event::Hover, 25).hover.unwrap();
    let tuned = trial("tuned", Event::Hover, 25).hover.unwrap();
    assert!(paper.std_m[0] > 2.0 * tuned.std_m[0], "paper {paper:?} tuned {tuned:?}");
}

/// RC lost in AUTO: the vehicle holds, then lands where it is (SPEC §8). Landed, it sits on the
/// floor where a hover's geofence ends, and the noise on its measured height must not raise
/// `outside_geofence` (a landing is no flyaway).
#[test]
fn a_hover_landed_for_rc_loss_is_inside_its_geofence() {
    use quadpipe_shared::failsafe::{FailsafeState, FaultBit};
    use quadpipe_sim::lockstep::{Lockstep, SampleFault};
    let cfg = Config::load_default().unwrap();
    let world = cfg.load_world().unwrap();
    let mut sim = Lockstep::new(&cfg, &world, Event::Hover, 1);
    let mut hold_z = 0.0;
    let steps_per_s = 1000;
    let mut hovering = false;
    for _ in 0..5 * steps_per_s {
        let t = sim.step().telemetry;
        hovering = t.quad_state == quadpipe_shared::fsm::QuadState::Hover as u8;
        hold_z = t.setpoint_m[2];
    }
    assert!(hovering, "hovering in AUTO before the loss");
    sim.set_sample_fault(Some(SampleFault::RcLoss));
    let mut landed_cycles = 0;
    let mut lowest_measured_z = f64::INFINITY;
    for _ in 0..20 * steps_per_s {
        let telemetry = sim.step().telemetry;
        if !sim.truth().landed {
            continue;
        }
        landed_cycles += 1;
        lowest_measured_z = lowest_measured_z.min(telemetry.position_m[2]);
        let failsafe = telemetry.failsafe;
        assert!([FailsafeState::RcLostLand as u8, FailsafeState::Landed as u8].contains(&failsafe), "{failsafe}");
        let (measured_z, true_z) = (telemetry.position_m[2], sim.truth().position_m.z);
        assert_eq!(
            telemetry.faults & FaultBit::OutsideGeofence.mask(),
            0,
            "landed at z {measured_z:.4} m measured ({true_z:.4} m true), cycle {}",
            telemetry.cycle
        );
    }
    assert!(landed_cycles > 2 * steps_per_s, "landed for {landed_cycles} cycles of the 20 s after the loss");
    // What this is about: landed, the measured height reads below the box around the hold point.
    let box_bottom = hold_z - cfg.failsafe.geofence_margin_m;
    assert!(
        lowest_measured_z < box_bottom,
        "measured {lowest_measured_z:.4} m landed, the box ends at {box_bottom:.4} m"
    );
}
