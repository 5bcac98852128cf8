//! Evaluation of predicted 3D keypoints against ground truth (spec/method.md "Evaluation",
//! spec/egoexo4d.md section 7).
//!
//! Predictions are (T, 67, 3) world-frame keypoints in metres in the OpenPose layout, NaN where
//! missing. Annotated joints are matched by name: the 17 COCO body joints and the 42 hand joints
//! ([`Part::keypoint_indices`]). Ground-truth joints triangulated from fewer than
//! [`EvalOptions::min_views`] views are excluded (a joint without a view count is kept); a valid
//! ground-truth joint without a finite prediction (or past the predicted frames) is counted in
//! [`PartReport::missing_predictions`] and left out of the errors.
//!
//! Two metrics, in mm: global MPJPE (no alignment) and PA-MPJPE (similarity Procrustes of the
//! prediction onto the ground truth: scale, proper rotation, translation). The body is aligned
//! over its matched joints per frame, each hand separately per frame; an alignment group needs
//! 3 or more matched joints that do not all coincide, else its PA error is skipped and counted.
//! Errors are averaged over the joints of a frame, then over frames; the median over frames is
//! reported too.

use crate::error::{Error, Result};
use crate::io::atomic::write_string;
use crate::io::ego_pose::{Annotation, GroundTruth, Joint3d, Part};
use crate::model::{kp, NUM_KEYPOINTS};
use crate::take::Take;
use nalgebra::{Matrix3, Vector3};
use ndarray::{ArrayView2, ArrayView3};
use serde::Serialize;
use std::fmt::Write as _;
use std::ops::Range;
use std::path::Path;

/// Joints per hand in the 42-joint hand annotation (right hand first).
const HAND21: usize = 21;

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalOptions {
    /// Ground-truth joints triangulated from fewer views than this are excluded (default 3).
    pub min_views: u32,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions { min_views: 3 }
    }
}

/// A similarity transform `x -> scale * rotation * x + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Uniform scale.
    pub scale: f64,
    /// Proper rotation (determinant +1).
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// Applies the transform to `p`.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }
}

/// Similarity Procrustes (Umeyama): the scale, proper rotation and translation minimising
/// `sum |s R src_i + t - dst_i|^2`. `None` with fewer than 3 pairs, unequal lengths, non-finite
/// input, or source points that all coincide. A reflection is never returned: where the best
/// orthogonal map is improper, the last singular direction is flipped.
pub fn similarity_procrustes(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Similarity> {
    if src.len() < 3 || src.len() != dst.len() {
        return None;
    }
    let n = src.len() as f64;
    let cs = src.iter().sum::<Vector3<f64>>() / n;
    let cd = dst.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    let mut var = 0.0;
    for (a, b) in src.iter().zip(dst) {
        let (a, b) = (a - cs, b - cd);
        h += a * b.transpose();
        var += a.norm_squared();
    }
    if !(var > 1e-18 && h.iter().all(|v| v.is_finite())) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, v) = (svd.u?, svd.v_t?.transpose());
    let mut d = Vector3::new(1.0, 1.0, 1.0);
    if (v * u.transpose()).determinant() < 0.0 {
        d.z = -1.0;
    }
    let rotation = v * Matrix3::from_diagonal(&d) * u.transpose();
    let scale = svd.singular_values.dot(&d) / var;
    Some(Similarity {
        scale,
        rotation,
        translation: cd - scale * (rotation * cs),
    })
}

/// One error statistic: per-frame means, averaged (and the median) over frames.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Metric {
    /// Mean over frames of the per-frame mean error, mm; `None` without any frame.
    pub mean_mm: Option<f64>,
    /// Median over frames of the per-frame mean error, mm.
    pub median_mm: Option<f64>,
    /// Frames that contributed.
    pub frames: usize,
    /// Joints that contributed, over all frames.
    pub joints: usize,
}

/// The evaluation of one part (body or hands).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PartReport {
    /// Frames with at least one valid ground-truth joint.
    pub annotated_frames: usize,
    /// Valid ground-truth joints over those frames (after the view-count filter).
    pub gt_joints: usize,
    /// Ground-truth joints excluded for having fewer than `min_views` views.
    pub excluded_min_views: usize,
    /// Valid ground-truth joints without a prediction; not part of the errors.
    pub missing_predictions: usize,
    /// Global MPJPE (no alignment).
    pub mpjpe: Metric,
    /// PA-MPJPE (similarity-aligned per frame; per hand for hands).
    pub pa_mpjpe: Metric,
    /// Alignment groups (the body of a frame, a hand of a frame) with matched joints that were too
    /// few (< 3) or degenerate to align; their joints count in MPJPE only.
    pub pa_skipped_groups: usize,
    /// Per evaluated frame: (take frame, its MPJPE in mm), in frame order.
    pub per_frame_mpjpe_mm: Vec<(usize, f64)>,
}

impl PartReport {
    /// Share of the valid ground-truth joints that had a prediction.
    pub fn matched_share(&self) -> Option<f64> {
        (self.gt_joints > 0)
            .then(|| (self.gt_joints - self.missing_predictions) as f64 / self.gt_joints as f64)
    }
}

/// The evaluation of one take.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EvalReport {
    /// The take's name, when known.
    pub take: Option<String>,
    /// The view-count filter used; `None` for keypoint-array comparisons, which have no counts.
    pub min_views: Option<u32>,
    /// Body results; `None` without body ground truth.
    pub body: Option<PartReport>,
    /// Hand results; `None` without hand ground truth.
    pub hands: Option<PartReport>,
}

impl EvalReport {
    /// A human-readable table, one row per part, and notes on excluded and missing joints.
    pub fn text(&self) -> String {
        let mut s = format!(
            "evaluation{}{}\n",
            self.take
                .as_ref()
                .map_or(String::new(), |t| format!(" of take {t}")),
            self.min_views.map_or(String::new(), |v| format!(
                " (ground-truth joints from >= {v} views)"
            )),
        );
        let _ = writeln!(
            s,
            "{:<6} {:>7} {:>8} {:>8}  {:>21}  {:>21}",
            "part", "frames", "joints", "missing", "MPJPE mm mean/median", "PA-MPJPE mean/median"
        );
        for (name, part) in [("body", &self.body), ("hands", &self.hands)] {
            match part {
                None => {
                    let _ = writeln!(s, "{name:<6} no ground truth");
                }
                Some(p) => {
                    let _ = writeln!(
                        s,
                        "{name:<6} {:>7} {:>8} {:>8}  {:>21}  {:>21}",
                        p.mpjpe.frames,
                        p.mpjpe.joints,
                        p.missing_predictions,
                        mean_median(&p.mpjpe),
                        mean_median(&p.pa_mpjpe)
                    );
                    s.push_str(&part_notes(name, p));
                }
            }
        }
        s
    }

    /// Writes the report as pretty JSON, atomically.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::io(path, std::io::Error::other(e)))?;
        write_string(path, &(text + "\n"))
    }
}

fn mean_median(m: &Metric) -> String {
    match (m.mean_mm, m.median_mm) {
        (Some(a), Some(b)) => format!("{a:.2} / {b:.2}"),
        _ => "-".to_string(),
    }
}

fn part_notes(name: &str, p: &PartReport) -> String {
    let mut notes = Vec::new();
    if p.missing_predictions > 0 {
        notes.push(format!(
            "{} of {} ground-truth joints had no prediction and are not in the errors",
            p.missing_predictions, p.gt_joints
        ));
    }
    if p.excluded_min_views > 0 {
        notes.push(format!(
            "{} ground-truth joints excluded for too few views",
            p.excluded_min_views
        ));
    }
    if p.pa_skipped_groups > 0 {
        notes.push(format!(
            "{} groups too small to align (PA skipped)",
            p.pa_skipped_groups
        ));
    }
    notes.iter().map(|n| format!("  {name}: {n}\n")).collect()
}

/// Evaluates predicted keypoints (T, 67, 3) against annotated ground truth. Annotated frames at or
/// past T have no prediction: their joints count as missing.
pub fn evaluate(pred: ArrayView3<f64>, gt: &GroundTruth, opts: &EvalOptions) -> Result<EvalReport> {
    check_keypoints("predicted keypoints", &pred)?;
    let part = |a: &Option<Annotation>, part: Part| {
        a.as_ref()
            .map(|a| evaluate_annotation(&pred, a, part, opts.min_views))
            .transpose()
    };
    Ok(EvalReport {
        take: None,
        min_views: Some(opts.min_views),
        body: part(&gt.body, Part::Body)?,
        hands: part(&gt.hand, Part::Hand)?,
    })
}

/// Evaluates predicted keypoints (one per take frame) against the take's ground truth.
pub fn evaluate_take(take: &Take, pred: ArrayView3<f64>, opts: &EvalOptions) -> Result<EvalReport> {
    let gt = take
        .ground_truth
        .as_ref()
        .ok_or_else(|| Error::usage(format!("take {}: no ground truth to evaluate", take.name)))?;
    if pred.shape()[0] != take.frames {
        return Err(Error::usage(format!(
            "take {}: {} predicted frames, the take has {}",
            take.name,
            pred.shape()[0],
            take.frames
        )));
    }
    let mut r = evaluate(pred, gt, opts)?;
    r.take = Some(take.name.clone());
    Ok(r)
}

/// Compares two keypoint arrays (T, 67, 3), ground truth NaN where unknown: all 67 keypoints,
/// the body being the 25 BODY_25 keypoints (aligned together per frame) and the hands the two
/// 21-point blocks (each aligned on its own). No view-count filter applies.
pub fn evaluate_keypoints(pred: ArrayView3<f64>, gt: ArrayView3<f64>) -> Result<EvalReport> {
    check_keypoints("predicted keypoints", &pred)?;
    check_keypoints("ground-truth keypoints", &gt)?;
    if pred.shape() != gt.shape() {
        return Err(Error::usage(format!(
            "evaluation: predicted keypoints {:?} and ground truth {:?} differ in shape",
            pred.shape(),
            gt.shape()
        )));
    }
    let body = ranges(&[0, kp::LEFT_HAND]);
    let hands = ranges(&[kp::LEFT_HAND, kp::RIGHT_HAND, NUM_KEYPOINTS]);
    let (mut b, mut h) = (Accum::default(), Accum::default());
    for (t, (p, g)) in pred.outer_iter().zip(gt.outer_iter()).enumerate() {
        b.add_frame(t, &keypoint_groups(&p, &g, &body));
        h.add_frame(t, &keypoint_groups(&p, &g, &hands));
    }
    Ok(EvalReport {
        take: None,
        min_views: None,
        body: Some(b.report()),
        hands: Some(h.report()),
    })
}

fn check_keypoints(what: &str, a: &ArrayView3<f64>) -> Result<()> {
    let s = a.shape();
    if s[1] != NUM_KEYPOINTS || s[2] != 3 {
        return Err(Error::usage(format!(
            "evaluation: {what} have shape {s:?}, expected (T, {NUM_KEYPOINTS}, 3)"
        )));
    }
    Ok(())
}

/// Alignment groups as consecutive index ranges between `bounds`.
fn ranges(bounds: &[usize]) -> Vec<Range<usize>> {
    bounds.windows(2).map(|w| w[0]..w[1]).collect()
}

/// A valid ground-truth joint and its prediction (`None` where missing).
#[derive(Clone, Copy, Debug)]
struct Pair {
    gt: Vector3<f64>,
    pred: Option<Vector3<f64>>,
}

fn finite_point(row: &ArrayView2<f64>, k: usize) -> Option<Vector3<f64>> {
    let p = Vector3::new(row[[k, 0]], row[[k, 1]], row[[k, 2]]);
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// The pairs of keypoint arrays, one group per keypoint range.
fn keypoint_groups(
    pred: &ArrayView2<f64>,
    gt: &ArrayView2<f64>,
    groups: &[Range<usize>],
) -> Vec<Vec<Pair>> {
    groups
        .iter()
        .map(|r| {
            r.clone()
                .filter_map(|k| {
                    finite_point(gt, k).map(|g| Pair {
                        gt: g,
                        pred: finite_point(pred, k),
                    })
                })
                .collect()
        })
        .collect()
}

fn evaluate_annotation(
    pred: &ArrayView3<f64>,
    ann: &Annotation,
    part: Part,
    min_views: u32,
) -> Result<PartReport> {
    let keypoints = part.keypoint_indices();
    // Alignment groups of the annotation's joints: the body, or the right then the left hand.
    let groups = match part {
        Part::Body => ranges(&[0, keypoints.len()]),
        Part::Hand => ranges(&[0, HAND21, keypoints.len()]),
    };
    let mut acc = Accum::default();
    for (&frame, fa) in &ann.frames {
        if fa.joints3d.len() != keypoints.len() {
            return Err(Error::usage(format!(
                "evaluation: ground truth frame {frame} has {} joints, expected {}",
                fa.joints3d.len(),
                keypoints.len()
            )));
        }
        let row = (frame < pred.shape()[0]).then(|| pred.index_axis(ndarray::Axis(0), frame));
        let frame_groups: Vec<Vec<Pair>> = groups
            .iter()
            .map(|r| {
                r.clone()
                    .filter_map(|j| {
                        let g = valid_joint(fa.joints3d[j].as_ref(), min_views, &mut acc)?;
                        let pred = row.as_ref().and_then(|p| finite_point(p, keypoints[j]));
                        Some(Pair { gt: g, pred })
                    })
                    .collect()
            })
            .collect();
        acc.add_frame(frame, &frame_groups);
    }
    Ok(acc.report())
}

/// The position of a ground-truth joint that passes the view-count filter (counting exclusions).
fn valid_joint(j: Option<&Joint3d>, min_views: u32, acc: &mut Accum) -> Option<Vector3<f64>> {
    let j = j?;
    if j.num_views.is_some_and(|n| n < min_views) {
        acc.part.excluded_min_views += 1;
        return None;
    }
    let p = Vector3::from(j.position);
    p.iter().all(|v| v.is_finite()).then_some(p)
}

/// Per-frame mean errors of one metric, and the number of joints behind them.
#[derive(Default)]
struct Frames {
    per_frame: Vec<f64>,
    frame_ids: Vec<usize>,
    joints: usize,
}

impl Frames {
    /// Adds frame `frame`'s joint errors (nothing when there are none).
    fn push(&mut self, frame: usize, errors: &[f64]) {
        if let Some(m) = mean(errors) {
            self.per_frame.push(m);
            self.frame_ids.push(frame);
            self.joints += errors.len();
        }
    }

    fn metric(&self) -> Metric {
        Metric {
            mean_mm: mean(&self.per_frame),
            median_mm: median(&self.per_frame),
            frames: self.per_frame.len(),
            joints: self.joints,
        }
    }
}

/// Counts and per-frame errors of one part, accumulated over frames.
#[derive(Default)]
struct Accum {
    part: PartReport,
    mpjpe: Frames,
    pa: Frames,
}

impl Accum {
    /// Adds one frame given as alignment groups of pairs.
    fn add_frame(&mut self, frame: usize, groups: &[Vec<Pair>]) {
        let n_gt: usize = groups.iter().map(Vec::len).sum();
        if n_gt == 0 {
            return;
        }
        let p = &mut self.part;
        p.annotated_frames += 1;
        p.gt_joints += n_gt;
        let (mut global, mut aligned) = (Vec::new(), Vec::new());
        for g in groups {
            let (src, dst): (Vec<_>, Vec<_>) =
                g.iter().filter_map(|q| Some((q.pred?, q.gt))).unzip();
            p.missing_predictions += g.len() - src.len();
            global.extend(src.iter().zip(&dst).map(|(a, b)| 1000.0 * (a - b).norm()));
            if src.is_empty() {
                continue;
            }
            match similarity_procrustes(&src, &dst) {
                Some(s) => aligned.extend(
                    src.iter()
                        .zip(&dst)
                        .map(|(a, b)| 1000.0 * (s.apply(a) - b).norm()),
                ),
                None => p.pa_skipped_groups += 1,
            }
        }
        self.mpjpe.push(frame, &global);
        self.pa.push(frame, &aligned);
    }

    fn report(self) -> PartReport {
        PartReport {
            mpjpe: self.mpjpe.metric(),
            pa_mpjpe: self.pa.metric(),
            per_frame_mpjpe_mm: self
                .mpjpe
                .frame_ids
                .iter()
                .copied()
                .zip(self.mpjpe.per_frame.iter().copied())
                .collect(),
            ..self.part
        }
    }
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The median of `v` (the mean of the middle two for an even count); `None` when empty.
pub fn median(v: &[f64]) -> Option<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(s[n / 2]),
        _ => Some(0.5 * (s[n / 2 - 1] + s[n / 2])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn points(n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|i| {
                let f = i as f64;
                Vector3::new(
                    0.1 * f,
                    (0.7 * f).sin(),
                    0.3 * (1.3 * f).cos() + 0.05 * f * f,
                )
            })
            .collect()
    }

    #[test]
    fn procrustes_recovers_a_similarity() {
        let a = points(10);
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner();
        let t = Vector3::new(1.0, -2.0, 0.5);
        let b: Vec<_> = a.iter().map(|p| 1.7 * (r * p) + t).collect();
        let s = similarity_procrustes(&a, &b).expect("aligned");
        assert!((s.scale - 1.7).abs() < 1e-12);
        assert!((s.rotation - r).norm() < 1e-12);
        assert!((s.translation - t).norm() < 1e-12);
    }

    #[test]
    fn procrustes_never_reflects() {
        let a = points(8);
        let b: Vec<_> = a.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
        let s = similarity_procrustes(&a, &b).expect("aligned");
        assert!((s.rotation.determinant() - 1.0).abs() < 1e-12);
        let err: f64 = a.iter().zip(&b).map(|(p, q)| (s.apply(p) - q).norm()).sum();
        assert!(err > 1e-3, "a mirror image cannot be matched by a rotation");
    }

    #[test]
    fn procrustes_rejects_degenerate_input() {
        let a = points(3);
        assert!(similarity_procrustes(&a[..2], &a[..2]).is_none());
        assert!(similarity_procrustes(&[a[0]; 3], &a).is_none());
        assert!(similarity_procrustes(&a, &a[..2]).is_none());
        let mut bad = a.clone();
        bad[1].x = f64::NAN;
        assert!(similarity_procrustes(&bad, &a).is_none());
    }

    #[test]
    fn median_of_even_and_odd_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }
}
