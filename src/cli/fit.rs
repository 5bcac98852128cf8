//! `ehm-gpu fit`: stage 3 on a take, with the quality filter.

use super::args::{FitArgs, ModelArgs, TakeArgs, TriArgs};
use super::BackendArgs;
use ehm_gpu::io::tri_npz;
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
    out: Option<PathBuf>,
    /// Batch mode: fits every take of SOURCE into --out-dir (see the README's bulk re-fitting).
    #[arg(long)]
    batch: bool,
    /// Batch: a folder of take folders, a manifest (one take folder per line), or with --egoexo
    /// a file of take names or uids (omitted: every take of the release).
    #[arg(value_name = "SOURCE", requires = "batch")]
    source: Option<PathBuf>,
    /// Batch: the output folder (DIR/<take>/fit.npz, fit.json, DIR/summary.jsonl).
    #[arg(long, requires = "batch")]
    out_dir: Option<PathBuf>,
    /// Batch: fit only shard I of N (0-based; by a stable hash of the take name); default from
    /// SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT when set, else every take.
    #[arg(long, requires = "batch")]
    shard: Option<String>,
    /// Batch: stop at the first failed take.
    #[arg(long, requires = "batch")]
    fail_fast: bool,
    /// Batch on a GPU: most takes fitted together in one engine batch (fewer keep less work in
    /// flight when a device is shared or unreliable; the fits are the same).
    #[arg(long, requires = "batch", default_value_t = ehm_gpu::batch::GROUP_TAKES as u64,
          value_parser = clap::value_parser!(u64).range(1..=1024))]
    group_takes: u64,
    /// Batch with --egoexo: only the takes of this split (annotations/splits.json).
    #[arg(long, requires = "batch", value_parser = ["train", "val", "test"])]
    split: Option<String>,
    /// A triangulation from `ehm-gpu triangulate`; triangulates when absent.
    #[arg(long)]
    tri: Option<PathBuf>,
    #[command(flatten)]
    tri_opts: TriArgs,
    #[command(flatten)]
    fit: FitArgs,
    #[command(flatten)]
    backend: BackendArgs,
    /// Also write charts beside the JSON: OUT.cost.png (the cost of every iteration, per stage)
    /// and OUT.reprojection.png (per-frame reprojection error per view).
    #[arg(long, conflicts_with = "batch")]
    plots: bool,
}

/// The JSON summary path beside an output file: OUT.json for OUT.npz.
pub fn summary_path(out: &std::path::Path) -> PathBuf {
    out.with_extension("json")
}

pub fn run(a: &FitCmdArgs) -> Result<()> {
    if a.batch {
        return run_batch(a);
    }
    let out = a
        .out
        .as_ref()
        .ok_or_else(|| Error::usage("fit needs --out FILE.npz (or --batch with --out-dir DIR)"))?;
    let take = a.take.open_inputs()?;
    let model = a.model.load()?;
    let th = a.tri_opts.preset(&take);
    let (opts, notice) = pipeline::options_for_take(&fit_options(a, &th)?, &take);
    if let Some(n) = notice {
        eprintln!("{n}");
    }
    let prior = a.fit.prior()?;
    let backend = a.backend.open()?;
    let cams = pipeline::camera_table(&take);
    let tri_opts = a.tri_opts.options_with(&th);
    let quality_opts = QualityOptions {
        min_conf: th.quality,
        ..QualityOptions::default()
    };
    let t0 = Instant::now();
    let tri = match &a.tri {
        Some(p) => {
            let mut tri = tri_npz::read(p, take.frames, take.views.len(), &take.time_offsets)?;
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
        &quality_opts,
        &progress,
    )?;
    progress.finish();
    let t_fit = t0.elapsed().as_secs_f64();
    pipeline::write_fit(
        out,
        &take,
        &run,
        &cams,
        &tri,
        &pipeline::FitRecord {
            backend: &backend.name(),
            model: &model.source,
            opts: &opts,
            seconds: (t_tri, t_fit),
            fingerprint: None,
        },
    )?;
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
        "the triangulation alone: {}",
        run.triangulation_quality.text()
    );
    println!(
        "wrote {} and {}",
        out.display(),
        summary_path(out).display()
    );
    if a.plots {
        let charts = ehm_gpu::plots::write_fit_charts(
            out,
            &take,
            &run.stages,
            run.keypoints.view(),
            &cams,
            quality_opts.min_conf,
        )?;
        for c in charts {
            println!("wrote {}", c.display());
        }
    }
    Ok(())
}

/// The fit options; with --keypoints-from the hip adjustment is on (the annotations' body is
/// COCO-17, whose hips sit where COCO detectors put them).
fn fit_options(
    a: &FitCmdArgs,
    th: &ehm_gpu::confidence::Preset,
) -> Result<ehm_gpu::fit::FitOptions> {
    let mut opts = a.fit.options_with(th)?;
    if a.take.keypoints_from.is_some() && !opts.hip_adjust {
        eprintln!(
            "notice: --keypoints-from: COCO-17 hips, so the fit's hip adjustment is on where the keypoint calibration does not run (which replaces it)"
        );
        opts.hip_adjust = true;
    }
    Ok(opts)
}

/// `fit --batch`: every take of the source, into --out-dir.
fn run_batch(a: &FitCmdArgs) -> Result<()> {
    use ehm_gpu::batch::{self, shard::Shard, source};
    if a.out.is_some() || a.tri.is_some() || a.take.take.is_some() {
        return Err(Error::usage(
            "--batch takes SOURCE and --out-dir, not --take, --out or --tri",
        ));
    }
    if a.take.sync.is_some() {
        return Err(Error::usage(
            "--batch follows each take's take.json \"sync\" (auto where absent; off for Ego-Exo4D releases), not --sync",
        ));
    }
    let out_dir = a
        .out_dir
        .clone()
        .ok_or_else(|| Error::usage("--batch needs --out-dir DIR"))?;
    let takes = match &a.take.egoexo {
        Some(root) => source::from_egoexo(
            root,
            a.source.as_deref(),
            a.split.as_deref(),
            &a.take.keypoint_source()?,
        )?,
        None => {
            if a.split.is_some() {
                return Err(Error::usage("--split needs --egoexo"));
            }
            let src = a.source.as_ref().ok_or_else(|| {
                Error::usage("--batch needs SOURCE: a folder of take folders or a manifest file")
            })?;
            source::from_path(src)?
        }
    };
    let shard = match &a.shard {
        Some(s) => Shard::parse(s)?,
        None => match Shard::from_slurm(|k| std::env::var(k).ok())? {
            Some(s) => {
                eprintln!("notice: shard {s} from SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT");
                s
            }
            None => Shard::ALL,
        },
    };
    let model = a.model.load()?;
    let model_file = a.model.path();
    // The named detector's defaults; with auto each take resolves its own from its take.json,
    // layout or confidences (batch::Runner::take_options), as a single `fit` does.
    let th = a.tri_opts.detector.preset();
    let explicit = a.fit.explicit(a.tri_opts.min_conf)?;
    let opts = fit_options(a, &th)?;
    let prior = a.fit.prior()?;
    let tri = a.tri_opts.options_with(&th);
    let quality = QualityOptions {
        min_conf: th.quality,
        ..QualityOptions::default()
    };
    let prior_file = match &a.fit.pose_prior {
        Some(p) => Some(batch::fingerprint::files(&[p])?),
        None => None,
    };
    let options = serde_json::json!({
        "detector": a.tri_opts.detector,
        "fit": opts,
        "triangulation": tri,
        "quality": quality,
        "pose_prior": prior_file,
    });
    let backend = a.backend.open()?;
    let cfg = batch::BatchConfig {
        out_dir: out_dir.clone(),
        shard,
        fail_fast: a.fail_fast,
        detector: a.tri_opts.detector,
        explicit,
        model: &model,
        model_file,
        tri,
        fit: opts,
        prior,
        quality,
        options,
        cpu_fallback: a.backend.backend == ehm_gpu::backend::BackendChoice::Auto,
        group_takes: a.group_takes as usize,
    };
    let t0 = Instant::now();
    let r = batch::run(backend, &takes, &cfg)?;
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "batch (shard {shard}): {} takes: {} ok, {} skipped, {} failed; {} frames fitted in {secs:.1} s ({:.1} frames/s); summary in {}",
        r.takes,
        r.ok,
        r.skipped,
        r.failed,
        r.frames,
        r.frames as f64 / secs.max(1e-9),
        out_dir.join(batch::summary::SUMMARY).display()
    );
    if r.failed > 0 {
        return Err(Error::usage(format!(
            "{} of {} takes failed (their errors are in {})",
            r.failed,
            r.takes,
            out_dir.join(batch::summary::SUMMARY).display()
        )));
    }
    Ok(())
}
