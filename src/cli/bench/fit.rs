//! `ehm-gpu bench --what fit`: whole-take fits of synthetic takes on every backend, with the
//! engine's counters, memory per frame and the fits' accuracy.

use super::BenchArgs;
use ehm_gpu::backend::{Backend, CpuBackend};
use ehm_gpu::fit::{Counters, FitData, FitOptions, FitProblem};
use ehm_gpu::model::{synth, NUM_KEYPOINTS};
use ehm_gpu::progress::Progress;
use ehm_gpu::{pipeline, Error, Result};
use std::time::Instant;

/// One backend's run, as `--json` writes it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Run {
    /// The backend.
    pub backend: String,
    /// Frames per take.
    pub frames: usize,
    /// Takes in the batch.
    pub takes: usize,
    /// Wall time of the fits (kernel compilation excluded, see `compile_seconds`).
    pub seconds: f64,
    /// The engine's counters over the batch (their fields at the top level of the JSON).
    #[serde(flatten)]
    pub counters: Counters,
    /// CPU: peak host memory of the fit per frame; GPU: device buffer bytes per frame.
    pub bytes_per_frame: u64,
    /// Mean over takes of the body MPJPE (17 COCO joints), mm.
    pub mpjpe_body_mm: f64,
    /// Mean over takes of the hand MPJPE (42 joints), mm.
    pub mpjpe_hands_mm: f64,
    /// Kernel compilation before the fits (GPU), seconds.
    pub compile_seconds: f64,
}

/// The resident and peak resident memory of this process, bytes (Linux).
fn rss() -> Option<(u64, u64)> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = s.lines().find(|l| l.starts_with(name))?;
        let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb * 1024)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

/// Resets the peak resident memory to the current one (Linux 4.0+); the current RSS.
fn reset_peak() -> Option<u64> {
    std::fs::write("/proc/self/clear_refs", "5").ok()?;
    rss().map(|r| r.0)
}

/// The 17 COCO body and 42 hand keypoints of a synthetic take's ground truth (NaN elsewhere).
fn gt_keypoints(take: &ehm_gpu::synth::SynthTake) -> ndarray::Array3<f64> {
    use ehm_gpu::model::skeleton::{hand42, COCO17};
    let keep: Vec<usize> = COCO17
        .iter()
        .map(|(_, k)| *k)
        .chain(hand42().iter().map(|(_, k)| *k))
        .collect();
    let mut gt = ndarray::Array3::from_elem(take.keypoints3d.dim(), f64::NAN);
    for t in 0..gt.shape()[0] {
        for &k in &keep {
            for c in 0..3 {
                gt[[t, k, c]] = take.keypoints3d[[t, k, c]];
            }
        }
    }
    gt
}

pub fn run(a: &BenchArgs, bs: &[Box<dyn Backend>], frames: usize) -> Result<()> {
    if a.takes == 0 {
        return Err(Error::usage("--takes must be at least 1"));
    }
    let model = synth::model(0);
    let cpu = CpuBackend::new();
    let hidden = Progress::hidden();
    let mut takes = Vec::with_capacity(a.takes);
    for seed in 0..a.takes as u64 {
        takes.push(ehm_gpu::synth::generate(
            &model,
            &ehm_gpu::synth::SynthOptions {
                frames,
                views: a.views,
                seed,
                ..Default::default()
            },
        )?);
    }
    let inputs: Vec<_> = takes
        .iter()
        .map(|t| (t.camera_table(), t.wearer_keypoints(), t.head_track()))
        .collect();
    let mut tris = Vec::with_capacity(a.takes);
    for (cams, kp, _) in &inputs {
        let input = ehm_gpu::triangulate::TriInput {
            cameras: cams,
            keypoints: kp.view(),
        };
        tris.push(pipeline::triangulate(
            &cpu,
            &input,
            &ehm_gpu::triangulate::TriOptions::default(),
            &hidden,
        )?);
    }
    let opts = FitOptions::default();
    let mut problems = Vec::with_capacity(a.takes);
    for (i, (cams, kp, head)) in inputs.iter().enumerate() {
        let data = FitData {
            cameras: cams,
            keypoints: kp.view(),
            tri: Some(&tris[i]),
            head: Some(head),
            fps: takes[i].fps,
        };
        problems.push(FitProblem::new(&model, &data, &opts, None)?);
    }
    let refs: Vec<&FitProblem> = problems.iter().collect();
    let gts: Vec<_> = takes.iter().map(gt_keypoints).collect();
    println!(
        "fit: {} synthetic take(s) of {frames} frames x {} views in one batch, all stages from the triangulated start (the keypoint calibration's rounds included where it runs)",
        a.takes, a.views
    );
    let mut runs = Vec::new();
    for b in bs {
        let t0 = Instant::now();
        b.prepare_fit()?;
        let compile = t0.elapsed().as_secs_f64();
        let base = if b.is_gpu() { None } else { reset_peak() };
        let t0 = Instant::now();
        let batch = pipeline::fit_problems(b.as_ref(), &refs, &hidden)?;
        let seconds = t0.elapsed().as_secs_f64();
        let peak = rss().map(|r| r.1);
        let c: Counters = batch.counters;
        let total = (frames * a.takes) as u64;
        let bytes_per_frame = if b.is_gpu() {
            c.device_bytes / total
        } else {
            match (base, peak) {
                (Some(b0), Some(p)) => p.saturating_sub(b0) / total,
                _ => 0,
            }
        };
        let (mut body, mut hands) = (0.0, 0.0);
        for (i, fit) in batch.fits.into_iter().enumerate() {
            let fit = fit?;
            if std::env::var_os("EHM_FIT_TRACE").is_some() {
                for s in &fit.stages {
                    eprintln!(
                        "  take {i} stage {:<5} {:>3} iterations, cost {:.6e} -> {:.6e}",
                        s.scope, s.iterations, s.cost_start, s.cost_end
                    );
                }
                eprintln!("  take {i} decisions {}", fit.lm.history_text());
            }
            let motion = fit.state.to_motion();
            let kp = pipeline::model_keypoints(&cpu, &model, &motion, fit.hip_adjusted)?;
            let kp = pipeline::with_offsets(&model, &motion, &kp, &fit.keypoint_offsets());
            let r = ehm_gpu::eval::evaluate_keypoints(kp.view(), gts[i].view())?;
            body += r.body.and_then(|p| p.mpjpe.mean_mm).unwrap_or(f64::NAN);
            hands += r.hands.and_then(|p| p.mpjpe.mean_mm).unwrap_or(f64::NAN);
        }
        debug_assert_eq!(NUM_KEYPOINTS, 67);
        runs.push(Run {
            backend: b.name(),
            frames,
            takes: a.takes,
            seconds,
            counters: c,
            bytes_per_frame,
            mpjpe_body_mm: body / a.takes as f64,
            mpjpe_hands_mm: hands / a.takes as f64,
            compile_seconds: compile,
        });
    }
    print_runs(&runs);
    if let Some(path) = &a.json {
        let text = serde_json::to_string_pretty(&serde_json::json!({ "runs": runs }))
            .map_err(|e| Error::usage(format!("bench JSON: {e}")))?;
        ehm_gpu::io::atomic::write_string(path, &text)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn print_runs(runs: &[Run]) {
    let w = runs
        .iter()
        .map(|r| r.backend.len())
        .max()
        .unwrap_or(7)
        .max(7);
    println!(
        "{:<w$} {:>9} {:>10} {:>6} {:>6} {:>10} {:>9} {:>9} {:>12} {:>12} {:>8} {:>8} {:>10} {:>7} {:>7}",
        "backend", "seconds", "frames/s", "LM it", "props", "disp/it", "subm/it", "waits/it",
        "up B/it", "back B/it", "buf>1st", "bg>1st", "B/frame", "body mm", "hand mm"
    );
    for r in runs {
        let c = &r.counters;
        let it = c.lm_iterations.max(1) as f64;
        println!(
            "{:<w$} {:>9.3} {:>10.1} {:>6} {:>6} {:>10.1} {:>9.2} {:>9.2} {:>12.0} {:>12.0} {:>8} {:>8} {:>10} {:>7.2} {:>7.2}",
            r.backend,
            r.seconds,
            (r.frames * r.takes) as f64 / r.seconds,
            c.lm_iterations,
            c.lm_proposals,
            c.dispatches as f64 / it,
            c.submits as f64 / it,
            c.host_waits as f64 / it,
            (c.bytes_uploaded - c.setup_bytes_uploaded) as f64 / it,
            (c.bytes_read_back - c.result_bytes_read_back) as f64 / it,
            c.buffers_created,
            c.bind_groups_created,
            r.bytes_per_frame,
            r.mpjpe_body_mm,
            r.mpjpe_hands_mm
        );
        if c.setup_bytes_uploaded + c.result_bytes_read_back > 0 {
            println!(
                "  ({}: besides, {} B of take data uploaded before the first iteration and {} B of fitted states read at the end)",
                r.backend, c.setup_bytes_uploaded, c.result_bytes_read_back
            );
        }
        if r.compile_seconds > 0.05 {
            println!(
                "  ({}: kernels compiled in {:.2} s before the fit)",
                r.backend, r.compile_seconds
            );
        }
    }
    if let (Some(c), Some(g)) = (
        runs.iter().find(|r| r.backend.starts_with("cpu")),
        runs.iter().find(|r| r.backend.starts_with("gpu")),
    ) {
        println!("gpu/cpu time ratio: {:.2}", g.seconds / c.seconds);
    }
}
