//! The typed configuration. Every key lives in the TOML files under `config/`; there are no
//! defaults hidden in code, so the files are the one place a value is set.

use serde::{Deserialize, Deserializer};

/// A list of exactly `N` values: serde's fixed-size arrays, read from TOML, pass over any
/// values beyond the `N`th without a word, so that a fifth servo id would be ignored. Read as a
/// tuple, as serde reads an array, so that other formats (a keyframe's) see no difference.
fn exactly<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(d: D) -> Result<[T; N], D::Error> {
    d.deserialize_tuple(N, Exactly::<T, N>(std::marker::PhantomData))
}

struct Exactly<T, const N: usize>(std::marker::PhantomData<T>);

impl<'de, T: Deserialize<'de>, const N: usize> serde::de::Visitor<'de> for Exactly<T, N> {
    type Value = [T; N];

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "exactly {N} values")
    }

    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<[T; N], A::Error> {
        let mut values = Vec::with_capacity(N);
        while values.len() < N {
            match seq.next_element()? {
                Some(v) => values.push(v),
                None => return Err(serde::de::Error::invalid_length(values.len(), &self)),
            }
        }
        let mut found = N;
        while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
            found += 1;
        }
        if found > N {
            return Err(serde::de::Error::invalid_length(found, &self));
        }
        values.try_into().map_err(|_| serde::de::Error::invalid_length(N, &self))
    }
}

/// `config/default.toml`: the vehicle, the devices, the failsafes and the loop.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SystemFile {
    /// Controller profile: a file name in `profiles/` beside this file, without `.toml`.
    pub profile: String,
    /// Simulated world: a path relative to this file.
    pub world: String,
    pub vehicle: VehicleConfig,
    pub arm: ArmConfig,
    pub servo: ServoConfig,
    pub mocap: MocapConfig,
    pub rc: RcConfig,
    pub fc: FcConfig,
    pub failsafe: FailsafeConfig,
    pub mission: MissionConfig,
    pub control_loop: LoopConfig,
    pub tune: TuneBounds,
    pub supervisor: SupervisorConfig,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// Arm base origin relative to the quad's centre, body frame (FLU), metres.
    #[serde(deserialize_with = "exactly")]
    pub arm_base_offset_m: [f64; 3],
    /// Calibration: where the motion-capture rigid body's centre sits relative to the quad's
    /// true centre, body frame, metres. Subtracted from every quad pose.
    #[serde(deserialize_with = "exactly")]
    pub marker_offset_m: [f64; 3],
}

/// Delta-arm geometry (paper Table I) and joint limits.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Base reference triangle side, metres.
    pub base_side_m: f64,
    /// End-effector reference triangle side, metres.
    pub platform_side_m: f64,
    /// Upper arm length, metres.
    pub upper_arm_m: f64,
    /// Lower link length, metres.
    pub lower_link_m: f64,
    pub joint_min_deg: f64,
    pub joint_max_deg: f64,
    /// Where RESET puts the effector, arm base frame, metres.
    #[serde(deserialize_with = "exactly")]
    pub home_m: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ServoConfig {
    /// Dynamixel IDs: joint 1, joint 2, joint 3, gripper.
    #[serde(deserialize_with = "exactly")]
    pub ids: [u8; 4],
    /// Calibration: count at which each joint angle is zero.
    #[serde(deserialize_with = "exactly")]
    pub zero_counts: [f64; 4],
    /// Calibration: +1 or -1 per servo.
    #[serde(deserialize_with = "exactly")]
    pub direction: [f64; 4],
    /// Gripper jaw angle (degrees) commanded to open and to close.
    pub gripper_open_deg: f64,
    pub gripper_close_deg: f64,
    pub baud: u32,
    pub rate_hz: f64,
    /// Time to wait for a status packet, milliseconds.
    pub reply_timeout_ms: f64,
    /// Retries of a read that timed out, before the servo is reported not responding.
    pub retries: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MocapConfig {
    /// "y" (Motive's default) or "z": the up axis of the stream.
    pub up_axis: String,
    /// Rigid-body ids of the quad, the pickup place and the dropoff place.
    pub quad_id: u32,
    pub pickup_id: u32,
    pub dropoff_id: u32,
    /// Where the driver listens for NatNet frames, and the only server it accepts them from.
    pub listen: String,
    pub server: String,
    /// How long before the next frame is due the driver loans its pose sample (0: at arrival).
    /// A publish path left alone for a frame period is cold; loaned shortly before, the hop
    /// after the frame is some µs shorter (docs/realtime.md).
    pub loan_ahead_us: f64,
    /// SCHED_FIFO priority of the driver, 1..98 (below control's), or 0 for normal scheduling:
    /// the driver wakes on time for its loan ahead and for each datagram (docs/realtime.md).
    pub priority: i32,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RcConfig {
    /// Channel index (0-based) of each function.
    pub thrust_channel: usize,
    pub roll_channel: usize,
    pub pitch_channel: usize,
    pub yaw_channel: usize,
    pub mode_channel: usize,
    pub event_channel: usize,
    /// Mode channel above this (µs) means AUTO.
    pub auto_above_us: u16,
    /// Event channel upper bounds (µs) of HOVER, TRANSIT, PICK_PLACE; above the last is CHASE.
    #[serde(deserialize_with = "exactly")]
    pub event_upper_us: [u16; 3],
    /// Spektrum satellite resolution: 1024 (DSM2 22 ms) or 2048 (DSMX 11 ms).
    pub resolution: u16,
    pub baud: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct FcConfig {
    /// S.BUS channel (0-based) of thrust, roll, pitch, yaw.
    #[serde(deserialize_with = "exactly")]
    pub channels: [usize; 4],
    /// S.BUS frame rate, Hz.
    pub rate_hz: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct FailsafeConfig {
    pub pose_timeout_s: f64,
    pub pose_max_jump_m: f64,
    /// Good pose needed before POSITION_LOST ends.
    pub pose_resume_s: f64,
    /// In POSITION_LOST, how long to hold altitude before descending.
    pub position_lost_hold_s: f64,
    /// On losing position, brake open-loop from the last velocity estimate before levelling:
    /// the stick offset used (µs) and the deceleration it gives on the flight controller
    /// (m/s²), from which the brake time follows. 0 µs: level at once.
    pub brake_stick_us: f64,
    pub brake_decel_mps2: f64,
    pub rc_timeout_s: f64,
    /// The RC mode switch must hold a new position this long before the mode changes
    /// (rejects a flickering switch).
    pub rc_mode_debounce_s: f64,
    /// In AUTO with RC lost, how long to hold position before landing.
    pub rc_lost_hold_s: f64,
    pub servo_timeout_s: f64,
    /// The output stage passes RC through when PWM samples are older than this.
    pub pwm_watchdog_s: f64,
    /// Thrust stick while descending to land, µs (below the flight controller's deadband).
    pub land_thrust_us: f64,
    /// Descent speed when landing with a position fix, m/s.
    pub land_speed_mps: f64,
    /// Below this height the vehicle counts as landed and the thrust is cut.
    pub landed_height_m: f64,
    /// The geofence is the box around the mission's places grown by this margin.
    pub geofence_margin_m: f64,
    pub max_vertical_speed_mps: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MissionConfig {
    /// TRANSIT's other point, world frame.
    #[serde(deserialize_with = "exactly")]
    pub transit_target_m: [f64; 3],
    pub stay_s: f64,
    pub reached_distance_m: f64,
    pub reached_speed_mps: f64,
    /// In CHASE the dropoff may move this far either way along x; the geofence includes it.
    pub chase_half_range_m: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    pub rate_hz: f64,
    /// CPU the control loop pins itself to; the drivers, the simulator and the recorder move off it.
    pub cpu: usize,
    /// SCHED_FIFO priority, 1..99.
    pub priority: i32,
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 while the loop runs, so that idle CPUs poll instead of
    /// halting and a timer wakes the loop without an idle-state exit (the kernel drops the
    /// request when the process ends, however it ends).
    pub zero_cpu_dma_latency: bool,
    /// Keep `cpu` alone out of idle states while the loop runs (its sysfs resume-latency limit
    /// at "n/a"): it polls instead of halting; the other CPUs still halt.
    pub poll_control_cpu: bool,
    /// Wake this long before each cycle, warm the caches with a rehearsal step, and spin to
    /// the deadline; 0: just sleep to the deadline.
    pub spin_us: f64,
    /// Of that, start the warm-up this long before the deadline: the first touch of what the
    /// cycle touches (drain the inputs, loan and prewrite the outputs, rehearse the step).
    pub warm_up_us: f64,
    /// Of that, touch it all again this long before the deadline (caches go cold while
    /// spinning on this VM, so as late as it still fits); 0: no second round.
    pub rehearse_us: f64,
    /// Shift the loop's phase (at most `phase_max_shift_us` per pose) so that poses arriving
    /// at a fixed phase of the period arrive this long before a cycle; 0: never shift.
    pub pose_lead_us: f64,
    pub phase_max_shift_us: f64,
    pub deadlines: DeadlineConfig,
}

/// Per-stage deadlines, microseconds (SPEC §9 stage names).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct DeadlineConfig {
    pub wake_lateness_us: f64,
    pub compute_us: f64,
    pub cycle_us: f64,
    pub pose_age_us: f64,
    pub end_to_end_us: f64,
}

/// Bounds a `control/tune` command must respect.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct TuneBounds {
    pub kp_max: f64,
    pub ki_max: f64,
    pub kd_max: f64,
    /// Output limits must stay inside this band, µs.
    pub output_min_us: f64,
    pub output_max_us: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Which ends of a driver `up` restarts (the simulator's and control's end the run).
    pub restart: RestartPolicy,
    /// Restarts allowed within `restart_window_s` before `up` gives up on a driver.
    pub max_restarts: u32,
    pub restart_window_s: f64,
    /// The wait before a restart that follows another within `restart_window_s`, doubled for
    /// each one after it (the first is at once): a device gone for a second does not use up
    /// every restart within milliseconds.
    pub restart_backoff_s: f64,
    /// After control dies, how long the rest keep running (flight-controller watchdog).
    pub control_grace_s: f64,
    /// Control stalled (alive, but no telemetry for this long): `up` kills it, and it counts as
    /// dead from then on. Well above the flight controller's PWM watchdog, which has handed the
    /// sticks to the pilot by then, and above the host's own stalls (tens of ms).
    pub control_stall_s: f64,
    /// A driver (or, under `up`, the simulator) alive but not feeding its watchdog
    /// (`process::WatchdogFeeder`, from its main loop) for this long is killed, and restarted as
    /// if it had died (the simulator's death ends the run).
    pub driver_stall_s: f64,
    /// How long a child may take to report ready: at start-up `up` then gives up; a driver's
    /// restart not ready in time is killed and counts as one more failure.
    pub ready_timeout_s: f64,
    /// How long a serial driver waits at start for its device to appear (a USB adapter still
    /// being enumerated at boot) before it fails; at most half of `ready_timeout_s`.
    pub device_wait_s: f64,
    /// How long a child may take to exit after SIGTERM before SIGKILL; and after a SIGKILL,
    /// before `up` gives it up as stuck in the kernel (a hung device, a frozen cgroup).
    pub stop_timeout_s: f64,
}

/// When a driver that ended is started again, named as systemd's `Restart=` (the drivers'
/// units use `on-failure` too). Exit 2, a bad argument or configuration, never is: a restart
/// would fail the same way (the units' `RestartPreventExitStatus=2`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// After an exit code other than 0, or a signal other than SIGHUP, SIGINT, SIGTERM or
    /// SIGPIPE (a stall's SIGKILL included): not after a clean stop.
    OnFailure,
    Always,
    Never,
}

impl RestartPolicy {
    /// Whether a driver that exited with `code`, or was killed by `signal`, is restarted (an
    /// end not known counts as a failure).
    pub fn restarts(self, code: Option<i32>, signal: Option<i32>) -> bool {
        if code == Some(i32::from(crate::process::EXIT_CONFIG)) {
            return false;
        }
        match self {
            RestartPolicy::Always => true,
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => match (code, signal) {
                (Some(code), _) => code != 0,
                (None, Some(signal)) => ![libc::SIGHUP, libc::SIGINT, libc::SIGTERM, libc::SIGPIPE].contains(&signal),
                (None, None) => true,
            },
        }
    }

    /// As written in the configuration.
    pub fn name(self) -> &'static str {
        match self {
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Always => "always",
            RestartPolicy::Never => "never",
        }
    }
}

impl SupervisorConfig {
    /// How long to wait before a driver's restart when `earlier` restarts of it fall within
    /// the window: none for the first, then `restart_backoff_s` doubled for each earlier one
    /// after the first, at most the window itself.
    pub fn restart_delay(&self, earlier: usize) -> std::time::Duration {
        let Some(doublings) = earlier.checked_sub(1) else { return std::time::Duration::ZERO };
        let factor = 2f64.powi(i32::try_from(doublings.min(30)).unwrap_or(30));
        let delay_s = (self.restart_backoff_s * factor).min(self.restart_window_s);
        std::time::Duration::from_nanos(crate::s_to_ns(delay_s))
    }

    /// `device_wait_s` (checked finite and non-negative when the file was loaded).
    pub fn device_wait(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(crate::s_to_ns(self.device_wait_s))
    }
}

/// `config/profiles/<name>.toml`: everything that makes one controller.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileConfig {
    pub description: String,
    pub ramp: RampConfig,
    /// Cut-off of the first-order filter on the finite-difference velocity, Hz.
    pub velocity_filter_hz: f64,
    pub pid: PidSet,
    pub gripper: GripperConfig,
    pub pick: PickConfig,
    pub release: ReleaseConfig,
}

/// Position error → desired velocity. Written with its `kind` and that kind's keys; read
/// through [`RampTable`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case", try_from = "RampTable")]
pub enum RampConfig {
    /// The paper's ramp: `sign(e)·min(v_max, s_o + s_l·|e|)` outside a deadband, 0 inside.
    Paper { deadband_m: f64, start_mps: f64, slope_per_s: f64, max_mps: f64 },
    /// Continuous: `sign(e)·min(gain·|e|, sqrt(2·accel·|e|), max)`, separate horizontal and
    /// vertical limits.
    Continuous { gain_per_s: f64, accel_mps2: f64, max_xy_mps: f64, max_z_mps: f64 },
}

/// `[ramp]` as written: the keys of both kinds, each optional, so that a key of the wrong type
/// is named (serde reads an internally tagged enum through a buffer that loses the key inside
/// it), and which kind takes which keys is said once, here.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RampTable {
    kind: RampKind,
    deadband_m: Option<f64>,
    start_mps: Option<f64>,
    slope_per_s: Option<f64>,
    max_mps: Option<f64>,
    gain_per_s: Option<f64>,
    accel_mps2: Option<f64>,
    max_xy_mps: Option<f64>,
    max_z_mps: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum RampKind {
    Paper,
    Continuous,
}

impl TryFrom<RampTable> for RampConfig {
    /// serde's own wording for a missing key, so that the loader names it as `ramp.<key>`.
    type Error = String;

    fn try_from(t: RampTable) -> Result<Self, String> {
        let paper = [
            ("deadband_m", t.deadband_m),
            ("start_mps", t.start_mps),
            ("slope_per_s", t.slope_per_s),
            ("max_mps", t.max_mps),
        ];
        let continuous = [
            ("gain_per_s", t.gain_per_s),
            ("accel_mps2", t.accel_mps2),
            ("max_xy_mps", t.max_xy_mps),
            ("max_z_mps", t.max_z_mps),
        ];
        let (kind, takes, other) = match t.kind {
            RampKind::Paper => ("paper", paper, continuous),
            RampKind::Continuous => ("continuous", continuous, paper),
        };
        if let Some((key, _)) = other.iter().find(|(_, value)| value.is_some()) {
            let names: Vec<String> = takes.iter().map(|(name, _)| format!("`{name}`")).collect();
            return Err(format!("`{key}` is not a key of kind = \"{kind}\", which takes {}", names.join(", ")));
        }
        if let Some((key, _)) = takes.iter().find(|(_, value)| value.is_none()) {
            return Err(format!("missing field `{key}`"));
        }
        let [a, b, c, d] = takes.map(|(_, value)| value.unwrap_or_default());
        Ok(match t.kind {
            RampKind::Paper => RampConfig::Paper { deadband_m: a, start_mps: b, slope_per_s: c, max_mps: d },
            RampKind::Continuous => {
                RampConfig::Continuous { gain_per_s: a, accel_mps2: b, max_xy_mps: c, max_z_mps: d }
            }
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PidSet {
    pub thrust: PidConfig,
    pub pitch: PidConfig,
    pub roll: PidConfig,
    pub yaw: PidConfig,
}

impl PidSet {
    pub fn get(&self, axis: crate::msg::PidAxis) -> &PidConfig {
        use crate::msg::PidAxis;
        match axis {
            PidAxis::Thrust => &self.thrust,
            PidAxis::Pitch => &self.pitch,
            PidAxis::Roll => &self.roll,
            PidAxis::Yaw => &self.yaw,
        }
    }
}

/// One PID: velocity error (m/s; heading error in rad for yaw) → PWM µs.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PidConfig {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Cut-off of the first-order filter on the measurement's rate before `kd` acts on it, Hz;
    /// 0 leaves it unfiltered. The rate of a velocity differentiated from mocap positions is
    /// mostly pose noise.
    pub derivative_filter_hz: f64,
    pub base_us: f64,
    pub min_us: f64,
    pub max_us: f64,
    /// Clamp on the integral term's contribution, µs.
    pub i_limit_us: f64,
    /// Feed-forward of the desired velocity straight to the stick, µs per m/s.
    pub feedforward_us_per_mps: f64,
    /// Added to the output's distance from base when it is non-zero, to step over the flight
    /// controller's stick deadband, µs.
    pub deadband_compensation_us: f64,
}

/// Gripper block detection (paper Algorithm 1, and its fix).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    /// The gripper counts as having reached its commanded angle within this, degrees.
    pub reached_tolerance_deg: f64,
    /// Load (XL-320 units) at or above which the jaws count as stalled on something.
    pub load_threshold: f64,
    /// A stall inside this jaw-angle window is the block; a stall at a smaller angle (wider
    /// jaws) is the pole base. From 0 up to `reached_tolerance_deg` below the close angle
    /// disables the check, as in the paper. It must end that far below the close angle, where
    /// stalled jaws no longer read as having reached it.
    #[serde(deserialize_with = "exactly")]
    pub block_window_deg: [f64; 2],
    /// The stall must hold this long before `block grabbed`.
    pub dwell_s: f64,
}

/// How the pick is flown and reached.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PickConfig {
    /// Effector depth below the arm base at which the grasp is made, metres (negative).
    pub grasp_depth_m: f64,
    /// Effector height above the pickup marker when grasping, metres.
    pub grasp_above_marker_m: f64,
    /// Effector height above the grasp point while reaching, before descending, metres.
    pub approach_above_m: f64,
    /// Start the pick when the quad is this close (horizontally) to its pick position.
    pub start_radius_m: f64,
    /// Max quad speed to start the pick, m/s.
    pub start_speed_mps: f64,
    /// Reach target tolerance before closing the jaws, metres.
    pub reach_tolerance_m: f64,
    /// The arm aims at the block through the quad's measured motion (true) or at a fixed point
    /// below the quad (false, as in the paper).
    pub track_target: bool,
    /// Give up a reach that has not converged after this, seconds.
    pub reach_timeout_s: f64,
    /// Give up a grasp that has not detected a block after this, seconds.
    pub grasp_timeout_s: f64,
    /// Picks that may fail in a row (closed on nothing, on the pole base, timed out) before the
    /// quad waits between attempts: an empty holder is not tried three times a second.
    pub failures_before_backoff: u32,
    /// The first wait, seconds; it doubles with each further failure, up to
    /// `retry_backoff_max_s`. 0 retries at once (the paper).
    pub retry_backoff_s: f64,
    pub retry_backoff_max_s: f64,
}

/// How the block is released over the bucket.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReleaseConfig {
    /// Effector height above the bucket rim when releasing, metres.
    pub above_rim_m: f64,
    /// Bucket rim height above the dropoff marker, metres.
    pub rim_height_m: f64,
    /// Release only when the predicted landing point is within this of the bucket centre.
    pub radius_m: f64,
    /// ...and has stayed there this long, seconds (0: release on arrival, as the paper).
    pub dwell_s: f64,
    /// Feed the bucket's measured velocity forward when chasing.
    pub track_target_velocity: bool,
    /// Predict where the block lands (effector velocity × fall time) instead of assuming it
    /// drops straight down.
    pub predict_fall: bool,
}

/// `config/world/standard.toml`: the simulated world (SPEC §7).
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    pub description: String,
    pub physics_rate_hz: f64,
    pub gravity_mps2: f64,
    pub flight_controller: FlightControllerModel,
    pub gust: GustModel,
    pub mocap: MocapModel,
    pub servo: ServoModel,
    pub gripper: GripperModel,
    pub block: BlockModel,
    pub bucket: BucketModel,
    pub places: PlacesModel,
    pub rc_script: RcScript,
    /// Arm base origin relative to the quad's true centre, body frame, metres.
    #[serde(deserialize_with = "exactly")]
    pub arm_base_offset_m: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct FlightControllerModel {
    pub stick_deadband_us: f64,
    pub stick_range_us: f64,
    pub max_climb_mps: f64,
    pub climb_tau_s: f64,
    pub max_tilt_deg: f64,
    pub tilt_tau_s: f64,
    pub max_yaw_rate_dps: f64,
    pub drag_per_s: f64,
    pub actuation_delay_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct GustModel {
    pub sigma_xy_mps2: f64,
    pub sigma_z_mps2: f64,
    pub tau_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MocapModel {
    pub rate_hz: f64,
    pub latency_s: f64,
    pub position_noise_m: f64,
    pub attitude_noise_deg: f64,
    /// Rigid-body centre relative to the true centre, body frame.
    #[serde(deserialize_with = "exactly")]
    pub marker_offset_m: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ServoModel {
    pub max_speed_dps: f64,
    /// Position read back in `counts` steps over `range_deg`.
    pub counts: f64,
    pub range_deg: f64,
    pub load_noise: f64,
    pub stall_load: f64,
    pub status_rate_hz: f64,
    /// From reading the bus to the status sample being published, seconds.
    pub status_latency_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct GripperModel {
    pub open_width_m: f64,
    /// Jaw angle at which the opening reaches zero, degrees.
    pub closed_angle_deg: f64,
    pub face_length_m: f64,
    pub face_height_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct BlockModel {
    pub size_m: f64,
    pub holder_width_m: f64,
    pub holder_height_m: f64,
    /// Vertical cover of the block the jaws need to take it, metres.
    pub min_cover_m: f64,
    pub across_tolerance_m: f64,
    pub along_tolerance_m: f64,
    pub count: u32,
    pub respawn_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct BucketModel {
    pub inner_radius_m: f64,
    pub rim_height_m: f64,
    /// A block counts if it crosses the rim height this far inside the inner radius.
    pub inside_margin_m: f64,
    pub chase_half_range_m: f64,
    pub chase_speed_min_mps: f64,
    pub chase_speed_max_mps: f64,
    pub chase_mean_reverse_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PlacesModel {
    #[serde(deserialize_with = "exactly")]
    pub quad_start_m: [f64; 3],
    /// Top of the block on the pickup holder.
    #[serde(deserialize_with = "exactly")]
    pub pickup_block_top_m: [f64; 3],
    /// Bucket base centre.
    #[serde(deserialize_with = "exactly")]
    pub dropoff_m: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RcScript {
    /// The RC switches to AUTO this long after the start, seconds.
    pub auto_after_s: f64,
    pub rate_hz: f64,
    /// From the transmitter to the RC sample being published (a 16-byte frame at 115200 baud).
    pub latency_s: f64,
}

#[cfg(test)]
mod tests {
    use super::RestartPolicy;

    #[test]
    fn on_failure_restarts_a_crash_or_a_kill_but_not_a_clean_stop_and_no_policy_restarts_exit_2() {
        let on_failure = RestartPolicy::OnFailure;
        assert!(on_failure.restarts(Some(1), None));
        assert!(on_failure.restarts(None, Some(libc::SIGKILL)), "a stall's kill");
        assert!(on_failure.restarts(None, Some(libc::SIGSEGV)));
        assert!(on_failure.restarts(None, None), "an end not known");
        assert!(!on_failure.restarts(Some(0), None));
        for clean in [libc::SIGHUP, libc::SIGINT, libc::SIGTERM, libc::SIGPIPE] {
            assert!(!on_failure.restarts(None, Some(clean)), "signal {clean}");
        }
        assert!(RestartPolicy::Always.restarts(Some(0), None));
        assert!(!RestartPolicy::Never.restarts(None, Some(libc::SIGKILL)));
        for policy in [RestartPolicy::OnFailure, RestartPolicy::Always, RestartPolicy::Never] {
            assert!(!policy.restarts(Some(2), None), "{policy:?} after exit 2");
        }
    }
}
