//! Evaluation without ground truth: leave one camera out. Each view in turn is held out; the take
//! is triangulated and fitted from the other views, and the held-out view's detections above the
//! confidence threshold are compared with the projections of the fit's keypoints, of ehm-gpu's
//! triangulation and of a plain confidence-weighted DLT over the same views. Reported per view and
//! overall (every held-out sample pooled): the median distance in the view's keypoint pixels and
//! the coverage (the share of those detections whose 3D point exists and projects).

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fit::{FitOptions, PosePrior};
use crate::geometry::camera::Camera;
use crate::pipeline;
use crate::progress::Progress;
use crate::quality::QualityOptions;
use crate::take::Take;
use crate::triangulate::{baselines, TriInput, TriOptions};
use nalgebra::{Vector2, Vector3};
use ndarray::ArrayView3;
use serde::Serialize;

/// One held-out view's (or all views') errors.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HoldoutStats {
    /// The view (`overall` for all).
    pub view: String,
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
}

/// The leave-one-out report of a take.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HoldoutReport {
    /// The take.
    pub take: String,
    /// The confidence threshold of the held-out detections.
    pub min_conf: f64,
    /// Per view.
    pub views: Vec<HoldoutStats>,
    /// Every held-out sample pooled.
    pub overall: HoldoutStats,
}

impl HoldoutReport {
    /// A table, one row per view and the overall row.
    pub fn text(&self) -> String {
        let f = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.1}"));
        let mut s = format!(
            "leave-one-camera-out on {} (held-out detections with confidence > {}): median px (coverage)\n",
            self.take, self.min_conf
        );
        s.push_str(&format!(
            "  {:<10} {:>8} {:>16} {:>16} {:>16}   {:>26}\n",
            "view",
            "samples",
            "fit",
            "triangulation",
            "plain DLT",
            "where all three: fit / tri / DLT"
        ));
        for r in self.views.iter().chain(std::iter::once(&self.overall)) {
            s.push_str(&format!(
                "  {:<10} {:>8} {:>8} ({:>4.0}%) {:>8} ({:>4.0}%) {:>8} ({:>4.0}%)   {:>6} {:>6} / {:>5} / {:>5}\n",
                r.view,
                r.samples,
                f(r.fit_px),
                100.0 * r.fit_coverage,
                f(r.tri_px),
                100.0 * r.tri_coverage,
                f(r.dlt_px),
                100.0 * r.dlt_coverage,
                r.common_samples,
                f(r.fit_px_common),
                f(r.tri_px_common),
                f(r.dlt_px_common)
            ));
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

/// The statistics of one set of samples' distances (fit, tri, dlt).
fn stats(view: &str, d: &[[Option<f64>; 3]]) -> HoldoutStats {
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
        view: view.to_string(),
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
    }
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
    let mut views = Vec::with_capacity(v_n);
    let mut all: Vec<[Option<f64>; 3]> = Vec::new();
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
            for k in 0..take.keypoints.shape()[2] {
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
        let d: Vec<[Option<f64>; 3]> = (0..samples.len()).map(|i| [a[i], b[i], c[i]]).collect();
        views.push(stats(&take.views[h].name, &d));
        all.extend(d);
        progress.inc(1);
    }
    Ok(HoldoutReport {
        take: take.name.clone(),
        min_conf,
        views,
        overall: stats("overall", &all),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_per_method_and_where_all_three_exist() {
        let d = [
            [Some(1.0), Some(2.0), Some(3.0)],
            [Some(10.0), None, Some(5.0)],
            [Some(4.0), Some(1.0), Some(1.0)],
            [None, None, Some(7.0)],
        ];
        let s = stats("cam01", &d);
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
    }
}
