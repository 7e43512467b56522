//! Real2Sim input: reconstruction manifests and their support-aware collision rectification.

pub mod manifest;
pub mod rectify;

pub use manifest::{LoadedManifest, Manifest, ManifestObject, SupportRelation};
pub use rectify::{RectifyReport, rectify};
