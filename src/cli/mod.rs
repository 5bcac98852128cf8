//! Command definitions (clap) and dispatch.

mod args;
mod bench;
mod demo;
mod detect;
mod eval;
mod export;
mod fit;
mod info;
mod mesh;
mod refine;
mod render;
mod synth;
mod triangulate;

use clap::{Parser, Subcommand};
use ehm_gpu::backend::{self, BackendChoice};
use ehm_gpu::Result;
use std::path::PathBuf;

/// ehm-gpu: multi-view 4D SMPL-H motion reconstruction on GPUs (wgpu) with a CPU reference.
#[derive(Parser)]
#[command(name = "ehm-gpu", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Options every compute command takes.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct BackendArgs {
    /// Compute backend: auto picks a hardware GPU adapter if there is one, else the CPU.
    /// EHM_GPU_BACKEND (vulkan, metal, dx12, gl) and EHM_GPU_ADAPTER (name substring) narrow the
    /// adapter search.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    pub backend: BackendChoice,
    /// Device memory one GPU fit batch may use, GB (wgpu reports no memory size; lower it on
    /// small GPUs).
    #[arg(long, default_value_t = 4.0)]
    pub gpu_memory: f64,
}

impl BackendArgs {
    /// Opens the backend and prints the auto-selection notice, if any.
    pub fn open(&self) -> Result<Box<dyn backend::Backend>> {
        if !(self.gpu_memory > 0.0 && self.gpu_memory.is_finite()) {
            return Err(ehm_gpu::Error::usage(format!(
                "--gpu-memory must be a positive number of GB, got {}",
                self.gpu_memory
            )));
        }
        let sel = backend::select(self.backend)?;
        sel.backend
            .set_memory_budget((self.gpu_memory * (1u64 << 30) as f64) as u64);
        if let Some(n) = sel.notice {
            eprintln!("{n}");
        }
        Ok(sel.backend)
    }
}

#[derive(Subcommand)]
enum Command {
    /// Lists GPU adapters, the one chosen, its limits and features; summarises a model or take.
    Info(info::InfoArgs),
    /// Writes a synthetic SMPL-H model in the AMASS model.npz layout.
    SynthModel {
        /// Output model.npz.
        #[arg(long)]
        out: PathBuf,
        /// Seed for the shape and pose directions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Writes a synthetic take (motion, GoPro rig, 2D detections, Aria head track, ground truth)
    /// as an Ego-Exo4D-style take folder.
    Synth(synth::SynthArgs),
    /// The main job on built-in synthetic data: model, take, triangulation, fit, quality filter,
    /// evaluation, outputs, and a summary table.
    Demo(demo::DemoArgs),
    /// Skins a motion: vertices, joints and keypoints to npz, or one frame's mesh to OBJ/PLY.
    Mesh(mesh::MeshArgs),
    /// Stage 1: 2D keypoints from a take's videos or image folders (ONNX Runtime; MediaPipe pose
    /// and hand models by default), written as OpenPose JSON for `fit` and `triangulate`.
    Detect(Box<detect::DetectArgs>),
    /// Stage 2: triangulates a take's keypoints (RANSAC over views) to tri.npz.
    Triangulate(triangulate::TriangulateArgs),
    /// Re-estimates a rig's camera poses from a take's keypoints (a bundle adjustment of the
    /// extrinsics) and writes them as a Pose2Sim calibration for later takes on the same rig.
    RefineCameras(Box<refine::RefineArgs>),
    /// Stage 3: fits SMPL-H to a whole take to fit.npz, with the quality filter.
    Fit(Box<fit::FitCmdArgs>),
    /// MPJPE and PA-MPJPE of a fit (or triangulation) against ground truth.
    Eval(Box<eval::EvalArgs>),
    /// Measures CPU and GPU throughput side by side on the same work.
    Bench(bench::BenchArgs),
    /// Writes a fit as an animated, skinned glTF 2.0 file (.glb or .gltf).
    Export(export::ExportArgs),
    /// Draws the fitted mesh over each view's frames (GPU render pipeline, real camera models):
    /// PNG frames, one mp4 per view, a grid of all views.
    Render(Box<render::RenderArgs>),
    /// Summarises a `fit --batch` output folder: takes ok / failed / skipped, frames, speed,
    /// failures by cause (each take's latest line of DIR/summary.jsonl).
    BatchSummary {
        /// The batch's --out-dir.
        dir: PathBuf,
    },
}

/// Parses the command line and runs the command.
pub fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info(a) => info::run(&a),
        Command::SynthModel { out, seed } => {
            ehm_gpu::model::synth::generate(seed).save(&out)?;
            println!(
                "wrote synthetic SMPL-H model (seed {seed}) to {}",
                out.display()
            );
            Ok(())
        }
        Command::Synth(a) => synth::run(&a),
        Command::Demo(a) => demo::run(&a),
        Command::Mesh(a) => mesh::run(&a),
        Command::Detect(a) => detect::run(&a),
        Command::Triangulate(a) => triangulate::run(&a),
        Command::RefineCameras(a) => refine::run(&a),
        Command::Fit(a) => fit::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Bench(a) => bench::run(&a),
        Command::Export(a) => export::run(&a),
        Command::Render(a) => render::run(&a),
        Command::BatchSummary { dir } => {
            print!(
                "{}",
                ehm_gpu::batch::summary::table(ehm_gpu::batch::summary::read(&dir)?)
            );
            Ok(())
        }
    }
}
