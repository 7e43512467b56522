//! Scenes as data: objects, the paper's subtasks and reset groups, loaded from TOML and validated.

pub mod shapes;
pub mod spec;

use std::collections::HashSet;
use std::path::{Path, PathBuf};

pub use spec::{
    Axis, ObjectSpec, PoseSpec, Relation, ResetGroupSpec, SceneSpec, ShapeSpec, SuccessTolerances, TaskSpec,
};

use crate::error::{Result, TwinError};

/// The scenes shipped with the twin: (short name, file name, TOML text).
const BUILTIN: [(&str, &str, &str); 3] = [
    ("s1", "s1_office.toml", include_str!("../../assets/scenes/s1_office.toml")),
    ("s2", "s2_kitchen.toml", include_str!("../../assets/scenes/s2_kitchen.toml")),
    ("s3", "s3_household.toml", include_str!("../../assets/scenes/s3_household.toml")),
];

/// Largest mass of a scene object, kg.
pub const MAX_MASS_KG: f64 = 100.0;

/// Largest friction coefficient.
pub const MAX_FRICTION: f64 = 10.0;

/// Largest magnitude of a pose coordinate (m, from the table centre) or yaw (rad), and of
/// a reset range's bounds: the twin's world is a table, and f32 keeps mm there.
pub const MAX_COORDINATE: f64 = 5.0;

/// A validated scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The parsed file.
    pub spec: SceneSpec,
    /// Where it came from (for messages).
    pub path: PathBuf,
}

impl Scene {
    /// Short names of the built-in scenes.
    pub const BUILTIN_NAMES: [&'static str; 3] = ["s1", "s2", "s3"];

    /// A built-in scene by short name (`s1`, `s2`, `s3`) or id (`s1_office`), or a TOML file path.
    pub fn load(name_or_path: &str) -> Result<Scene> {
        for (short, file, text) in BUILTIN {
            if name_or_path == short || name_or_path == file.trim_end_matches(".toml") {
                return Scene::from_toml_str(text, Path::new(&format!("<built-in {file}>")));
            }
        }
        let path = Path::new(name_or_path);
        if path.extension().is_some_and(|e| e == "toml") || path.exists() {
            let text = std::fs::read_to_string(path).map_err(|cause| TwinError::Io { path: path.into(), cause })?;
            return Scene::from_toml_str(&text, path);
        }
        Err(TwinError::unknown("scene", name_or_path, &["s1", "s2", "s3", "<file>.toml"]))
    }

    /// Parses and validates TOML text; `path` is used in messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Scene> {
        let mut spec: SceneSpec =
            toml::from_str(text).map_err(|e| TwinError::Parse { path: path.into(), message: e.to_string() })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        for o in &mut spec.objects {
            if let ShapeSpec::Mesh { file, scale, data } = &mut o.shape {
                let loaded = spec::MeshData::load_obj(&dir.join(&*file), *scale)
                    .map_err(|m| TwinError::invalid(path, format!("objects.{}.shape.file", o.name), m))?;
                *data = Some(std::sync::Arc::new(loaded));
            }
        }
        let scene = Scene { spec, path: path.into() };
        scene.validate()?;
        Ok(scene)
    }

    /// Index of an object by name.
    pub fn object_index(&self, name: &str) -> Option<usize> {
        self.spec.objects.iter().position(|o| o.name == name)
    }

    /// A task by id (`S1-2`).
    pub fn task(&self, id: &str) -> Result<&TaskSpec> {
        self.spec.tasks.iter().find(|t| t.id.eq_ignore_ascii_case(id)).ok_or_else(|| {
            let ids: Vec<&str> = self.spec.tasks.iter().map(|t| t.id.as_str()).collect();
            TwinError::unknown("task", id, &ids)
        })
    }

    fn validate(&self) -> Result<()> {
        let p = &self.path;
        let s = &self.spec;
        let bad = |field: String, msg: String| Err(TwinError::invalid(p, field, msg));
        if s.objects.is_empty() {
            return bad("objects".into(), "a scene needs at least one object".into());
        }
        let mut names = HashSet::new();
        for o in &s.objects {
            let f = |what: &str| format!("objects.{}.{what}", o.name);
            // A `.` would make field paths (here, in datasets' pose columns) ambiguous.
            if o.name.is_empty() || o.name.contains('.') || !names.insert(o.name.as_str()) {
                return bad("objects.name".into(), format!("`{}` is empty, holds a `.` or is used twice", o.name));
            }
            if let Err((what, msg)) = o.shape.check() {
                return bad(f(&format!("shape.{what}")), msg);
            }
            let mass_ok = o.mass.is_finite() && o.mass > 0.0 && o.mass <= MAX_MASS_KG;
            if !o.fixed && !mass_ok {
                return bad(f("mass"), format!("{} must be a mass in kg within (0, {MAX_MASS_KG}]", o.mass));
            }
            if !(o.friction.is_finite() && (0.0..=MAX_FRICTION).contains(&o.friction)) {
                return bad(f("friction"), format!("{} must be within [0, {MAX_FRICTION}]", o.friction));
            }
            if o.color.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return bad(f("color"), format!("{:?}: each channel must be in [0, 1]", o.color));
            }
            if o.pose.xyz.iter().chain([&o.pose.yaw]).any(|v| !(v.is_finite() && v.abs() <= MAX_COORDINATE)) {
                return bad(f("pose"), format!("every coordinate must be a finite number within +-{MAX_COORDINATE}"));
            }
        }
        let mut ids = HashSet::new();
        for t in &s.tasks {
            let f = |what: &str| format!("tasks.{}.{what}", t.id);
            if !ids.insert(t.id.to_ascii_lowercase()) {
                return bad("tasks.id".into(), format!("`{}` is used twice", t.id));
            }
            for (what, name) in [("source", &t.source), ("target", &t.target)] {
                if self.object_index(name).is_none() {
                    return bad(f(what), format!("no object named `{name}`"));
                }
            }
            if t.source == t.target {
                return bad(f("target"), "the target must differ from the source".into());
            }
            if t.relation == Relation::Inside
                && let Some(i) = self.object_index(&t.target)
                && s.objects[i].shape.interior().is_none()
            {
                return bad(
                    f("relation"),
                    format!("`inside` needs a container (cup or tray), `{}` is solid", t.target),
                );
            }
        }
        let mut grouped = HashSet::new();
        for g in &s.reset_groups {
            let f = |what: &str| format!("reset_groups.{}.{what}", g.name);
            if g.members.is_empty() {
                return bad(f("members"), "a reset group needs at least one member".into());
            }
            for m in &g.members {
                if self.object_index(m).is_none() {
                    return bad(f("members"), format!("no object named `{m}`"));
                }
                if !grouped.insert(m.as_str()) {
                    return bad(f("members"), format!("`{m}` is already in another reset group"));
                }
            }
            for (what, [lo, hi]) in [("x", g.x), ("y", g.y), ("yaw", g.yaw)] {
                if !lo.is_finite() || !hi.is_finite() || lo > hi || lo.abs().max(hi.abs()) > MAX_COORDINATE {
                    return bad(
                        f(what),
                        format!("[{lo}, {hi}] is not a range (min <= max, within +-{MAX_COORDINATE})"),
                    );
                }
            }
        }
        let t = &s.success;
        for (what, v) in [
            ("inside_margin", t.inside_margin),
            ("footprint_margin", t.footprint_margin),
            ("support_gap", t.support_gap),
            ("rest_speed", t.rest_speed),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return bad(format!("success.{what}"), format!("{v} must be within [0, 1] (m or m/s)"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_scenes_hold_the_papers_fourteen_subtasks() {
        let mut total = 0;
        for (name, objects, tasks) in [("s1", 12, 6), ("s2", 6, 4), ("s3", 7, 4)] {
            let s = Scene::load(name).unwrap();
            assert_eq!(s.spec.objects.len(), objects, "{name}");
            assert_eq!(s.spec.tasks.len(), tasks, "{name}");
            total += tasks;
        }
        assert_eq!(total, 14);
        assert_eq!(Scene::load("s1").unwrap().task("s1-2").unwrap().target, "green_cup");
    }

    #[test]
    fn malformed_scenes_name_the_file_and_field() {
        let text = include_str!("../../assets/scenes/s2_kitchen.toml");
        let err = Scene::from_toml_str(&text.replace("mass = 0.12", "mass = -1.0"), Path::new("k.toml")).unwrap_err();
        assert!(err.to_string().starts_with("k.toml: objects.blue_bowl.mass: -1 must be"), "{err}");
        let err = Scene::from_toml_str(&text.replace("target = \"plate\"", "target = \"sink\""), Path::new("k.toml"))
            .unwrap_err();
        assert_eq!(err.to_string(), "k.toml: tasks.S2-1.target: no object named `sink`");
        let err = Scene::from_toml_str(&format!("{text}\nlighting = 3\n"), Path::new("k.toml")).unwrap_err();
        assert!(err.to_string().contains("lighting"), "{err}");
        assert!(Scene::load("s9").is_err());
    }

    /// A scene with one mesh object (`mesh.obj` written beside it) and a box.
    fn mesh_scene(obj: &str, scale: &str, box_size: &str) -> Result<Scene> {
        let dir = std::env::temp_dir().join(format!("scene-bounds-{}-{}", std::process::id(), obj.len()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("mesh.obj"), obj).unwrap();
        let text = format!(
            "name = \"m\"\ntitle = \"m\"\n\
             [[objects]]\nname = \"scan\"\ncategory = \"scan\"\nmass = 0.1\ncolor = [0.5, 0.5, 0.5]\n\
             shape = {{ kind = \"mesh\", file = \"mesh.obj\", scale = {scale} }}\npose = {{ xyz = [0.3, 0.0, 0.0] }}\n\
             [[objects]]\nname = \"plate\"\ncategory = \"plate\"\nfixed = true\ncolor = [0.9, 0.9, 0.9]\n\
             shape = {{ kind = \"box\", size = [{box_size}, 0.1, 0.01] }}\npose = {{ xyz = [0.3, -0.2, 0.0] }}\n"
        );
        let scene = Scene::from_toml_str(&text, &dir.join("scene.toml"));
        std::fs::remove_dir_all(&dir).unwrap();
        scene
    }

    const CUBE: &str = "v 0 0 0\nv 0.05 0 0\nv 0.05 0.05 0\nv 0 0.05 0\nv 0 0 0.05\nv 0.05 0 0.05\nv 0.05 0.05 0.05\n\
                        v 0 0.05 0.05\nf 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\n\
                        f 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n";

    #[test]
    fn sizes_that_f32_cannot_hold_and_degenerate_meshes_are_refused_before_the_physics_sees_them() {
        assert!(mesh_scene(CUBE, "1.0", "0.1").is_ok());
        // Finite in f64, inf in f32 (parry panicked on it).
        let err = mesh_scene(CUBE, "1e300", "0.1").unwrap_err().to_string();
        assert!(err.contains("objects.scan.shape.file") && err.contains("at most 2 m a side"), "{err}");
        let err = mesh_scene(CUBE, "1.0", "1e300").unwrap_err().to_string();
        assert!(err.contains("objects.plate.shape.size") && err.contains("(0, 2]"), "{err}");
        // A flat mesh, tilted so that no axis shows it (parry's decomposition panicked).
        let flat = "v 0 0 0\nv 0.05 0 0.05\nv 0.05 0.05 0.05\nv 0 0.05 0\nf 1 2 3\nf 1 3 4\n";
        let err = mesh_scene(flat, "1.0", "0.1").unwrap_err().to_string();
        assert!(err.contains("flat or degenerate"), "{err}");
        // Every vertex in one place.
        let point = "v 0.1 0.1 0.1\nv 0.1 0.1 0.1\nv 0.1 0.1 0.1\nv 0.1 0.1 0.1\nf 1 2 3\nf 1 3 4\n";
        assert!(mesh_scene(point, "1.0", "0.1").unwrap_err().to_string().contains("flat or degenerate"));
        // A face naming a vertex the file does not have.
        let dangling = "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.05\nf 1 2 9\n";
        assert!(mesh_scene(dangling, "1.0", "0.1").is_err());
    }
}
