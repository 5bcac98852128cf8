//! Stage 3: whole-take SMPL-H fitting by Levenberg-Marquardt on analytic Jacobians.
//!
//! The unknowns ([`layout`]) are every frame's translation and 52 joint rotations and one shape per
//! take. The terms ([`system`]): 2D reprojection of the 67 keypoints in every view through the real
//! camera model (confidence-squared weights, Geman-McClure as IRLS weights), 3D distance to the
//! triangulated points, the wearer's head following the Aria track, temporal smoothness of the
//! parameters between neighbouring frames, pose-magnitude and joint-limit priors, an optional
//! Gaussian pose prior and a shape prior. Only smoothness couples frames and only the betas couple
//! all frames, so the normal equations are block-tridiagonal with a 16-wide border ([`pattern`]
//! holds the sparsity of a frame's block); [`solve`] solves them exactly, [`lm`] is the
//! Levenberg-Marquardt rule and [`engine`] the CPU engine that applies it.

pub mod calibrate;
pub mod engine;
pub mod init;
pub mod joint;
pub mod kinematics;
pub mod layout;
pub mod lm;
pub mod noise;
pub mod options;
pub mod pattern;
pub mod points;
pub mod problem;
pub mod solve;
pub mod system;

pub use engine::{Counters, FitBatch, FitJob, FitOutcome, StageLog};
pub use options::{Calibration, CalibrationSolve, FitOptions, PointSet, Stage, StageScope, Terms};
pub use problem::{FitData, FitProblem, FitState, PosePrior};

use crate::model::Motion;
use crate::quality::QualityReport;
use ndarray::Array3;

/// What a fit of a take produced.
#[derive(Clone, Debug)]
pub struct FitRun {
    /// The fitted motion.
    pub motion: Motion,
    /// Per stage: iterations and costs.
    pub stages: Vec<StageLog>,
    /// The rule's decisions in order (`+` accepted, `=` stalled, `-` rejected) and counts.
    pub lm: lm::Lm,
    /// The views' noise scales of the last stage (views x 2: body, hands; then the 2 groups'
    /// levels; [`noise`]).
    pub noise_scales: Vec<f64>,
    /// The fitted 67 keypoints (T, 67, 3): the model's with the calibration's offsets, where a
    /// detector and its annotators put them.
    pub keypoints: Array3<f64>,
    /// The model's own 67 keypoints (T, 67, 3).
    pub keypoints_model: Array3<f64>,
    /// The calibration's keypoint offsets (67, each in its joint's frame; zero when not
    /// calibrated).
    pub keypoint_offsets: Vec<[f64; 3]>,
    /// The paper's quality filter.
    pub quality: QualityReport,
    /// The same filter on the triangulation alone (its points, a missing point failing its
    /// detections): whether a point-wise reconstruction of the same detections would pass.
    pub triangulation_quality: QualityReport,
    /// Per frame: whether enough of it was triangulated (10 or more keypoints).
    pub valid: Vec<bool>,
}
