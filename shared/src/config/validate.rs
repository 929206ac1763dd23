//! Range checks: every number a file can carry has an allowed range, named in the error.

use super::error::{Checker, ConfigError};
use super::schema::*;
use crate::kinematics::{DeltaGeometry, ServoMap, MAX_COUNT, RAD_PER_COUNT};
use crate::msg::PWM_NEUTRAL_US;
use crate::proto::dynamixel::{encode_status, encode_sync_read, encode_sync_write, max_encoded_len, StatusError};
use crate::proto::xl320::{
    POSITION_CENTER, POSITION_MAX, POSITION_RANGE_DEG, READING_ADDRESS, READING_LEN, REG_GOAL_POSITION,
};
use nalgebra::Vector3;
use std::path::Path;

type R = Result<(), ConfigError>;

fn at<'a>(file: &'a Path, prefix: &'a str) -> Checker<'a> {
    Checker { file, prefix }
}

/// What a whole-number key allows.
enum Allowed {
    Range(i128, i128),
    OneOf(&'static [i128]),
}

/// A whole-number key (or list of them) and what it allows: the one place its range is set, for
/// the range check below and for the error serde gives first on a value that does not even fit
/// the key's type (`control_loop.cpu = -1`, `servo.ids = [1, 2, 3, 300]`, `servo.baud = "fast"`).
pub(crate) struct Whole {
    /// Dotted key; no two files share a whole-number key.
    key: &'static str,
    allowed: Allowed,
    /// What the values are, shown after the rule; may be empty.
    note: &'static str,
}

/// The largest NatNet rigid-body id: the wire's ids are i32, and the driver drops negative ones.
const NATNET_ID_MAX: i128 = i32::MAX as i128;
const RC_CHANNEL_MAX: i128 = crate::msg::RC_CHANNELS as i128 - 1;
const PWM_MIN_US: i128 = crate::msg::PWM_MIN_US as i128;
const PWM_MAX_US: i128 = crate::msg::PWM_MAX_US as i128;
const RC_CHANNEL_NOTE: &str = "0-based, of the 8 channels an RC sample carries";
const NATNET_ID_NOTE: &str = "NatNet carries rigid-body ids as 32-bit signed integers";

const SERVO_IDS: Whole = Whole::range("servo.ids", 0, 252, "Dynamixel ids; 253 and up are reserved");
const SERVO_BAUD_RATES: [i128; 4] = [9600, 57600, 115_200, 1_000_000];
const SERVO_BAUD: Whole = Whole::one_of("servo.baud", &SERVO_BAUD_RATES, "the XL-320's rates");
const SERVO_RETRIES: Whole = Whole::range("servo.retries", 0, 10, "");
const MOCAP_QUAD_ID: Whole = Whole::range("mocap.quad_id", 0, NATNET_ID_MAX, NATNET_ID_NOTE);
const MOCAP_PICKUP_ID: Whole = Whole::range("mocap.pickup_id", 0, NATNET_ID_MAX, NATNET_ID_NOTE);
const MOCAP_DROPOFF_ID: Whole = Whole::range("mocap.dropoff_id", 0, NATNET_ID_MAX, NATNET_ID_NOTE);
const MOCAP_PRIORITY: Whole =
    Whole::range("mocap.priority", 0, 98, "0: normal scheduling; 1 and up: SCHED_FIFO, below control_loop.priority");
const RC_THRUST_CHANNEL: Whole = Whole::range("rc.thrust_channel", 0, RC_CHANNEL_MAX, RC_CHANNEL_NOTE);
const RC_ROLL_CHANNEL: Whole = Whole::range("rc.roll_channel", 0, RC_CHANNEL_MAX, RC_CHANNEL_NOTE);
const RC_PITCH_CHANNEL: Whole = Whole::range("rc.pitch_channel", 0, RC_CHANNEL_MAX, RC_CHANNEL_NOTE);
const RC_YAW_CHANNEL: Whole = Whole::range("rc.yaw_channel", 0, RC_CHANNEL_MAX, RC_CHANNEL_NOTE);
const RC_MODE_CHANNEL: Whole = Whole::range("rc.mode_channel", 0, RC_CHANNEL_MAX, RC_CHANNEL_NOTE);
const RC_EVENT_CHANNEL: Whole = Whole::range("rc.event_channel", 0, RC_CHANNEL_MAX, RC_CHANNEL_NOTE);
const RC_AUTO_ABOVE_US: Whole = Whole::range(
    "rc.auto_above_us",
    PWM_MIN_US,
    PWM_MAX_US - 1,
    "µs, inside the PWM range 1000..2000; AUTO is above it, so at 2000 it could never be selected",
);
const RC_EVENT_UPPER_US: Whole = Whole::range(
    "rc.event_upper_us",
    PWM_MIN_US,
    PWM_MAX_US - 1,
    "µs, inside the PWM range 1000..2000; CHASE is above the last",
);
const RC_RESOLUTION: Whole = Whole::one_of("rc.resolution", &[1024, 2048], "1024: DSM2, 2048: DSMX");
const RC_BAUD: Whole = Whole::range("rc.baud", 9600, 4_000_000, "");
const FC_CHANNELS: Whole = Whole::range("fc.channels", 0, 15, "S.BUS channels, 0-based");
const LOOP_CPU: Whole = Whole::range("control_loop.cpu", 0, 1023, "");
const LOOP_PRIORITY: Whole = Whole::range("control_loop.priority", 1, 99, "SCHED_FIFO");
const MAX_RESTARTS: Whole = Whole::range("supervisor.max_restarts", 0, 1000, "");
const FAILURES_BEFORE_BACKOFF: Whole = Whole::range("pick.failures_before_backoff", 1, 1000, "");
const BLOCK_COUNT: Whole = Whole::range("block.count", 0, 10_000, "");

/// S.BUS, the flight controller's only output (services/fc/src/output.rs): 25-byte frames at
/// 100000 baud, 8E2 (start, 8 data, parity, 2 stop bits: 12 a byte).
const SBUS_BAUD: f64 = 100_000.0;
const SBUS_FRAME_BITS: f64 = crate::proto::sbus::FRAME_LEN as f64 * 12.0;
/// The fastest `fc.rate_hz`: a frame on the line for at most 9/10 of its period, so that a gap
/// is left for the receiver to find the next frame's start by.
const SBUS_MAX_RATE_HZ: f64 = SBUS_BAUD * 9.0 / 10.0 / SBUS_FRAME_BITS;

/// The share of each period the servo driver gives its bus (services/servo/src/serve.rs).
const SERVO_BUS_SHARE: f64 = 0.95;
/// Bits a byte on the servo line (start, 8 data, stop), as the servo driver counts them.
const SERVO_BITS_PER_BYTE: f64 = 10.0;
/// The fewest samples a failsafe timeout (`failsafe.servo_timeout_s`, `pose_timeout_s`,
/// `rc_timeout_s`) must hold, from the real drivers and the simulated world alike.
const SAMPLES_PER_TIMEOUT: f64 = 2.0;
/// The longest a Spektrum satellite takes between frames, seconds (22 ms systems).
const SLOWEST_RC_FRAME_S: f64 = 0.022;
/// Control periods `failsafe.pwm_watchdog_s` must hold at least.
const PWM_WATCHDOG_PERIODS: f64 = 3.0;

/// Every whole-number key of the system file, the profiles and the world.
const WHOLE: [&Whole; 23] = [
    &SERVO_IDS,
    &SERVO_BAUD,
    &SERVO_RETRIES,
    &MOCAP_QUAD_ID,
    &MOCAP_PICKUP_ID,
    &MOCAP_DROPOFF_ID,
    &MOCAP_PRIORITY,
    &RC_THRUST_CHANNEL,
    &RC_ROLL_CHANNEL,
    &RC_PITCH_CHANNEL,
    &RC_YAW_CHANNEL,
    &RC_MODE_CHANNEL,
    &RC_EVENT_CHANNEL,
    &RC_AUTO_ABOVE_US,
    &RC_EVENT_UPPER_US,
    &RC_RESOLUTION,
    &RC_BAUD,
    &FC_CHANNELS,
    &LOOP_CPU,
    &LOOP_PRIORITY,
    &MAX_RESTARTS,
    &FAILURES_BEFORE_BACKOFF,
    &BLOCK_COUNT,
];

impl Whole {
    const fn range(key: &'static str, min: i128, max: i128, note: &'static str) -> Self {
        Self { key, allowed: Allowed::Range(min, max), note }
    }

    const fn one_of(key: &'static str, values: &'static [i128], note: &'static str) -> Self {
        Self { key, allowed: Allowed::OneOf(values), note }
    }

    fn admits(&self, value: i128) -> bool {
        match self.allowed {
            Allowed::Range(min, max) => (min..=max).contains(&value),
            Allowed::OneOf(values) => values.contains(&value),
        }
    }

    /// "must be …", for the key or for each element of it.
    fn allowed(&self) -> String {
        let rule = match self.allowed {
            Allowed::Range(min, max) => format!("must be a whole number from {min} to {max}"),
            Allowed::OneOf(values) => {
                let values: Vec<String> = values.iter().map(i128::to_string).collect();
                format!("must be one of {}", values.join(", "))
            }
        };
        if self.note.is_empty() {
            rule
        } else {
            format!("{rule} ({})", self.note)
        }
    }

    fn check(&self, file: &Path, value: impl Into<i128>) -> R {
        let value = value.into();
        if self.admits(value) {
            Ok(())
        } else {
            Err(at(file, "").invalid(self.key, value, self.allowed()))
        }
    }

    /// Each element of the list `values` must be allowed.
    fn check_each<T: Copy + Into<i128> + std::fmt::Debug>(&self, file: &Path, values: &[T]) -> R {
        match values.iter().position(|v| !self.admits((*v).into())) {
            None => Ok(()),
            Some(i) => {
                Err(at(file, "").invalid(self.key, format!("{values:?}"), format!("element {i} {}", self.allowed())))
            }
        }
    }
}

/// What a key that takes one of a few words allows, for a message that serde gives without it
/// (a missing tag).
pub(crate) fn allowed_word(key: &str) -> Option<String> {
    (key == "ramp.kind").then(|| {
        "must be \"paper\" (the paper's ramp: deadband_m, start_mps, slope_per_s, max_mps) or \"continuous\" \
         (gain_per_s, accel_mps2, max_xy_mps, max_z_mps)"
            .to_string()
    })
}

/// What the whole-number key `key` (dotted, as serde names it: `servo.ids[3]` for an element)
/// allows, if it is one.
pub(crate) fn allowed_whole(key: &str) -> Option<String> {
    let (base, element) = match key.strip_suffix(']').and_then(|k| k.split_once('[')) {
        Some((base, index)) => (base, Some(index)),
        None => (key, None),
    };
    let whole = WHOLE.iter().find(|w| w.key == base)?;
    Some(match element {
        Some(i) => format!("element {i} {}", whole.allowed()),
        None => whole.allowed(),
    })
}

pub fn system(file: &Path, s: &SystemFile) -> R {
    let c = at(file, "vehicle");
    c.vec3("arm_base_offset_m", s.vehicle.arm_base_offset_m, -1.0, 1.0)?;
    c.vec3("marker_offset_m", s.vehicle.marker_offset_m, -0.5, 0.5)?;

    let c = at(file, "arm");
    let a = &s.arm;
    c.range("base_side_m", a.base_side_m, 0.01, 2.0)?;
    c.range("platform_side_m", a.platform_side_m, 0.001, 2.0)?;
    c.range("upper_arm_m", a.upper_arm_m, 0.01, 2.0)?;
    c.range("lower_link_m", a.lower_link_m, 0.01, 3.0)?;
    c.range("joint_min_deg", a.joint_min_deg, -90.0, 90.0)?;
    c.range("joint_max_deg", a.joint_max_deg, -90.0, 120.0)?;
    c.ordered("joint_min_deg", a.joint_min_deg, "joint_max_deg", a.joint_max_deg)?;
    c.vec3("home_m", a.home_m, -3.0, 3.0)?;
    if a.home_m[2] >= 0.0 {
        return Err(c.invalid("home_m", format!("{:?}", a.home_m), "z must be negative (below the base)"));
    }
    let geometry = DeltaGeometry::from_config(a);
    if let Err(e) = geometry.ik(Vector3::from(a.home_m)) {
        let allowed = format!("must be a point the arm can reach ({e}){}", axis_reach(&geometry));
        return Err(c.invalid("home_m", format!("{:?}", a.home_m), allowed));
    }

    let c = at(file, "servo");
    let sv = &s.servo;
    SERVO_IDS.check_each(file, &sv.ids)?;
    c.distinct_elements(
        "ids",
        &sv.ids.map(u64::from),
        &["joint 1", "joint 2", "joint 3", "gripper"],
        "each servo on the bus needs its own id",
    )?;
    for (i, z) in sv.zero_counts.iter().enumerate() {
        if !(z.is_finite() && (0.0..=1023.0).contains(z)) {
            return Err(c.invalid(
                "zero_counts",
                format!("{:?}", sv.zero_counts),
                format!("element {i} must be 0..1023"),
            ));
        }
    }
    for (i, d) in sv.direction.iter().enumerate() {
        if *d != 1.0 && *d != -1.0 {
            return Err(c.invalid("direction", format!("{:?}", sv.direction), format!("element {i} must be 1 or -1")));
        }
    }
    c.range("gripper_open_deg", sv.gripper_open_deg, -150.0, 150.0)?;
    c.range("gripper_close_deg", sv.gripper_close_deg, -150.0, 150.0)?;
    if sv.gripper_open_deg >= sv.gripper_close_deg {
        let allowed = format!(
            "must be below `servo.gripper_close_deg` ({}): the jaws close toward larger angles",
            sv.gripper_close_deg
        );
        return Err(c.invalid("gripper_open_deg", sv.gripper_open_deg, allowed));
    }
    calibration_reaches(file, a, sv)?;
    SERVO_BAUD.check(file, sv.baud)?;
    c.range("rate_hz", sv.rate_hz, 1.0, 1000.0)?;
    c.range("reply_timeout_ms", sv.reply_timeout_ms, 0.1, 1000.0)?;
    SERVO_RETRIES.check(file, sv.retries)?;

    let c = at(file, "mocap");
    let m = &s.mocap;
    if m.up_axis != "y" && m.up_axis != "z" {
        return Err(c.invalid("up_axis", format!("{:?}", m.up_axis), "must be \"y\" (Motive's default) or \"z\""));
    }
    MOCAP_QUAD_ID.check(file, m.quad_id)?;
    MOCAP_PICKUP_ID.check(file, m.pickup_id)?;
    MOCAP_DROPOFF_ID.check(file, m.dropoff_id)?;
    c.distinct(
        &[("quad_id", m.quad_id.into()), ("pickup_id", m.pickup_id.into()), ("dropoff_id", m.dropoff_id.into())],
        "each rigid body needs its own id",
    )?;
    let listen = socket_addr(&c, "listen", &m.listen)?;
    if listen.port() == 0 {
        let allowed = "must give a port: with 0 the kernel picks one, which the NatNet server cannot know to send to \
                       (`--listen` takes 0, for a test that tells the sender)";
        return Err(c.invalid("listen", format!("{:?}", m.listen), allowed));
    }
    if let Some(why) = crate::values::not_a_source(&socket_addr(&c, "server", &m.server)?) {
        return Err(c.invalid("server", format!("{:?}", m.server), format!("must be the NatNet server's: {why}")));
    }
    c.range("loan_ahead_us", m.loan_ahead_us, 0.0, 10_000.0)?;
    // Below control_loop.priority too: checked with it, once it is known to be one.
    MOCAP_PRIORITY.check(file, m.priority)?;

    let c = at(file, "rc");
    let r = &s.rc;
    let channels = [
        (&RC_THRUST_CHANNEL, r.thrust_channel),
        (&RC_ROLL_CHANNEL, r.roll_channel),
        (&RC_PITCH_CHANNEL, r.pitch_channel),
        (&RC_YAW_CHANNEL, r.yaw_channel),
        (&RC_MODE_CHANNEL, r.mode_channel),
        (&RC_EVENT_CHANNEL, r.event_channel),
    ];
    for (whole, ch) in channels {
        whole.check(file, ch as u64)?;
    }
    let channels = channels.map(|(whole, ch)| (whole.key.trim_start_matches("rc."), ch as u64));
    c.distinct(&channels, "each function needs its own receiver channel")?;
    RC_AUTO_ABOVE_US.check(file, r.auto_above_us)?;
    RC_EVENT_UPPER_US.check_each(file, &r.event_upper_us)?;
    if !(r.event_upper_us[0] < r.event_upper_us[1] && r.event_upper_us[1] < r.event_upper_us[2]) {
        return Err(c.invalid(
            "event_upper_us",
            format!("{:?}", r.event_upper_us),
            "must be strictly increasing (the upper bounds of HOVER, TRANSIT and PICK_PLACE)",
        ));
    }
    RC_RESOLUTION.check(file, r.resolution)?;
    RC_BAUD.check(file, r.baud)?;

    let c = at(file, "fc");
    let fc_channels = s.fc.channels.map(|ch| ch as u64);
    FC_CHANNELS.check_each(file, &fc_channels)?;
    c.distinct_elements(
        "channels",
        &fc_channels,
        &["thrust", "roll", "pitch", "yaw"],
        "each stick needs its own S.BUS channel",
    )?;
    if !(10.0..=SBUS_MAX_RATE_HZ).contains(&s.fc.rate_hz) {
        let frame_ms = SBUS_FRAME_BITS / SBUS_BAUD * 1e3;
        let allowed = format!(
            "must be a number from 10 to {SBUS_MAX_RATE_HZ}: an S.BUS frame ({} bytes at 100000 baud 8E2, 12 bits a \
             byte) is {frame_ms:.1} ms on the line, and must leave a tenth of its period as the gap before the next \
             (above {:.0} Hz frames would queue in the UART, ever later)",
            crate::proto::sbus::FRAME_LEN,
            1e3 / frame_ms
        );
        return Err(c.invalid("rate_hz", s.fc.rate_hz, allowed));
    }

    let c = at(file, "failsafe");
    let f = &s.failsafe;
    c.range("pose_timeout_s", f.pose_timeout_s, 0.001, 10.0)?;
    c.range("pose_max_jump_m", f.pose_max_jump_m, 0.001, 10.0)?;
    c.range("pose_resume_s", f.pose_resume_s, 0.0, 60.0)?;
    c.range("position_lost_hold_s", f.position_lost_hold_s, 0.0, 60.0)?;
    c.range("brake_stick_us", f.brake_stick_us, 0.0, 400.0)?;
    c.range("brake_decel_mps2", f.brake_decel_mps2, 0.1, 20.0)?;
    c.range("rc_timeout_s", f.rc_timeout_s, 0.001, 10.0)?;
    c.range("rc_mode_debounce_s", f.rc_mode_debounce_s, 0.0, 5.0)?;
    c.range("rc_lost_hold_s", f.rc_lost_hold_s, 0.0, 60.0)?;
    c.range("servo_timeout_s", f.servo_timeout_s, 0.001, 10.0)?;
    c.range("pwm_watchdog_s", f.pwm_watchdog_s, 0.001, 10.0)?;
    c.range("land_thrust_us", f.land_thrust_us, 1000.0, 1500.0)?;
    if f.land_thrust_us >= f64::from(PWM_NEUTRAL_US) {
        let allowed = format!("must be below {PWM_NEUTRAL_US} (the neutral stick): a landing must descend");
        return Err(c.invalid("land_thrust_us", f.land_thrust_us, allowed));
    }
    c.range("land_speed_mps", f.land_speed_mps, 0.05, 1.5)?;
    c.range("landed_height_m", f.landed_height_m, 0.0, 1.0)?;
    c.range("geofence_margin_m", f.geofence_margin_m, 0.1, 100.0)?;
    c.range("max_vertical_speed_mps", f.max_vertical_speed_mps, 0.1, 20.0)?;
    let min_timeout_s = SAMPLES_PER_TIMEOUT * SLOWEST_RC_FRAME_S;
    if f.rc_timeout_s < min_timeout_s {
        let allowed = format!(
            "must be at least {SAMPLES_PER_TIMEOUT} × {} ms = {min_timeout_s} s: a Spektrum satellite sends a frame \
             every 11 or 22 ms, and the flight core counts the RC missing when none came for that long",
            SLOWEST_RC_FRAME_S * 1e3
        );
        return Err(c.invalid("rc_timeout_s", f.rc_timeout_s, allowed));
    }
    let climbed_m = f.max_vertical_speed_mps * f.pose_timeout_s;
    if f.pose_max_jump_m <= climbed_m {
        let allowed = format!(
            "must be more than `failsafe.max_vertical_speed_mps` ({}) × `failsafe.pose_timeout_s` ({}) = \
             {climbed_m} m: poses up to that far apart are compared, and a vehicle climbing as fast as the failsafe \
             lets it would have its poses refused as jumps",
            f.max_vertical_speed_mps, f.pose_timeout_s
        );
        return Err(c.invalid("pose_max_jump_m", f.pose_max_jump_m, allowed));
    }

    let c = at(file, "mission");
    let mi = &s.mission;
    c.vec3("transit_target_m", mi.transit_target_m, -100.0, 100.0)?;
    above_the_floor(&c, "transit_target_m", mi.transit_target_m)?;
    c.range("stay_s", mi.stay_s, 0.0, 600.0)?;
    c.range("reached_distance_m", mi.reached_distance_m, 0.001, 10.0)?;
    c.range("reached_speed_mps", mi.reached_speed_mps, 0.001, 10.0)?;
    c.range("chase_half_range_m", mi.chase_half_range_m, 0.0, 100.0)?;

    let c = at(file, "control_loop");
    let l = &s.control_loop;
    c.range("rate_hz", l.rate_hz, 10.0, super::MAX_LOOP_RATE_HZ)?;
    let min_watchdog_s = PWM_WATCHDOG_PERIODS / l.rate_hz;
    if f.pwm_watchdog_s < min_watchdog_s {
        let allowed = format!(
            "must be at least {PWM_WATCHDOG_PERIODS} / `control_loop.rate_hz` ({}) = {min_watchdog_s} s: the flight \
             controller hands the sticks to the pilot when no PWM came for that long, which a cycle or two woken \
             late must not do",
            l.rate_hz
        );
        return Err(at(file, "failsafe").invalid("pwm_watchdog_s", f.pwm_watchdog_s, allowed));
    }
    LOOP_CPU.check(file, l.cpu as u64)?;
    LOOP_PRIORITY.check(file, l.priority)?;
    // mocap.priority is 0 or 1..98 (checked above); a SCHED_FIFO one must also be below control's.
    if m.priority != 0 && m.priority >= l.priority {
        let allowed = if l.priority > 1 {
            format!(
                "must be 0 (normal scheduling) or from 1 to {}, below control_loop.priority ({})",
                l.priority - 1,
                l.priority
            )
        } else {
            format!("must be 0 (normal scheduling): control_loop.priority ({}) leaves none below it", l.priority)
        };
        return Err(at(file, "mocap").invalid("priority", m.priority, allowed));
    }
    c.range("spin_us", l.spin_us, 0.0, super::max_spin_us(l.rate_hz))?;
    c.range("warm_up_us", l.warm_up_us, 0.0, 0.5e6 / l.rate_hz)?;
    c.ordered("warm_up_us", l.warm_up_us, "spin_us", l.spin_us)?;
    c.range("rehearse_us", l.rehearse_us, 0.0, 0.5e6 / l.rate_hz)?;
    c.ordered("rehearse_us", l.rehearse_us, "warm_up_us", l.warm_up_us)?;
    c.range("pose_lead_us", l.pose_lead_us, 0.0, 0.5e6 / l.rate_hz)?;
    c.range("phase_max_shift_us", l.phase_max_shift_us, 0.1, 0.1e6 / l.rate_hz)?;
    let c = at(file, "control_loop.deadlines");
    let d = &l.deadlines;
    for (key, v) in [
        ("wake_lateness_us", d.wake_lateness_us),
        ("compute_us", d.compute_us),
        ("cycle_us", d.cycle_us),
        ("pose_age_us", d.pose_age_us),
        ("end_to_end_us", d.end_to_end_us),
    ] {
        c.range(key, v, 0.1, 1e7)?;
    }

    let c = at(file, "tune");
    let t = &s.tune;
    c.range("kp_max", t.kp_max, 0.0, 1e6)?;
    c.range("ki_max", t.ki_max, 0.0, 1e6)?;
    c.range("kd_max", t.kd_max, 0.0, 1e6)?;
    c.range("output_min_us", t.output_min_us, 1000.0, 2000.0)?;
    c.range("output_max_us", t.output_max_us, 1000.0, 2000.0)?;
    c.ordered("output_min_us", t.output_min_us, "output_max_us", t.output_max_us)?;

    let c = at(file, "supervisor");
    let sp = &s.supervisor;
    MAX_RESTARTS.check(file, sp.max_restarts)?;
    c.range("restart_window_s", sp.restart_window_s, 0.1, 3600.0)?;
    c.range("restart_backoff_s", sp.restart_backoff_s, 0.0, 60.0)?;
    c.range("control_grace_s", sp.control_grace_s, 0.0, 600.0)?;
    c.range("control_stall_s", sp.control_stall_s, 0.1, 600.0)?;
    // The flight controller rides out a shorter silence, flying control's last PWM until its
    // watchdog: a control killed for one would lose the sticks it still had.
    let watchdog_s = s.failsafe.pwm_watchdog_s;
    if sp.control_stall_s <= watchdog_s {
        let allowed = format!(
            "must be above `failsafe.pwm_watchdog_s` ({watchdog_s} s): a control silent for less still has the \
             sticks (the flight controller passes the RC through only after that)"
        );
        return Err(c.invalid("control_stall_s", sp.control_stall_s, allowed));
    }
    c.range("driver_stall_s", sp.driver_stall_s, 0.1, 600.0)?;
    // The servo driver feeds its watchdog once a cycle, and a cycle may wait out a silent
    // servo's tries: a stall must be well above the longest cycle.
    let sv = &s.servo;
    let servo_cycle_s = 1.0 / sv.rate_hz + (f64::from(sv.retries) + 1.0) * sv.reply_timeout_ms / 1000.0;
    if sp.driver_stall_s < 2.0 * servo_cycle_s {
        let allowed = format!(
            "must be at least twice the servo driver's longest cycle, 1/servo.rate_hz + (servo.retries + 1) × \
             servo.reply_timeout_ms = {servo_cycle_s:.3} s"
        );
        return Err(c.invalid("driver_stall_s", sp.driver_stall_s, allowed));
    }
    c.range("ready_timeout_s", sp.ready_timeout_s, 0.1, 600.0)?;
    c.range("device_wait_s", sp.device_wait_s, 0.0, 600.0)?;
    // The wait comes before the port and the IPC are opened, within the same ready timeout.
    if sp.device_wait_s > sp.ready_timeout_s / 2.0 {
        let allowed = format!("must not exceed half of `supervisor.ready_timeout_s` ({} s)", sp.ready_timeout_s / 2.0);
        return Err(c.invalid("device_wait_s", sp.device_wait_s, allowed));
    }
    c.range("stop_timeout_s", sp.stop_timeout_s, 0.1, 600.0)?;
    // Last, as it spans [servo] and [failsafe]; after the stall check, which names its own keys.
    servo_timing(file, s)
}

/// Degrees per XL-320 position count.
fn deg_per_count() -> f64 {
    RAD_PER_COUNT.to_degrees()
}

/// Every angle a servo is sent to (the joints' whole range, which inverse kinematics keeps
/// to; the gripper's open and close angles) must map to a position count: a goal that does not
/// is dropped, and the servo silently keeps its last one.
fn calibration_reaches(file: &Path, a: &ArmConfig, sv: &ServoConfig) -> R {
    let map = ServoMap::from_config(sv);
    let angles = [
        ("arm", "joint_min_deg", a.joint_min_deg, [0, 1, 2].as_slice()),
        ("arm", "joint_max_deg", a.joint_max_deg, &[0, 1, 2]),
        ("servo", "gripper_open_deg", sv.gripper_open_deg, &[3]),
        ("servo", "gripper_close_deg", sv.gripper_close_deg, &[3]),
    ];
    for (table, key, deg, servos) in angles {
        for &i in servos {
            if map.counts(i, deg.to_radians()).is_some() {
                continue;
            }
            let (zero, dir) = (sv.zero_counts[i], sv.direction[i]);
            let count = zero + deg / (deg_per_count() * dir);
            let ends = [0.0, f64::from(MAX_COUNT)].map(|c| (c - zero) * deg_per_count() * dir);
            let (low, high) = (ends[0].min(ends[1]), ends[0].max(ends[1]));
            let servo = ["joint 1", "joint 2", "joint 3", "gripper"][i];
            let sent = if i < 3 { " (inverse kinematics may send a joint anywhere between its limits)" } else { "" };
            let allowed = format!(
                "must map to a position count from 0 to {MAX_COUNT}, but `servo.zero_counts[{i}]` ({zero}) and \
                 `servo.direction[{i}]` ({dir}) of the {servo} servo take it to {count:.0}{sent}; through them \
                 counts 0 to {MAX_COUNT} are {low:.1}° to {high:.1}°"
            );
            return Err(at(file, table).invalid(key, deg, allowed));
        }
    }
    Ok(())
}

/// The heights the arm reaches straight below its base (1 mm apart), for a message.
pub(crate) fn axis_reach(geometry: &DeltaGeometry) -> String {
    let reached: Vec<f64> = (1..=3000)
        .map(|mm| -f64::from(mm) / 1000.0)
        .filter(|z| geometry.is_reachable(Vector3::new(0.0, 0.0, *z)))
        .collect();
    match (reached.last(), reached.first()) {
        (Some(low), Some(high)) => format!("; straight below its base it reaches z from {low:.3} to {high:.3} m"),
        _ => "; it reaches no point straight below its base".to_string(),
    }
}

/// Bytes of one servo driver cycle when every servo answers, as services/servo/src/driver.rs
/// sends them: the goals' sync write, the readings' sync read, and each servo's reply.
fn servo_cycle_bytes(sv: &ServoConfig) -> [(&'static str, usize); 3] {
    const ROOM: usize = max_encoded_len(4 + 4 * 3);
    let mut out = [0u8; ROOM];
    let goals = sv.ids.map(|id| (id, POSITION_CENTER.to_le_bytes()));
    let goal_write = encode_sync_write(REG_GOAL_POSITION.address, &goals, &mut out).unwrap_or(ROOM);
    let sync_read = encode_sync_read(READING_ADDRESS, READING_LEN, &sv.ids, &mut out).unwrap_or(ROOM);
    let readings = [0u8; READING_LEN as usize];
    let replies: usize =
        sv.ids.iter().map(|&id| encode_status(id, StatusError(0), &readings, &mut out).unwrap_or(ROOM)).sum();
    [("the goal write", goal_write), ("the readings' sync read", sync_read), ("the servos' replies", replies)]
}

/// The servo driver's cycle must fit its period: the bus time at `servo.baud`, and with it one
/// reply waited out for `servo.reply_timeout_ms`. Its status must come often enough for
/// `failsafe.servo_timeout_s`, which resets the arm without it.
fn servo_timing(file: &Path, s: &SystemFile) -> R {
    let c = at(file, "servo");
    let sv = &s.servo;
    let timeout_s = s.failsafe.servo_timeout_s;
    let min_rate_hz = SAMPLES_PER_TIMEOUT / timeout_s;
    if sv.rate_hz < min_rate_hz {
        let allowed = format!(
            "must be at least {SAMPLES_PER_TIMEOUT} / `failsafe.servo_timeout_s` ({timeout_s} s) = \
             {min_rate_hz} Hz: the arm is reset as a servo missing when no status came for that long, so it must \
             hold {SAMPLES_PER_TIMEOUT} status samples at least"
        );
        return Err(c.invalid("rate_hz", sv.rate_hz, allowed));
    }
    let bus_ms = SERVO_BUS_SHARE * 1e3 / sv.rate_hz;
    let packets = servo_cycle_bytes(sv);
    let bytes: usize = packets.iter().map(|(_, n)| n).sum();
    let wire_ms = |baud: f64| bytes as f64 * SERVO_BITS_PER_BYTE * 1e3 / baud;
    let cycle_ms = wire_ms(f64::from(sv.baud));
    let told: Vec<String> = packets.iter().map(|(what, n)| format!("{what} {n}")).collect();
    let share =
        format!("{:.0}% of a period of `servo.rate_hz` ({bus_ms:.2} ms at {} Hz)", SERVO_BUS_SHARE * 100.0, sv.rate_hz);
    if cycle_ms > bus_ms {
        let fitting: Vec<String> =
            SERVO_BAUD_RATES.iter().filter(|&&b| wire_ms(b as f64) <= bus_ms).map(|b| b.to_string()).collect();
        let fitting = if fitting.is_empty() {
            "none of the XL-320's rates does: lower `servo.rate_hz`".to_string()
        } else {
            format!("{} (or a lower `servo.rate_hz`)", fitting.join(", "))
        };
        let allowed = format!(
            "must carry a cycle's {bytes} bytes ({}) within {share}, but takes {cycle_ms:.2} ms for them; fitting: \
             {fitting}",
            told.join(", ")
        );
        return Err(c.invalid("baud", sv.baud, allowed));
    }
    if cycle_ms + sv.reply_timeout_ms > bus_ms {
        let allowed = format!(
            "must be at most {:.2} ms: a cycle whose one late reply is waited out, its {bytes} bytes ({cycle_ms:.2} \
             ms at {} baud) and the reply timeout, must fit within {share}",
            bus_ms - cycle_ms,
            sv.baud
        );
        return Err(c.invalid("reply_timeout_ms", sv.reply_timeout_ms, allowed));
    }
    Ok(())
}

/// A place the quad flies to or a thing sits: not below the floor (z = 0), where the
/// simulator's ground stops the quad and the blocks.
fn above_the_floor(c: &Checker, key: &str, point: [f64; 3]) -> R {
    if point[2] >= 0.0 {
        return Ok(());
    }
    let allowed = "element 2 (z) must be 0 or more: the floor is at z = 0 (the simulator's ground, which stops the \
                   quad and the blocks)";
    Err(c.invalid(key, format!("{point:?}"), allowed))
}

fn socket_addr(c: &Checker, key: &str, v: &str) -> Result<std::net::SocketAddr, ConfigError> {
    v.parse::<std::net::SocketAddr>()
        .map_err(|_| c.invalid(key, format!("{v:?}"), format!("must be {}", crate::values::SOCKET_ADDRESS_FORM)))
}

/// A profile's range whose bounds the system file sets, refused naming where they are set
/// (live tuning is held to the same bounds).
fn bounded_by(checked: R, bounds: &str) -> R {
    checked.map_err(|e| match e {
        ConfigError::Invalid { file, key, value, allowed } => ConfigError::Invalid {
            file,
            key,
            value,
            allowed: format!("{allowed} ({bounds} of the system configuration)"),
        },
        other => other,
    })
}

pub fn profile(file: &Path, p: &ProfileConfig, s: &SystemFile) -> R {
    let c = at(file, "ramp");
    match p.ramp {
        RampConfig::Paper { deadband_m, start_mps, slope_per_s, max_mps } => {
            c.range("deadband_m", deadband_m, 0.0, 1.0)?;
            c.range("start_mps", start_mps, 0.0, 5.0)?;
            c.range("slope_per_s", slope_per_s, 0.0, 50.0)?;
            c.range("max_mps", max_mps, 0.01, 10.0)?;
        }
        RampConfig::Continuous { gain_per_s, accel_mps2, max_xy_mps, max_z_mps } => {
            c.range("gain_per_s", gain_per_s, 0.01, 50.0)?;
            c.range("accel_mps2", accel_mps2, 0.01, 50.0)?;
            c.range("max_xy_mps", max_xy_mps, 0.01, 10.0)?;
            c.range("max_z_mps", max_z_mps, 0.01, 10.0)?;
        }
    }
    at(file, "").range("velocity_filter_hz", p.velocity_filter_hz, 0.1, 1000.0)?;
    for (name, pid) in [("thrust", &p.pid.thrust), ("pitch", &p.pid.pitch), ("roll", &p.pid.roll), ("yaw", &p.pid.yaw)]
    {
        let prefix = format!("pid.{name}");
        let c = at(file, &prefix);
        bounded_by(c.range("kp", pid.kp, 0.0, s.tune.kp_max), "the most: `tune.kp_max`")?;
        bounded_by(c.range("ki", pid.ki, 0.0, s.tune.ki_max), "the most: `tune.ki_max`")?;
        bounded_by(c.range("kd", pid.kd, 0.0, s.tune.kd_max), "the most: `tune.kd_max`")?;
        c.range("derivative_filter_hz", pid.derivative_filter_hz, 0.0, 500.0)?;
        c.range("base_us", pid.base_us, 1000.0, 2000.0)?;
        let output = "the bounds: `tune.output_min_us` and `tune.output_max_us`";
        bounded_by(c.range("min_us", pid.min_us, s.tune.output_min_us, s.tune.output_max_us), output)?;
        bounded_by(c.range("max_us", pid.max_us, s.tune.output_min_us, s.tune.output_max_us), output)?;
        c.ordered("min_us", pid.min_us, "max_us", pid.max_us)?;
        c.ordered("min_us", pid.min_us, "base_us", pid.base_us)?;
        c.ordered("base_us", pid.base_us, "max_us", pid.max_us)?;
        c.range("i_limit_us", pid.i_limit_us, 0.0, 1000.0)?;
        c.range("feedforward_us_per_mps", pid.feedforward_us_per_mps, 0.0, 10_000.0)?;
        c.range("deadband_compensation_us", pid.deadband_compensation_us, 0.0, 200.0)?;
    }
    let c = at(file, "gripper");
    let g = &p.gripper;
    c.range("reached_tolerance_deg", g.reached_tolerance_deg, 0.0, 90.0)?;
    c.range("load_threshold", g.load_threshold, 0.0, 1023.0)?;
    c.range("block_window_deg", g.block_window_deg[0], -360.0, 360.0)?;
    c.range("block_window_deg", g.block_window_deg[1], -360.0, 360.0)?;
    c.ordered("block_window_deg", g.block_window_deg[0], "block_window_deg", g.block_window_deg[1])?;
    c.range("dwell_s", g.dwell_s, 0.0, 10.0)?;
    // Jaws within the tolerance of the angle they were sent to have reached it: no block.
    let (open, close) = (s.servo.gripper_open_deg, s.servo.gripper_close_deg);
    let tolerance = g.reached_tolerance_deg;
    if close - open < tolerance {
        let allowed = format!(
            "must not exceed `servo.gripper_close_deg` − `servo.gripper_open_deg` ({close} − {open}): jaws still \
             open would read as closed, a miss before they move"
        );
        return Err(c.invalid("reached_tolerance_deg", tolerance, allowed));
    }
    if g.block_window_deg[1] > close - tolerance {
        let allowed = format!(
            "must end at most {}, `gripper.reached_tolerance_deg` ({tolerance}) below `servo.gripper_close_deg` \
             ({close}): jaws stalled on a block nearer the close angle read as having reached it, no block",
            close - tolerance
        );
        return Err(c.invalid("block_window_deg", format!("{:?}", g.block_window_deg), allowed));
    }
    let c = at(file, "pick");
    let k = &p.pick;
    c.range("grasp_depth_m", k.grasp_depth_m, -3.0, -0.001)?;
    let geometry = DeltaGeometry::from_config(&s.arm);
    if let Err(e) = geometry.ik(Vector3::new(0.0, 0.0, k.grasp_depth_m)) {
        let allowed = format!(
            "must put the grasp point, straight below the arm's base, where the arm can reach ({e}){}",
            axis_reach(&geometry)
        );
        return Err(c.invalid("grasp_depth_m", k.grasp_depth_m, allowed));
    }
    c.range("grasp_above_marker_m", k.grasp_above_marker_m, -0.5, 0.5)?;
    c.range("approach_above_m", k.approach_above_m, 0.0, 0.5)?;
    let approach_m = k.grasp_depth_m + k.approach_above_m;
    if let Err(e) = geometry.ik(Vector3::new(0.0, 0.0, approach_m)) {
        let allowed = format!(
            "must put the approach point, this above `pick.grasp_depth_m` ({}), straight below the arm's base, \
             where the arm can reach (at {approach_m:.3} m {e}){}",
            k.grasp_depth_m,
            axis_reach(&geometry)
        );
        return Err(c.invalid("approach_above_m", k.approach_above_m, allowed));
    }
    c.range("start_radius_m", k.start_radius_m, 0.001, 2.0)?;
    c.range("start_speed_mps", k.start_speed_mps, 0.001, 5.0)?;
    c.range("reach_tolerance_m", k.reach_tolerance_m, 0.0001, 0.5)?;
    c.range("reach_timeout_s", k.reach_timeout_s, 0.01, 60.0)?;
    c.range("grasp_timeout_s", k.grasp_timeout_s, 0.01, 60.0)?;
    FAILURES_BEFORE_BACKOFF.check(file, k.failures_before_backoff)?;
    c.range("retry_backoff_s", k.retry_backoff_s, 0.0, 600.0)?;
    c.range("retry_backoff_max_s", k.retry_backoff_max_s, 0.0, 600.0)?;
    c.ordered("retry_backoff_s", k.retry_backoff_s, "retry_backoff_max_s", k.retry_backoff_max_s)?;
    let c = at(file, "release");
    let r = &p.release;
    c.range("above_rim_m", r.above_rim_m, 0.0, 3.0)?;
    c.range("rim_height_m", r.rim_height_m, 0.0, 3.0)?;
    c.range("radius_m", r.radius_m, 0.001, 2.0)?;
    c.range("dwell_s", r.dwell_s, 0.0, 10.0)?;
    Ok(())
}

/// The world against the system file that names it and the profile that flies in it.
pub fn world_of_system(
    file: &Path,
    w: &WorldConfig,
    (system_file, s): (&Path, &SystemFile),
    (profile_file, p): (&Path, &ProfileConfig),
) -> R {
    let rate_hz = s.control_loop.rate_hz;
    if w.physics_rate_hz != rate_hz {
        let allowed = format!(
            "must equal `control_loop.rate_hz` ({rate_hz}) of {}: the simulator runs one control cycle a physics tick",
            system_file.display()
        );
        return Err(at(file, "").invalid("physics_rate_hz", w.physics_rate_hz, allowed));
    }
    let f = &s.failsafe;
    let fed = [
        ("mocap", "rate_hz", w.mocap.rate_hz, "pose_timeout_s", f.pose_timeout_s, "the pose missing"),
        ("servo", "status_rate_hz", w.servo.status_rate_hz, "servo_timeout_s", f.servo_timeout_s, "a servo missing"),
        ("rc_script", "rate_hz", w.rc_script.rate_hz, "rc_timeout_s", f.rc_timeout_s, "the RC missing"),
    ];
    for (table, key, rate_hz, timeout_key, timeout_s, verdict) in fed {
        let min_rate_hz = SAMPLES_PER_TIMEOUT / timeout_s;
        if rate_hz < min_rate_hz {
            let allowed = format!(
                "must be at least {SAMPLES_PER_TIMEOUT} / `failsafe.{timeout_key}` ({timeout_s} s) of {} = \
                 {min_rate_hz} Hz: the flight core counts {verdict} when no sample came for that long, so it must \
                 hold {SAMPLES_PER_TIMEOUT} samples at least",
                system_file.display()
            );
            return Err(at(file, table).invalid(key, rate_hz, allowed));
        }
    }
    let release = &p.release;
    let release_height_m = release.rim_height_m + release.above_rim_m;
    if w.bucket.rim_height_m >= release_height_m {
        let allowed = format!(
            "must be below the height the profile lets the block go at, `release.rim_height_m` + \
             `release.above_rim_m` ({} + {}) of {}: a block let go below the rim never falls in",
            release.rim_height_m,
            release.above_rim_m,
            profile_file.display()
        );
        return Err(at(file, "bucket").invalid("rim_height_m", w.bucket.rim_height_m, allowed));
    }
    Ok(())
}

pub fn world(file: &Path, w: &WorldConfig) -> R {
    let c = at(file, "");
    c.range("physics_rate_hz", w.physics_rate_hz, 100.0, 100_000.0)?;
    c.range("gravity_mps2", w.gravity_mps2, 0.0, 100.0)?;
    c.vec3("arm_base_offset_m", w.arm_base_offset_m, -1.0, 1.0)?;
    let c = at(file, "flight_controller");
    let f = &w.flight_controller;
    c.range("stick_deadband_us", f.stick_deadband_us, 0.0, 200.0)?;
    c.range("stick_range_us", f.stick_range_us, 100.0, 1000.0)?;
    c.range("max_climb_mps", f.max_climb_mps, 0.1, 20.0)?;
    c.range("climb_tau_s", f.climb_tau_s, 0.001, 10.0)?;
    c.range("max_tilt_deg", f.max_tilt_deg, 1.0, 80.0)?;
    c.range("tilt_tau_s", f.tilt_tau_s, 0.001, 10.0)?;
    c.range("max_yaw_rate_dps", f.max_yaw_rate_dps, 1.0, 2000.0)?;
    c.range("drag_per_s", f.drag_per_s, 0.0, 10.0)?;
    c.range("actuation_delay_s", f.actuation_delay_s, 0.0, 1.0)?;
    let c = at(file, "gust");
    c.range("sigma_xy_mps2", w.gust.sigma_xy_mps2, 0.0, 20.0)?;
    c.range("sigma_z_mps2", w.gust.sigma_z_mps2, 0.0, 20.0)?;
    c.range("tau_s", w.gust.tau_s, 0.001, 100.0)?;
    let c = at(file, "mocap");
    let m = &w.mocap;
    c.range("rate_hz", m.rate_hz, 1.0, 1000.0)?;
    c.range("latency_s", m.latency_s, 0.0, 1.0)?;
    c.range("position_noise_m", m.position_noise_m, 0.0, 1.0)?;
    c.range("attitude_noise_deg", m.attitude_noise_deg, 0.0, 90.0)?;
    c.vec3("marker_offset_m", m.marker_offset_m, -0.5, 0.5)?;
    let c = at(file, "servo");
    let s = &w.servo;
    c.range("max_speed_dps", s.max_speed_dps, 1.0, 10_000.0)?;
    let xl320_counts = f64::from(POSITION_MAX) + 1.0;
    if s.counts != xl320_counts || s.range_deg != POSITION_RANGE_DEG {
        let (key, value) = if s.counts != xl320_counts { ("counts", s.counts) } else { ("range_deg", s.range_deg) };
        let allowed = format!(
            "must be the XL-320's: counts = {xl320_counts}, range_deg = {POSITION_RANGE_DEG} (the simulator serves \
             XL-320s, whose positions the flight core reads so)"
        );
        return Err(c.invalid(key, value, allowed));
    }
    c.range("load_noise", s.load_noise, 0.0, 1023.0)?;
    c.range("stall_load", s.stall_load, 0.0, 1023.0)?;
    c.range("status_rate_hz", s.status_rate_hz, 1.0, 1000.0)?;
    c.range("status_latency_s", s.status_latency_s, 0.0, 1.0)?;
    let c = at(file, "gripper");
    let g = &w.gripper;
    c.range("open_width_m", g.open_width_m, 0.001, 1.0)?;
    c.range("closed_angle_deg", g.closed_angle_deg, 1.0, 300.0)?;
    c.range("face_length_m", g.face_length_m, 0.001, 1.0)?;
    c.range("face_height_m", g.face_height_m, 0.001, 1.0)?;
    let c = at(file, "block");
    let b = &w.block;
    c.range("size_m", b.size_m, 0.001, 1.0)?;
    c.range("holder_width_m", b.holder_width_m, 0.001, 1.0)?;
    c.range("holder_height_m", b.holder_height_m, 0.0, 1.0)?;
    c.range("min_cover_m", b.min_cover_m, 0.0, 1.0)?;
    c.range("across_tolerance_m", b.across_tolerance_m, 0.0, 1.0)?;
    c.range("along_tolerance_m", b.along_tolerance_m, 0.0, 1.0)?;
    BLOCK_COUNT.check(file, b.count)?;
    c.range("respawn_s", b.respawn_s, 0.0, 600.0)?;
    if b.size_m >= g.open_width_m {
        return Err(c.invalid(
            "size_m",
            b.size_m,
            format!("must be smaller than gripper.open_width_m ({})", g.open_width_m),
        ));
    }
    let c = at(file, "bucket");
    let k = &w.bucket;
    c.range("inner_radius_m", k.inner_radius_m, 0.01, 10.0)?;
    c.range("rim_height_m", k.rim_height_m, 0.0, 10.0)?;
    c.range("inside_margin_m", k.inside_margin_m, 0.0, k.inner_radius_m)?;
    c.range("chase_half_range_m", k.chase_half_range_m, 0.0, 100.0)?;
    c.range("chase_speed_min_mps", k.chase_speed_min_mps, 0.0, 10.0)?;
    c.range("chase_speed_max_mps", k.chase_speed_max_mps, 0.0, 10.0)?;
    c.ordered("chase_speed_min_mps", k.chase_speed_min_mps, "chase_speed_max_mps", k.chase_speed_max_mps)?;
    c.range("chase_mean_reverse_s", k.chase_mean_reverse_s, 0.01, 1000.0)?;
    let c = at(file, "places");
    c.vec3("quad_start_m", w.places.quad_start_m, -100.0, 100.0)?;
    c.vec3("pickup_block_top_m", w.places.pickup_block_top_m, -100.0, 100.0)?;
    c.vec3("dropoff_m", w.places.dropoff_m, -100.0, 100.0)?;
    above_the_floor(&c, "quad_start_m", w.places.quad_start_m)?;
    above_the_floor(&c, "pickup_block_top_m", w.places.pickup_block_top_m)?;
    above_the_floor(&c, "dropoff_m", w.places.dropoff_m)?;
    let c = at(file, "rc_script");
    c.range("auto_after_s", w.rc_script.auto_after_s, 0.0, 600.0)?;
    c.range("rate_hz", w.rc_script.rate_hz, 1.0, 1000.0)?;
    c.range("latency_s", w.rc_script.latency_s, 0.0, 1.0)?;
    Ok(())
}
