//! The log's messages: each topic, its Foxglove JSON schema, and each message's JSON
//! encoding. One definition for the MCAP log ([`crate::mcap_log`]) and the live view
//! (the `live` crate's Foxglove WebSocket server), so that the two cannot drift.

use base64::Engine;
use control::{Event, JOINT_NAMES, TickRecord, TimedEvent};
use serde::Serialize;
use serde_json::{Value, json};

use crate::episode::{EpisodeMeta, source_name};

/// One topic: its name, schema name and JSON schema (messages are JSON, `jsonschema`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Topic {
    /// Topic name.
    pub name: &'static str,
    /// Schema name (`foxglove.Log`, `embodirsi.JointStates`).
    pub schema_name: &'static str,
    /// The JSON schema.
    pub schema: &'static str,
}

/// Topic names.
pub mod topics {
    /// Joint states and commands, every recorded tick.
    pub const JOINT_STATES: &str = "/joint_states";
    /// Loop events (source changes, gates, limiter, faults) as log messages.
    pub const EVENTS: &str = "/events";
    /// Frame transforms: the arms' links (forward kinematics of the joint states) and,
    /// in the twin, the objects.
    pub const TF: &str = "/tf";
    /// The station's URDF (both arms on their mounts, the table), for the 3D panel.
    pub const ROBOT_DESCRIPTION: &str = "/robot_description";
    /// Episode metadata.
    pub const EPISODE: &str = "/episode";
    /// Camera images: `/camera/<name>`.
    pub const CAMERA_PREFIX: &str = "/camera/";
    /// The session's status (live view): who has the arms, trial, episode, marks.
    pub const SESSION: &str = "/session";
}

const JOINT_STATES_SCHEMA: &str = r#"{"title":"embodirsi.JointStates","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"tick":{"type":"integer"},"name":{"type":"array","items":{"type":"string"}},
"position":{"type":"array","items":{"type":"number"}},"velocity":{"type":"array","items":{"type":"number"}},
"effort":{"type":"array","items":{"type":"number"}},"command":{"type":"array","items":{"type":"number"}},
"source":{"type":"string"},"flags":{"type":"integer"},"records_dropped":{"type":"integer"}}}"#;

const COMPRESSED_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.CompressedImage","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#;

const FRAME_TRANSFORMS_SCHEMA: &str = r#"{"title":"foxglove.FrameTransforms","type":"object","properties":{
"transforms":{"type":"array","items":{"type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},
"translation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},
"rotation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}}"#;

const LOG_SCHEMA: &str = r#"{"title":"foxglove.Log","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"level":{"type":"integer"},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}}}"#;

// `std_msgs/String` in JSON: the schema Foxglove's 3D panel loads a URDF topic from.
const STRING_SCHEMA: &str = r#"{"title":"std_msgs/String","type":"object","properties":{"data":{"type":"string"}}}"#;

const EPISODE_SCHEMA: &str = r#"{"title":"embodirsi.Episode","type":"object"}"#;

const SESSION_SCHEMA: &str = r#"{"title":"embodirsi.SessionStatus","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"source":{"type":"string"},"tick":{"type":"integer"},"elapsed_s":{"type":"number"},"faults":{"type":"string"},
"trial":{"type":"string"},"setup":{"type":"string"},"episode":{"type":"integer"},"last_mark":{"type":"string"},
"records_dropped":{"type":"integer"},"live_dropped":{"type":"integer"}}}"#;

/// Joint states and commands.
pub const JOINT_STATES: Topic =
    Topic { name: topics::JOINT_STATES, schema_name: "embodirsi.JointStates", schema: JOINT_STATES_SCHEMA };
/// Loop events and other log lines.
pub const EVENTS: Topic = Topic { name: topics::EVENTS, schema_name: "foxglove.Log", schema: LOG_SCHEMA };
/// Frame transforms (arm links, objects).
pub const TF: Topic =
    Topic { name: topics::TF, schema_name: "foxglove.FrameTransforms", schema: FRAME_TRANSFORMS_SCHEMA };
/// The station's URDF, as `std_msgs/String` (`data`).
pub const ROBOT_DESCRIPTION: Topic =
    Topic { name: topics::ROBOT_DESCRIPTION, schema_name: "std_msgs/String", schema: STRING_SCHEMA };
/// Episode metadata.
pub const EPISODE: Topic = Topic { name: topics::EPISODE, schema_name: "embodirsi.Episode", schema: EPISODE_SCHEMA };
/// The session's status.
pub const SESSION: Topic =
    Topic { name: topics::SESSION, schema_name: "embodirsi.SessionStatus", schema: SESSION_SCHEMA };
/// A camera's images (`/camera/<name>`; the name is the camera's).
pub const IMAGE_SCHEMA: (&str, &str) = ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA);

/// `{sec, nsec}` of a time in ns.
pub fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A tick record as joint states.
pub fn joint_states(r: &TickRecord) -> Value {
    json!({
        "timestamp": stamp(r.time_ns), "tick": r.tick, "name": JOINT_NAMES,
        "position": r.state.position.0, "velocity": r.state.velocity.0, "effort": r.state.effort.0,
        "command": r.command.position.0, "source": source_name(r.source), "flags": r.flags.0,
        "records_dropped": r.records_dropped,
    })
}

/// A `foxglove.Log` line from `name` (level: 2 info, 3 warning, 4 error; `line` carries
/// the tick where one applies).
pub fn log(time_ns: u64, level: u8, name: &str, message: &str, line: u64) -> Value {
    json!({"timestamp": stamp(time_ns), "level": level, "message": message, "name": name, "file": "", "line": line})
}

/// A loop event as a `foxglove.Log` line (faults and e-stops errors; holds and refused
/// inputs warnings; the rest info).
pub fn event(e: &TimedEvent) -> Value {
    let level = match e.event {
        Event::Fault { .. } | Event::EStopLatched => 4,
        Event::WatchdogHold { .. }
        | Event::InputRejected { .. }
        | Event::TargetRejected { .. }
        | Event::EventsDropped { .. } => 3,
        _ => 2,
    };
    let message = serde_json::to_string(&e.event).unwrap_or_default();
    log(e.time_ns, level, "control_loop", &message, e.tick)
}

/// Object poses (world frame: position m, quaternion xyzw) as frame transforms.
pub fn objects(time_ns: u64, objects: &[(String, [f64; 3], [f64; 4])]) -> Value {
    transforms(time_ns, objects.iter().map(|(name, t, q)| ("world", name.as_str(), *t, *q)))
}

/// Frame transforms `(parent, child, translation m, rotation xyzw)`: the pose of each
/// child in its parent, as `foxglove.FrameTransforms`.
pub fn transforms<'a>(time_ns: u64, items: impl IntoIterator<Item = (&'a str, &'a str, [f64; 3], [f64; 4])>) -> Value {
    let transforms: Vec<_> = items
        .into_iter()
        .map(|(parent, child, t, q)| {
            json!({"timestamp": stamp(time_ns), "parent_frame_id": parent, "child_frame_id": child,
                   "translation": {"x": t[0], "y": t[1], "z": t[2]}, "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}})
        })
        .collect();
    json!({ "transforms": transforms })
}

/// A URDF as the `/robot_description` message.
pub fn robot_description(urdf: &str) -> Value {
    json!({ "data": urdf })
}

/// An encoded camera image (`format`: `png` or `jpeg`) as `foxglove.CompressedImage`.
pub fn image(camera: &str, time_ns: u64, format: &str, data: &[u8]) -> Value {
    json!({"timestamp": stamp(time_ns), "frame_id": camera, "format": format,
           "data": base64::engine::general_purpose::STANDARD.encode(data)})
}

/// An episode's metadata.
pub fn episode(meta: &EpisodeMeta) -> Value {
    serde_json::to_value(meta).unwrap_or(Value::Null)
}

/// The session's status as the live view shows it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SessionStatus {
    /// Loop time, ns (as `{sec, nsec}` in the message).
    #[serde(skip)]
    pub time_ns: u64,
    /// Who has the arms: hold, policy, recovery, operator, stopped.
    pub source: String,
    /// The latest tick.
    pub tick: u64,
    /// Loop time since the run started, s.
    pub elapsed_s: f64,
    /// The faults the robot reports now (`none` when none).
    pub faults: String,
    /// The trial, when the run has trials (a campaign's or an evaluation's): e.g.
    /// `3 of 6: S1-2 #1`.
    pub trial: String,
    /// What the person at the robot sets up for the next trial (a campaign's
    /// announcement: the task, its instruction, where each object goes).
    pub setup: String,
    /// Episodes committed to the dataset so far.
    pub episode: u64,
    /// The operator's latest mark or command.
    pub last_mark: String,
    /// Tick records the loop dropped (its queue was full).
    pub records_dropped: u64,
    /// Messages the live view dropped (its queue was full).
    pub live_dropped: u64,
}

/// The status as a message.
pub fn session(s: &SessionStatus) -> Value {
    let mut v = serde_json::to_value(s).unwrap_or(Value::Null);
    if let Some(m) = v.as_object_mut() {
        m.insert("timestamp".into(), stamp(s.time_ns));
    }
    v
}
