//! The target bodies, one module per input surface.

pub mod can;
pub mod checkpoint;
pub mod config;
pub mod lcm;
pub mod lerobot;
pub mod mcap;
pub mod openpi;
pub mod scene;
pub mod urdf;
