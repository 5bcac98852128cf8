//! Geometry: rotations and camera models.

pub mod rotation;
