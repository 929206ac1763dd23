//! The driver's cycle allocates nothing once started: goals written, servos read back, over a
//! real pty, with one servo unplugged so the fallback reads and timeouts run too.

mod common;

use common::{relaxed_servo_config, SimBus};
use quadpipe_servo::driver::Driver;
use quadpipe_shared::msg::{ServoGoal, SERVO_COUNT};
use quadpipe_shared::process::monotonic_ns;

use quadpipe_shared::alloc_count;

#[global_allocator]
static ALLOCATOR: quadpipe_shared::alloc_count::CountingAllocator = quadpipe_shared::alloc_count::CountingAllocator;

#[test]
fn a_cycle_allocates_nothing() {
    let sim = SimBus::start();
    let cfg = relaxed_servo_config();
    let mut bus = sim.open(&cfg);
    let mut driver = Driver::new(&cfg);
    let mut events = 0u32;
    driver.start(&mut bus, &mut |_| events += 1).expect("the line works");
    let period_ns = (1e9 / cfg.rate_hz) as u64;
    let mut goal = ServoGoal {
        stamp_ns: monotonic_ns(),
        seq: 1,
        goal: [400; SERVO_COUNT],
        torque_enable: [1; SERVO_COUNT],
        _pad: [0; 4],
    };
    let run = |driver: &mut Driver, bus: &mut _, goal: &mut ServoGoal, cycles: u32| {
        for k in 0..cycles {
            goal.stamp_ns = monotonic_ns();
            goal.goal = [400 + (k % 50) as u16; SERVO_COUNT];
            driver.cycle(bus, Some(goal), monotonic_ns() + period_ns, &mut |_| {});
        }
    };
    run(&mut driver, &mut bus, &mut goal, 5);
    sim.unplug(Some(2));
    let before = alloc_count::allocations();
    run(&mut driver, &mut bus, &mut goal, 30);
    let allocations = alloc_count::allocations() - before;
    assert_eq!(allocations, 0, "{allocations} heap allocations in 30 cycles");
    assert!(driver.counters().fallback_reads > 0, "the fallback path ran");
    assert_eq!(driver.states()[2].responding, 0);
}
