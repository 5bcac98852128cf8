//! `ehm-gpu export`: a fit (or any motion) as an animated, skinned glTF 2.0 file.

use super::args::ModelArgs;
use ehm_gpu::io::gltf::{self, ExportOptions};
use ehm_gpu::model::Motion;
use ehm_gpu::{Error, Result};
use std::path::PathBuf;

/// Arguments of `export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// fit.npz, or any motion npz (AMASS or ehm-gpu layout).
    #[arg(long)]
    fit: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
    /// take.glb (one binary file), take.gltf (JSON with take.bin beside it), or take.bvh (the
    /// skeleton and its motion only).
    #[arg(long)]
    out: PathBuf,
    /// Frames A:B (B exclusive; either may be left out).
    #[arg(long)]
    frames: Option<String>,
    /// Frames per second of the animation.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Also export the pose blend shapes as 459 morph targets driven per frame (about 38 MB).
    #[arg(long)]
    correctives: bool,
}

/// Parses `A:B` against `n` frames.
fn frame_range(spec: Option<&str>, n: usize) -> Result<std::ops::Range<usize>> {
    let Some(spec) = spec else { return Ok(0..n) };
    let bad = || {
        Error::usage(format!(
            "--frames: expected A:B with 0 <= A < B <= {n}, found {spec:?}"
        ))
    };
    let (a, b) = spec.split_once(':').ok_or_else(bad)?;
    let a: usize = if a.trim().is_empty() {
        0
    } else {
        a.trim().parse().map_err(|_| bad())?
    };
    let b: usize = if b.trim().is_empty() {
        n
    } else {
        b.trim().parse().map_err(|_| bad())?
    };
    if a >= b || b > n {
        return Err(bad());
    }
    Ok(a..b)
}

pub fn run(a: &ExportArgs) -> Result<()> {
    let model = a.model.load()?;
    let motion = Motion::load(&a.fit)?;
    let frames = frame_range(a.frames.as_deref(), motion.frames())?;
    let n = frames.len();
    let bvh = a
        .out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
    if bvh {
        if a.correctives {
            return Err(Error::usage(
                "--correctives needs a mesh: export .glb or .gltf",
            ));
        }
        ehm_gpu::io::bvh::write(&a.out, &model, &motion, frames, a.fps)?;
    } else {
        gltf::write(
            &a.out,
            &model,
            &motion,
            &ExportOptions {
                frames,
                fps: a.fps,
                correctives: a.correctives,
            },
        )?;
    }
    println!(
        "wrote {}: {} joints, {} vertices, {n} frames at {} fps (Y-up, metres)",
        a.out.display(),
        ehm_gpu::model::NUM_JOINTS,
        model.num_vertices(),
        a.fps
    );
    Ok(())
}
