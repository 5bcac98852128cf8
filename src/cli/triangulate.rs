//! `ehm-gpu triangulate`: stage 2 on a take.

use super::args::{TakeArgs, TriArgs};
use super::BackendArgs;
use ehm_gpu::io::tri_npz;
use ehm_gpu::pipeline;
use ehm_gpu::progress::Progress;
use ehm_gpu::Result;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `triangulate`.
#[derive(clap::Args)]
pub struct TriangulateArgs {
    #[command(flatten)]
    take: TakeArgs,
    /// Output tri.npz.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    tri: TriArgs,
    /// Also compare against plain DLT and the released code's method on the take's ground truth:
    /// median and 95th-percentile 3D error.
    #[arg(long)]
    compare: bool,
    #[command(flatten)]
    backend: BackendArgs,
}

pub fn run(a: &TriangulateArgs) -> Result<()> {
    let take = if a.compare {
        a.take.open()?
    } else {
        a.take.open_inputs()?
    };
    let backend = a.backend.open()?;
    let cams = pipeline::camera_table(&take);
    let progress = if take.frames >= 2000 {
        Progress::bar(take.frames as u64, "triangulate")
    } else {
        Progress::hidden()
    };
    let t0 = Instant::now();
    let tri_opts = a.tri.options_with(&a.tri.preset(&take));
    let tri = pipeline::triangulate_take(backend.as_ref(), &take, &cams, &tri_opts, &progress)?;
    progress.finish();
    let secs = t0.elapsed().as_secs_f64();
    tri_npz::write(&a.out, &tri, &take.time_offsets)?;
    println!(
        "{}: {} frames x {} views on {} in {secs:.2} s ({:.0} points/s)",
        take.name,
        take.frames,
        take.views.len(),
        backend.name(),
        tri.status.len() as f64 / secs.max(1e-9)
    );
    println!("{}", tri.summary());
    if a.compare {
        compare(&take, &cams, &tri, &tri_opts)?;
    }
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Prints the 3D error of three triangulation methods against the ground truth.
fn compare(
    take: &ehm_gpu::take::Take,
    cams: &ehm_gpu::geometry::camera::CameraTable,
    tri: &ehm_gpu::triangulate::TriOutput,
    opts: &ehm_gpu::triangulate::TriOptions,
) -> Result<()> {
    use ehm_gpu::triangulate::{baselines, TriInput};
    let gt = pipeline::gt_keypoints(take, 3).ok_or_else(|| {
        ehm_gpu::Error::usage(format!(
            "--compare: take {} has no 3D ground truth",
            take.name
        ))
    })?;
    let input = TriInput {
        cameras: cams,
        keypoints: take.keypoints.view(),
    };
    let methods = [
        ("plain DLT, all views", baselines::dlt_all(&input, opts)),
        (
            "released (lowest-cost subset)",
            baselines::released(&input, opts),
        ),
        ("ehm-gpu (RANSAC + refine)", tri.points.clone()),
    ];
    println!("3D error against the ground truth (annotated joints; mm):");
    println!(
        "  {:<32} {:>8} {:>8} {:>8}",
        "method", "median", "p95", "points"
    );
    for (name, pts) in &methods {
        let (med, p95, n) = baselines::error_stats(&pts.view(), &gt.view());
        println!("  {name:<32} {med:>8.1} {p95:>8.1} {n:>8}");
    }
    Ok(())
}
