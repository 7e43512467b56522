//! Cameras: the same state gives the same image; the head camera sees the table, the arms and
//! the objects; wrist cameras move with the arms; PNGs are written.

use control::{JointCommand, Robot};
use sim_twin::render::{Camera, CameraName, Frame, Renderer};
use sim_twin::{ArmKind, Scene, Station, Twin};

fn twin(seed: u64) -> Twin {
    Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), seed).unwrap()
}

fn image(t: &Twin, name: CameraName, size: usize) -> Frame {
    let renderer = Renderer::new(t);
    let camera = Camera::default_rig(size, size).into_iter().find(|c| c.name == name).unwrap();
    let mut frame = Frame::new(size, size);
    renderer.render(t, &camera, &mut frame).unwrap();
    frame
}

fn count_near(frame: &Frame, color: [f64; 3]) -> usize {
    // Flat shading scales the colour by 0.35 .. 1.0: match the hue, not the brightness.
    let target = color.map(|c| c as f32);
    let norm = |v: [f32; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-6);
        v.map(|c| c / n)
    };
    let t = norm(target);
    frame
        .rgb
        .chunks_exact(3)
        .filter(|p| {
            let v = norm([p[0] as f32, p[1] as f32, p[2] as f32]);
            (v[0] - t[0]).abs() + (v[1] - t[1]).abs() + (v[2] - t[2]).abs() < 0.06 && p.iter().any(|c| *c > 20)
        })
        .count()
}

#[test]
fn the_same_state_renders_the_same_image() {
    let (a, b) = (twin(4), twin(4));
    for name in CameraName::ALL {
        let (fa, fb) = (image(&a, name, 96), image(&b, name, 96));
        assert_eq!(fa.rgb, fb.rgb, "{name:?}");
        assert_eq!(
            fa.depth.iter().map(|d| d.to_bits()).collect::<Vec<_>>(),
            fb.depth.iter().map(|d| d.to_bits()).collect::<Vec<_>>()
        );
    }
}

#[test]
fn the_head_camera_sees_the_table_and_every_coloured_object() {
    let t = twin(0);
    let frame = image(&t, CameraName::CamHigh, 224);
    let hit = frame.depth.iter().filter(|d| d.is_finite()).count();
    assert!(hit > frame.width * frame.height / 2, "the table fills most of the view");
    for name in ["red_cap_marker", "green_cup", "yellow_cap_marker", "mouse_pad", "basket"] {
        let i = t.scene().object_index(name).unwrap();
        let n = count_near(&frame, t.scene().spec.objects[i].color);
        assert!(n > 5, "{name}: {n} pixels");
    }
    let d = frame.depth.iter().copied().filter(|d| d.is_finite()).fold(f32::INFINITY, f32::min);
    assert!(d > 0.2 && d < 1.0, "nearest depth {d} m");
}

#[test]
fn wrist_cameras_move_with_the_arm() {
    let mut t = twin(0);
    let before = image(&t, CameraName::CamLeftWrist, 64);
    let mut target = t.station().home;
    target[0] = 0.6;
    target[1] = 1.2;
    t.write_command(&JointCommand::position(target)).unwrap();
    for _ in 0..500 {
        t.step();
    }
    let after = image(&t, CameraName::CamLeftWrist, 64);
    assert_ne!(before.rgb, after.rgb);
    let right_before = image(&twin(0), CameraName::CamRightWrist, 64);
    let right_after = image(&t, CameraName::CamRightWrist, 64);
    assert_eq!(right_before.rgb, right_after.rgb, "the right arm did not move");
}

#[test]
fn frames_are_written_as_png_and_bad_sizes_are_refused() {
    let t = twin(0);
    let frame = image(&t, CameraName::CamHigh, 32);
    let path = std::env::temp_dir().join(format!("embodirsi-render-{}.png", std::process::id()));
    frame.write_png(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let renderer = Renderer::new(&t);
    let mut camera = Camera::default_rig(0, 10)[0];
    assert!(renderer.render(&t, &camera, &mut Frame::new(1, 1)).is_err());
    camera.width = 10;
    assert!(renderer.render(&t, &camera, &mut Frame::new(1, 1)).is_ok());
}
