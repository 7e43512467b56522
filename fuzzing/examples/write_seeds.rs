//! Writes the seed inputs of every target into `fuzz/corpus/<target>/seed-*` from real
//! encoders and the repository's own files (scenes, URDFs, configs, the tiny dataset),
//! so each target starts from inputs its code accepts. `cargo run -p fuzzing --example
//! write_seeds`; libFuzzer grows the corpora from there (`scripts/fuzz.sh`).

use std::path::{Path, PathBuf};

use firmware_host::can::Incoming;
use firmware_host::can::emulated::encode_datagram;
use firmware_host::protocol::CanFrame;
use policy_bridge::msgpack_numpy::pack;
use policy_bridge::openpi::{reply_value, request_value};
use policy_bridge::protocol::{Image, Observation};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = repo().join("fuzzing/fuzz/corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(format!("seed-{name}")), bytes).unwrap();
}

fn with_prefix(prefix: u8, bytes: &[u8]) -> Vec<u8> {
    let mut out = vec![prefix];
    out.extend_from_slice(bytes);
    out
}

fn can() {
    // One poll's worth of what an arm sends: status, joint pairs, gripper, per-motor speeds
    // and low-speed states, plus a bus error report.
    let mut frames = vec![
        Incoming::Data(CanFrame::new(0x2A1, &[1, 0, 1, 0, 0, 0, 0, 0])),
        Incoming::Data(CanFrame::new(0x2A5, &1000i32.to_be_bytes().repeat(2))),
        Incoming::Data(CanFrame::new(0x2A6, &(-2000i32).to_be_bytes().repeat(2))),
        Incoming::Data(CanFrame::new(0x2A7, &300i32.to_be_bytes().repeat(2))),
        Incoming::Data(CanFrame::new(0x2A8, &[0, 0, 0x4E, 0x20, 0, 100, 0x40, 0])),
    ];
    for m in 1..=6u16 {
        frames.push(Incoming::Data(CanFrame::new(0x250 + m, &[0, 10, 0, 20, 0, 0, 0, 5])));
        frames.push(Incoming::Data(CanFrame::new(0x260 + m, &[0, 240, 0, 30, 25, 0x40, 0, 0])));
    }
    let mut bytes: Vec<u8> = frames.iter().flat_map(encode_datagram).collect();
    write("can_feedback", "poll", &bytes);
    bytes.truncate(16 * 3 + 7);
    write("can_feedback", "cut", &bytes);
}

fn lcm_datagram(sender: u8, datagram: &[u8]) -> Vec<u8> {
    let mut out = vec![sender, (datagram.len() >> 8) as u8, datagram.len() as u8];
    out.extend_from_slice(datagram);
    out
}

fn lcm() {
    use firmware_host::lcm::types::{OperatorEventMsg, Signature};
    let event = OperatorEventMsg {
        utime: 1,
        kind: 0,
        detail: "takeover".into(),
        signature: Signature { session: 7, sequence: 1, sender: "pedal".into(), mac: [3; 32] },
    };
    let payload = event.encode();
    let channel = b"EMBODIRSI_OPERATOR\0";
    let mut short = b"LC02".to_vec();
    short.extend_from_slice(&7u32.to_be_bytes());
    short.extend_from_slice(channel);
    short.extend_from_slice(&payload);
    write("lcm_reassembly", "short", &lcm_datagram(1, &short));
    // The same message in two fragments, the second first, from another sender between.
    let split = payload.len() / 2;
    let fragment = |k: u16, offset: usize, body: &[u8]| {
        let mut d = b"LC03".to_vec();
        d.extend_from_slice(&9u32.to_be_bytes());
        d.extend_from_slice(&(payload.len() as u32).to_be_bytes());
        d.extend_from_slice(&(offset as u32).to_be_bytes());
        d.extend_from_slice(&k.to_be_bytes());
        d.extend_from_slice(&2u16.to_be_bytes());
        d.extend_from_slice(body);
        d
    };
    let mut first_body = channel.to_vec();
    first_body.extend_from_slice(&payload[..split]);
    let mut bytes = lcm_datagram(2, &fragment(1, split, &payload[split..]));
    bytes.extend(lcm_datagram(1, &short));
    bytes.extend(lcm_datagram(2, &fragment(0, 0, &first_body)));
    write("lcm_reassembly", "fragments", &bytes);
}

fn openpi() {
    let image = |h: usize, w: usize| Image { height: h, width: w, rgb: (0..h * w * 3).map(|i| i as u8).collect() };
    let obs = Observation {
        state: [0.1; 14],
        images: vec![("cam_high".into(), image(6, 8)), ("cam_left_wrist".into(), image(4, 4))],
        prompt: "Place the soda bottle on the shelf.".into(),
        advantage: Some(true),
        episode: 0,
        step: 0,
        timestamp_ns: 0,
    };
    let request = pack(&request_value(&obs, Some(4)));
    let reply = pack(&reply_value(&[[0.5; 14]; 3], 1.0, 2.0));
    write("msgpack_numpy", "request", &request);
    write("msgpack_numpy", "reply", &reply);
    write("openpi_messages", "request", &with_prefix(0, &request));
    write("openpi_messages", "reply", &with_prefix(1, &reply));
}

fn scene() {
    let toml = r#"name = "fuzz"
title = "a mesh beside a box"

[[objects]]
name = "mug"
category = "mug"
shape = { kind = "mesh", file = "mesh.obj", scale = 1.0 }
mass = 0.2
color = [0.8, 0.2, 0.2]
pose = { xyz = [0.3, 0.1, 0.0] }

[[objects]]
name = "plate"
category = "plate"
shape = { kind = "box", size = [0.12, 0.12, 0.01] }
fixed = true
color = [0.9, 0.9, 0.9]
pose = { xyz = [0.35, -0.1, 0.0] }

[[tasks]]
id = "F-1"
instruction = "Put the mug on the plate."
source = "mug"
target = "plate"
relation = "on_top_of"

[[reset_groups]]
name = "mug"
members = ["mug"]
x = [-0.02, 0.02]
y = [-0.02, 0.02]
"#;
    let cube = "v 0 0 0\nv 0.05 0 0\nv 0.05 0.05 0\nv 0 0.05 0\nv 0 0 0.08\nv 0.05 0 0.08\nv 0.05 0.05 0.08\nv 0 0.05 0.08\n\
                f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n";
    let sep = fuzzing::targets::scene::MESH_SEPARATOR;
    let join = |obj: &[u8]| [toml.as_bytes(), sep, obj].concat();
    write("scene_mesh", "cube", &join(cube.as_bytes()));
    let mug = std::fs::read(repo().join("sim-twin/assets/real2sim/desk_scan/mug.obj")).unwrap();
    write("scene_mesh", "scanned-mug", &join(&mug));
}

fn files() {
    for arm in ["piper", "vx300s"] {
        write("urdf", arm, &std::fs::read(repo().join(format!("sim-twin/assets/robots/{arm}.urdf"))).unwrap());
    }
    for (k, file) in fuzzing::targets::lerobot::FILES.iter().enumerate() {
        let bytes = std::fs::read(repo().join("testkit/data/aloha-tiny-image").join(file)).unwrap();
        write("lerobot_dataset", &file.replace('/', "_"), &with_prefix(k as u8, &bytes));
    }
    let examples = repo().join("firmware-host/examples");
    for (prefix, name) in [
        (0, "run-emulated.toml"),
        (0, "run-evaluation-emulated.toml"),
        (1, "emulate.toml"),
        (1, "emulate-evaluation.toml"),
    ] {
        write("run_config", name, &with_prefix(prefix, &std::fs::read(examples.join(name)).unwrap()));
    }
}

fn images() {
    // A stored camera image, 8 x 6 px RGB, as the dataset writer stores it.
    let mut png_bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut png_bytes, 8, 6);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header().unwrap().write_image_data(&[90; 8 * 6 * 3]).unwrap();
    let files = fuzzing::targets::lerobot::FILES.len() as u8;
    write("lerobot_dataset", "png", &[&[files, 7, 5][..], &png_bytes].concat());
}

fn mcap() {
    let dir = std::env::temp_dir().join(format!("embodirsi-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("log.mcap");
    let mut log = record::mcap_log::McapLog::create(&path).unwrap();
    for k in 0..20u64 {
        log.log_message(k * 1_000_000, 2, "fuzz", &format!("message {k}"), k).unwrap();
    }
    log.log_image("cam_high", 30_000_000, "jpeg", &[0xFF, 0xD8, 0xFF, 0xD9]).unwrap();
    log.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    write("mcap_recover", "finished", &bytes);
    write("mcap_recover", "killed", &bytes[..bytes.len() * 2 / 3]);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn main() {
    can();
    lcm();
    openpi();
    scene();
    files();
    images();
    mcap();
    println!("seeds written under {}", repo().join("fuzzing/fuzz/corpus").display());
}
