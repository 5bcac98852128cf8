//! The stages glued together for a take: cameras, triangulation, fit, quality filter, outputs.
//! The CLI and the demo are thin layers over these functions.

use crate::backend::{Backend, SkinOutput};
use crate::error::Result;
use crate::fit::{
    init, points, FitBatch, FitData, FitJob, FitOptions, FitOutcome, FitProblem, FitRun, PosePrior,
};
use crate::geometry::camera::CameraTable;
use crate::io::manifest::SyncMode;
use crate::model::{Motion, SmplhModel, NUM_KEYPOINTS};
use crate::progress::Progress;
use crate::quality::{self, QualityOptions};
use crate::take::Take;
use crate::triangulate::{TriInput, TriOptions, TriOutput};
use ndarray::Array3;

/// Reads a take folder, picks the wearer in every view and frame ([`crate::select`]) and aligns
/// the views' clocks as take.json `sync` says ([`crate::sync`]).
pub fn open_take(dir: impl AsRef<std::path::Path>) -> Result<Take> {
    open_take_as(dir, true, None)
}

/// [`open_take`] without the ground truth ([`Take::open_inputs`]), for stages that do not
/// evaluate.
pub fn open_take_inputs(dir: impl AsRef<std::path::Path>) -> Result<Take> {
    open_take_as(dir, false, None)
}

/// [`open_take`] (`with_gt`) or [`open_take_inputs`], with `sync` overriding take.json's.
pub fn open_take_as(
    dir: impl AsRef<std::path::Path>,
    with_gt: bool,
    sync: Option<SyncMode>,
) -> Result<Take> {
    let take = if with_gt {
        Take::open(dir)?
    } else {
        Take::open_inputs(dir)?
    };
    prepare(take, sync)
}

/// Reads a take of an Ego-Exo4D release with its 2D keypoints from `source`
/// ([`Take::open_egoexo_with`]), picks the wearer and, where `sync` asks (the release's views are
/// synchronised, so by default not), aligns the views' clocks.
pub fn open_egoexo_take_with(
    root: impl AsRef<std::path::Path>,
    take: &str,
    source: &crate::take::KeypointSource,
    sync: Option<SyncMode>,
) -> Result<Take> {
    prepare(Take::open_egoexo_with(root, take, source)?, sync)
}

/// Reads a take of an Ego-Exo4D release ([`Take::open_egoexo`]) and picks the wearer.
pub fn open_egoexo_take(
    root: impl AsRef<std::path::Path>,
    take: &str,
    keypoints_dir: impl AsRef<std::path::Path>,
) -> Result<Take> {
    prepare(Take::open_egoexo(root, take, keypoints_dir)?, None)
}

/// The person selection, then the clocks.
fn prepare(mut take: Take, sync: Option<SyncMode>) -> Result<Take> {
    crate::select::select_people(&mut take)?;
    take.warn_repeated_frames();
    crate::sync::synchronize(&mut take, sync)?;
    Ok(take)
}

/// The observation cameras of every view and frame of `take`.
pub fn camera_table(take: &Take) -> CameraTable {
    let per_frame = take.views.iter().any(|v| v.per_frame.is_some());
    if per_frame {
        let cams = (0..take.views.len())
            .flat_map(|v| (0..take.frames).map(move |t| (v, t)))
            .map(|(v, t)| take.camera(v, t))
            .collect();
        CameraTable {
            views: take.views.len(),
            frames: take.frames,
            per_frame: true,
            cams,
        }
    } else {
        CameraTable::fixed(
            (0..take.views.len()).map(|v| take.camera(v, 0)).collect(),
            take.frames,
        )
    }
}

/// Triangulates `take`.
pub fn triangulate_take(
    backend: &dyn Backend,
    take: &Take,
    cams: &CameraTable,
    opts: &TriOptions,
    progress: &Progress,
) -> Result<TriOutput> {
    let input = TriInput {
        cameras: cams,
        keypoints: take.keypoints.view(),
    };
    triangulate(backend, &input, opts, progress)
}

/// Stage 2 on `backend`: validates the options and the input, then triangulates every point.
pub fn triangulate(
    backend: &dyn Backend,
    input: &TriInput,
    opts: &TriOptions,
    progress: &Progress,
) -> Result<TriOutput> {
    opts.validate()?;
    input.validate()?;
    backend.triangulate(input, opts, progress)
}

/// Stage 3 on `backend` for several problems at once (one engine batch on the GPU), each from its
/// initialisation on the triangulated points.
pub fn fit_problems(
    backend: &dyn Backend,
    problems: &[&FitProblem],
    progress: &Progress,
) -> Result<FitBatch> {
    let jobs = problems
        .iter()
        .map(|p| {
            Ok(FitJob {
                problem: p,
                start: init::initial_state(p)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    backend.fit_batch(&jobs, progress)
}

/// Stage 3 on `backend` for one take's data: the problem, the initialisation, the fit.
pub fn fit(
    backend: &dyn Backend,
    model: &SmplhModel,
    data: &FitData,
    opts: &FitOptions,
    prior: Option<PosePrior>,
    progress: &Progress,
) -> Result<FitOutcome> {
    let problem = FitProblem::new(model, data, opts, prior)?;
    let mut batch = fit_problems(backend, &[&problem], progress)?;
    batch.fits.pop().unwrap_or_else(|| {
        Err(crate::Error::Numerical(
            "fit: the engine returned no fit".into(),
        ))
    })
}

/// Fills the observation counts of a triangulation read from a file.
pub fn recount(tri: &mut TriOutput, take: &Take, cams: &CameraTable, opts: &TriOptions) {
    let input = TriInput {
        cameras: cams,
        keypoints: take.keypoints.view(),
    };
    tri.recount(&input, opts);
}

/// The model's 67 keypoints (T, 67, 3) for `motion`, as the fit sees them (hip adjustment
/// included when `hip_adjust`).
pub fn model_keypoints(
    backend: &dyn Backend,
    model: &SmplhModel,
    motion: &Motion,
    hip_adjust: bool,
) -> Result<Array3<f64>> {
    let joints = backend.skin(model, motion, SkinOutput::Joints)?.joints;
    let combos = points::combinations(hip_adjust);
    let t_n = motion.frames();
    Ok(Array3::from_shape_fn(
        (t_n, NUM_KEYPOINTS, 3),
        |(t, k, c)| {
            combos[k]
                .iter()
                .map(|&(m, w)| w * joints[[t, m, c]] as f64)
                .sum()
        },
    ))
}

/// The keypoints `points` (T, 67, 3) of `motion` moved by the calibration's `offsets` (67, each
/// in the frame of the joint its keypoint hangs from, [`points::attach_joints`]).
pub fn with_offsets(
    model: &SmplhModel,
    motion: &Motion,
    points: &Array3<f64>,
    offsets: &[[f64; 3]],
) -> Array3<f64> {
    let mut out = points.clone();
    if offsets.iter().all(|o| *o == [0.0; 3]) {
        return out;
    }
    let attach = points::attach_joints(&crate::fit::kinematics::FitModel::new(model));
    let entries: Vec<(usize, usize, [f64; 3])> = offsets
        .iter()
        .enumerate()
        .map(|(k, &o)| (k, attach[k], o))
        .collect();
    crate::model::lbs::add_joint_offsets(model, motion, &mut out, &entries);
    out
}

/// The fit's view of `take` and its triangulation.
pub fn fit_data<'a>(take: &'a Take, cams: &'a CameraTable, tri: &'a TriOutput) -> FitData<'a> {
    FitData {
        cameras: cams,
        keypoints: take.keypoints.view(),
        tri: Some(tri),
        head: take.head.as_deref(),
        fps: take.fps,
    }
}

/// The fit options for `take`: keypoints whose hips sit where COCO's do (every declared layout
/// but BODY_25: BODY_25B, HALPE_26, COCO-17, COCO-WholeBody) get the hip adjustment unless the
/// keypoint calibration runs (its hip offsets replace it); returns the options and a notice when
/// they changed.
pub fn options_for_take(opts: &FitOptions, take: &Take) -> (FitOptions, Option<String>) {
    let mut o = opts.clone();
    if take.body_layout.coco_hips() && !o.hip_adjust && !o.calibrates(take.frames) {
        o.hip_adjust = true;
        return (
            o,
            Some(format!(
                "notice: {}: {} keypoints have COCO-style hips, so the fit's hip adjustment is on",
                take.name,
                take.body_layout.name()
            )),
        );
    }
    (o, None)
}

/// Fits `take` from its triangulation, then applies the quality filter.
#[allow(clippy::too_many_arguments)]
pub fn fit_take(
    backend: &dyn Backend,
    model: &SmplhModel,
    take: &Take,
    cams: &CameraTable,
    tri: &TriOutput,
    opts: &FitOptions,
    prior: Option<PosePrior>,
    quality_opts: &QualityOptions,
    progress: &Progress,
) -> Result<FitRun> {
    let res = fit(
        backend,
        model,
        &fit_data(take, cams, tri),
        opts,
        prior,
        progress,
    )?;
    finish_fit(backend, model, take, cams, tri, quality_opts, res)
}

/// A fitted take's outputs: the motion, its keypoints (with the calibration's offsets), the model's
/// own keypoints, the quality filter and the valid frames.
pub fn finish_fit(
    backend: &dyn Backend,
    model: &SmplhModel,
    take: &Take,
    cams: &CameraTable,
    tri: &TriOutput,
    quality_opts: &QualityOptions,
    res: FitOutcome,
) -> Result<FitRun> {
    let motion = res.state.to_motion();
    let keypoints_model = model_keypoints(backend, model, &motion, res.hip_adjusted)?;
    let offsets = res.keypoint_offsets();
    let keypoints = with_offsets(model, &motion, &keypoints_model, &offsets);
    let quality = quality::check_quality(
        keypoints.view(),
        take.keypoints.view(),
        cams,
        tri.coverage(),
        quality_opts,
    )?;
    let triangulation_quality = quality::check_quality(
        tri.points.mapv(f64::from).view(),
        take.keypoints.view(),
        cams,
        tri.coverage(),
        quality_opts,
    )?;
    let valid = (0..take.frames)
        .map(|t| {
            (0..NUM_KEYPOINTS)
                .filter(|&k| tri.status[[t, k]] == 0)
                .count()
                >= 10
        })
        .collect();
    Ok(FitRun {
        motion,
        keypoints_model,
        keypoint_offsets: offsets,
        stages: res.stages,
        lm: res.lm,
        noise_scales: res.noise_scales,
        keypoints,
        quality,
        triangulation_quality,
        valid,
    })
}

/// What `fit.json` records of a fit besides the fit itself.
pub struct FitRecord<'a> {
    /// The backend's name.
    pub backend: &'a str,
    /// The model's source (file or synthetic seed).
    pub model: &'a str,
    /// The fit options used.
    pub opts: &'a FitOptions,
    /// Seconds spent triangulating and fitting.
    pub seconds: (f64, f64),
    /// The inputs' fingerprint (batch resume), if any.
    pub fingerprint: Option<serde_json::Value>,
}

/// Writes `fit.npz` at `out` and then `fit.json` beside it (OUT.json), each atomically; a
/// complete `fit.json` means a complete `fit.npz`.
pub fn write_fit(
    out: &std::path::Path,
    take: &Take,
    run: &FitRun,
    cams: &CameraTable,
    tri: &TriOutput,
    rec: &FitRecord,
) -> Result<()> {
    crate::io::fit_npz::write(out, run, cams, tri)?;
    let mut summary = serde_json::json!({
        "take": take.name,
        "frames": take.frames,
        "views": take.views.len(),
        "backend": rec.backend,
        "model": rec.model,
        "seconds": { "triangulate": rec.seconds.0, "fit": rec.seconds.1 },
        "triangulation": { "coverage": tri.coverage(), "point_coverage": tri.point_coverage(), "counts": tri.counts },
        "stages": run.stages,
        "lm": { "linearizations": run.lm.linearizations, "solves": run.lm.solves, "decisions": run.lm.history_text() },
        "quality": run.quality,
        "triangulation_quality": run.triangulation_quality,
        "noise_scales": noise_scales_json(take, &run.noise_scales),
        "noise_levels": {
            "body": crate::fit::noise::level(&run.noise_scales, 0),
            "hands": crate::fit::noise::level(&run.noise_scales, 1),
        },
        "time_offsets": crate::sync::offsets_json(take),
        "options": rec.opts,
    });
    if let Some(f) = &rec.fingerprint {
        summary["fingerprint"] = f.clone();
    }
    let text = serde_json::to_string_pretty(&summary)
        .map_err(|e| crate::Error::usage(format!("fit.json: {e}")))?;
    crate::io::atomic::write_string(out.with_extension("json"), &text)
}

/// The views' noise scales (fit::noise; the levels after them are written apart) as
/// `{ view: { "body": s, "hands": s } }`.
fn noise_scales_json(take: &Take, scales: &[f64]) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for (v, view) in take.views.iter().enumerate() {
        let at = |g: usize| scales.get(v * crate::fit::noise::GROUPS + g).copied();
        m.insert(
            view.name.clone(),
            serde_json::json!({ "body": at(0), "hands": at(1) }),
        );
    }
    serde_json::Value::Object(m)
}

/// Ground-truth keypoints (T, 67, 3) of `take` from its body and hand annotations (NaN where not
/// annotated, or triangulated from fewer than `min_views` views).
pub fn gt_keypoints(take: &Take, min_views: u32) -> Option<Array3<f64>> {
    use crate::model::skeleton::{hand42, COCO17};
    let gt = take.ground_truth.as_ref()?;
    let mut out = Array3::from_elem((take.frames, NUM_KEYPOINTS, 3), f64::NAN);
    let hands = hand42();
    let mut any = false;
    for t in 0..take.frames {
        type Part<'a> = (
            Option<&'a [Option<crate::io::ego_pose::Joint3d>]>,
            Vec<usize>,
        );
        let parts: [Part; 2] = [
            (gt.body_at(t), COCO17.iter().map(|(_, k)| *k).collect()),
            (gt.hand_at(t), hands.iter().map(|(_, k)| *k).collect()),
        ];
        for (joints, map) in parts {
            let Some(joints) = joints else { continue };
            for (j, k) in joints.iter().zip(map) {
                if let Some(j) = j
                    .as_ref()
                    .filter(|j| j.num_views.is_none_or(|n| n >= min_views))
                {
                    for c in 0..3 {
                        out[[t, k, c]] = j.position[c];
                    }
                    any = true;
                }
            }
        }
    }
    any.then_some(out)
}
