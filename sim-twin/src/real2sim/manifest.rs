//! Reconstruction manifests: per object a category, a mesh file, a pose and its support relation,
//! as a SAM 3D-style Real2Sim pipeline writes them (JSON).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Result, TwinError};

/// The manifest file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Scene name.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub note: String,
    /// Reconstructed objects (the table is implicit: z = 0 is its top).
    pub objects: Vec<ManifestObject>,
}

/// One reconstructed object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestObject {
    /// Unique name.
    pub name: String,
    /// Semantic category.
    pub category: String,
    /// OBJ mesh file, relative to the manifest (metres, z up).
    pub mesh: String,
    /// Pose of the mesh frame in the world.
    pub pose: ManifestPose,
    /// What the object rests on.
    pub relation: SupportRelation,
}

/// A pose: position (m) and yaw about z (rad).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestPose {
    /// Position, m.
    pub xyz: [f64; 3],
    /// Yaw, rad.
    #[serde(default)]
    pub yaw: f64,
}

/// Support or containment, as inferred from the image.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SupportRelation {
    /// Rests on the table.
    OnTable,
    /// Rests on another object.
    OnTopOf {
        /// The support.
        of: String,
    },
    /// Is contained in another object.
    Inside {
        /// The container.
        of: String,
    },
}

impl SupportRelation {
    /// The supporting or containing object, if not the table.
    pub fn parent(&self) -> Option<&str> {
        match self {
            SupportRelation::OnTable => None,
            SupportRelation::OnTopOf { of } | SupportRelation::Inside { of } => Some(of),
        }
    }
}

/// A loaded manifest with its meshes' vertices (mesh frame, m).
#[derive(Clone, Debug)]
pub struct LoadedManifest {
    /// The file.
    pub manifest: Manifest,
    /// Where it came from.
    pub path: PathBuf,
    /// Vertices of each object's mesh, in manifest order.
    pub vertices: Vec<Vec<[f64; 3]>>,
}

impl LoadedManifest {
    /// Reads a manifest and its OBJ meshes; errors name the file and the object.
    pub fn load(path: &Path) -> Result<LoadedManifest> {
        let text = std::fs::read_to_string(path).map_err(|cause| TwinError::Io { path: path.into(), cause })?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| TwinError::Parse { path: path.into(), message: e.to_string() })?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut vertices = Vec::with_capacity(manifest.objects.len());
        let names: Vec<&str> = manifest.objects.iter().map(|o| o.name.as_str()).collect();
        for (i, o) in manifest.objects.iter().enumerate() {
            let field = |f: &str| format!("objects.{}.{f}", o.name);
            if names[..i].contains(&o.name.as_str()) {
                return Err(TwinError::invalid(path, field("name"), "used twice"));
            }
            if o.pose.xyz.iter().chain([&o.pose.yaw]).any(|v| !v.is_finite()) {
                return Err(TwinError::invalid(path, field("pose"), "every coordinate must be finite"));
            }
            if let Some(parent) = o.relation.parent()
                && (!names.contains(&parent) || parent == o.name)
            {
                return Err(TwinError::invalid(
                    path,
                    field("relation.of"),
                    format!("no other object named `{parent}`"),
                ));
            }
            let mesh_path = dir.join(&o.mesh);
            let (models, _) =
                tobj::load_obj(&mesh_path, &tobj::LoadOptions { triangulate: true, ..Default::default() })
                    .map_err(|e| TwinError::invalid(path, field("mesh"), format!("{}: {e}", mesh_path.display())))?;
            let v: Vec<[f64; 3]> = models
                .iter()
                .flat_map(|m| m.mesh.positions.chunks_exact(3).map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]))
                .collect();
            if v.len() < 4 || v.iter().flatten().any(|c| !c.is_finite()) {
                return Err(TwinError::invalid(
                    path,
                    field("mesh"),
                    format!("{}: needs at least 4 finite vertices", mesh_path.display()),
                ));
            }
            vertices.push(v);
        }
        // Support chains must end on the table.
        for o in &manifest.objects {
            let mut seen = vec![o.name.as_str()];
            let mut cur = o;
            while let Some(p) = cur.relation.parent() {
                if seen.contains(&p) {
                    return Err(TwinError::invalid(
                        path,
                        format!("objects.{}.relation", o.name),
                        "support relations form a cycle",
                    ));
                }
                seen.push(p);
                cur = manifest.objects.iter().find(|x| x.name == p).unwrap_or(cur);
            }
        }
        Ok(LoadedManifest { manifest, path: path.into(), vertices })
    }
}
