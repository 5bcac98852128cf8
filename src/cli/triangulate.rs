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
    #[command(flatten)]
    backend: BackendArgs,
}

pub fn run(a: &TriangulateArgs) -> Result<()> {
    let take = a.take.open()?;
    let backend = a.backend.open()?;
    let cams = pipeline::camera_table(&take);
    let progress = if take.frames >= 2000 {
        Progress::bar(take.frames as u64, "triangulate")
    } else {
        Progress::hidden()
    };
    let t0 = Instant::now();
    let tri =
        pipeline::triangulate_take(backend.as_ref(), &take, &cams, &a.tri.options(), &progress)?;
    progress.finish();
    let secs = t0.elapsed().as_secs_f64();
    tri_npz::write(&a.out, &tri)?;
    println!(
        "{}: {} frames x {} views on {} in {secs:.2} s ({:.0} points/s)",
        take.name,
        take.frames,
        take.views.len(),
        backend.name(),
        tri.status.len() as f64 / secs.max(1e-9)
    );
    println!("{}", tri.summary());
    println!("wrote {}", a.out.display());
    Ok(())
}
