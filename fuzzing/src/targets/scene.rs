//! A scene file a lab writes (or `real2sim scene` writes) with an OBJ mesh beside it:
//! parsed, validated, built into the twin (collision by convex decomposition) and its
//! renderer (the mesh's triangles).

use std::sync::OnceLock;

use sim_twin::model::ArmKind;
use sim_twin::render::Renderer;
use sim_twin::scene::Scene;
use sim_twin::station::Station;
use sim_twin::twin::Twin;

/// Separates the scene's TOML from the OBJ file's bytes in an input.
pub const MESH_SEPARATOR: &[u8] = b"\n#--- mesh.obj ---\n";

fn station() -> Station {
    static STATION: OnceLock<Station> = OnceLock::new();
    STATION.get_or_init(|| Station::new(ArmKind::Piper).expect("the shipped station loads")).clone()
}

/// `<scene TOML>` [`MESH_SEPARATOR`] `<mesh.obj>`; the scene refers to the mesh as
/// `file = "mesh.obj"`.
pub fn scene_mesh(data: &[u8]) {
    let (toml, obj) = crate::scratch::split(data, MESH_SEPARATOR);
    let Ok(toml) = std::str::from_utf8(toml) else { return };
    let dir = crate::scratch::fresh();
    std::fs::write(dir.join("mesh.obj"), obj).expect("scratch is writable");
    let Ok(scene) = Scene::from_toml_str(toml, &dir.join("scene.toml")) else { return };
    // A valid scene builds: the twin settles it and the renderer meshes it.
    if let Ok(twin) = Twin::new(scene, station(), 0) {
        let _ = Renderer::new(&twin).triangle_count();
    }
}
