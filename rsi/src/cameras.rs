//! What the twin's cameras give: the policy's observation (joint state, images,
//! instruction) and a dataset frame (the tick's state and command, and the images),
//! both rendered at the moment they are asked for.

use anyhow::Result;
use control::POLICY_STEP_NS;
use record::lerobot::DatasetSpec;
use record::{CameraImage, RecordedFrame};
use sim_twin::Scene;
use sim_twin::Twin;
use sim_twin::render::{Camera, Frame, Renderer};

/// What the policy sees at 50 Hz step `step` (stamped `step` policy steps after the
/// episode's start): the joint state `state` and the cameras `cams` rendered now, with
/// the instruction `task` (never object poses).
pub fn observation(
    twin: &Twin,
    renderer: &Renderer,
    cams: &[Camera],
    state: &control::JointVector,
    task: &str,
    step: u64,
) -> Result<policy_bridge::Observation> {
    let mut images = Vec::with_capacity(cams.len());
    for c in cams {
        let frame = render(twin, renderer, c)?;
        images.push((
            c.name.as_str().to_string(),
            policy_bridge::Image { height: frame.height, width: frame.width, rgb: frame.rgb },
        ));
    }
    Ok(policy_bridge::Observation {
        state: state.0.map(|x| x as f32),
        images,
        prompt: task.to_string(),
        advantage: None,
        episode: 0,
        step,
        timestamp_ns: step * POLICY_STEP_NS,
    })
}

/// The dataset of twin episodes: 50 Hz, ALOHA, the twin's cameras (PNG, or MP4 video),
/// and every object of `scene` in the privileged, training-only pose column.
pub fn dataset_spec(cameras: &[Camera], video: bool, scene: &Scene) -> DatasetSpec {
    DatasetSpec {
        fps: (1_000_000_000 / POLICY_STEP_NS) as u32,
        robot_type: "aloha".into(),
        cameras: cameras.iter().map(|c| (c.name.as_str().to_string(), c.height, c.width)).collect(),
        video,
        advantage: false,
        camera_timing: false,
        privileged_objects: scene.spec.objects.iter().map(|o| o.name.clone()).collect(),
    }
}

/// One dataset frame: the tick's state and command, the cameras rendered now and, in
/// the privileged column only, where every object is now.
pub fn recorded_frame(
    twin: &Twin,
    renderer: &Renderer,
    cams: &[Camera],
    r: &control::TickRecord,
) -> Result<RecordedFrame> {
    let to32 = |v: &control::JointVector| v.0.map(|x| x as f32);
    let mut images = Vec::with_capacity(cams.len());
    for c in cams {
        let frame = render(twin, renderer, c)?;
        images.push(CameraImage::from_rgb(frame.width, frame.height, frame.rgb));
    }
    Ok(RecordedFrame {
        state: to32(&r.state.position),
        velocity: to32(&r.state.velocity),
        effort: to32(&r.state.effort),
        action: to32(&r.command.position),
        source: r.source,
        intervention: r.flags.contains(control::TickFlags::INTERVENTION),
        recovery: r.flags.contains(control::TickFlags::RECOVERY),
        limited: r.flags.contains(control::TickFlags::LIMITED),
        advantage: None,
        images,
        privileged_object_poses: object_poses(twin),
    })
}

/// Every object's pose now, [`record::OBJECT_POSE_LEN`] values each (x, y, z in m, then
/// the quaternion w, x, y, z), in the table frame (the twin's world frame: z = 0 on the
/// tabletop), for the privileged column.
pub fn object_poses(twin: &Twin) -> Vec<f32> {
    let mut out = Vec::with_capacity(twin.scene().spec.objects.len() * record::OBJECT_POSE_LEN);
    for i in 0..twin.scene().spec.objects.len() {
        let pose = twin.object_pose(i);
        let (t, q) = (pose.translation.vector, pose.rotation.quaternion());
        out.extend([t.x, t.y, t.z, q.w, q.i, q.j, q.k].map(|v| v as f32));
    }
    out
}

/// Camera `cam` rendered now.
pub fn render(twin: &Twin, renderer: &Renderer, cam: &Camera) -> Result<Frame> {
    let mut frame = Frame::new(cam.width, cam.height);
    renderer.render(twin, cam, &mut frame)?;
    Ok(frame)
}

/// `frame` as PNG bytes (RGB, 8 bit).
pub fn png_bytes(frame: &Frame) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, frame.width as u32, frame.height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(&frame.rgb)?;
    drop(w);
    Ok(out)
}
