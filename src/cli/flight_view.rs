//! The recording's view channel: what control decided, as JSON with a JSON Schema, on the topic
//! `control/telemetry`, so that tools that know no quadpipe layout (Foxglove, `mcap cat --json`)
//! can list and plot a flight. Every [`VIEW_EVERY`]th cycle (100 Hz at the 1 kHz default): the
//! cycle records beside it keep every cycle, bit for bit, for `replay`.

use quadpipe_shared::failsafe::{FailsafeState, FaultBit};
use quadpipe_shared::fsm::{ArmState, GripperStatus, QuadState};
use quadpipe_shared::msg::{Event, PwmMode, RcMode, SERVO_COUNT};
use quadpipe_shared::record::CycleRecord;
use serde::Serialize;
use serde_json::{json, Value};

pub const TOPIC: &str = quadpipe_shared::ipc::TELEMETRY.name;
pub const SCHEMA_NAME: &str = "quadpipe.TelemetryView";
/// The cycles with `seq % VIEW_EVERY == 0` are viewed.
pub const VIEW_EVERY: u64 = 10;

pub fn is_viewed(record: &CycleRecord) -> bool {
    record.seq % VIEW_EVERY == 0
}

#[derive(Serialize)]
struct Xyz {
    x: f64,
    y: f64,
    z: f64,
}

impl From<[f64; 3]> for Xyz {
    // serde_json writes a non-finite number as null, which the schema allows.
    fn from([x, y, z]: [f64; 3]) -> Self {
        Self { x, y, z }
    }
}

#[derive(Serialize)]
struct Time {
    sec: u64,
    nsec: u64,
}

#[derive(Serialize)]
struct Sticks {
    thrust: u16,
    pitch: u16,
    roll: u16,
    yaw: u16,
}

/// A state's name, or "unknown (N)" for a value this build cannot decode (shown, not dropped).
enum StateName {
    Known(&'static str),
    Unknown(u8),
}

impl Serialize for StateName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            StateName::Known(name) => s.serialize_str(name),
            StateName::Unknown(raw) => s.collect_str(&format_args!("unknown ({raw})")),
        }
    }
}

fn state<T>(raw: u8, decode: impl Fn(u8) -> Option<T>, name: impl Fn(T) -> &'static str) -> StateName {
    decode(raw).map_or(StateName::Unknown(raw), |v| StateName::Known(name(v)))
}

/// One viewed cycle; the field names are the JSON's (see [`schema`]).
#[derive(Serialize)]
pub struct View {
    /// The time the cycle gave `step`, as a Foxglove `Time`.
    timestamp: Time,
    cycle: u64,
    mode: StateName,
    mission: StateName,
    quad_state: StateName,
    arm_state: StateName,
    gripper: StateName,
    failsafe: StateName,
    faults: Vec<&'static str>,
    position_m: Xyz,
    velocity_mps: Xyz,
    yaw_rad: f64,
    setpoint_m: Xyz,
    desired_velocity_mps: Xyz,
    position_error_m: Xyz,
    effector_goal_m: Xyz,
    pwm_us: Sticks,
    pwm_mode: StateName,
    servo_goal: [u16; SERVO_COUNT],
    servo_torque: [bool; SERVO_COUNT],
    picks: u32,
    releases: u32,
}

pub fn view(r: &CycleRecord) -> View {
    let t = &r.telemetry;
    View {
        timestamp: Time { sec: r.now_ns / 1_000_000_000, nsec: r.now_ns % 1_000_000_000 },
        cycle: r.seq,
        mode: state(t.mode, RcMode::from_u8, |m| match m {
            RcMode::Manual => "manual",
            RcMode::Auto => "auto",
        }),
        mission: state(t.event, Event::from_u8, Event::name),
        quad_state: state(t.quad_state, QuadState::from_u8, QuadState::name),
        arm_state: state(t.arm_state, ArmState::from_u8, ArmState::name),
        gripper: state(t.gripper, GripperStatus::from_u8, GripperStatus::name),
        failsafe: state(t.failsafe, FailsafeState::from_u8, FailsafeState::name),
        faults: FaultBit::ALL.iter().filter(|b| t.faults & b.mask() != 0).map(|b| b.name()).collect(),
        position_m: t.position_m.into(),
        velocity_mps: t.velocity_mps.into(),
        yaw_rad: t.yaw_rad,
        setpoint_m: t.setpoint_m.into(),
        desired_velocity_mps: t.desired_velocity_mps.into(),
        position_error_m: t.position_error_m.into(),
        effector_goal_m: t.effector_goal_m.into(),
        pwm_us: Sticks { thrust: r.pwm.thrust_us, pitch: r.pwm.pitch_us, roll: r.pwm.roll_us, yaw: r.pwm.yaw_us },
        pwm_mode: state(r.pwm.mode, PwmMode::from_u8, PwmMode::name),
        servo_goal: r.servo_goal.goal,
        servo_torque: r.servo_goal.torque_enable.map(|on| on != 0),
        picks: t.picks,
        releases: t.releases,
    }
}

/// The JSON Schema of [`view`]'s messages.
pub fn schema() -> Value {
    let number = json!({"type": ["number", "null"]});
    let text = json!({"type": "string"});
    let xyz = json!({
        "type": "object",
        "properties": {"x": number, "y": number, "z": number},
        "required": ["x", "y", "z"],
    });
    let count = json!({"type": "integer", "minimum": 0});
    let us = json!({"type": "integer", "minimum": 0, "maximum": 65535});
    let properties = json!({
        "timestamp": {
            "type": "object",
            "description": "the time the cycle gave the flight core, CLOCK_MONOTONIC",
            "properties": {"sec": count, "nsec": count},
            "required": ["sec", "nsec"],
        },
        "cycle": count,
        "mode": text,
        "mission": text,
        "quad_state": text,
        "arm_state": text,
        "gripper": text,
        "failsafe": text,
        "faults": {"type": "array", "items": text},
        "position_m": xyz,
        "velocity_mps": xyz,
        "yaw_rad": number,
        "setpoint_m": xyz,
        "desired_velocity_mps": xyz,
        "position_error_m": xyz,
        "effector_goal_m": xyz,
        "pwm_us": {
            "type": "object",
            "properties": {"thrust": us, "pitch": us, "roll": us, "yaw": us},
            "required": ["thrust", "pitch", "roll", "yaw"],
        },
        "pwm_mode": text,
        "servo_goal": {"type": "array", "items": us, "minItems": SERVO_COUNT, "maxItems": SERVO_COUNT},
        "servo_torque": {"type": "array", "items": {"type": "boolean"}, "minItems": SERVO_COUNT, "maxItems": SERVO_COUNT},
        "picks": count,
        "releases": count,
    });
    let required: Vec<&String> = properties.as_object().map(|p| p.keys().collect()).unwrap_or_default();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAME,
        "description": format!("What quadpipe's control decided in one cycle (every {VIEW_EVERY}th cycle of the recording)"),
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every key of `value` is described by `schema`, recursively, with a type that fits.
    fn conforms(value: &Value, schema: &Value, at: &str) {
        let types: Vec<&str> = match &schema["type"] {
            Value::String(t) => vec![t.as_str()],
            Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
            other => panic!("{at}: no type in the schema ({other})"),
        };
        let fits = match value {
            Value::Null => types.contains(&"null"),
            Value::Bool(_) => types.contains(&"boolean"),
            Value::Number(n) => types.contains(&"number") || (types.contains(&"integer") && n.is_u64()),
            Value::String(_) => types.contains(&"string"),
            Value::Array(items) => {
                items.iter().enumerate().for_each(|(i, v)| conforms(v, &schema["items"], &format!("{at}[{i}]")));
                types.contains(&"array")
            }
            Value::Object(fields) => {
                for (k, v) in fields {
                    conforms(v, &schema["properties"][k], &format!("{at}.{k}"));
                }
                let required = schema["required"].as_array().expect("required listed");
                assert!(
                    required.iter().all(|k| fields.contains_key(k.as_str().unwrap())),
                    "{at}: missing one of {required:?}"
                );
                types.contains(&"object")
            }
        };
        assert!(fits, "{at}: {value} is not of type {types:?}");
    }

    #[test]
    fn a_viewed_cycle_names_its_states_and_fits_its_schema() {
        let mut r = CycleRecord { seq: 20, now_ns: 3_250_000_000, ..Default::default() };
        r.telemetry.mode = 1;
        r.telemetry.event = Event::PickPlace as u8;
        r.telemetry.quad_state = 200;
        r.telemetry.faults = FaultBit::PoseMissing.mask() | FaultBit::InputOverflow.mask();
        r.telemetry.position_m = [1.0, f64::NAN, -0.5];
        r.pwm.thrust_us = 1520;
        r.pwm.mode = PwmMode::Auto as u8;
        r.servo_goal.goal = std::array::from_fn(|i| 100 * (i as u16 + 1));
        r.servo_goal.torque_enable = std::array::from_fn(|i| u8::from(i != 1));
        let v = serde_json::to_value(view(&r)).unwrap();
        conforms(&v, &schema(), "view");
        assert_eq!(v["timestamp"], json!({"sec": 3, "nsec": 250_000_000}));
        assert_eq!((v["mode"].as_str(), v["mission"].as_str()), (Some("auto"), Some("pick-place")));
        assert_eq!(v["quad_state"], "unknown (200)", "an undecodable state is shown, not dropped");
        assert_eq!(v["faults"], json!(["pose_missing", "input_overflow"]));
        assert_eq!(v["position_m"], json!({"x": 1.0, "y": null, "z": -0.5}));
        assert_eq!((v["pwm_us"]["thrust"].as_u64(), v["pwm_mode"].as_str()), (Some(1520), Some("auto")));
        assert_eq!(v["servo_goal"][1], 200);
        assert_eq!((v["servo_torque"][0].as_bool(), v["servo_torque"][1].as_bool()), (Some(true), Some(false)));
        assert!(is_viewed(&r) && !is_viewed(&CycleRecord { seq: 21, ..r }));
    }

    #[test]
    fn the_schema_requires_every_field_it_describes() {
        let s = schema();
        let described: Vec<&String> = s["properties"].as_object().unwrap().keys().collect();
        let required: Vec<&str> = s["required"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
        assert_eq!(described.len(), required.len());
        assert!(described.iter().all(|k| required.contains(&k.as_str())));
        conforms(&serde_json::to_value(view(&CycleRecord::default())).unwrap(), &s, "default");
    }
}
