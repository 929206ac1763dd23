//! Issue 6 targets on a small campaign (the full one is `quadpipe faults campaign --seeds 100`):
//! every transient fault detected within 2 cycles of its threshold, no flyaway, and the
//! mission still completed.

use quadpipe_shared::config::Config;
use quadpipe_sim::campaign::{self, CASES};
use std::sync::atomic::AtomicBool;

#[test]
fn transient_faults_are_detected_within_two_cycles_and_never_cause_a_flyaway() {
    let cfg = Config::load_default().unwrap();
    let world = cfg.load_world().unwrap();
    let outcomes = campaign::run(&cfg, &world, (3, 5), &AtomicBool::new(false), &|| {});
    assert_eq!(outcomes.len(), campaign::job_count(3));
    for case in CASES.iter().filter(|c| c.transient) {
        let mine: Vec<_> = outcomes.iter().filter(|o| o.fault == case.name).collect();
        assert!(!mine.is_empty());
        for o in &mine {
            assert!(o.injected && o.detected, "{o:?}");
            assert!(!o.flyaway, "{o:?}");
            let latency = o.latency_cycles.unwrap_or(f64::INFINITY);
            assert!(latency <= 2.0, "{} detected {latency} cycles after its threshold: {o:?}", case.name);
        }
        let completed = mine.iter().filter(|o| o.completed).count() as f64 / mine.len() as f64;
        assert!(completed >= 0.9, "{}: mission completed in {completed} of trials", case.name);
    }
}
