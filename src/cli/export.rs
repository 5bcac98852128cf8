//! `ehm-gpu export`: a fit (or any motion) as an animated, skinned glTF 2.0 file.

use super::args::{frame_range, HandPcaArgs, ModelArgs};
use ehm_gpu::io::gltf::{self, ExportOptions};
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
    #[command(flatten)]
    hands: HandPcaArgs,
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

pub fn run(a: &ExportArgs) -> Result<()> {
    let model = a.model.load()?;
    let motion = a.hands.load_motion(&a.fit)?;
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
