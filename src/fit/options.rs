//! Fit settings: term weights and scales, robust functions, stages.

use super::layout::Active;
use crate::error::{Error, Result};

/// Which unknowns a stage frees.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StageScope {
    /// Translation and root orientation.
    Root,
    /// Translation, root and the 21 body joints.
    Body,
    /// Every pose and the translation, not the betas.
    Pose,
    /// Everything, betas included.
    All,
}

impl StageScope {
    /// The active unknowns.
    pub fn active(&self) -> Active {
        match self {
            StageScope::Root => Active::root(),
            StageScope::Body => Active::body(),
            StageScope::Pose => Active::all(false),
            StageScope::All => Active::all(true),
        }
    }
}

/// Which fit points a stage's data terms use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PointSet {
    /// Hips, shoulders, neck and mid-hip: what the root alone can explain.
    Torso,
    /// The 25 body keypoints and the head.
    Body,
    /// All 67 keypoints and the head.
    All,
}

impl PointSet {
    /// Whether fit point `k` (67 keypoints, then the head) takes part.
    pub fn includes(&self, k: usize) -> bool {
        use crate::model::kp;
        match self {
            PointSet::Torso => [
                kp::R_HIP,
                kp::L_HIP,
                kp::R_SHOULDER,
                kp::L_SHOULDER,
                kp::NECK,
                kp::MID_HIP,
            ]
            .contains(&k),
            PointSet::Body => k < 25 || k == super::points::HEAD,
            PointSet::All => true,
        }
    }
}

/// Whether a take's fit calibrates its keypoints ([`super::calibrate`]).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Calibration {
    /// On for takes of at least `calibration_min_frames` frames.
    #[default]
    Auto,
    /// Always.
    On,
    /// Never (preset offsets, if any, are used as they are).
    Off,
}

/// How the keypoint calibration minimises its joint cost ([`super::calibrate`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CalibrationSolve {
    /// Alternating exact block minimisations: the offsets on the host with the pose fixed, then
    /// the last stage with the offsets fixed, `calibration_rounds` times (either backend).
    #[default]
    Alternate,
    /// The offsets the data support as border unknowns of the exact solve beside the pose, in
    /// one run of the last stage ([`super::joint`]; the CPU backend only).
    Joint,
}

/// What the data terms of a stage use: the robust scale multiplier, the points and the views'
/// noise scales.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Terms<'a> {
    /// Multiplier on every robust scale (large: nearly quadratic, for a far-off start).
    pub robust_mult: f64,
    /// The points.
    pub points: PointSet,
    /// Per view and group (body, hands), the 2D sigma's multiplier, then per group its noise
    /// level, the divisor of its smoothness sigmas ([`super::noise`]; views x 2, row-major, then
    /// 2); empty: every multiplier 1.
    pub noise: &'a [f64],
}

impl Terms<'static> {
    /// The final terms: every point, the robust scales as set, no noise scales.
    pub fn full() -> Self {
        Terms {
            robust_mult: 1.0,
            points: PointSet::All,
            noise: &[],
        }
    }
}

impl<'a> Terms<'a> {
    /// These terms with the views' noise scales `noise`.
    pub fn with_noise(self, noise: &'a [f64]) -> Terms<'a> {
        Terms { noise, ..self }
    }

    /// The 2D sigma multiplier of view `v`, keypoint group `g`.
    #[inline]
    pub fn noise_scale(&self, v: usize, g: usize) -> f64 {
        self.noise
            .get(v * super::noise::GROUPS + g)
            .copied()
            .unwrap_or(1.0)
    }
}

/// One stage of Levenberg-Marquardt iterations.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    /// What it frees.
    pub scope: StageScope,
    /// Which points its data terms use.
    pub points: PointSet,
    /// Largest number of iterations.
    pub max_iters: usize,
    /// Multiplier on every robust scale (large: nearly quadratic, for a far-off start).
    pub robust_mult: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub tol: f64,
    /// Estimate the views' noise scales at the stage's start (with the fit option
    /// `noise_scales`; [`super::noise`]); otherwise the stage keeps the scales it finds (1 at
    /// first).
    #[serde(default)]
    pub estimate_noise: bool,
}

impl Stage {
    /// The stage's terms (without noise scales).
    pub fn terms(&self) -> Terms<'static> {
        Terms {
            robust_mult: self.robust_mult,
            points: self.points,
            noise: &[],
        }
    }
}

/// Term weights and scales of the fit. Pixel values are for an image with a 1920 px long side
/// and scale with each view's long side; residuals are divided by their sigma, so a weight of 1
/// means "one sigma costs one".
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitOptions {
    /// Weight of the 2D reprojection term.
    pub w_2d: f64,
    /// Pixel noise of the 2D keypoints (at a 1920 px long side).
    pub sigma_2d_px: f64,
    /// Geman-McClure scale of body keypoints (px at a 1920 long side; SLAHMR: 100).
    pub robust_body_px: f64,
    /// Geman-McClure scale of hand keypoints (px at a 1920 long side; SLAHMR: 20).
    pub robust_hand_px: f64,
    /// Body observations need at least this confidence (SLAHMR: 0.4).
    pub min_conf_body: f64,
    /// Hand observations need at least this confidence (the released code: 0.6).
    pub min_conf_hand: f64,
    /// Drop 2D observations that triangulation rejected as outliers of a valid point ...
    pub mask_tri_outliers: bool,
    /// ... in a view off as a whole (its median distance to the triangulation over two 2D
    /// sigmas), where they lie farther from that point's projection than this many times that
    /// median (0: wherever rejected). A view whose calibration or clock puts the person tens of
    /// pixels off has RANSAC reject much of it at the inlier threshold: those observations are
    /// the person, seen off as that view sees everything, and the fit keeps them (under its
    /// robust weights); an outlier proper lies far beyond the view's usual distance.
    pub tri_outlier_spread: f64,
    /// SLAHMR's hip adjustment of the model's hip keypoints (for COCO-style detections).
    pub hip_adjust: bool,
    /// Estimate a noise scale per view and keypoint group (body, hands) from the 2D residuals
    /// at the start of every stage ([`super::noise`]), so a noisier view weighs less.
    pub noise_scales: bool,
    /// With `noise_scales`, also estimate each keypoint group's overall noise level against
    /// `sigma_2d_px` ([`super::noise`]); it divides the group's smoothness sigmas, so a noisier
    /// take is smoothed more over time.
    pub noise_level: bool,
    /// Weight of the 3D term (distance to the triangulated points).
    pub w_3d: f64,
    /// Sigma of the 3D term, metres.
    pub sigma_3d: f64,
    /// Geman-McClure scale of the 3D term, metres.
    pub robust_3d: f64,
    /// Weight of the head term (the model's head follows the Aria head track).
    pub w_head: f64,
    /// Sigma of the head term, metres.
    pub sigma_head: f64,
    /// Geman-McClure scale of the head term, metres.
    pub robust_head: f64,
    /// Weight of temporal smoothness.
    pub w_smooth: f64,
    /// Sigma of a joint rotation change between frames at 30 fps, radians.
    pub sigma_smooth_rot: f64,
    /// Sigma of a translation change between frames at 30 fps, metres.
    pub sigma_smooth_trans: f64,
    /// Sigma of the body pose magnitude prior, radians.
    pub sigma_pose_body: f64,
    /// Sigma of the hand pose magnitude prior, radians.
    pub sigma_pose_hand: f64,
    /// Sigma of a joint-limit excess, radians.
    pub sigma_limits: f64,
    /// Sigma of the shape prior.
    pub sigma_betas: f64,
    /// Keypoint calibration: per-take offsets of the fit points in their joints' frames.
    pub keypoint_calibration: Calibration,
    /// `auto` calibrates takes of at least this many frames.
    pub calibration_min_frames: usize,
    /// Offset estimates, each followed by a run of the last stage.
    pub calibration_rounds: usize,
    /// Iterations of the last stage after the second and later estimates (the first runs it in
    /// full).
    pub calibration_iters: usize,
    /// How the calibration minimises its cost: `alternate` (the default, either backend) or
    /// `joint` (CPU only).
    pub calibration_solve: CalibrationSolve,
    /// Keep only the offsets the data support (the Bayesian information criterion,
    /// [`super::calibrate`]); the others stay at their prior means.
    pub offset_selection: bool,
    /// Prior sigma of a body keypoint's offset, metres.
    pub sigma_offset_body: f64,
    /// Prior sigma of a hand keypoint's offset, metres.
    pub sigma_offset_hand: f64,
    /// Preset keypoint offsets (67 rows, metres, each in its joint's frame; `--keypoint-offsets`):
    /// the start and the prior mean of the calibration, or the offsets used as they are when it
    /// does not run.
    pub preset_offsets: Option<Vec<[f64; 3]>>,
    /// The stages.
    pub stages: Vec<Stage>,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            w_2d: 1.0,
            sigma_2d_px: 2.0,
            robust_body_px: 100.0,
            robust_hand_px: 20.0,
            min_conf_body: 0.4,
            min_conf_hand: 0.6,
            mask_tri_outliers: true,
            tri_outlier_spread: 12.0,
            hip_adjust: false,
            noise_scales: true,
            noise_level: true,
            w_3d: 1.0,
            sigma_3d: 0.02,
            robust_3d: 0.15,
            w_head: 1.0,
            sigma_head: 0.03,
            robust_head: 0.2,
            w_smooth: 1.0,
            sigma_smooth_rot: 0.025,
            sigma_smooth_trans: 0.01,
            sigma_pose_body: 1.5,
            sigma_pose_hand: 1.0,
            sigma_limits: 0.1,
            sigma_betas: 1.0,
            keypoint_calibration: Calibration::Auto,
            calibration_min_frames: 10,
            calibration_rounds: 3,
            calibration_iters: 10,
            calibration_solve: CalibrationSolve::Alternate,
            offset_selection: true,
            sigma_offset_body: 0.03,
            sigma_offset_hand: 0.01,
            preset_offsets: None,
            stages: vec![
                Stage {
                    scope: StageScope::Root,
                    points: PointSet::Torso,
                    max_iters: 10,
                    robust_mult: 10.0,
                    estimate_noise: false,
                    tol: 1e-3,
                },
                Stage {
                    scope: StageScope::Body,
                    points: PointSet::Body,
                    max_iters: 20,
                    robust_mult: 3.0,
                    estimate_noise: false,
                    tol: 1e-4,
                },
                Stage {
                    scope: StageScope::Pose,
                    points: PointSet::All,
                    max_iters: 20,
                    robust_mult: 1.5,
                    estimate_noise: false,
                    tol: 1e-4,
                },
                Stage {
                    scope: StageScope::All,
                    points: PointSet::All,
                    max_iters: 30,
                    robust_mult: 1.0,
                    estimate_noise: true,
                    tol: 1e-5,
                },
            ],
        }
    }
}

impl FitOptions {
    /// Checks that every weight is non-negative and every scale positive (NaN fails every check).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn validate(&self) -> Result<()> {
        let weights = [
            ("w_2d", self.w_2d),
            ("w_3d", self.w_3d),
            ("w_head", self.w_head),
            ("w_smooth", self.w_smooth),
        ];
        for (n, v) in weights {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::usage(format!(
                    "fit option {n} must be a non-negative number, got {v}"
                )));
            }
        }
        let scales = [
            ("sigma_2d_px", self.sigma_2d_px),
            ("robust_body_px", self.robust_body_px),
            ("robust_hand_px", self.robust_hand_px),
            ("sigma_3d", self.sigma_3d),
            ("robust_3d", self.robust_3d),
            ("sigma_head", self.sigma_head),
            ("robust_head", self.robust_head),
            ("sigma_smooth_rot", self.sigma_smooth_rot),
            ("sigma_smooth_trans", self.sigma_smooth_trans),
            ("sigma_pose_body", self.sigma_pose_body),
            ("sigma_pose_hand", self.sigma_pose_hand),
            ("sigma_limits", self.sigma_limits),
            ("sigma_betas", self.sigma_betas),
            ("sigma_offset_body", self.sigma_offset_body),
            ("sigma_offset_hand", self.sigma_offset_hand),
        ];
        for (n, v) in scales {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::usage(format!(
                    "fit option {n} must be positive, got {v}"
                )));
            }
        }
        if !(self.tri_outlier_spread >= 0.0 && self.tri_outlier_spread.is_finite()) {
            return Err(Error::usage(format!(
                "fit option tri_outlier_spread must be 0 or more, got {}",
                self.tri_outlier_spread
            )));
        }
        for (n, v) in [
            ("min_conf_body", self.min_conf_body),
            ("min_conf_hand", self.min_conf_hand),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(Error::usage(format!(
                    "fit option {n} must lie in [0, 1], got {v}"
                )));
            }
        }
        if self.calibration_rounds == 0
            || self.calibration_rounds > 20
            || self.calibration_iters == 0
            || self.calibration_iters > 10_000
        {
            return Err(Error::usage(
                "fit options: calibration_rounds must lie in 1..=20 and calibration_iters in 1..=10000",
            ));
        }
        if let Some(o) = &self.preset_offsets {
            super::calibrate::check_offsets(o, "fit option preset_offsets")?;
        }
        if self.stages.len() > super::lm::MAX_STAGES {
            return Err(Error::usage(format!(
                "fit options: at most {} stages, got {}",
                super::lm::MAX_STAGES,
                self.stages.len()
            )));
        }
        if self
            .stages
            .iter()
            .any(|s| s.max_iters == 0 || s.max_iters > 10_000)
        {
            return Err(Error::usage(
                "fit options: every stage needs max_iters between 1 and 10000",
            ));
        }
        if self.stages.is_empty()
            || self.stages.iter().any(|s| {
                !(s.robust_mult > 0.0
                    && s.robust_mult.is_finite()
                    && s.tol >= 0.0
                    && s.tol.is_finite())
            })
        {
            return Err(Error::usage(
                "fit options need at least one stage, each with a positive robust_mult",
            ));
        }
        Ok(())
    }
}

impl FitOptions {
    /// Whether a take of `frames` frames calibrates its keypoints.
    pub fn calibrates(&self, frames: usize) -> bool {
        match self.keypoint_calibration {
            Calibration::On => true,
            Calibration::Off => false,
            Calibration::Auto => frames >= self.calibration_min_frames,
        }
    }
}

/// Geman-McClure on a normalised residual e with scale s: rho = s^2 e^2 / (s^2 + e^2), and the
/// iteratively-reweighted least-squares weight rho'(e) / (2 e) = s^4 / (s^2 + e^2)^2.
pub fn geman_mcclure(e2: f64, s: f64) -> (f64, f64) {
    let s2 = s * s;
    let d = s2 + e2;
    (s2 * e2 / d, s2 * s2 / (d * d))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_json_may_name_any_subset() {
        let o: FitOptions =
            serde_json::from_str(r#"{"sigma_limits": 0.5, "w_head": 0}"#).expect("partial options");
        assert_eq!(o.sigma_limits, 0.5);
        assert_eq!(o.w_head, 0.0);
        assert_eq!(o.stages, FitOptions::default().stages);
        // Every key round-trips, and a misspelt one is an error, not ignored.
        let all = serde_json::to_string(&FitOptions::default()).expect("json");
        let back: FitOptions = serde_json::from_str(&all).expect("full options");
        assert_eq!(back, FitOptions::default());
        assert!(serde_json::from_str::<FitOptions>(r#"{"sigma_limit": 0.5}"#).is_err());
        let bad_stage = r#"{"stages": [{"scope": "root", "points": "torso", "max_iters": 3,
            "robust_mult": 1.0, "tol": 0.1, "extra": 1}]}"#;
        assert!(serde_json::from_str::<FitOptions>(bad_stage).is_err());
    }
}
