//! `ehm-gpu eval`: MPJPE and PA-MPJPE of a fit against ground truth.

use super::args::{FitArgs, ModelArgs, TakeArgs, TriArgs};
use super::BackendArgs;
use ehm_gpu::eval::{self, EvalOptions};
use ehm_gpu::io::ego_pose::{Annotation, GroundTruth, Part};
use ehm_gpu::io::npz::NpzIn;
use ehm_gpu::{Error, Result};
use ndarray::{Axis, Ix3};
use std::path::PathBuf;

/// Arguments of `eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// A fit.npz (its `joints3d` are evaluated) or a tri.npz (its `points3d`); not used with
    /// --leave-one-out.
    #[arg(long, required_unless_present = "leave_one_out")]
    fit: Option<PathBuf>,
    /// Evaluation without ground truth: hold each view of --take out in turn, triangulate and fit
    /// the others (with the fit and triangulation options below), and compare the held-out
    /// detections above --min-conf with the projections of the fit, of the triangulation and of
    /// a plain confidence-weighted DLT.
    #[arg(long, requires = "take", conflicts_with = "fit")]
    leave_one_out: bool,
    /// With --leave-one-out, also print a row per keypoint (every view pooled; --json has them
    /// always).
    #[arg(long, requires = "leave_one_out")]
    per_keypoint: bool,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    tri_opts: TriArgs,
    #[command(flatten)]
    fit_opts: FitArgs,
    #[command(flatten)]
    backend: BackendArgs,
    /// The take whose ground truth to use.
    #[arg(long, conflicts_with_all = ["gt", "gt_body", "gt_hand"])]
    take: Option<String>,
    /// Align the views' clocks of --take (auto, the default for a take folder, or off; see
    /// `fit --help`).
    #[arg(long, value_enum)]
    sync: Option<ehm_gpu::io::manifest::SyncMode>,
    /// Ground-truth ego_pose annotation JSON, body or hand (told apart by their joint names);
    /// give it twice for both.
    #[arg(long)]
    gt: Vec<PathBuf>,
    /// Ground-truth body annotation JSON (Ego-Exo4D ego_pose format).
    #[arg(long)]
    gt_body: Option<PathBuf>,
    /// Ground-truth hand annotation JSON (Ego-Exo4D ego_pose format).
    #[arg(long)]
    gt_hand: Option<PathBuf>,
    /// Ground-truth joints triangulated from fewer views are excluded.
    #[arg(long, default_value_t = 3)]
    min_views: u32,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write the per-frame MPJPE chart beside the JSON (JSON.mpjpe.png; needs --json).
    #[arg(long, requires = "json")]
    plots: bool,
}

/// Reads predicted keypoints (T, 67, 3) from a fit.npz or tri.npz.
pub fn read_prediction(path: &PathBuf) -> Result<ndarray::Array3<f64>> {
    let mut npz = NpzIn::open(path)?;
    let (key, a) = if npz.has("joints3d") {
        ("joints3d", npz.float_any("joints3d")?)
    } else if npz.has("points3d") {
        ("points3d", npz.float_any("points3d")?)
    } else {
        return Err(Error::invalid(
            path.display(),
            "joints3d",
            "a fit.npz (joints3d) or tri.npz (points3d)",
        ));
    };
    let a = if a.ndim() == 4 && a.shape()[0] == 1 {
        a.index_axis_move(Axis(0), 0)
    } else {
        a
    };
    npz.check_shape(key, a.shape(), &[None, Some(67), Some(3)])?;
    Ok(a.into_dimensionality::<Ix3>().expect("checked rank"))
}

/// `eval --leave-one-out`.
fn leave_one_out(a: &EvalArgs) -> Result<()> {
    let take = TakeArgs {
        take: a.take.clone(),
        egoexo: None,
        keypoints: None,
        keypoints_from: None,
        sync: a.sync,
    }
    .open_inputs()?;
    let model = a.model.load()?;
    let th = a.tri_opts.preset(&take);
    let (opts, notice) = ehm_gpu::pipeline::options_for_take(&a.fit_opts.options_with(&th)?, &take);
    if let Some(n) = notice {
        eprintln!("{n}");
    }
    let prior = a.fit_opts.prior()?;
    let backend = a.backend.open()?;
    let tri_opts = a.tri_opts.options_with(&th);
    let progress = ehm_gpu::progress::Progress::bar(take.views.len() as u64, "hold out");
    let report = ehm_gpu::holdout::leave_one_out(
        backend.as_ref(),
        &model,
        &take,
        &tri_opts,
        &opts,
        prior.as_ref(),
        tri_opts.min_conf,
        &progress,
    )?;
    progress.finish();
    print!("{}", report.text());
    if a.per_keypoint {
        print!("{}", report.keypoints_text());
    }
    if let Some(j) = &a.json {
        report.write_json(j)?;
        println!("wrote {}", j.display());
    }
    Ok(())
}

pub fn run(a: &EvalArgs) -> Result<()> {
    if a.leave_one_out {
        return leave_one_out(a);
    }
    let fit = a
        .fit
        .as_ref()
        .ok_or_else(|| Error::usage("eval needs --fit FILE (or --leave-one-out)"))?;
    let pred = read_prediction(fit)?;
    let opts = EvalOptions {
        min_views: a.min_views,
    };
    let report = match &a.take {
        Some(t) => {
            let take = TakeArgs {
                take: Some(t.clone()),
                egoexo: None,
                keypoints: None,
                keypoints_from: None,
                sync: a.sync,
            }
            .open()?;
            eval::evaluate_take(&take, pred.view(), &opts)?
        }
        None if a.gt_body.is_some() || a.gt_hand.is_some() || !a.gt.is_empty() => {
            let read = |p: &Option<PathBuf>, part| {
                p.as_ref().map(|p| Annotation::read_3d(p, part)).transpose()
            };
            let mut gt = GroundTruth {
                body: read(&a.gt_body, Part::Body)?,
                hand: read(&a.gt_hand, Part::Hand)?,
            };
            for p in &a.gt {
                // Body files name COCO joints, hand files the 42 hand joints: keep the reading
                // that matched more joints.
                let known = |x: &Annotation| -> usize {
                    x.frames
                        .values()
                        .map(|f| f.joints3d.iter().flatten().count())
                        .sum()
                };
                let (body, hand) = (
                    Annotation::read_3d(p, Part::Body)?,
                    Annotation::read_3d(p, Part::Hand)?,
                );
                if known(&body) >= known(&hand) {
                    gt.body = Some(body);
                } else {
                    gt.hand = Some(hand);
                }
            }
            eval::evaluate(pred.view(), &gt, &opts)?
        }
        None => {
            return Err(Error::usage(
                "eval needs --take DIR, or --gt FILE.json (body and/or hand)",
            ))
        }
    };
    println!("{}", report.text());
    if let Some(j) = &a.json {
        report.write_json(j)?;
        println!("wrote {}", j.display());
        if a.plots {
            let p = ehm_gpu::plots::beside(j, "mpjpe.png");
            ehm_gpu::io::plot::write(&p, &ehm_gpu::plots::mpjpe_chart(&report))?;
            println!("wrote {}", p.display());
        }
    }
    Ok(())
}
