//! `ehm-gpu fit`: stage 3 on a take, with the quality filter.

use super::args::{FitArgs, ModelArgs, TakeArgs, TriArgs};
use super::BackendArgs;
use ehm_gpu::io::{atomic, fit_npz, tri_npz};
use ehm_gpu::pipeline;
use ehm_gpu::progress::Progress;
use ehm_gpu::quality::QualityOptions;
use ehm_gpu::{Error, Result};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `fit`.
#[derive(clap::Args)]
pub struct FitCmdArgs {
    #[command(flatten)]
    take: TakeArgs,
    #[command(flatten)]
    model: ModelArgs,
    /// Output fit.npz (the Ego-Exo4D-HM layout); a JSON summary goes beside it.
    #[arg(long)]
    out: PathBuf,
    /// A triangulation from `ehm-gpu triangulate`; triangulates when absent.
    #[arg(long)]
    tri: Option<PathBuf>,
    #[command(flatten)]
    tri_opts: TriArgs,
    #[command(flatten)]
    fit: FitArgs,
    #[command(flatten)]
    backend: BackendArgs,
}

/// The JSON summary path beside an output file: OUT.json for OUT.npz.
pub fn summary_path(out: &std::path::Path) -> PathBuf {
    out.with_extension("json")
}

pub fn run(a: &FitCmdArgs) -> Result<()> {
    let take = a.take.open()?;
    let model = a.model.load()?;
    let opts = a.fit.options()?;
    let prior = a.fit.prior()?;
    let backend = a.backend.open()?;
    let cams = pipeline::camera_table(&take);
    let tri_opts = a.tri_opts.options();
    let t0 = Instant::now();
    let tri = match &a.tri {
        Some(p) => {
            let mut tri = tri_npz::read(p, take.frames, take.views.len())?;
            pipeline::recount(&mut tri, &take, &cams, &tri_opts);
            tri
        }
        None => pipeline::triangulate_take(
            backend.as_ref(),
            &take,
            &cams,
            &tri_opts,
            &Progress::hidden(),
        )?,
    };
    let t_tri = t0.elapsed().as_secs_f64();
    let iters: usize = opts.stages.iter().map(|s| s.max_iters).sum();
    let progress = Progress::bar(iters as u64, "fit");
    let t0 = Instant::now();
    let run = pipeline::fit_take(
        backend.as_ref(),
        &model,
        &take,
        &cams,
        &tri,
        &opts,
        prior,
        &QualityOptions::default(),
        &progress,
    )?;
    progress.finish();
    let t_fit = t0.elapsed().as_secs_f64();
    fit_npz::write(&a.out, &run, &cams, &tri)?;
    let summary = serde_json::json!({
        "take": take.name,
        "frames": take.frames,
        "views": take.views.len(),
        "backend": backend.name(),
        "model": model.source,
        "seconds": { "triangulate": t_tri, "fit": t_fit },
        "triangulation": { "coverage": tri.coverage(), "point_coverage": tri.point_coverage(), "counts": tri.counts },
        "stages": run.stages,
        "lm": { "linearizations": run.lm.linearizations, "solves": run.lm.solves, "decisions": run.lm.history_text() },
        "quality": run.quality,
        "options": opts,
    });
    let text = serde_json::to_string_pretty(&summary)
        .map_err(|e| Error::usage(format!("summary JSON: {e}")))?;
    atomic::write_string(summary_path(&a.out), &text)?;
    println!(
        "{}: {} frames x {} views, fit on {} in {t_fit:.2} s",
        take.name,
        take.frames,
        take.views.len(),
        backend.name()
    );
    for s in &run.stages {
        println!(
            "  stage {:<5} {:>3} iterations, cost {:.4e} -> {:.4e}",
            s.scope, s.iterations, s.cost_start, s.cost_end
        );
    }
    println!("{}", run.quality.text());
    println!(
        "wrote {} and {}",
        a.out.display(),
        summary_path(&a.out).display()
    );
    Ok(())
}
