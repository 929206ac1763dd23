//! Device faults: on and off commands on `sim/fault`, to a stand-in for the simulator.

mod common;

use common::*;
use quadpipe_inject::{inject, Fault, Injection};
use quadpipe_shared::ipc;
use quadpipe_shared::msg::{DeviceFault, FaultCommand};
use quadpipe_shared::process::monotonic_ns;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn commands(suffix: &str, injection: &Injection) -> (quadpipe_inject::InjectReport, Vec<Received<FaultCommand>>) {
    let inst = instance(suffix);
    let _residue = Residue(inst.clone());
    let sim = Recorder::start(&inst, &ipc::SIM_FAULT);
    let report = run(&inst, injection);
    (report, sim.finish())
}

#[test]
fn every_lasting_device_fault_is_switched_on_then_off_after_its_duration() {
    let lasting = DeviceFault::ALL.into_iter().filter(|d| *d != DeviceFault::BlockSlip);
    for (i, device) in lasting.enumerate() {
        let injection = Injection { for_s: 0.1, ..Injection::new(Fault::Device(device)) };
        let (report, got) = commands(&format!("dev{i}"), &injection);
        let cmds: Vec<FaultCommand> = got.iter().map(|r| r.sample).collect();
        assert_eq!(cmds.len(), 2, "{}: {cmds:?}", device.name());
        assert_eq!(report.published, 2);
        assert!(report.ok(), "{:?}", report.problems);
        let (on, off) = (cmds[0], cmds[1]);
        assert_eq!((on.fault, on.active, on.param), (device as u8, 1, 1), "{}", device.name());
        assert_eq!((off.fault, off.active), (device as u8, 0), "{}", device.name());
        let held = off.stamp_ns - on.stamp_ns;
        assert!((100 * MS..150 * MS).contains(&held), "{} on for {} ms", device.name(), held / MS);
        assert!(off.seq > on.seq && quadpipe_inject::is_injected_seq(on.seq));
    }
}

#[test]
fn servo_unplug_names_the_servo_and_block_slip_is_one_shot() {
    let unplug = Injection { for_s: 0.05, param: 3, ..Injection::new(Fault::Device(DeviceFault::ServoUnplug)) };
    let (_, got) = commands("unplug", &unplug);
    assert!(got.iter().all(|r| r.sample.param == 3), "{got:?}");
    assert_eq!(got.len(), 2);

    let (report, got) = commands("slip", &Injection::new(Fault::Device(DeviceFault::BlockSlip)));
    assert_eq!((report.published, got.len()), (1, 1));
    assert_eq!((got[0].sample.fault, got[0].sample.active), (DeviceFault::BlockSlip as u8, 1));
}

#[test]
fn a_stopped_device_fault_is_still_switched_off() {
    let inst = instance("devstop");
    let _residue = Residue(inst.clone());
    let sim = Recorder::start(&inst, &ipc::SIM_FAULT);
    let stop = Arc::new(AtomicBool::new(false));
    // Stopped once the on command has arrived.
    let setter = StopOnFirst::start(&inst, &ipc::SIM_FAULT, &stop, |r: &Received<FaultCommand>| r.sample.active == 1);
    let t0 = monotonic_ns();
    let injection = Injection { for_s: 30.0, ..Injection::new(Fault::Device(DeviceFault::MocapDropout)) };
    let report = inject(&inst, &injection, &stop).expect("runs");
    assert!(setter.saw_it(), "the on command never reached the stop setter within {PATIENCE:?}");
    let got = sim.finish();
    assert!(monotonic_ns() - t0 < 1_000_000_000, "stop honoured");
    assert!(report.stopped);
    let active: Vec<u8> = got.iter().map(|r| r.sample.active).collect();
    assert_eq!(active, [1, 0], "on, then off despite the stop");
}

#[test]
fn a_device_fault_nobody_receives_is_reported() {
    let inst = instance("devnone");
    let _residue = Residue(inst.clone());
    let injection = Injection { for_s: 0.0, ..Injection::new(Fault::Device(DeviceFault::RcLoss)) };
    let report = run(&inst, &injection);
    assert!(!report.ok());
    assert!(report.problems[0].contains("quadpipe-sim"), "{:?}", report.problems);
}
