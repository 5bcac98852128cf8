//! `ehm-gpu bench`: CPU and GPU throughput side by side for the same work.

use super::BackendArgs;
use ehm_gpu::backend::{Backend, BackendChoice, SkinOutput};
use ehm_gpu::model::{synth, Motion};
use ehm_gpu::Result;
use std::time::Instant;

mod fit;

/// What to measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum What {
    /// Full-mesh linear blend skinning (pose and shape blend shapes, LBS) of every frame.
    Skin,
    /// Triangulation with RANSAC and refinement of every keypoint of a synthetic take.
    Triangulate,
    /// The whole-take SMPL-H fit of a synthetic take (all stages).
    Fit,
    /// Opening a take folder: reading its OpenPose files, then the wearer selection.
    Read,
    /// Overlay rendering (GPU render pipeline, PNG per view and frame) of a fitted synthetic
    /// take, beside the CPU time of fitting that take.
    Render,
    /// The detect stage's crop warp: rotated 256x256 crops of a 3840x2160 fisheye frame,
    /// undistorted through KB4, 8 per frame (a frame's body and hand crops), with the frame's
    /// upload and the crops' read-back on the GPU.
    Crop,
}

/// Arguments of `bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// The work to measure.
    #[arg(long, value_enum, default_value_t = What::Skin)]
    pub what: What,
    /// Frames of work (default: skin 2000, triangulate 10000, fit 1000, read 3000).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Views of the synthetic take (triangulate, fit).
    #[arg(long, default_value_t = 4)]
    pub views: usize,
    /// Repetitions; the best is reported (the fit runs once).
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Measure only this backend (default: the CPU and, when an adapter opens, the GPU).
    #[arg(long, value_enum)]
    pub backend: Option<BackendChoice>,
    /// Fit: synthetic takes (seeds 0, 1, ...) fitted together as one batch.
    #[arg(long, default_value_t = 1)]
    pub takes: usize,
    /// Fit: also write the runs as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// Device memory one GPU fit batch may use, GB.
    #[arg(long, default_value_t = 4.0)]
    pub gpu_memory: f64,
    /// Render: output size as a fraction of the 3840x2160 cameras (0.25: 960x540).
    #[arg(long, default_value_t = 0.25)]
    pub scale: f64,
}

/// One measured row.
struct Row {
    backend: String,
    what: String,
    seconds: f64,
    items: f64,
    unit: &'static str,
}

fn backends(only: Option<BackendChoice>, gpu_memory: f64) -> Vec<Box<dyn Backend>> {
    let choices = match only {
        Some(c) => vec![c],
        None => vec![BackendChoice::Cpu, BackendChoice::Gpu],
    };
    let mut out = Vec::new();
    for c in choices {
        match (BackendArgs {
            backend: c,
            gpu_memory,
        })
        .open()
        {
            Ok(b) => out.push(b),
            Err(e) => eprintln!("note: skipping the {c:?} backend: {e}"),
        }
    }
    out
}

/// Best wall time of `repeat` runs of `f`, after one warm-up run.
fn best_of(repeat: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut best = f64::INFINITY;
    for _ in 0..repeat.max(1) {
        let t0 = Instant::now();
        f()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(best)
}

pub fn run(a: &BenchArgs) -> Result<()> {
    let mut rows = Vec::new();
    let bs = backends(a.backend, a.gpu_memory);
    let frames = a.frames.unwrap_or(match a.what {
        What::Skin => 2000,
        What::Triangulate => 10000,
        What::Fit => 1000,
        What::Read => 3000,
        What::Render => 300,
        What::Crop => 20,
    });
    match a.what {
        What::Skin => {
            let model = synth::model(0);
            let motion = Motion::random(frames, 7, 1.0);
            let warm = motion.slice(0..frames.min(64));
            println!(
                "skin: {} frames x {} vertices (pose blend shapes as a {} x {} matrix product per frame, then LBS)",
                frames,
                model.num_vertices(),
                model.num_vertices() * 3,
                ehm_gpu::model::NUM_POSE_DIRS + ehm_gpu::model::NUM_BETAS
            );
            for b in &bs {
                b.skin(&model, &warm, SkinOutput::Discard)?;
                for (mode, label) in [
                    (SkinOutput::Discard, "compute"),
                    (SkinOutput::Vertices, "with download"),
                ] {
                    let s = best_of(a.repeat, || b.skin(&model, &motion, mode).map(|_| ()))?;
                    rows.push(Row {
                        backend: b.name(),
                        what: label.to_string(),
                        seconds: s,
                        items: frames as f64,
                        unit: "frames/s",
                    });
                }
            }
        }
        What::Triangulate => {
            let take = synthetic_take(frames, a.views)?;
            let cams = take.camera_table();
            let kp = take.wearer_keypoints();
            let input = ehm_gpu::triangulate::TriInput {
                cameras: &cams,
                keypoints: kp.view(),
            };
            let tri_opts = ehm_gpu::triangulate::TriOptions::default();
            let hidden = ehm_gpu::progress::Progress::hidden();
            println!(
                "triangulate: synthetic take, {frames} frames x {} views x 67 keypoints = {} points (RANSAC over view pairs, Gauss-Newton refinement)",
                a.views,
                frames * 67
            );
            for b in &bs {
                let s = best_of(a.repeat, || {
                    ehm_gpu::pipeline::triangulate(b.as_ref(), &input, &tri_opts, &hidden)
                        .map(|_| ())
                })?;
                rows.push(Row {
                    backend: b.name(),
                    what: "ransac+refine".into(),
                    seconds: s,
                    items: (frames * 67) as f64,
                    unit: "points/s",
                });
            }
        }
        What::Crop => {
            use ehm_gpu::detect::crop::{CropJob, PixelSpace, Roi};
            let calib = ehm_gpu::geometry::camera::Intrinsics {
                width: 3840,
                height: 2160,
                fx: 1800.0,
                fy: 1800.0,
                cx: 1920.0,
                cy: 1080.0,
                distortion: ehm_gpu::geometry::camera::Distortion::Fisheye([
                    0.02, -0.01, 0.003, -0.0005,
                ]),
            };
            let frame = image::RgbImage::from_fn(3840, 2160, |x, y| {
                image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x ^ y) % 239) as u8])
            });
            let space = PixelSpace::for_frame(Some(&calib), 3840, 2160);
            let jobs: Vec<CropJob> = (0..8)
                .map(|i| CropJob {
                    space,
                    roi: Roi {
                        center: nalgebra::Vector2::new(
                            600.0 + 350.0 * i as f64,
                            500.0 + 120.0 * i as f64,
                        ),
                        size: nalgebra::Vector2::new(
                            200.0 + 60.0 * i as f64,
                            200.0 + 60.0 * i as f64,
                        ),
                        rotation: 0.2 * i as f64,
                    },
                })
                .collect();
            let cfg = ehm_gpu::detect::config::Config::read(None)?.pose;
            println!(
                "crop: {frames} frames of 3840x2160 (KB4 fisheye), {} rotated {}x{} crops each, undistorted in the warp, NHWC floats",
                jobs.len(),
                cfg.size[0],
                cfg.size[1]
            );
            for b in &bs {
                b.crop(&frame, &jobs, &cfg)?;
                let s = best_of(a.repeat, || {
                    (0..frames).try_for_each(|_| b.crop(&frame, &jobs, &cfg).map(|_| ()))
                })?;
                rows.push(Row {
                    backend: b.name(),
                    what: "warp (with transfers)".into(),
                    seconds: s,
                    items: (frames * jobs.len()) as f64,
                    unit: "crops/s",
                });
            }
            if bs.iter().any(|b| b.is_gpu()) {
                // The device's counters for one frame's crops (a device of its own, so the
                // counts are this work's alone).
                let g = ehm_gpu::backend::GpuBackend::new(
                    &ehm_gpu::backend::gpu::AdapterRequest::from_env(true)?,
                )?;
                g.crop(&frame, &jobs, &cfg)?;
                let before = g.ctx.stats();
                g.crop(&frame, &jobs, &cfg)?;
                let c = g.ctx.stats() - before;
                println!(
                    "gpu counters per frame ({} crops): {} dispatches, {} submits, {} waits, {} B uploaded, {} B read back, {} buffers, {} bind groups",
                    jobs.len(),
                    c.dispatches,
                    c.submits,
                    c.waits,
                    c.uploaded,
                    c.read_back,
                    c.buffers,
                    c.bind_groups
                );
            }
        }
        What::Fit => return fit::run(a, &bs, frames),
        What::Read => return read(a, frames),
        What::Render => return render(a, frames),
    }
    print_rows(&rows);
    Ok(())
}

fn print_rows(rows: &[Row]) {
    let w = rows
        .iter()
        .map(|r| r.backend.len())
        .max()
        .unwrap_or(7)
        .max(7);
    println!(
        "{:<w$}  {:<14} {:>12} {:>14}",
        "backend", "mode", "seconds", "throughput"
    );
    for r in rows {
        println!(
            "{:<w$}  {:<14} {:>12.4} {:>14.1} {}",
            r.backend,
            r.what,
            r.seconds,
            r.items / r.seconds,
            r.unit
        );
    }
    if let (Some(cpu), Some(gpu)) = (
        rows.iter().find(|r| r.backend.starts_with("cpu")),
        rows.iter()
            .find(|r| r.backend.starts_with("gpu") && r.what == rows[0].what),
    ) {
        println!(
            "gpu/cpu throughput ratio ({}): {:.2}",
            cpu.what,
            cpu.seconds / gpu.seconds
        );
    }
}

/// The default synthetic take of `frames` frames and `views` views (model seed 0).
fn synthetic_take(frames: usize, views: usize) -> Result<ehm_gpu::synth::SynthTake> {
    let opts = ehm_gpu::synth::SynthOptions {
        frames,
        views,
        ..Default::default()
    };
    ehm_gpu::synth::generate(&synth::model(0), &opts)
}

/// `bench --what read`: a synthetic take folder written to a temporary folder, then opened (the
/// best of `repeat`): files and frames per second, reading and wearer selection apart.
fn read(a: &BenchArgs, frames: usize) -> Result<()> {
    let take = synthetic_take(frames, a.views)?;
    let dir = std::env::temp_dir().join(format!("ehm-gpu-bench-read-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let w = ehm_gpu::synth::write_take(&dir, &take, &ehm_gpu::synth::WriteOptions::default())?;
    let files = ehm_gpu::batch::fingerprint::files(&[dir.join("keypoints2d")])?;
    let n_files = files["files"].as_u64().unwrap_or(0);
    println!(
        "read: a synthetic take folder of {frames} frames x {} views ({n_files} OpenPose files, {:.1} MB; wearer test with the cross-view check)",
        a.views,
        files["bytes"].as_u64().unwrap_or(0) as f64 / 1e6
    );
    let (mut best_read, mut best_select) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..a.repeat.max(1) {
        let t0 = Instant::now();
        let mut t = ehm_gpu::take::Take::open(&w.dir)?;
        let t_read = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        ehm_gpu::select::select_people(&mut t)?;
        let t_select = t1.elapsed().as_secs_f64();
        if t_read + t_select < best_read + best_select {
            (best_read, best_select) = (t_read, t_select);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let total = best_read + best_select;
    println!(
        "{:<28} {:>9} {:>14} {:>14}",
        "step", "seconds", "files/s", "frames/s"
    );
    for (step, secs) in [
        ("read files", best_read),
        ("wearer selection", best_select),
        ("open take (both)", total),
    ] {
        println!(
            "{step:<28} {secs:>9.3} {:>14.0} {:>14.0}",
            n_files as f64 / secs.max(1e-12),
            frames as f64 / secs.max(1e-12)
        );
    }
    Ok(())
}

/// `bench --what render`: a synthetic take written to a temporary folder, fitted on the CPU
/// (timed: triangulation and fit), then its fit rendered over every view and frame on the GPU
/// (timed: skinning, drawing, reading back, PNG encoding and writing; no mp4).
fn render(a: &BenchArgs, frames: usize) -> Result<()> {
    use ehm_gpu::pipeline;
    use ehm_gpu::progress::Progress;
    let model = synth::model(0);
    let st = synthetic_take(frames, a.views)?;
    let dir = std::env::temp_dir().join(format!("ehm-gpu-bench-render-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    ehm_gpu::synth::write_take(
        &dir.join("take"),
        &st,
        &ehm_gpu::synth::WriteOptions::default(),
    )?;
    let result = (|| {
        let take = pipeline::open_take_inputs(dir.join("take"))?;
        let cpu = ehm_gpu::backend::CpuBackend::new();
        let cams = pipeline::camera_table(&take);
        let t0 = Instant::now();
        let tri = pipeline::triangulate_take(
            &cpu,
            &take,
            &cams,
            &Default::default(),
            &Progress::hidden(),
        )?;
        let run = pipeline::fit_take(
            &cpu,
            &model,
            &take,
            &cams,
            &tri,
            &Default::default(),
            None,
            &Default::default(),
            &Progress::hidden(),
        )?;
        let t_fit = t0.elapsed().as_secs_f64();
        let gpu = ehm_gpu::backend::GpuBackend::new(
            &ehm_gpu::backend::gpu::AdapterRequest::from_env(true)?,
        )?;
        let size = ehm_gpu::render::target_size(&take.views[0].calib.intrinsics, a.scale);
        println!(
            "render: synthetic take, {frames} frames x {} views at {}x{} (scale {}), PNG per image; the fit of the same take on the CPU beside it",
            a.views, size.0, size.1, a.scale
        );
        let mut best = f64::INFINITY;
        let mut images = 0;
        for _ in 0..a.repeat.max(1) {
            let out = dir.join("render");
            let _ = std::fs::remove_dir_all(&out);
            let r = ehm_gpu::render::render_take(
                &gpu,
                &model,
                &take,
                &dir.join("take"),
                &run.motion,
                None,
                &ehm_gpu::render::RenderOptions {
                    views: vec![],
                    frames: 0..frames,
                    scale: a.scale,
                    detections: None,
                    png: true,
                    video: false,
                    grid: vec![],
                    fps: take.fps,
                    style: Default::default(),
                },
                &out,
                &Progress::hidden(),
            )?;
            best = best.min(r.seconds);
            images = r.images;
        }
        println!("{:<60} {:>9} {:>14}", "step", "seconds", "throughput");
        println!(
            "{:<60} {t_fit:>9.3} {:>10.1} frames/s",
            format!("fit ({}, triangulation included)", cpu.name()),
            frames as f64 / t_fit
        );
        println!(
            "{:<60} {best:>9.3} {:>10.1} images/s",
            format!("render ({})", gpu.ctx.describe()),
            images as f64 / best
        );
        println!("render / fit time: {:.2}", best / t_fit);
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}
