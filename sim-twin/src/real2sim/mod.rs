//! Real2Sim input: reconstruction manifests and their support-aware collision rectification.

pub mod manifest;
pub mod rectify;
pub mod to_scene;

pub use manifest::{LoadedManifest, Manifest, ManifestObject, SupportRelation};
pub use rectify::{RectifyReport, rectify};
pub use to_scene::{TaskList, to_scene};
