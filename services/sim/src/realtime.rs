//! `quadpipe-sim`: the standard world in real time at its physics rate, exposed as the real
//! devices (an XL-320 bus, a Spektrum receiver and an S.BUS flight controller on ptys, a NatNet
//! server on loopback UDP), with its true state on `sim/truth` and device faults taken from
//! `sim/fault`.

use crate::emulate::natnet::NatNetServer;
use crate::emulate::sbus::SbusReceiver;
use crate::emulate::servo_bus::ServoBusEmulator;
use crate::emulate::spektrum::SpektrumTransmitter;
use crate::trial::world_geofence;
use crate::world::{World, WorldFaults, WorldSetup};
use clap::Parser;
use device_faults::{Applied, HeldFaults, InForce, SamplePeriods, SenderCensus};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use quadpipe_shared::config::Config;
use quadpipe_shared::devices;
use quadpipe_shared::failsafe::Geofence;
use quadpipe_shared::ipc::{self, Bus, Svc};
use quadpipe_shared::msg::{Event, FaultCommand, RcMode, SimTruth};
use quadpipe_shared::process::{self, monotonic_ns, sleep_until_ns, stopping};
use quadpipe_shared::service::{parse_args, ServiceArgs};
use quadpipe_shared::stderr_line;
use quadpipe_shared::values;
use serde_json::json;
use std::ffi::OsString;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;

pub mod device_faults;

#[derive(Parser, Debug)]
#[command(name = "quadpipe-sim", version, about = "The standard simulated world in real time, as the real devices")]
pub struct Args {
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Mission the pilot's transmitter selects.
    #[arg(long, default_value = "pick-place", value_parser = ["hover", "transit", "pick-place", "chase"])]
    pub mission: String,
    /// Seed of the simulated world.
    #[arg(long, default_value_t = 1, value_parser = values::seed())]
    pub seed: u64,
    /// Write the devices served (ptys, NatNet addresses) to this file as one JSON object (a
    /// file that cannot be created there is a bad argument, found at start).
    #[arg(long, value_name = "PATH")]
    pub devices_file: Option<PathBuf>,
    /// Address the NatNet server sends from [default: config mocap.server]; port 0 picks a free one.
    #[arg(long, value_name = "ADDR", value_parser = values::socket_address)]
    pub natnet_source: Option<SocketAddr>,
    /// Address the NatNet frames go to [default: config mocap.listen]; port 0 picks a free one.
    #[arg(long, value_name = "ADDR", value_parser = values::socket_address)]
    pub natnet_dest: Option<SocketAddr>,
    /// Stop after this many seconds, at most 86400 [default: run until SIGINT, SIGTERM or SIGHUP].
    #[arg(long, value_parser = values::Number::run_seconds().hint(values::UNTIL_STOPPED))]
    pub duration: Option<f64>,
}

pub fn run(args: Vec<OsString>) -> ExitCode {
    let args: Args = match parse_args(args) {
        Ok(a) => a,
        Err(code) => return code,
    };
    match serve(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => {
            stderr_line!("quadpipe-sim: {msg}");
            ExitCode::from(code)
        }
    }
}

type Failure = (u8, String);

fn runtime(what: impl std::fmt::Display) -> impl FnOnce(std::io::Error) -> Failure {
    let what = what.to_string();
    move |e| (process::EXIT_RUNTIME, format!("{what}: {e}"))
}

/// A free loopback port, for `port 0` addresses that something else must bind.
fn resolve_port_zero(addr: SocketAddr) -> std::io::Result<SocketAddr> {
    if addr.port() != 0 {
        return Ok(addr);
    }
    UdpSocket::bind(addr)?.local_addr()
}

struct Devices {
    servo: ServoBusEmulator,
    rc: SpektrumTransmitter,
    fc: SbusReceiver,
    natnet: NatNetServer,
    natnet_dest: SocketAddr,
    /// The slave ends stay open here so the ptys live while drivers restart.
    _slaves: [serialport::TTYPort; 3],
    description: serde_json::Value,
}

fn open_devices(cfg: &Config, args: &Args) -> Result<Devices, Failure> {
    let pair = |what: &str| {
        serialport::TTYPort::pair()
            .map_err(|e| (process::EXIT_RUNTIME, format!("cannot create a pty for the {what}: {e}")))
    };
    let (servo_master, servo_slave) = pair("servo bus")?;
    let (rc_master, rc_slave) = pair("RC receiver")?;
    let (fc_master, fc_slave) = pair("flight controller")?;
    let name = |p: &serialport::TTYPort| serialport::SerialPort::name(p).unwrap_or_default();
    let (servo_port, rc_port, fc_port) = (name(&servo_slave), name(&rc_slave), name(&fc_slave));

    let parse = |s: &str| s.parse::<SocketAddr>().map_err(|e| (process::EXIT_CONFIG, format!("{s}: {e}")));
    let source = args.natnet_source.map_or_else(|| parse(&cfg.mocap.server), Ok)?;
    let dest = args.natnet_dest.map_or_else(|| parse(&cfg.mocap.listen), Ok)?;
    let dest = resolve_port_zero(dest).map_err(runtime(format!("cannot pick a port for {dest}")))?;
    let natnet = NatNetServer::bind(source).map_err(runtime(format!("cannot bind the NatNet server on {source}")))?;
    let description = json!({
        "servo_port": servo_port,
        "rc_port": rc_port,
        "fc_port": fc_port,
        "natnet_source": natnet.local_addr().to_string(),
        "natnet_destination": dest.to_string(),
        "pid": std::process::id(),
    });
    Ok(Devices {
        servo: ServoBusEmulator::seeded(servo_master, cfg.servo.ids, args.seed)
            .map_err(runtime("servo bus emulator"))?,
        rc: SpektrumTransmitter::new(rc_master, cfg.rc.resolution).map_err(runtime("RC emulator"))?,
        fc: SbusReceiver::new(fc_master, cfg.fc.channels).map_err(runtime("flight-controller emulator"))?,
        natnet,
        natnet_dest: dest,
        _slaves: [servo_slave, rc_slave, fc_slave],
        description,
    })
}

/// Writes the devices file atomically (a reader never sees half of it).
fn write_devices_file(path: &std::path::Path, description: &serde_json::Value) -> Result<(), Failure> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, format!("{description}\n")).map_err(runtime(format!("cannot write {}", tmp.display())))?;
    std::fs::rename(&tmp, path).map_err(runtime(format!("cannot write {}", path.display())))
}

struct Ports {
    truth: Publisher<Svc, SimTruth, ()>,
    faults: Subscriber<Svc, FaultCommand, ()>,
    senders: SenderCensus,
}

/// How often the simulator looks for injectors gone without switching their faults off.
const SENDER_CHECK_NS: u64 = 1_000_000_000;

/// The device faults held, and those the world and the devices show.
struct Faults {
    held: HeldFaults,
    shown: InForce,
    next_sender_check_ns: u64,
}

/// Takes every waiting fault command: at most a subscriber's buffer of them, all there can be
/// when the tick begins (those sent while it takes them wait for the next). Returns whether a
/// block slips.
fn take_fault_commands(subscriber: &Subscriber<Svc, FaultCommand, ()>, held: &mut HeldFaults, now_ns: u64) -> bool {
    let mut slip = false;
    for _ in 0..ipc::SIM_FAULT.buffer {
        let Ok(Some(sample)) = subscriber.receive() else { break };
        let applied = held.apply(sample.origin().value(), sample.payload(), now_ns);
        slip |= applied == Applied::Slip { on: true };
        stderr_line!("quadpipe-sim: {applied}");
    }
    slip
}

/// Ends the holds of injectors that are gone (killed, so that their off never comes).
fn release_gone_senders(senders: &SenderCensus, held: &mut HeldFaults) {
    match senders.live() {
        Ok(live) => {
            for fault in held.release_all_but(&live) {
                stderr_line!("quadpipe-sim: fault {fault} released: the injector holding it is gone");
            }
        }
        Err(e) => stderr_line!("quadpipe-sim: cannot tell whether fault injectors are alive: {e}"),
    }
}

/// Shows the faults in force on the world and the devices.
fn show_faults(in_force: &InForce, world: &mut World, devices: &mut Devices) {
    show_world_faults(in_force, world.faults_mut());
    devices.servo.set_noise(in_force.bus_noise);
}

/// Shows the faults the world holds.
fn show_world_faults(in_force: &InForce, w: &mut WorldFaults) {
    w.mocap_dropout = in_force.mocap_dropout;
    w.mocap_untracked = in_force.mocap_untracked;
    w.servo_unplugged = in_force.servo_unplugged;
}

fn serve(args: &Args) -> Result<(), Failure> {
    let (cfg, instance) = args.service.load_off_control_cpu("quadpipe-sim").map_err(|e| (process::EXIT_CONFIG, e))?;
    // --duration's parser bounds it; the devices file must be one that can be written, before
    // anything starts (it is written beside, then renamed: see `write_devices_file`).
    if let Some(path) = &args.devices_file {
        values::creatable("--devices-file", path, &path.with_extension("tmp"))
            .map_err(|e| (process::EXIT_CONFIG, e))?;
    }
    let world_cfg = cfg.load_world().map_err(|e| (process::EXIT_CONFIG, e.to_string()))?;
    let mission = Event::from_name(&args.mission).unwrap_or(Event::PickPlace);
    let stop = process::shutdown_flag();
    let _residue = ipc::InstanceResidue(instance.clone());
    let bus = Bus::open(&instance, "quadpipe-sim").map_err(|e| (process::EXIT_RUNTIME, e.to_string()))?;
    let ports = Ports {
        truth: bus.publisher(&ipc::SIM_TRUTH).map_err(|e| (process::EXIT_RUNTIME, e.to_string()))?,
        faults: bus.subscriber(&ipc::SIM_FAULT).map_err(|e| (process::EXIT_RUNTIME, e.to_string()))?,
        senders: SenderCensus::open(&bus).map_err(|e| (process::EXIT_RUNTIME, e))?,
    };
    let mut devices = open_devices(&cfg, args)?;
    let mut world = World::new(&WorldSetup {
        world: &world_cfg,
        arm: &cfg.arm,
        servo: &cfg.servo,
        rc: &cfg.rc,
        mocap_ids: devices::role_ids(&cfg.mocap),
        mission,
        seed: args.seed,
    });
    if let Some(path) = &args.devices_file {
        write_devices_file(path, &devices.description)?;
    }
    stderr_line!(
        "quadpipe-sim: {} world, mission {}, serving {}",
        world_cfg.description,
        mission.name(),
        devices.description
    );
    process::notify_ready();

    let outcome = run_world(&cfg, &world_cfg, mission, args, &stop, &ports, &mut devices, &mut world);
    if let Some(path) = &args.devices_file {
        let _ = std::fs::remove_file(path);
    }
    process::print_summary(&outcome.to_string());
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_world(
    cfg: &Config,
    world_cfg: &quadpipe_shared::config::WorldConfig,
    mission: Event,
    args: &Args,
    stop: &std::sync::atomic::AtomicBool,
    ports: &Ports,
    devices: &mut Devices,
    world: &mut World,
) -> serde_json::Value {
    let tick = world.tick_ns();
    let rc_period = quadpipe_shared::s_to_ns(1.0 / world_cfg.rc_script.rate_hz);
    let truth_period = 10_000_000u64;
    let up_axis_y = cfg.mocap.up_axis == "y";
    let fence: Geofence = world_geofence(cfg, world_cfg, mission);
    let max_vz = cfg.failsafe.max_vertical_speed_mps;
    let mut faults = Faults {
        held: HeldFaults::new(SamplePeriods {
            mocap_ns: quadpipe_shared::s_to_ns(1.0 / world_cfg.mocap.rate_hz),
            servo_ns: quadpipe_shared::s_to_ns(1.0 / cfg.servo.rate_hz),
            rc_ns: rc_period,
        }),
        shown: InForce::default(),
        next_sender_check_ns: 0,
    };
    let mut flyaway = false;
    let mut send_errors = 0u64;
    let mut truth_seq = 0u64;
    let started = monotonic_ns();
    let end = args.duration.map(|d| started.saturating_add(quadpipe_shared::s_to_ns(d)));
    let (mut next_tick, mut next_rc, mut next_truth) = (started, started, started);
    let mut late_ticks = 0u64;
    let mut watchdog = quadpipe_shared::process::WatchdogFeeder::from_env();

    while !stopping(stop) && end.is_none_or(|e| next_tick < e) {
        sleep_until_ns(next_tick);
        // Catch up with wall time tick by tick (bounded), so simulated time stays real time.
        let mut steps = 0;
        while next_tick <= monotonic_ns() && steps < 50 {
            world.tick();
            next_tick += tick;
            steps += 1;
        }
        if steps > 1 {
            late_ticks += steps - 1;
        }
        if next_tick <= monotonic_ns() {
            next_tick = monotonic_ns() + tick;
        }
        let now = monotonic_ns();
        watchdog.feed(now);

        if take_fault_commands(&ports.faults, &mut faults.held, world.now_ns()) {
            world.faults_mut().block_slip = true;
        }
        if faults.held.holds_any() && now >= faults.next_sender_check_ns {
            faults.next_sender_check_ns = now + SENDER_CHECK_NS;
            release_gone_senders(&ports.senders, &mut faults.held);
        }
        let in_force = faults.held.in_force(world.now_ns());
        if in_force != faults.shown {
            show_faults(&in_force, world, devices);
            faults.shown = in_force;
        }
        if let Some(frame) = world.poll_mocap() {
            if devices.natnet.send_frame(&frame, devices.natnet_dest, up_axis_y).is_err() {
                send_errors += 1;
            }
        }
        if now >= next_rc {
            next_rc += rc_period;
            if !faults.shown.rc_loss && devices.rc.send(&world.rc_channels()).is_err() {
                send_errors += 1;
            }
        }
        devices.servo.poll(world);
        if let Some(sticks) = devices.fc.poll() {
            world.set_sticks(sticks);
        }

        let truth = world.truth();
        let auto = devices::rc_mode(&world.rc_channels(), &cfg.rc) == RcMode::Auto;
        if auto && !flyaway && (!fence.contains(&truth.position_m) || truth.velocity_mps.z.abs() > max_vz) {
            flyaway = true;
            stderr_line!("quadpipe-sim: FLYAWAY at {:?} m, {:?} m/s", truth.position_m, truth.velocity_mps);
        }
        if now >= next_truth {
            next_truth += truth_period;
            truth_seq += 1;
            let s = world.stats();
            let sample = SimTruth {
                stamp_ns: now,
                seq: truth_seq,
                position_m: truth.position_m.into(),
                velocity_mps: truth.velocity_mps.into(),
                yaw_rad: truth.yaw,
                effector_world_m: truth.effector_world_m.into(),
                bucket_m: truth.bucket_m.into(),
                blocks_delivered: s.blocks_delivered,
                grasp_attempts: s.grasp_attempts,
                grasps: s.grasps,
                pole_base: s.pole_base,
                miss: s.miss,
                slip: s.slip,
                knocked_off: s.knocked_off,
                drops_missed: s.drops_missed,
                blocks_remaining: s.blocks_remaining,
                sticks_us: [
                    truth.sticks_in_effect.thrust_us,
                    truth.sticks_in_effect.roll_us,
                    truth.sticks_in_effect.pitch_us,
                    truth.sticks_in_effect.yaw_us,
                ],
                holding_block: truth.holding_block as u8,
                landed: truth.landed as u8,
                flyaway: flyaway as u8,
                _pad: [0; 1],
            };
            let _ = ipc::publish(&ports.truth, &sample);
        }
    }
    let s = *world.stats();
    json!({
        "sim_seconds": (world.now_ns() - crate::world::START_NS) as f64 * 1e-9,
        "late_ticks": late_ticks,
        "send_errors": send_errors,
        "flyaway": flyaway,
        "world": s,
        "fc_frames": devices.fc.frames(),
        "servo_bus": format!("{:?}", devices.servo.stats()),
    })
}

#[cfg(test)]
mod tests {
    use super::device_faults::Lasting;
    use super::*;
    use quadpipe_shared::msg::DeviceFault;

    #[test]
    fn every_fault_command_waiting_at_a_tick_is_taken() {
        let instance = format!("rtf{}", std::process::id() % 100_000);
        let _residue = ipc::InstanceResidue(instance.clone());
        let bus = Bus::open(&instance, "quadpipe-sim").expect("the bus opens");
        let subscriber = bus.subscriber(&ipc::SIM_FAULT).expect("a subscriber");
        let publisher = bus.publisher(&ipc::SIM_FAULT).expect("a publisher");
        let command = |fault: DeviceFault| FaultCommand { fault: fault as u8, active: 1, ..FaultCommand::default() };
        let waiting = ipc::SIM_FAULT.buffer;
        for _ in 1..waiting {
            assert_eq!(ipc::publish(&publisher, &command(DeviceFault::RcLoss)), Ok(1));
        }
        assert_eq!(ipc::publish(&publisher, &command(DeviceFault::BlockSlip)), Ok(1));
        let mut held = HeldFaults::new(SamplePeriods::default());
        assert!(take_fault_commands(&subscriber, &mut held, 0), "the block slip, last, was taken");
        assert_eq!(held.holds_of(Lasting::RcLoss) as usize, waiting - 1);
    }

    #[test]
    fn servos_held_unplugged_together_are_unplugged_together() {
        let mut world = WorldFaults::default();
        let mut in_force = InForce { servo_unplugged: [false, false, true, false], ..InForce::default() };
        show_world_faults(&in_force, &mut world);
        assert_eq!(world.servo_unplugged, [false, false, true, false]);
        in_force.servo_unplugged[1] = true;
        show_world_faults(&in_force, &mut world);
        assert_eq!(world.servo_unplugged, [false, true, true, false]);
        in_force.servo_unplugged[2] = false;
        show_world_faults(&in_force, &mut world);
        assert_eq!(world.servo_unplugged, [false, true, false, false]);
        show_world_faults(&InForce::default(), &mut world);
        assert_eq!(world, WorldFaults::default());
    }
}
