//! The faults the injector knows, their names on the command line and their defaults.

use quadpipe_shared::ipc;
use quadpipe_shared::msg::DeviceFault;

/// Processes `kill NAME` and `freeze NAME` can target: the drivers `up` restarts, the
/// simulator and control.
pub const PROCESS_TARGETS: [&str; 6] = ["servo", "rc", "fc", "mocap", "sim", "control"];

/// One fault to inject.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Fault {
    /// Copies of the newest real pose with the quad position NaN.
    PoseNan,
    /// The newest real pose moved twice `failsafe.pose_max_jump_m` along x.
    PoseJump,
    /// The newest real pose stamped 1 s ago.
    PoseStale,
    /// The newest real pose repeated unchanged (same seq and stamp).
    PoseFrozen,
    /// A 10 kHz burst of NaN poses.
    PoseFlood,
    /// Copies of the newest real RC sample with the mode switch flickering AUTO/MANUAL.
    RcGlitch,
    /// Copies of the newest real servo status with one servo's overload error bit set.
    ServoError,
    /// Tune commands with NaN and out-of-range gains, on every axis.
    TuneBad,
    /// A device fault the simulated world shows, switched through `sim/fault`.
    Device(DeviceFault),
    /// SIGKILL the process of a service (one of [`PROCESS_TARGETS`]).
    Kill(String),
    /// SIGSTOP the process of a service for `--for`, then SIGCONT (a process that hangs: a
    /// deadlock, a debugger, a starved CPU).
    Freeze(String),
}

/// The faults published as samples beside the real publisher, in listing order.
pub const SAMPLE_FAULTS: [Fault; 8] = [
    Fault::PoseNan,
    Fault::PoseJump,
    Fault::PoseStale,
    Fault::PoseFrozen,
    Fault::PoseFlood,
    Fault::RcGlitch,
    Fault::ServoError,
    Fault::TuneBad,
];

/// Which bus service or mechanism a fault goes through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Pose,
    Rc,
    Servo,
    Tune,
    SimFault,
    Process,
}

impl Fault {
    /// Parses a fault name as written on the command line: `pose-nan`, `mocap-dropout`,
    /// `kill servo`, ...
    pub fn parse(name: &str) -> Option<Fault> {
        let words: Vec<&str> = name.split_whitespace().collect();
        match words.as_slice() {
            ["kill", target] => PROCESS_TARGETS.contains(target).then(|| Fault::Kill((*target).to_string())),
            ["freeze", target] => PROCESS_TARGETS.contains(target).then(|| Fault::Freeze((*target).to_string())),
            [one] => SAMPLE_FAULTS
                .iter()
                .find(|f| f.name() == *one)
                .cloned()
                .or_else(|| DeviceFault::from_name(one).map(Fault::Device)),
            _ => None,
        }
    }

    pub fn name(&self) -> String {
        match self {
            Fault::PoseNan => "pose-nan".into(),
            Fault::PoseJump => "pose-jump".into(),
            Fault::PoseStale => "pose-stale".into(),
            Fault::PoseFrozen => "pose-frozen".into(),
            Fault::PoseFlood => "pose-flood".into(),
            Fault::RcGlitch => "rc-glitch".into(),
            Fault::ServoError => "servo-error".into(),
            Fault::TuneBad => "tune-bad".into(),
            Fault::Device(d) => d.name().into(),
            Fault::Kill(target) => format!("kill {target}"),
            Fault::Freeze(target) => format!("freeze {target}"),
        }
    }

    /// Every fault, in listing order.
    pub fn all() -> Vec<Fault> {
        let mut all = SAMPLE_FAULTS.to_vec();
        all.extend(DeviceFault::ALL.into_iter().map(Fault::Device));
        all.extend(PROCESS_TARGETS.iter().map(|t| Fault::Kill((*t).to_string())));
        all.extend(PROCESS_TARGETS.iter().map(|t| Fault::Freeze((*t).to_string())));
        all
    }

    pub fn all_names() -> Vec<String> {
        Self::all().iter().map(Fault::name).collect()
    }

    /// One line on what the fault does, for `--list`.
    pub fn describe(&self) -> &'static str {
        match self {
            Fault::PoseNan => "copies of the newest real pose with the quad position NaN (mocap/pose, 120 Hz)",
            Fault::PoseJump => {
                "the newest real pose moved 2 x failsafe.pose_max_jump_m on x, fresh stamp (one sample, or at --rate for --for)"
            }
            Fault::PoseStale => "the newest real pose with a stamp 1 s old (mocap/pose, 120 Hz)",
            Fault::PoseFrozen => "the newest real pose repeated with the same seq and stamp (mocap/pose, 120 Hz)",
            Fault::PoseFlood => "NaN poses with fresh stamps at 10 kHz (mocap/pose)",
            Fault::RcGlitch => "the newest real RC sample with the mode flipping AUTO/MANUAL every sample (50 Hz)",
            Fault::ServoError => "the newest real servo status with servo --param's overload error bit (100 Hz)",
            Fault::TuneBad => "tune commands with kp NaN, kp 1e9 and min > max on each axis (10 Hz), acks read back",
            Fault::Device(DeviceFault::MocapDropout) => "the simulated motion capture sends no frames (sim/fault)",
            Fault::Device(DeviceFault::MocapUntracked) => "the quad's rigid body reported untracked (sim/fault)",
            Fault::Device(DeviceFault::ServoUnplug) => "servo --param stops answering on the bus (sim/fault)",
            Fault::Device(DeviceFault::BusNoise) => "garbage bytes on the servo bus (sim/fault)",
            Fault::Device(DeviceFault::RcLoss) => "the simulated RC receiver sends no frames (sim/fault)",
            Fault::Device(DeviceFault::BlockSlip) => "the held block slips out of the gripper (sim/fault, one-shot)",
            Fault::Kill(_) => "SIGKILL the service's process on this instance",
            Fault::Freeze(_) => "SIGSTOP the service's process on this instance for --for (1 s), then SIGCONT",
        }
    }

    pub fn channel(&self) -> Channel {
        match self {
            Fault::PoseNan | Fault::PoseJump | Fault::PoseStale | Fault::PoseFrozen | Fault::PoseFlood => Channel::Pose,
            Fault::RcGlitch => Channel::Rc,
            Fault::ServoError => Channel::Servo,
            Fault::TuneBad => Channel::Tune,
            Fault::Device(_) => Channel::SimFault,
            Fault::Kill(_) | Fault::Freeze(_) => Channel::Process,
        }
    }

    /// The service the fault is published on ("process" for a kill or a freeze).
    pub fn service(&self) -> &'static str {
        match self.channel() {
            Channel::Pose => ipc::POSE.name,
            Channel::Rc => ipc::RC.name,
            Channel::Servo => ipc::SERVO_STATUS.name,
            Channel::Tune => ipc::TUNE.name,
            Channel::SimFault => ipc::SIM_FAULT.name,
            Channel::Process => "process",
        }
    }

    /// The publishing rate when `--rate` is not given; `None` for faults that do not publish
    /// at a rate (device faults, kills, freezes).
    pub fn default_rate_hz(&self) -> Option<f64> {
        match self {
            Fault::PoseNan | Fault::PoseJump | Fault::PoseStale | Fault::PoseFrozen => Some(120.0),
            Fault::PoseFlood => Some(f64::from(quadpipe_shared::fault_samples::FLOOD_RATE_HZ)),
            Fault::RcGlitch => Some(50.0),
            Fault::ServoError => Some(100.0),
            Fault::TuneBad => Some(10.0),
            Fault::Device(_) | Fault::Kill(_) | Fault::Freeze(_) => None,
        }
    }

    /// How long the fault lasts when `--for` is not given (0: one sample, or one shot).
    pub fn default_for_s(&self) -> f64 {
        match self {
            Fault::PoseJump | Fault::Device(DeviceFault::BlockSlip) | Fault::Kill(_) => 0.0,
            // Twelve commands: each of the three bad kinds on each of the four axes.
            Fault::TuneBad => 1.2,
            _ => 1.0,
        }
    }

    /// True for the faults that act on one servo, the one `--param` names.
    pub fn uses_servo(&self) -> bool {
        matches!(self, Fault::ServoError | Fault::Device(DeviceFault::ServoUnplug))
    }

    /// True for faults that take no duration: the on command alone, or the kill.
    pub fn is_one_shot(&self) -> bool {
        matches!(self, Fault::Device(DeviceFault::BlockSlip) | Fault::Kill(_))
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_parses_back_to_its_fault() {
        for fault in Fault::all() {
            assert_eq!(Fault::parse(&fault.name()), Some(fault.clone()), "{fault}");
        }
        assert_eq!(Fault::all_names().len(), 8 + 6 + 6 + 6);
        assert_eq!(Fault::parse("  kill   control "), Some(Fault::Kill("control".into())));
        assert_eq!(Fault::parse("freeze control"), Some(Fault::Freeze("control".into())));
        assert_eq!(Fault::Freeze("mocap".into()).default_for_s(), 1.0);
        assert!(!Fault::Freeze("mocap".into()).is_one_shot());
    }

    #[test]
    fn unknown_names_do_not_parse() {
        for bad in
            ["", "pose", "kill", "kill nothing", "kill servo rc", "freeze", "freeze up", "pose-nan extra", "POSE-NAN"]
        {
            assert_eq!(Fault::parse(bad), None, "{bad:?}");
        }
    }
}
