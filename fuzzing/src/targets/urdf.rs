//! A robot description (URDF) in place of a shipped one: parsed into the arm model, its
//! forward kinematics evaluated, and the twin built with both arms of it.

use std::sync::OnceLock;

use sim_twin::model::{ArmKind, ArmModel};
use sim_twin::scene::Scene;
use sim_twin::station::Station;
use sim_twin::twin::Twin;

fn scene() -> Scene {
    static SCENE: OnceLock<Scene> = OnceLock::new();
    SCENE.get_or_init(|| Scene::load("s3").expect("the built-in scene loads")).clone()
}

/// URDF text.
pub fn urdf(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(model) = ArmModel::from_urdf_str(text, std::path::Path::new("fuzz.urdf")) else { return };
    for (lower, upper) in [(0.0, 0.0), (1.0, 0.0), (0.5, 0.5)] {
        let q: [f64; 6] = std::array::from_fn(|k| {
            let (lo, hi) = model.joint_ranges()[k];
            lo * lower + hi * upper
        });
        let _ = model.forward_kinematics(&q, 0.5);
    }
    let mut station = Station::new(ArmKind::Piper).expect("the shipped station loads");
    station.model = model;
    let _ = Twin::new(scene(), station, 0);
}
