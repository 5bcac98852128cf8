//! ehm-gpu: multi-view 4D SMPL-H human motion reconstruction with wgpu GPU kernels and a plain-Rust
//! CPU reference.

pub mod error;
pub mod geometry;
pub mod io;
pub mod model;
pub mod synth;

pub use error::{Error, Result};
