//! Stage 2: triangulation of the 67 keypoints of every frame from the calibrated views, with RANSAC
//! over views.
//!
//! Per (frame, keypoint): the views whose confidence passes `min_conf` and whose observation is
//! valid (at least 2, else the point is missing); every view pair is a hypothesis, triangulated by
//! confidence-weighted linear least squares in undistorted normalised camera coordinates (the
//! inhomogeneous DLT); each hypothesis point is scored on every valid view by its inlier count under
//! a pixel threshold, with the truncated squared error as tie-break, so the largest consensus wins;
//! the winner's inliers are re-triangulated and refined by Gauss-Newton on the pixel reprojection
//! error through the real camera model (optionally Huber-weighted), and the inlier set is updated once
//! from the refined point. The CPU reference is in [`cpu`]; the GPU kernels compute the same in f32.

pub mod baselines;
pub mod cpu;

use crate::error::{Error, Result};
use crate::geometry::camera::CameraTable;
use crate::model::{is_hand_keypoint, kp, NUM_KEYPOINTS};
use ndarray::{Array2, Array3, ArrayView4};

/// Largest number of views a take may have (inlier sets are 64-bit masks on both backends).
pub const MAX_VIEWS: usize = 64;

/// Default cap on RANSAC's view pairs: every pair up to 22 views (231 pairs); beyond, the best
/// pairs of each view ([`ransac_pairs`]).
pub const DEFAULT_MAX_PAIRS: usize = 256;

fn default_max_pairs() -> usize {
    DEFAULT_MAX_PAIRS
}

/// Which keypoints get RANSAC over views; the others use all their confident views.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum RansacScope {
    /// Every keypoint (default).
    All,
    /// The paper's choice: the wrists (OpenPose 4, 7) and the hand keypoints (25..66).
    HandsAndWrists,
    /// None: plain weighted triangulation over all confident views, then refinement.
    Off,
}

impl RansacScope {
    /// Whether keypoint `k` gets RANSAC.
    pub fn applies(&self, k: usize) -> bool {
        match self {
            RansacScope::All => true,
            RansacScope::HandsAndWrists => {
                k == kp::R_WRIST || k == kp::L_WRIST || is_hand_keypoint(k)
            }
            RansacScope::Off => false,
        }
    }
}

/// Triangulation settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TriOptions {
    /// Observations need a confidence above this (default 0.6).
    pub min_conf: f64,
    /// Inlier threshold in pixels at a 3840 px image long side, scaled with each view's long side
    /// ([`crate::geometry::camera::Intrinsics::long_side`]; default 35).
    pub threshold_px: f64,
    /// Keypoints that get RANSAC.
    pub ransac: RansacScope,
    /// Huber scale in pixels (at a 3840 px long side) for the refinement, or none for plain least squares.
    pub huber_px: Option<f64>,
    /// Gauss-Newton iterations of the refinement (default 8).
    pub refine_iters: usize,
    /// Smallest angle between the two rays of a hypothesis, degrees (default 1): below it the pair
    /// is degenerate (a point on the baseline, cameras at one place).
    pub min_parallax_deg: f64,
    /// Most view pairs RANSAC draws hypotheses from (default [`DEFAULT_MAX_PAIRS`]); a take with
    /// more pairs uses the best-placed pairs of each view ([`ransac_pairs`]).
    #[serde(default = "default_max_pairs")]
    pub max_pairs: usize,
}

impl Default for TriOptions {
    fn default() -> Self {
        TriOptions {
            min_conf: 0.6,
            threshold_px: 35.0,
            ransac: RansacScope::All,
            huber_px: None,
            refine_iters: 8,
            min_parallax_deg: 1.0,
            max_pairs: DEFAULT_MAX_PAIRS,
        }
    }
}

impl TriOptions {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::usage(format!("triangulation option {what}")));
        if !(0.0..=1.0).contains(&self.min_conf) {
            return bad("min_conf must lie in [0, 1]");
        }
        if !(self.threshold_px > 0.0 && self.threshold_px.is_finite()) {
            return bad("threshold_px must be positive");
        }
        if self.huber_px.is_some_and(|h| !(h > 0.0 && h.is_finite())) {
            return bad("huber_px must be positive");
        }
        if !(0.0..90.0).contains(&self.min_parallax_deg) {
            return bad("min_parallax_deg must lie in [0, 90)");
        }
        if self.max_pairs == 0 {
            return bad("max_pairs must be at least 1");
        }
        Ok(())
    }

    /// The inlier threshold for an image whose long side is `long_side` pixels.
    pub fn threshold_for(&self, long_side: u32) -> f64 {
        self.threshold_px * long_side as f64 / 3840.0
    }
}

/// Every view pair (i, j), i < j, in that order.
pub fn all_pairs(views: usize) -> Vec<(usize, usize)> {
    (0..views)
        .flat_map(|i| (i + 1..views).map(move |j| (i, j)))
        .collect()
}

/// The view pairs RANSAC draws its hypotheses from, in the order it tries them: every pair
/// (i, j), i < j, in that order when there are at most `max_pairs`; otherwise, for each view,
/// the partners that see the rig's working volume under the widest angle (up to 90 degrees;
/// at least `2 max_pairs / views` partners each, rounded up), all of them ordered by that
/// angle's sine, best first. A point whose inliers include two views of a good pair is found
/// as by exhaustive search; the cap bounds the work at `max_pairs` hypotheses per point where
/// exhaustive pairs grow with the square of the views (465 pairs at 31 views, 2,016 at 64).
/// The working volume is the point nearest every camera's optical axis (least squares), from
/// each view's first camera.
pub fn ransac_pairs(cams: &CameraTable, max_pairs: usize) -> Vec<(usize, usize)> {
    let v_n = cams.views;
    let all = all_pairs(v_n);
    if all.len() <= max_pairs.max(1) {
        return all;
    }
    use nalgebra::{Matrix3, Vector3};
    let first: Vec<&crate::geometry::camera::Camera> = (0..v_n).map(|v| cams.get(v, 0)).collect();
    // The point nearest every optical axis: sum (I - a a^T) x = sum (I - a a^T) c.
    let (mut m, mut b) = (Matrix3::zeros(), Vector3::zeros());
    for c in &first {
        let a = c.axis();
        let p = Matrix3::identity() - a * a.transpose();
        m += p;
        b += p * c.center();
    }
    let focus = m
        .try_inverse()
        .map(|mi| mi * b)
        .filter(|x| x.iter().all(|v| v.is_finite()))
        .unwrap_or_else(|| first.iter().map(|c| c.center()).sum::<Vector3<f64>>() / v_n as f64);
    let dirs: Vec<Vector3<f64>> = first
        .iter()
        .map(|c| {
            (focus - c.center())
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::z)
        })
        .collect();
    let sine = |i: usize, j: usize| dirs[i].cross(&dirs[j]).norm();
    let per_view = (2 * max_pairs).div_ceil(v_n).max(1);
    let mut chosen = vec![false; all.len()];
    let index = |i: usize, j: usize| {
        // Position of (i, j), i < j, in `all`.
        i * v_n - i * (i + 1) / 2 + (j - i - 1)
    };
    for i in 0..v_n {
        let mut partners: Vec<usize> = (0..v_n).filter(|&j| j != i).collect();
        partners.sort_by(|&a, &b| sine(i, b).total_cmp(&sine(i, a)).then(a.cmp(&b)));
        for &j in partners.iter().take(per_view) {
            chosen[index(i.min(j), i.max(j))] = true;
        }
    }
    let mut out: Vec<(usize, usize)> = all
        .iter()
        .zip(&chosen)
        .filter(|(_, &c)| c)
        .map(|(&p, _)| p)
        .collect();
    out.sort_by(|&(a, b), &(c, d)| sine(c, d).total_cmp(&sine(a, b)).then((a, b).cmp(&(c, d))));
    out
}

/// Why a point is missing (stored per point; 0 is a valid point).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Status {
    /// Triangulated.
    Valid = 0,
    /// Fewer than 2 confident, valid observations.
    TooFewViews = 1,
    /// Every hypothesis was degenerate (too little parallax, behind a camera, singular).
    Degenerate = 2,
    /// The refinement failed (non-finite or behind an inlier camera).
    RefineFailed = 3,
    /// No two views agree: every well-posed pair has a view off by more than the threshold.
    NoConsensus = 4,
}

impl Status {
    /// All statuses, in code order.
    pub const ALL: [Status; 5] = [
        Status::Valid,
        Status::TooFewViews,
        Status::Degenerate,
        Status::RefineFailed,
        Status::NoConsensus,
    ];

    /// A short name for summaries.
    pub fn name(&self) -> &'static str {
        match self {
            Status::Valid => "valid",
            Status::TooFewViews => "too_few_views",
            Status::Degenerate => "degenerate",
            Status::RefineFailed => "refine_failed",
            Status::NoConsensus => "no_consensus",
        }
    }
}

/// The input: cameras and 2D keypoints (V, T, 67, 3) as (x, y, conf) in each view's pixel space.
pub struct TriInput<'a> {
    /// The observation cameras (mapping world points to keypoint pixels).
    pub cameras: &'a CameraTable,
    /// Keypoints (V, T, 67, 3).
    pub keypoints: ArrayView4<'a, f32>,
}

impl TriInput<'_> {
    /// Checks that the cameras and keypoints agree in views and frames.
    pub fn validate(&self) -> Result<()> {
        let s = self.keypoints.shape();
        if s[0] != self.cameras.views
            || s[1] != self.cameras.frames
            || s[2] != NUM_KEYPOINTS
            || s[3] != 3
        {
            return Err(Error::usage(format!(
                "triangulation input: keypoints {:?} do not match {} views x {} frames x 67 x 3",
                s, self.cameras.views, self.cameras.frames
            )));
        }
        if s[0] > MAX_VIEWS {
            return Err(Error::usage(format!(
                "triangulation supports at most {MAX_VIEWS} views, the take has {}",
                s[0]
            )));
        }
        Ok(())
    }
}

/// Counts of what happened, for the summary.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct TriCounts {
    /// Points per status, in [`Status::ALL`] order.
    pub status: [u64; Status::ALL.len()],
    /// Observations rejected as invalid: non-finite coordinates, confidence outside [0, 1],
    /// or not undistortable (at or past 90 degrees off axis).
    pub bad_observations: u64,
    /// Observations with confidence above the threshold.
    pub confident_observations: u64,
    /// Confident observations that were inliers of a valid point.
    pub inlier_observations: u64,
}

/// Triangulation results.
#[derive(Clone, Debug)]
pub struct TriOutput {
    /// Points (T, 67, 3) in world coordinates, NaN where missing.
    pub points: Array3<f32>,
    /// Status per point (T, 67), see [`Status`]; 0 = valid.
    pub status: Array2<u8>,
    /// Inlier mask (T, 67, V).
    pub inliers: Array3<u8>,
    /// Inlier views per point (T, 67).
    pub num_views: Array2<u8>,
    /// Mean reprojection error over the inlier views, pixels (T, 67); NaN where missing.
    pub reproj_px: Array2<f32>,
    /// What happened.
    pub counts: TriCounts,
}

impl TriOutput {
    /// An output of the right shape with every point missing.
    pub fn empty(frames: usize, views: usize) -> Self {
        TriOutput {
            points: Array3::from_elem((frames, NUM_KEYPOINTS, 3), f32::NAN),
            status: Array2::from_elem((frames, NUM_KEYPOINTS), Status::TooFewViews as u8),
            inliers: Array3::zeros((frames, NUM_KEYPOINTS, views)),
            num_views: Array2::zeros((frames, NUM_KEYPOINTS)),
            reproj_px: Array2::from_elem((frames, NUM_KEYPOINTS), f32::NAN),
            counts: TriCounts::default(),
        }
    }

    /// Valid mask (T, 67) as 0/1.
    pub fn valid(&self) -> Array2<u8> {
        self.status.mapv(|s| (s == Status::Valid as u8) as u8)
    }

    /// The paper's triangulation coverage: the share of confident keypoint observations whose
    /// point was triangulated.
    pub fn coverage(&self) -> f64 {
        if self.counts.confident_observations == 0 {
            0.0
        } else {
            self.counts.inlier_observations as f64 / self.counts.confident_observations as f64
        }
    }

    /// The share of (frame, keypoint) slots with a valid point.
    pub fn point_coverage(&self) -> f64 {
        let n = self.status.len().max(1) as f64;
        self.counts.status[0] as f64 / n
    }

    /// Recomputes the status and observation counts from the arrays and the input.
    pub fn recount(&mut self, input: &TriInput, opts: &TriOptions) {
        let mut c = TriCounts {
            bad_observations: self.counts.bad_observations,
            ..Default::default()
        };
        let (v_n, t_n) = (input.cameras.views, input.cameras.frames);
        for t in 0..t_n {
            for k in 0..NUM_KEYPOINTS {
                let s = self.status[[t, k]] as usize;
                c.status[s.min(Status::ALL.len() - 1)] += 1;
                for v in 0..v_n {
                    let conf = input.keypoints[[v, t, k, 2]];
                    if (conf as f64) > opts.min_conf && conf <= 1.0 {
                        c.confident_observations += 1;
                        if s == 0 && self.inliers[[t, k, v]] != 0 {
                            c.inlier_observations += 1;
                        }
                    }
                }
            }
        }
        self.counts = c;
    }

    /// A multi-line summary: statuses, coverage, reprojection error.
    pub fn summary(&self) -> String {
        let errs: Vec<f32> = self
            .reproj_px
            .iter()
            .copied()
            .filter(|e| e.is_finite())
            .collect();
        let mean = errs.iter().map(|&e| e as f64).sum::<f64>() / errs.len().max(1) as f64;
        let mut s = format!(
            "triangulated {} of {} points ({:.1}%), coverage {:.1}% of confident observations, mean reprojection {:.2} px",
            self.counts.status[0],
            self.status.len(),
            100.0 * self.point_coverage(),
            100.0 * self.coverage(),
            mean
        );
        let reasons: Vec<String> = Status::ALL[1..]
            .iter()
            .filter(|st| self.counts.status[**st as usize] > 0)
            .map(|st| format!("{} {}", st.name(), self.counts.status[*st as usize]))
            .collect();
        if !reasons.is_empty() {
            s.push_str(&format!("\n  missing: {}", reasons.join(", ")));
        }
        if self.counts.bad_observations > 0 {
            s.push_str(&format!(
                "\n  rejected {} invalid observations (non-finite, confidence outside [0, 1], or not undistortable)",
                self.counts.bad_observations
            ));
        }
        s
    }
}
