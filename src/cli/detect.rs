//! `ehm-gpu detect`: stage 1 on a take's videos or image folders.

use ehm_gpu::detect::{self, config::Config, runtime::Ep, DetectOptions};
use ehm_gpu::progress::Progress;
use ehm_gpu::{Error, Result};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// Where the crop warp runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CropOn {
    /// The CPU twin.
    Cpu,
    /// A GPU adapter (WGSL kernel).
    Gpu,
}

/// Arguments of `detect`.
#[derive(clap::Args)]
pub struct DetectArgs {
    /// Take folder with `videos/<cam>.mp4` (any container ffmpeg reads), `frames/<cam>/%06d.jpg`
    /// or `frame_aligned_videos/<cam>.mp4`.
    #[arg(long)]
    take: PathBuf,
    /// Model config (TOML; see the README). Default: the built-in MediaPipe pose and hand models.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where the config's relative model files are (default: EHM_MODELS, else `models`).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Keypoint folder to write (default: TAKE/keypoints2d).
    #[arg(long)]
    out: Option<PathBuf>,
    /// ONNX Runtime execution provider (falls back to the CPU, with a notice, where the runtime
    /// library lacks it). The library comes from ORT_DYLIB_PATH.
    #[arg(long, value_enum, default_value_t = Ep::Cpu)]
    ep: Ep,
    /// Crops per inference run, across the views of a frame (a model whose file fixes its batch
    /// size, like MediaPipe's, runs that many).
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// ONNX Runtime intra-op threads (0: its default, every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// At most this many frames from the first (default: take.json `frames`, else all).
    #[arg(long)]
    frames: Option<usize>,
    /// Passes of the MediaPipe pose crop from the whole frame when a view starts or has lost
    /// the person (each pass places the next crop from the last one's landmarks).
    #[arg(long, default_value_t = 3)]
    start_passes: usize,
    /// Writes every crop as the model sees it (PNG, in run order) to this folder, to check a
    /// model config.
    #[arg(long)]
    dump_crops: Option<PathBuf>,
    /// Where the crop warp runs: cpu (default; ONNX Runtime reads host memory, so the GPU warp
    /// adds an upload of each frame and a read-back of its crops) or gpu (any adapter).
    #[arg(long, value_enum, default_value_t = CropOn::Cpu)]
    crop_on: CropOn,
    /// Presence score under which a view has lost the person and searches again.
    #[arg(long, default_value_t = 0.5)]
    min_presence: f64,
    /// Let each view follow its own person: no search again where a calibrated view's person is
    /// not the one most views see (see the README, Stage 1).
    #[arg(long)]
    no_consensus: bool,
}

pub fn run(a: &DetectArgs) -> Result<()> {
    if a.batch == 0 || a.batch > 1024 {
        return Err(Error::usage(format!(
            "--batch {}: expected 1..=1024",
            a.batch
        )));
    }
    if a.start_passes == 0 || a.start_passes > 16 {
        return Err(Error::usage(format!(
            "--start-passes {}: expected 1..=16",
            a.start_passes
        )));
    }
    if !(0.0..=1.0).contains(&a.min_presence) {
        return Err(Error::usage(format!(
            "--min-presence {}: expected 0..=1",
            a.min_presence
        )));
    }
    let models = a
        .models
        .clone()
        .or_else(|| std::env::var_os("EHM_MODELS").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("models"));
    let opts = DetectOptions {
        config: Config::read(a.config.as_deref())?,
        models,
        ep: a.ep,
        batch: a.batch,
        threads: a.threads,
        max_frames: a.frames,
        min_presence: a.min_presence,
        start_passes: a.start_passes,
        dump_crops: a.dump_crops.clone(),
        consensus: !a.no_consensus,
        crop_backend: match a.crop_on {
            CropOn::Cpu => Arc::new(ehm_gpu::backend::CpuBackend::new()),
            CropOn::Gpu => {
                Arc::from(ehm_gpu::backend::select(ehm_gpu::backend::BackendChoice::Gpu)?.backend)
            }
        },
    };
    if let Some(d) = &a.dump_crops {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let progress = Progress::bar(a.frames.unwrap_or(0) as u64, "detect");
    let t0 = Instant::now();
    let r = detect::detect_take(&a.take, a.out.as_deref(), &opts, &progress)?;
    progress.finish();
    let secs = t0.elapsed().as_secs_f64();
    for n in &r.notices {
        eprintln!("notice: {n}");
    }
    println!(
        "{}: {} frames x {} views on {:?} in {secs:.2} s; keypoints in {}",
        a.take.display(),
        r.frames,
        r.views.len(),
        r.ep,
        r.out.display()
    );
    println!(
        "{:<12} {:>7} {:>9} {:>7} {:>9} {:>11} {:>11} {:>16} {:>15} {:>11}  source",
        "view",
        "frames",
        "detected",
        "hands",
        "restarts",
        "head seeds",
        "view seeds",
        "consensus seeds",
        "detector seeds",
        "palm seeds"
    );
    for v in &r.views {
        println!(
            "{:<12} {:>7} {:>9} {:>7} {:>9} {:>11} {:>11} {:>16} {:>15} {:>11}  {}",
            v.name,
            v.frames,
            v.detected,
            v.hands,
            v.restarts,
            v.head_seeds,
            v.view_seeds,
            v.consensus_seeds,
            v.detector_seeds,
            v.palm_seeds,
            v.source
        );
    }
    let view_frames: usize = r.views.iter().map(|v| v.frames).sum();
    let t = &r.times;
    println!(
        "frames/s per stage ({view_frames} view-frames, {} body and {} hand crops (palm searches included) in {} runs): decode {:.1}, crop {:.1}, inference {:.1}, outputs {:.1}",
        r.crops[0],
        r.crops[1],
        r.runs,
        rate(view_frames, t.decode),
        rate(view_frames, t.crop),
        rate(view_frames, t.inference),
        rate(view_frames, t.outputs),
    );
    Ok(())
}

fn rate(n: usize, secs: f64) -> f64 {
    n as f64 / secs.max(1e-9)
}
