//! Readers and writers: npz archives, meshes, Ego-Exo4D and OpenPose files.

pub mod atomic;
pub mod mesh;
pub mod npz;
