//! ehm-gpu: multi-view 4D SMPL-H human motion reconstruction with wgpu GPU kernels and a plain-Rust
//! CPU reference.

pub mod backend;
pub mod batch;
pub mod confidence;
pub mod detect;
pub mod error;
pub mod eval;
pub mod fit;
pub mod geometry;
pub mod holdout;
pub mod io;
pub mod model;
pub mod pipeline;
pub mod plots;
pub mod progress;
pub mod quality;
pub mod render;
pub mod rig;
pub mod select;
pub mod sync;
pub mod synth;
pub mod take;
pub mod triangulate;

pub use error::{Error, Result};
