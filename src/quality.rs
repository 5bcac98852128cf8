//! The paper's quality filter (spec/method.md "Quality filter"; no code was released for it).
//!
//! A take fails if either holds:
//! 1. reprojection self-consistency: the final 3D keypoints (T, 67, 3), reprojected through each
//!    view's observation camera, are farther than [`QualityOptions::max_error_px`] (at 1920 px
//!    image long side, scaled by each view's long side / 1920: a portrait view is a landscape one
//!    turned) from more than
//!    [`QualityOptions::max_failure_share`] of the confident 2D detections;
//! 2. triangulation coverage (e.g. [`crate::triangulate::TriOutput::coverage`]) is below
//!    [`QualityOptions::min_coverage`].
//!
//! A sample is a detection with finite pixel coordinates and a confidence in
//! (`min_conf`, 1]; others are counted as invalid and not checked. A sample whose 3D keypoint is
//! missing (non-finite) or projects behind the camera counts as a failure: the reconstruction
//! did not explain a confident detection.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, CameraTable};
use crate::model::NUM_KEYPOINTS;
use nalgebra::{Vector2, Vector3};
use ndarray::{ArrayView1, ArrayView3, ArrayView4};
use serde::Serialize;

/// Image long side (pixels, [`crate::geometry::camera::Intrinsics::long_side`]) at which
/// [`QualityOptions::max_error_px`] applies.
pub const REFERENCE_SIDE: u32 = 1920;

/// Quality-filter settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct QualityOptions {
    /// Detections with a confidence above this are checked (default 0.5).
    pub min_conf: f64,
    /// A sample fails beyond this reprojection error, pixels at a 1920 px long side (default 50).
    pub max_error_px: f64,
    /// The take fails when more than this share of the samples fail (default 0.10).
    pub max_failure_share: f64,
    /// The take fails when the triangulation coverage is below this (default 0.5).
    pub min_coverage: f64,
}

impl Default for QualityOptions {
    fn default() -> Self {
        QualityOptions {
            min_conf: 0.5,
            max_error_px: 50.0,
            max_failure_share: 0.10,
            min_coverage: 0.5,
        }
    }
}

impl QualityOptions {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        let bad = |what: &str| Err(Error::usage(format!("quality option {what}")));
        if !unit(self.min_conf) {
            return bad("min_conf must lie in [0, 1]");
        }
        if !(self.max_error_px > 0.0 && self.max_error_px.is_finite()) {
            return bad("max_error_px must be positive");
        }
        if !unit(self.max_failure_share) {
            return bad("max_failure_share must lie in [0, 1]");
        }
        if !unit(self.min_coverage) {
            return bad("min_coverage must lie in [0, 1]");
        }
        Ok(())
    }

    /// The error threshold for an image whose long side is `long_side` pixels.
    pub fn threshold_for(&self, long_side: u32) -> f64 {
        self.max_error_px * long_side as f64 / REFERENCE_SIDE as f64
    }
}

/// Samples and failures of one view.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ViewQuality {
    /// Confident detections checked.
    pub samples: u64,
    /// Of those, the failures (too far, missing 3D point, or behind the camera).
    pub failures: u64,
    /// `failures / samples`; `None` without samples.
    pub failure_share: Option<f64>,
}

impl ViewQuality {
    fn finish(&mut self) {
        self.failure_share = share(self.failures, self.samples);
    }
}

/// The verdict of the quality filter on one take.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct QualityReport {
    /// Confident detections checked, over all views.
    pub samples: u64,
    /// Of those, the failures (all causes).
    pub failures: u64,
    /// Failures whose 3D keypoint was missing.
    pub missing_3d: u64,
    /// Failures whose 3D keypoint projected behind the camera.
    pub behind_camera: u64,
    /// Detections above the confidence threshold left out as invalid (non-finite pixel or
    /// confidence above 1).
    pub invalid_detections: u64,
    /// `failures / samples`; `None` without samples (which fails the take).
    pub failure_share: Option<f64>,
    /// The triangulation coverage passed in.
    pub coverage: f64,
    /// Per view, in camera order.
    pub views: Vec<ViewQuality>,
    /// Whether the reprojection check passed.
    pub reprojection_ok: bool,
    /// Whether the coverage check passed.
    pub coverage_ok: bool,
    /// Whether the take is kept (both checks passed).
    pub passed: bool,
    /// Why it failed (empty when passed).
    pub reasons: Vec<String>,
    /// The settings used.
    pub options: QualityOptions,
}

impl QualityReport {
    /// A one-paragraph summary.
    pub fn text(&self) -> String {
        let o = &self.options;
        let reproj = match self.failure_share {
            Some(s) => format!(
                "{:.1}% of {} confident detections (conf > {}) are more than {} px (at a {} px long side) \
                 from the reprojected keypoints ({} missing 3D, {} behind a camera; limit {:.1}%)",
                100.0 * s,
                self.samples,
                o.min_conf,
                o.max_error_px,
                REFERENCE_SIDE,
                self.missing_3d,
                self.behind_camera,
                100.0 * o.max_failure_share
            ),
            None => "no confident detections to check".to_string(),
        };
        let worst = self
            .views
            .iter()
            .enumerate()
            .filter_map(|(v, q)| Some((v, q.failure_share?)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(String::new(), |(v, s)| {
                format!("; worst view {v} at {:.1}%", 100.0 * s)
            });
        let failed: Vec<&str> = [
            (self.reprojection_ok, "reprojection"),
            (self.coverage_ok, "coverage"),
        ]
        .into_iter()
        .filter_map(|(ok, name)| (!ok).then_some(name))
        .collect();
        let verdict = if failed.is_empty() {
            "passed".to_string()
        } else {
            format!("FAILED ({})", failed.join(", "))
        };
        format!(
            "quality {verdict}. Reprojection: {reproj}{worst}. Triangulation coverage {:.1}% \
             (minimum {:.1}%).",
            100.0 * self.coverage,
            100.0 * o.min_coverage
        )
    }
}

/// Runs the quality filter: `points` (T, 67, 3) world-frame 3D keypoints (NaN where missing),
/// `detections` (V, T, 67, 3) as (x, y, conf) in each view's observation pixels, `cameras` the
/// observation cameras (V views, T frames), and the triangulation `coverage` in [0, 1].
pub fn check_quality(
    points: ArrayView3<f64>,
    detections: ArrayView4<f32>,
    cameras: &CameraTable,
    coverage: f64,
    opts: &QualityOptions,
) -> Result<QualityReport> {
    opts.validate()?;
    check_input(&points, &detections, cameras, coverage)?;
    let mut r = QualityReport {
        samples: 0,
        failures: 0,
        missing_3d: 0,
        behind_camera: 0,
        invalid_detections: 0,
        failure_share: None,
        coverage,
        views: vec![ViewQuality::default(); cameras.views],
        reprojection_ok: false,
        coverage_ok: false,
        passed: false,
        reasons: Vec::new(),
        options: opts.clone(),
    };
    for (v, view) in r.views.iter_mut().enumerate() {
        for t in 0..cameras.frames {
            let cam = cameras.get(v, t);
            let threshold = opts.threshold_for(cam.intrinsics.long_side());
            for k in 0..NUM_KEYPOINTS {
                let det = detections.slice(ndarray::s![v, t, k, ..]);
                let Some(uv) = sample(&det, opts.min_conf, &mut r.invalid_detections) else {
                    continue;
                };
                let x = Vector3::new(points[[t, k, 0]], points[[t, k, 1]], points[[t, k, 2]]);
                view.samples += 1;
                match outcome(cam, &x, &uv, threshold) {
                    Outcome::Close => continue,
                    Outcome::Far => {}
                    Outcome::Missing => r.missing_3d += 1,
                    Outcome::Behind => r.behind_camera += 1,
                }
                view.failures += 1;
            }
        }
        view.finish();
        r.samples += view.samples;
        r.failures += view.failures;
    }
    r.failure_share = share(r.failures, r.samples);
    let reprojection = reprojection_failure(&r, opts);
    let coverage = coverage_failure(&r, opts);
    r.reprojection_ok = reprojection.is_none();
    r.coverage_ok = coverage.is_none();
    r.passed = r.reprojection_ok && r.coverage_ok;
    r.reasons = reprojection.into_iter().chain(coverage).collect();
    Ok(r)
}

/// Per view and frame (V, T), the median distance in pixels between the detections above
/// `min_conf` and the reprojected `points` (NaN where a frame has no such detection with a 3D
/// point in front of the camera): the per-frame reprojection error the `--plots` chart shows.
pub fn reprojection_per_frame(
    points: ArrayView3<f64>,
    detections: ArrayView4<f32>,
    cameras: &CameraTable,
    min_conf: f64,
) -> Result<ndarray::Array2<f64>> {
    check_input(&points, &detections, cameras, 1.0)?;
    let mut out = ndarray::Array2::from_elem((cameras.views, cameras.frames), f64::NAN);
    let mut invalid = 0;
    for v in 0..cameras.views {
        for t in 0..cameras.frames {
            let cam = cameras.get(v, t);
            let errors: Vec<f64> = (0..NUM_KEYPOINTS)
                .filter_map(|k| {
                    let det = detections.slice(ndarray::s![v, t, k, ..]);
                    let uv = sample(&det, min_conf, &mut invalid)?;
                    let x = Vector3::new(points[[t, k, 0]], points[[t, k, 1]], points[[t, k, 2]]);
                    x.iter().all(|c| c.is_finite()).then_some(())?;
                    Some((cam.project(&x)? - uv).norm())
                })
                .collect();
            if let Some(m) = crate::eval::median(&errors) {
                out[[v, t]] = m;
            }
        }
    }
    Ok(out)
}

fn check_input(
    points: &ArrayView3<f64>,
    detections: &ArrayView4<f32>,
    cameras: &CameraTable,
    coverage: f64,
) -> Result<()> {
    let (v, t) = (cameras.views, cameras.frames);
    let expected_cams = if cameras.per_frame { v * t } else { v };
    if cameras.cams.len() != expected_cams {
        return Err(Error::usage(format!(
            "quality: the camera table holds {} cameras, expected {expected_cams} for {v} views x {t} frames",
            cameras.cams.len()
        )));
    }
    if detections.shape() != [v, t, NUM_KEYPOINTS, 3] {
        return Err(Error::usage(format!(
            "quality: detections {:?} do not match {v} views x {t} frames x {NUM_KEYPOINTS} x 3",
            detections.shape()
        )));
    }
    if points.shape() != [t, NUM_KEYPOINTS, 3] {
        return Err(Error::usage(format!(
            "quality: 3D keypoints {:?} do not match {t} frames x {NUM_KEYPOINTS} x 3",
            points.shape()
        )));
    }
    if !(0.0..=1.0).contains(&coverage) {
        return Err(Error::usage(format!(
            "quality: triangulation coverage {coverage} must lie in [0, 1]"
        )));
    }
    Ok(())
}

/// The pixel of a detection that is a sample (confidence above `min_conf`), counting confident
/// but invalid ones.
fn sample(det: &ArrayView1<f32>, min_conf: f64, invalid: &mut u64) -> Option<Vector2<f64>> {
    let (x, y, conf) = (det[0] as f64, det[1] as f64, det[2] as f64);
    if conf.is_nan() || conf <= min_conf {
        return None;
    }
    if conf > 1.0 || !x.is_finite() || !y.is_finite() {
        *invalid += 1;
        return None;
    }
    Some(Vector2::new(x, y))
}

/// What a sample's reprojection gives.
enum Outcome {
    /// Within the threshold.
    Close,
    /// Beyond the threshold.
    Far,
    /// The 3D keypoint is missing.
    Missing,
    /// The 3D keypoint is at or behind the camera's image plane.
    Behind,
}

fn outcome(cam: &Camera, x: &Vector3<f64>, uv: &Vector2<f64>, threshold: f64) -> Outcome {
    if !x.iter().all(|c| c.is_finite()) {
        return Outcome::Missing;
    }
    match cam.project(x) {
        None => Outcome::Behind,
        Some(p) if (p - uv).norm() <= threshold => Outcome::Close,
        Some(_) => Outcome::Far,
    }
}

/// Why the reprojection check fails, if it does.
fn reprojection_failure(r: &QualityReport, o: &QualityOptions) -> Option<String> {
    match r.failure_share {
        None => Some(format!(
            "no detections with confidence above {} to check the reprojection against",
            o.min_conf
        )),
        Some(s) if s > o.max_failure_share => Some(format!(
            "{:.1}% of the detections are more than {} px (at a {} px long side) from the reprojected \
             keypoints, above {:.1}%",
            100.0 * s,
            o.max_error_px,
            REFERENCE_SIDE,
            100.0 * o.max_failure_share
        )),
        Some(_) => None,
    }
}

/// Why the coverage check fails, if it does.
fn coverage_failure(r: &QualityReport, o: &QualityOptions) -> Option<String> {
    (r.coverage < o.min_coverage).then(|| {
        format!(
            "triangulation coverage {:.1}% is below {:.1}%",
            100.0 * r.coverage,
            100.0 * o.min_coverage
        )
    })
}

fn share(part: u64, whole: u64) -> Option<f64> {
    (whole > 0).then(|| part as f64 / whole as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_scale_with_the_long_side() {
        let o = QualityOptions::default();
        assert_eq!(o.threshold_for(1920), 50.0);
        assert_eq!(o.threshold_for(3840), 100.0);
        assert_eq!(o.threshold_for(512), 50.0 * 512.0 / 1920.0);
    }

    #[test]
    fn options_are_validated() {
        assert!(QualityOptions::default().validate().is_ok());
        for bad in [
            QualityOptions {
                min_conf: 1.5,
                ..Default::default()
            },
            QualityOptions {
                max_error_px: 0.0,
                ..Default::default()
            },
            QualityOptions {
                max_failure_share: f64::NAN,
                ..Default::default()
            },
            QualityOptions {
                min_coverage: -0.1,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn samples_need_confidence_and_finite_pixels() {
        let mut invalid = 0;
        let det = |x: f32, c: f32| ndarray::arr1(&[x, 2.0, c]);
        assert!(sample(&det(1.0, 0.9).view(), 0.5, &mut invalid).is_some());
        assert!(sample(&det(1.0, 0.5).view(), 0.5, &mut invalid).is_none());
        assert!(sample(&det(1.0, f32::NAN).view(), 0.5, &mut invalid).is_none());
        assert_eq!(invalid, 0);
        assert!(sample(&det(f32::NAN, 0.9).view(), 0.5, &mut invalid).is_none());
        assert!(sample(&det(1.0, 1.5).view(), 0.5, &mut invalid).is_none());
        assert_eq!(invalid, 2);
    }
}
