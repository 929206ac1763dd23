//! The realtime simulator ends the device faults of an injector killed before it could switch
//! them off: iceoryx2 sees its node dead, and its publisher no longer counts as a live sender.

use quadpipe_shared::ipc::{self, Bus, InstanceResidue};
use quadpipe_shared::msg::{DeviceFault, FaultCommand};
use quadpipe_sim::realtime::device_faults::{HeldFaults, InForce, SamplePeriods, SenderCensus};
use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const INJECTOR_ENV: &str = "QUADPIPE_SIM_TEST_INJECTOR";
const PATIENCE: Duration = Duration::from_secs(10);

/// Not a test: the injector the test below starts and kills (`QUADPIPE_SIM_TEST_INJECTOR`
/// names its instance). It switches `rc-loss` on, says so, and waits at most 30 s for its end.
#[test]
#[ignore = "run by a_killed_injectors_faults_are_released"]
fn helper_injector() {
    let Ok(instance) = std::env::var(INJECTOR_ENV) else { return };
    let bus = Bus::open(&instance, "quadpipe-inject").expect("the bus opens");
    let publisher = bus.publisher(&ipc::SIM_FAULT).expect("a publisher");
    let on = FaultCommand { fault: DeviceFault::RcLoss as u8, active: 1, ..FaultCommand::default() };
    assert_eq!(ipc::publish(&publisher, &on), Ok(1), "the simulator's subscriber is there");
    println!("on");
    std::thread::sleep(Duration::from_secs(30));
}

#[test]
fn a_killed_injectors_faults_are_released() {
    let instance = format!("sdf{}", std::process::id() % 100_000);
    let _residue = InstanceResidue(instance.clone());
    let bus = Bus::open(&instance, "quadpipe-sim").expect("the bus opens");
    let subscriber = bus.subscriber(&ipc::SIM_FAULT).expect("a subscriber");
    let senders = SenderCensus::open(&bus).expect("the census opens");

    let mut injector = Command::new(std::env::current_exe().expect("test binary"))
        .args(["--ignored", "--exact", "helper_injector", "--nocapture", "--quiet"])
        .env(INJECTOR_ENV, &instance)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the injector starts");
    let stdout = injector.stdout.take().expect("its stdout");
    let (said_on, on_said) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let on = std::io::BufReader::new(stdout).lines().map_while(Result::ok).any(|line| line == "on");
        let _ = said_on.send(on);
    });
    if on_said.recv_timeout(PATIENCE) != Ok(true) {
        let _ = injector.kill();
        let _ = injector.wait();
        panic!("the injector never sent its on command");
    }

    let mut held = HeldFaults::new(SamplePeriods::default());
    let sample = subscriber.receive().expect("receive").expect("the on command is waiting");
    held.apply(sample.origin().value(), sample.payload(), 0);
    assert!(held.in_force(1).rc_loss);
    assert_eq!(held.release_all_but(&senders.live().expect("live senders")), [], "the injector is alive");

    injector.kill().expect("SIGKILL");
    injector.wait().expect("it is reaped");
    let deadline = Instant::now() + PATIENCE;
    while held.holds_any() {
        assert!(Instant::now() < deadline, "the dead injector's hold was never released");
        std::thread::sleep(Duration::from_millis(5));
        held.release_all_but(&senders.live().expect("live senders"));
    }
    assert_eq!(held.in_force(1), InForce::default());
}
