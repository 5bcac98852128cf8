//! Evaluation without ground truth: leave one camera out. Each view in turn is held out; the take
//! is triangulated and fitted from the other views, and the held-out view's detections above the
//! confidence threshold are compared with the projections of the fit's keypoints, of ehm-gpu's
//! triangulation and of a plain confidence-weighted DLT over the same views. Reported per view,
//! overall (every held-out sample pooled), per keypoint group and per keypoint (every view
//! pooled): the median distance in the view's keypoint pixels and the coverage (the share of those
//! detections whose 3D point exists and projects). Beside them, the median distance to the plain
//! DLT of every view, the held-out one included (in sample): how far the views disagree among
//! themselves even when the view's own detections are used, what the held-out medians are read
//! against (not a strict bound: a fit can hold a view out lower); and the frame-to-frame part of
//! that disagreement ([`frame_to_frame`]): the share of it that is white noise, which temporal
//! context can average, where the rest (detector biases that last, the calibration, clocks) is
//! the same from one frame to the next and no smoothing removes it.

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fit::{FitOptions, PosePrior};
use crate::geometry::camera::Camera;
use crate::model::{keypoint_group, keypoint_name, KEYPOINT_GROUPS};
use crate::pipeline;
use crate::progress::Progress;
use crate::quality::QualityOptions;
use crate::take::Take;
use crate::triangulate::{baselines, TriInput, TriOptions};
use nalgebra::{Vector2, Vector3};
use ndarray::ArrayView3;
use serde::Serialize;

/// The errors of a set of held-out samples: one view's, one keypoint's, a group's or all.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HoldoutStats {
    /// Detections above the threshold.
    pub samples: usize,
    /// Median pixel distance of the fit's keypoints (None without any projected point).
    pub fit_px: Option<f64>,
    /// Of ehm-gpu's triangulation.
    pub tri_px: Option<f64>,
    /// Of a plain confidence-weighted DLT.
    pub dlt_px: Option<f64>,
    /// Share of the samples with a fitted point.
    pub fit_coverage: f64,
    /// With a triangulated point.
    pub tri_coverage: f64,
    /// With a DLT point.
    pub dlt_coverage: f64,
    /// Samples where all three have a point: the like-for-like comparison.
    pub common_samples: usize,
    /// The fit's median over those.
    pub fit_px_common: Option<f64>,
    /// The triangulation's.
    pub tri_px_common: Option<f64>,
    /// The DLT's.
    pub dlt_px_common: Option<f64>,
    /// Median distance to the plain DLT of every view, the held-out view included (in sample),
    /// over the samples with such a point.
    pub dlt_in_sample_px: Option<f64>,
    /// The frame-to-frame part of the in-sample distances ([`frame_to_frame`]): the median of
    /// |r(t+1) - 2 r(t) + r(t-1)| / sqrt 6 over the samples whose keypoint has an in-sample
    /// residual r in the frames before and after too. For residuals that are white noise it is
    /// `dlt_in_sample_px`; for residuals that stay the same over frames, 0.
    pub dlt_in_sample_jitter_px: Option<f64>,
}

/// A frame-to-frame part below this (pixels) says the detections do not change between frames.
pub const REPEATED_PX: f64 = 0.01;

/// One sample's distances: the fit's, the triangulation's, the DLT's (all held out), the
/// in-sample DLT's and that residual's frame-to-frame part ([`frame_to_frame`]).
type Distances = [Option<f64>; 5];
/// The in-sample DLT's place in [`Distances`].
const IN_SAMPLE: usize = 3;
/// The frame-to-frame part's place in [`Distances`].
const JITTER: usize = 4;

/// One held-out view's errors.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ViewStats {
    /// The view.
    pub view: String,
    /// Its samples' errors.
    #[serde(flatten)]
    pub stats: HoldoutStats,
}

/// One keypoint's errors, every view's held-out samples of it pooled.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct KeypointStats {
    /// Its name (`model::keypoint_name`, such as `LHip` or `rhand_Index4`).
    pub keypoint: String,
    /// Its group (`model::KEYPOINT_GROUPS`).
    pub group: String,
    /// Its samples' errors.
    #[serde(flatten)]
    pub stats: HoldoutStats,
}

/// One keypoint group's errors, every view's held-out samples of its keypoints pooled.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct GroupStats {
    /// The group (`model::KEYPOINT_GROUPS`).
    pub group: String,
    /// Its samples' errors.
    #[serde(flatten)]
    pub stats: HoldoutStats,
}

/// The leave-one-out report of a take.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HoldoutReport {
    /// The take.
    pub take: String,
    /// The confidence threshold of the held-out detections.
    pub min_conf: f64,
    /// Per view.
    pub views: Vec<ViewStats>,
    /// Per keypoint group (body, face, feet, hands) with samples.
    pub groups: Vec<GroupStats>,
    /// Per keypoint with samples, in the 67-point order.
    pub keypoints: Vec<KeypointStats>,
    /// Every held-out sample pooled.
    pub overall: HoldoutStats,
}

/// A median in pixels to one decimal, `-` where there is none.
fn px(x: Option<f64>) -> String {
    x.map_or("-".to_string(), |v| format!("{v:.1}"))
}

/// One table row: a label, the samples, each method's median and coverage, and the like-for-like
/// medians.
fn row(label: &str, r: &HoldoutStats) -> String {
    format!(
        "  {:<13} {:>8} {:>8} ({:>4.0}%) {:>8} ({:>4.0}%) {:>8} ({:>4.0}%)   {:>6} {:>6} / {:>5} / {:>5}\n",
        label,
        r.samples,
        px(r.fit_px),
        100.0 * r.fit_coverage,
        px(r.tri_px),
        100.0 * r.tri_coverage,
        px(r.dlt_px),
        100.0 * r.dlt_coverage,
        r.common_samples,
        px(r.fit_px_common),
        px(r.tri_px_common),
        px(r.dlt_px_common)
    )
}

/// The header of a table whose rows are `label`s.
fn header(label: &str) -> String {
    format!(
        "  {:<13} {:>8} {:>16} {:>16} {:>16}   {:>26}\n",
        label, "samples", "fit", "triangulation", "plain DLT", "where all three: fit / tri / DLT"
    )
}

impl HoldoutReport {
    /// A table, one row per view and the overall row, then one per keypoint group.
    pub fn text(&self) -> String {
        let mut s = format!(
            "leave-one-camera-out on {} (held-out detections with confidence > {}): median px (coverage)\n",
            self.take, self.min_conf
        );
        s.push_str(&header("view"));
        for v in &self.views {
            s.push_str(&row(&v.view, &v.stats));
        }
        s.push_str(&row("overall", &self.overall));
        let floor: Vec<String> = self
            .views
            .iter()
            .map(|v| format!("{} {}", v.view, px(v.stats.dlt_in_sample_px)))
            .chain([format!("overall {}", px(self.overall.dlt_in_sample_px))])
            .collect();
        s.push_str(&format!(
            "  in sample (the DLT of every view, the held-out one's detections included): {}\n",
            floor.join(", ")
        ));
        let jitter: Vec<String> = self
            .views
            .iter()
            .map(|v| format!("{} {}", v.view, px(v.stats.dlt_in_sample_jitter_px)))
            .chain([format!(
                "overall {}",
                px(self.overall.dlt_in_sample_jitter_px)
            )])
            .collect();
        s.push_str(&format!(
            "  of which frame to frame (white noise, what temporal context can average): {}\n",
            jitter.join(", ")
        ));
        if self
            .overall
            .dlt_in_sample_jitter_px
            .is_some_and(|j| j < REPEATED_PX)
        {
            s.push_str(
                "  (the views' disagreement does not change from frame to frame, so temporal context has nothing to average: one frame's detections repeated, or keypoints made without frame-to-frame noise)\n",
            );
        }
        s.push_str(&header("group"));
        for g in &self.groups {
            s.push_str(&row(&g.group, &g.stats));
        }
        s
    }

    /// A table, one row per keypoint (every view pooled).
    pub fn keypoints_text(&self) -> String {
        let mut s = header("keypoint");
        for k in &self.keypoints {
            s.push_str(&row(&k.keypoint, &k.stats));
        }
        s
    }

    /// Writes the report as JSON (atomically).
    pub fn write_json(&self, path: impl AsRef<std::path::Path>) -> Result<()> {
        let path = path.as_ref();
        let v =
            serde_json::to_value(self).map_err(|e| Error::io(path, std::io::Error::other(e)))?;
        crate::io::json::write_json(path, &v, true)
    }
}

/// Distances of the held-out samples to the projections of `points` (None where the point is
/// missing or behind the camera), in sample order.
fn distances(
    samples: &[(usize, usize, Vector2<f64>)],
    points: impl Fn(usize, usize) -> Option<Vector3<f64>>,
    camera: impl Fn(usize) -> Camera,
) -> Vec<Option<f64>> {
    samples
        .iter()
        .map(|&(t, k, uv)| {
            let x = points(t, k)?;
            Some((camera(t).project(&x)? - uv).norm())
        })
        .collect()
}

/// The statistics of one set of samples' distances.
fn stats(d: &[Distances]) -> HoldoutStats {
    let col = |i: usize| -> (Option<f64>, f64) {
        let v: Vec<f64> = d.iter().filter_map(|x| x[i]).collect();
        let cov = if d.is_empty() {
            0.0
        } else {
            v.len() as f64 / d.len() as f64
        };
        (crate::eval::median(&v), cov)
    };
    let ((fit_px, fit_coverage), (tri_px, tri_coverage), (dlt_px, dlt_coverage)) =
        (col(0), col(1), col(2));
    let common: Vec<[f64; 3]> = d
        .iter()
        .filter_map(|x| Some([x[0]?, x[1]?, x[2]?]))
        .collect();
    let common_median =
        |i: usize| crate::eval::median(&common.iter().map(|c| c[i]).collect::<Vec<f64>>());
    HoldoutStats {
        samples: d.len(),
        fit_px,
        tri_px,
        dlt_px,
        fit_coverage,
        tri_coverage,
        dlt_coverage,
        common_samples: common.len(),
        fit_px_common: common_median(0),
        tri_px_common: common_median(1),
        dlt_px_common: common_median(2),
        dlt_in_sample_px: col(IN_SAMPLE).0,
        dlt_in_sample_jitter_px: col(JITTER).0,
    }
}

/// Per sample `(t, k, uv)`, the frame-to-frame part of its residual r(t) = projection - uv
/// (`residual(i)` for sample i, None without a point): |r(t+1) - 2 r(t) + r(t-1)| / sqrt 6 where
/// keypoint k has a sample with a residual in frames t - 1 and t + 1 too, else None. The second
/// difference removes whatever stays the same or changes linearly over three frames (a detector
/// bias that lasts, a calibration error, a clock offset on steady motion); for white noise of
/// sigma per coordinate it is distributed as |r| is, scaled by sqrt 6, so its median over sqrt 6
/// is the median |r| of white residuals.
fn frame_to_frame(
    samples: &[(usize, usize, Vector2<f64>)],
    residual: impl Fn(usize) -> Option<Vector2<f64>>,
) -> Vec<Option<f64>> {
    let at: std::collections::HashMap<(usize, usize), Vector2<f64>> = samples
        .iter()
        .enumerate()
        .filter_map(|(i, &(t, k, _))| Some(((t, k), residual(i)?)))
        .collect();
    samples
        .iter()
        .map(|&(t, k, _)| {
            let r = at.get(&(t, k))?;
            let before = at.get(&(t.checked_sub(1)?, k))?;
            let after = at.get(&(t + 1, k))?;
            Some((after - 2.0 * r + before).norm() / 6f64.sqrt())
        })
        .collect()
}

/// The per-group and per-keypoint rows of the samples' distances, `per_keypoint[k]` those of
/// keypoint `k` of the 67 (every view pooled); groups and keypoints without samples are left out.
fn keypoint_tables(per_keypoint: &[Vec<Distances>]) -> (Vec<GroupStats>, Vec<KeypointStats>) {
    let groups = KEYPOINT_GROUPS
        .iter()
        .filter_map(|&g| {
            let d: Vec<Distances> = (0..per_keypoint.len())
                .filter(|&k| keypoint_group(k) == g)
                .flat_map(|k| per_keypoint[k].iter().copied())
                .collect();
            (!d.is_empty()).then(|| GroupStats {
                group: g.to_string(),
                stats: stats(&d),
            })
        })
        .collect();
    let keypoints = (0..per_keypoint.len())
        .filter(|&k| !per_keypoint[k].is_empty())
        .map(|k| KeypointStats {
            keypoint: keypoint_name(k),
            group: keypoint_group(k).to_string(),
            stats: stats(&per_keypoint[k]),
        })
        .collect();
    (groups, keypoints)
}

fn point(a: &ArrayView3<f64>, t: usize, k: usize) -> Option<Vector3<f64>> {
    let p = Vector3::new(a[[t, k, 0]], a[[t, k, 1]], a[[t, k, 2]]);
    p.iter().all(|c| c.is_finite()).then_some(p)
}

/// Leave-one-camera-out over every view of `take` (which needs at least 3): triangulation and
/// the fit with `tri_opts` and `fit_opts` on the other views, samples above `min_conf`.
#[allow(clippy::too_many_arguments)]
pub fn leave_one_out(
    backend: &dyn Backend,
    model: &crate::model::SmplhModel,
    take: &Take,
    tri_opts: &TriOptions,
    fit_opts: &FitOptions,
    prior: Option<&PosePrior>,
    min_conf: f64,
    progress: &Progress,
) -> Result<HoldoutReport> {
    let v_n = take.views.len();
    if v_n < 3 {
        return Err(Error::usage(format!(
            "leave-one-out: take {} has {v_n} views; holding one out needs at least 3",
            take.name
        )));
    }
    if !(0.0..1.0).contains(&min_conf) {
        return Err(Error::usage(format!(
            "leave-one-out: a confidence threshold in [0, 1), got {min_conf}"
        )));
    }
    let k_n = take.keypoints.shape()[2];
    let mut views = Vec::with_capacity(v_n);
    let mut per_keypoint: Vec<Vec<Distances>> = vec![Vec::new(); k_n];
    // The in-sample DLT: every view's detections, the held-out one's included.
    let all_cams = pipeline::camera_table(take);
    let dlt_every = baselines::dlt_all(
        &TriInput {
            cameras: &all_cams,
            keypoints: take.keypoints.view(),
        },
        tri_opts,
    )
    .mapv(f64::from);
    for h in 0..v_n {
        let sub = take.without_view(h);
        let cams = pipeline::camera_table(&sub);
        let tri = pipeline::triangulate_take(backend, &sub, &cams, tri_opts, &Progress::hidden())?;
        let run = pipeline::fit_take(
            backend,
            model,
            &sub,
            &cams,
            &tri,
            fit_opts,
            prior.cloned(),
            &QualityOptions::default(),
            &Progress::hidden(),
        )?;
        let dlt = baselines::dlt_all(
            &TriInput {
                cameras: &cams,
                keypoints: sub.keypoints.view(),
            },
            tri_opts,
        );
        let mut samples = Vec::new();
        for t in 0..take.frames {
            for k in 0..k_n {
                let d = take.keypoints.slice(ndarray::s![h, t, k, ..]);
                let (x, y, c) = (d[0] as f64, d[1] as f64, d[2] as f64);
                if c > min_conf && x.is_finite() && y.is_finite() {
                    samples.push((t, k, Vector2::new(x, y)));
                }
            }
        }
        let cam = |t: usize| take.camera(h, t);
        let fit_k = run.keypoints.view();
        let tri_p = tri.points.mapv(f64::from);
        let dlt_p = dlt.mapv(f64::from);
        let a = distances(&samples, |t, k| point(&fit_k, t, k), cam);
        let b = distances(&samples, |t, k| point(&tri_p.view(), t, k), cam);
        let c = distances(&samples, |t, k| point(&dlt_p.view(), t, k), cam);
        // The in-sample residuals, for their distances and their frame-to-frame part.
        let inside: Vec<Option<Vector2<f64>>> = samples
            .iter()
            .map(|&(t, k, uv)| Some(cam(t).project(&point(&dlt_every.view(), t, k)?)? - uv))
            .collect();
        let j = frame_to_frame(&samples, |i| inside[i]);
        let d: Vec<Distances> = (0..samples.len())
            .map(|i| [a[i], b[i], c[i], inside[i].map(|r| r.norm()), j[i]])
            .collect();
        for (s, x) in samples.iter().zip(&d) {
            per_keypoint[s.1].push(*x);
        }
        views.push(ViewStats {
            view: take.views[h].name.clone(),
            stats: stats(&d),
        });
        progress.inc(1);
    }
    let (groups, keypoints) = keypoint_tables(&per_keypoint);
    Ok(HoldoutReport {
        take: take.name.clone(),
        min_conf,
        views,
        groups,
        keypoints,
        // Every held-out sample is one keypoint's: the keypoints' samples pooled are all of them.
        overall: stats(&per_keypoint.concat()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_per_method_and_where_all_three_exist() {
        let d = [
            [Some(1.0), Some(2.0), Some(3.0), Some(1.0), None],
            [Some(10.0), None, Some(5.0), Some(2.0), Some(0.5)],
            [Some(4.0), Some(1.0), Some(1.0), None, None],
            [None, None, Some(7.0), Some(6.0), Some(1.5)],
        ];
        let s = stats(&d);
        assert_eq!((s.samples, s.common_samples), (4, 2));
        assert_eq!(
            (s.fit_px, s.tri_px, s.dlt_px),
            (Some(4.0), Some(1.5), Some(4.0))
        );
        assert_eq!(
            (s.fit_coverage, s.tri_coverage, s.dlt_coverage),
            (0.75, 0.5, 1.0)
        );
        assert_eq!(
            (s.fit_px_common, s.tri_px_common, s.dlt_px_common),
            (Some(2.5), Some(1.5), Some(2.0))
        );
        // The in-sample DLT over its own points, outside the like-for-like set, and its
        // frame-to-frame part over the samples that have one.
        assert_eq!(s.dlt_in_sample_px, Some(2.0));
        assert_eq!(s.dlt_in_sample_jitter_px, Some(1.0));
    }

    /// Residuals that stay the same or move steadily over frames have no frame-to-frame part;
    /// residuals that flip sign every frame have all of it; a keypoint without a residual in the
    /// frame before or after has none; white noise has its own median.
    #[test]
    fn the_frame_to_frame_part_keeps_only_what_changes_between_frames() {
        let samples: Vec<(usize, usize, Vector2<f64>)> = (0..6)
            .flat_map(|t| (0..4).map(move |k| (t, k, Vector2::zeros())))
            .collect();
        let r = |t: usize, k: usize| -> Option<Vector2<f64>> {
            let t = t as f64;
            match k {
                0 => Some(Vector2::new(3.0, -4.0)),
                1 => Some(Vector2::new(1.0 + 2.0 * t, 0.5 * t)),
                2 => Some(Vector2::new(
                    if t as usize % 2 == 0 { 1.0 } else { -1.0 },
                    0.0,
                )),
                _ => (t as usize != 3).then_some(Vector2::new(t * t, 0.0)),
            }
        };
        let j = frame_to_frame(&samples, |i| r(samples[i].0, samples[i].1));
        for (&(t, k, _), v) in samples.iter().zip(&j) {
            let inner = t > 0 && t < 5;
            match k {
                0 | 1 if inner => assert!(v.unwrap().abs() < 1e-12, "t {t} k {k}: {v:?}"),
                2 if inner => assert!((v.unwrap() - 4.0 / 6f64.sqrt()).abs() < 1e-12),
                // A constant second difference (2) where frames 2..4 are all there: none is.
                3 if inner && ![2, 3, 4].contains(&t) => {
                    assert!((v.unwrap() - 2.0 / 6f64.sqrt()).abs() < 1e-12)
                }
                _ => assert_eq!(*v, None, "t {t} k {k}"),
            }
        }
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = rand_distr::Normal::new(0.0, 5.0).unwrap();
        let white: Vec<Vector2<f64>> = (0..20_000)
            .map(|_| Vector2::new(n.sample(&mut rng), n.sample(&mut rng)))
            .collect();
        let samples: Vec<(usize, usize, Vector2<f64>)> =
            (0..white.len()).map(|t| (t, 0, Vector2::zeros())).collect();
        let j: Vec<f64> = frame_to_frame(&samples, |i| Some(white[i]))
            .into_iter()
            .flatten()
            .collect();
        let m = crate::eval::median(&j).unwrap();
        let direct = crate::eval::median(&white.iter().map(|w| w.norm()).collect::<Vec<_>>());
        assert!(
            (m / direct.unwrap() - 1.0).abs() < 0.03,
            "{m} against {direct:?}"
        );
    }

    #[test]
    fn keypoints_and_groups_pool_their_samples() {
        let mut per = vec![Vec::new(); crate::model::NUM_KEYPOINTS];
        per[crate::model::kp::L_HIP] = vec![[Some(2.0), None, Some(4.0), Some(1.0), None]];
        per[crate::model::kp::NECK] = vec![[Some(4.0), Some(1.0), Some(2.0), Some(1.0), None]];
        per[crate::model::kp::NOSE] = vec![[Some(9.0), Some(9.0), None, None, None]; 3];
        let (groups, keypoints) = keypoint_tables(&per);
        let names: Vec<&str> = keypoints.iter().map(|k| k.keypoint.as_str()).collect();
        assert_eq!(names, ["Nose", "Neck", "LHip"]);
        assert_eq!(keypoints[2].group, "body");
        assert_eq!(keypoints[0].stats.samples, 3);
        // Body pools the neck and the hip; the face has the nose alone; no feet, no hands.
        let g: Vec<(&str, usize)> = groups
            .iter()
            .map(|g| (g.group.as_str(), g.stats.samples))
            .collect();
        assert_eq!(g, [("body", 2), ("face", 3)]);
        assert_eq!(groups[0].stats.fit_px, Some(3.0));
        assert_eq!(groups[0].stats.common_samples, 1);
        assert_eq!(groups[1].stats.dlt_coverage, 0.0);
    }
}
