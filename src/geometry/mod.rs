//! Geometry: rotations and camera models.

pub mod camera;
pub mod rotation;
