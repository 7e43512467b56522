//! The Foxglove layout shipped in `docs/foxglove-layout.json` names only topics the live
//! view and the MCAP logs serve, so that the layout cannot drift from them: every
//! panel's topic is one of `record::log_messages`' topics or a camera of the default
//! rig, and every panel the layout places has its configuration.

use record::log_messages::{self as messages, topics};

/// Every string under `v` that names a topic (starts with `/`), with its key.
fn topic_refs(v: &serde_json::Value, key: &str, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::String(s) if s.starts_with('/') => out.push((key.to_string(), s.clone())),
        serde_json::Value::Array(a) => a.iter().for_each(|x| topic_refs(x, key, out)),
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                if k.starts_with('/') {
                    out.push(("topics".into(), k.clone()));
                }
                topic_refs(x, k, out);
            }
        }
        _ => {}
    }
}

fn panels(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Object(m) => {
            ["first", "second"].iter().filter_map(|k| m.get(*k)).for_each(|x| panels(x, out))
        }
        _ => {}
    }
}

#[test]
fn the_layout_names_only_served_topics() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/foxglove-layout.json");
    let layout: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let served: Vec<&str> = [
        messages::JOINT_STATES,
        messages::EVENTS,
        messages::TF,
        messages::ROBOT_DESCRIPTION,
        messages::SESSION,
        messages::EPISODE,
    ]
    .iter()
    .map(|t| t.name)
    .collect();
    let cameras = ["cam_high", "cam_left_wrist", "cam_right_wrist"].map(|c| format!("{}{c}", topics::CAMERA_PREFIX));
    let mut refs = Vec::new();
    topic_refs(&layout["configById"], "", &mut refs);
    assert!(refs.len() >= 10, "{refs:?}");
    for (key, r) in &refs {
        // A message path (`/joint_states.position[3]`) names its topic before the dot.
        let topic = r.split(['.', '{', '[']).next().unwrap();
        assert!(served.contains(&topic) || cameras.iter().any(|c| c == topic), "{key}: {r} is not served");
    }
    for topic in [topics::ROBOT_DESCRIPTION, topics::TF, topics::SESSION, topics::EVENTS] {
        assert!(refs.iter().any(|(_, r)| r.starts_with(topic)), "the layout shows nothing of {topic}");
    }
    let mut placed = Vec::new();
    panels(&layout["layout"], &mut placed);
    for p in &placed {
        assert!(layout["configById"].get(p).is_some(), "panel {p} has no configuration");
    }
    assert!(placed.iter().any(|p| p.starts_with("3D!")), "{placed:?}");
}
