//! The fitting problem of a take: cameras, weighted observations, triangulated points, head track,
//! the model's fit view, and the parameter state.

use super::kinematics::FitModel;
use super::layout::{joint_block, BETA_DIM, FRAME_DIM};
use super::options::FitOptions;
use super::pattern::Pattern;
use super::points::{self, NUM_POINTS};
use crate::error::{Error, Result};
use crate::geometry::camera::CameraTable;
use crate::geometry::rotation::{exp_so3_slice, log_so3};
use crate::model::{is_hand_keypoint, Motion, SmplhModel, NUM_BETAS, NUM_JOINTS, NUM_KEYPOINTS};
use crate::triangulate::TriOutput;
use nalgebra::Vector3;
use ndarray::{Array2, Array3, Array4, ArrayView4};

/// What a take gives the fit.
pub struct FitData<'a> {
    /// Observation cameras per view and frame.
    pub cameras: &'a CameraTable,
    /// 2D keypoints (V, T, 67, 3): x, y, confidence.
    pub keypoints: ArrayView4<'a, f32>,
    /// Triangulated points (and their inlier views), if any.
    pub tri: Option<&'a TriOutput>,
    /// The wearer's head per frame, if known.
    pub head: Option<&'a [Option<[f64; 3]>]>,
    /// Frames per second.
    pub fps: f64,
}

/// A Gaussian prior on the pose: mean and the Cholesky factor L of the precision (P = L^T L), over
/// the first `dim` values of body pose then hand pose (63 or 153).
#[derive(Clone, Debug)]
pub struct PosePrior {
    /// Mean.
    pub mean: Vec<f64>,
    /// Upper-triangular factor, row-major dim x dim.
    pub factor: Vec<f64>,
    /// 63 or 153.
    pub dim: usize,
}

/// The problem, ready for a backend.
#[derive(Clone)]
pub struct FitProblem {
    /// Frames.
    pub frames: usize,
    /// Views.
    pub views: usize,
    /// Observation cameras.
    pub cameras: CameraTable,
    /// (V, T, 67, 3): x, y, weight (confidence squared, 0 when unused).
    pub obs: Array4<f32>,
    /// Per view, its image long side over 1920 (pixel scales multiply by it).
    pub view_scale: Vec<f64>,
    /// Triangulated points (T, 67, 3), NaN where missing.
    pub tri: Option<Array3<f64>>,
    /// Head per frame (T, 3), NaN where missing.
    pub head: Option<Array2<f64>>,
    /// Frames per second.
    pub fps: f64,
    /// Fit points as combinations of model joints.
    pub combos: Vec<Vec<(usize, f64)>>,
    /// The joint each fit point hangs from ([`points::attach_joints`]).
    pub attach: [usize; NUM_POINTS],
    /// Each fit point's offset in its joint's frame (metres; zero unless calibrated or preset),
    /// constant within one engine run ([`super::calibrate`] updates it between runs).
    pub offsets: Vec<Vector3<f64>>,
    /// The offsets' prior means (the preset offsets, or zero).
    pub offset_prior: Vec<Vector3<f64>>,
    /// The noise scales and levels an engine run starts with (laid out as
    /// [`super::noise::len`] says; empty: all 1). A stage that estimates them replaces them; the
    /// calibration's re-runs of the last stage hold the first run's ([`super::calibrate`]).
    pub noise_start: Vec<f64>,
    /// The model's fit view.
    pub model: FitModel,
    /// The id of the model it came from ([`SmplhModel::id`]).
    pub model_id: u64,
    /// The sparsity of a frame's normal equations (from the model, the points and the prior).
    pub pattern: std::sync::Arc<Pattern>,
    /// Settings.
    pub opts: FitOptions,
    /// Optional Gaussian pose prior.
    pub prior: Option<PosePrior>,
}

/// Observation `k` of view `v` at frame `t` if the fit may use it: finite, with a confidence in
/// [min, 1] (the body's or the hands' minimum).
fn usable(
    data: &FitData,
    opts: &FitOptions,
    v: usize,
    t: usize,
    k: usize,
) -> Option<(f32, f32, f32)> {
    let q = |c: usize| data.keypoints[[v, t, k, c]];
    let (x, y, c) = (q(0), q(1), q(2));
    let min = if is_hand_keypoint(k) {
        opts.min_conf_hand
    } else {
        opts.min_conf_body
    };
    (c.is_finite() && (c as f64) >= min && c <= 1.0 && x.is_finite() && y.is_finite())
        .then_some((x, y, c))
}

/// The pixel distance of observation `k` of view `v` at frame `t` from its triangulated point
/// projected into the view (`None`: no valid point, or it does not project).
fn tri_distance(data: &FitData, tr: &TriOutput, v: usize, t: usize, k: usize) -> Option<f64> {
    if tr.status[[t, k]] != 0 {
        return None;
    }
    let p = Vector3::from_fn(|c, _| tr.points[[t, k, c]] as f64);
    let uv = data.cameras.get(v, t).project(&p)?;
    let q = |c: usize| data.keypoints[[v, t, k, c]] as f64;
    Some((uv - nalgebra::Vector2::new(q(0), q(1))).norm())
}

/// A view whose usable observations lie a median of more than this many 2D sigmas
/// (`sigma_2d_px`) from their triangulated points is off as a whole (its calibration, its
/// clock): the triangulation's rejections there are mostly the person, seen off, and only those
/// beyond `tri_outlier_spread` times that median are dropped. Elsewhere every rejection is. On
/// synthetic takes with the default noise the medians are 0.8-1.5 sigmas (4 to 31 views), on the
/// real captures 1.8-9 (Pose2Sim's rig).
const OFF_VIEW_SIGMAS: f64 = 2.0;

/// Per view, how far beyond its triangulated point an observation the triangulation rejected
/// must lie to be dropped (`mask_tri_outliers`): 0 (every rejected one) where the view is not
/// off as a whole ([`OFF_VIEW_SIGMAS`]), else `tri_outlier_spread` times the median distance of
/// the view's usable observations from their valid points. Empty (nothing dropped) without the
/// mask or a triangulation. `view_scale`: each view's long side over 1920.
fn outlier_distances(data: &FitData, opts: &FitOptions, view_scale: &[f64]) -> Vec<f64> {
    let Some(tr) = data.tri.filter(|_| opts.mask_tri_outliers) else {
        return vec![];
    };
    let (v_n, t_n) = (data.keypoints.shape()[0], data.keypoints.shape()[1]);
    (0..v_n)
        .map(|v| {
            let mut d: Vec<f64> = (0..t_n)
                .flat_map(|t| (0..NUM_KEYPOINTS).map(move |k| (t, k)))
                .filter(|&(t, k)| usable(data, opts, v, t, k).is_some())
                .filter_map(|(t, k)| tri_distance(data, tr, v, t, k))
                .collect();
            if d.is_empty() {
                return 0.0;
            }
            let mid = d.len() / 2;
            d.select_nth_unstable_by(mid, f64::total_cmp);
            if d[mid] <= OFF_VIEW_SIGMAS * opts.sigma_2d_px * view_scale[v] {
                return 0.0;
            }
            opts.tri_outlier_spread * d[mid]
        })
        .collect()
}

impl FitProblem {
    /// Builds the problem from a take's data.
    pub fn new(
        model: &SmplhModel,
        data: &FitData,
        opts: &FitOptions,
        prior: Option<PosePrior>,
    ) -> Result<Self> {
        opts.validate()?;
        let (v_n, t_n) = (data.cameras.views, data.cameras.frames);
        let s = data.keypoints.shape();
        if s != [v_n, t_n, NUM_KEYPOINTS, 3] {
            return Err(Error::usage(format!(
                "fit input: keypoints {s:?} do not match {v_n} views x {t_n} frames"
            )));
        }
        if t_n == 0 {
            return Err(Error::usage("fit input: the take has no frames"));
        }
        if !(data.fps > 0.0 && data.fps.is_finite()) {
            return Err(Error::usage(format!(
                "fit input: fps must be positive, got {}",
                data.fps
            )));
        }
        let view_scale: Vec<f64> = (0..v_n)
            .map(|v| data.cameras.get(v, 0).intrinsics.long_side() as f64 / 1920.0)
            .collect();
        let outlier_px = outlier_distances(data, opts, &view_scale);
        let mut obs = Array4::<f32>::zeros((v_n, t_n, NUM_KEYPOINTS, 3));
        for v in 0..v_n {
            for t in 0..t_n {
                for k in 0..NUM_KEYPOINTS {
                    let Some((x, y, c)) = usable(data, opts, v, t, k) else {
                        continue;
                    };
                    let masked = data.tri.is_some_and(|tr| {
                        tr.status[[t, k]] == 0
                            && tr.inliers[[t, k, v]] == 0
                            && outlier_px.get(v).is_some_and(|&far| {
                                tri_distance(data, tr, v, t, k).is_none_or(|d| d > far)
                            })
                    });
                    if !masked {
                        obs[[v, t, k, 0]] = x;
                        obs[[v, t, k, 1]] = y;
                        obs[[v, t, k, 2]] = c * c;
                    }
                }
            }
        }
        let tri = data.tri.map(|tr| tr.points.mapv(|x| x as f64));
        let head = match data.head {
            Some(h) if h.len() != t_n => {
                return Err(Error::usage(format!(
                    "fit input: head track has {} frames, the take {t_n}",
                    h.len()
                )))
            }
            Some(h) => Some(Array2::from_shape_fn((t_n, 3), |(t, c)| {
                h[t].map_or(f64::NAN, |p| p[c])
            })),
            None => None,
        };
        if let Some(p) = &prior {
            if !(p.dim == 63 || p.dim == 153)
                || p.mean.len() != p.dim
                || p.factor.len() != p.dim * p.dim
            {
                return Err(Error::usage(
                    "pose prior: expected dimension 63 or 153 with a matching factor",
                ));
            }
        }
        let fit_model = FitModel::new(model);
        // The calibration's hip offsets replace the hip adjustment (no double correction).
        let combos = points::combinations(opts.hip_adjust && !opts.calibrates(t_n));
        let attach = points::attach_joints(&fit_model);
        let pattern = std::sync::Arc::new(Pattern::new(
            &fit_model,
            &combos,
            prior.as_ref().map_or(0, |p| p.dim),
        ));
        let mut problem = FitProblem {
            frames: t_n,
            views: v_n,
            cameras: data.cameras.clone(),
            obs,
            view_scale,
            tri,
            head,
            fps: data.fps,
            combos,
            attach,
            offsets: vec![Vector3::zeros(); NUM_POINTS],
            offset_prior: vec![Vector3::zeros(); NUM_POINTS],
            noise_start: Vec::new(),
            model: fit_model,
            model_id: model.id,
            pattern,
            opts: opts.clone(),
            prior,
        };
        if let Some(o) = &opts.preset_offsets {
            problem.preset_offsets(o)?;
        }
        Ok(problem)
    }

    /// The noise scales and levels an engine run starts with: [`Self::noise_start`], or all 1.
    pub fn start_noise(&self) -> Vec<f64> {
        if self.noise_start.len() == super::noise::len(self.views) {
            self.noise_start.clone()
        } else {
            super::noise::ones(self.views)
        }
    }

    /// Presets the keypoint offsets (67 rows, metres, each in its joint's frame): the fit starts
    /// from them and, when it calibrates, draws them toward them instead of toward zero.
    pub fn preset_offsets(&mut self, offsets: &[[f64; 3]]) -> Result<()> {
        if offsets.len() != NUM_KEYPOINTS {
            return Err(Error::usage(format!(
                "keypoint offsets: expected {NUM_KEYPOINTS} rows, got {}",
                offsets.len()
            )));
        }
        for (k, o) in offsets.iter().enumerate() {
            self.offsets[k] = Vector3::from(*o);
            self.offset_prior[k] = Vector3::from(*o);
        }
        Ok(())
    }

    /// Whether the keypoint calibration runs on this take ([`FitOptions::calibrates`]).
    pub fn calibrates(&self) -> bool {
        self.opts.calibrates(self.frames)
    }

    /// Whether the keypoint calibration runs on this take as one joint solve
    /// (`calibration_solve` `joint`, [`super::joint`]) rather than the alternation.
    pub fn calibrates_jointly(&self) -> bool {
        self.calibrates() && self.opts.calibration_solve == super::options::CalibrationSolve::Joint
    }

    /// Whether the points are hip-adjusted (the option, unless the calibration replaces it).
    pub fn hip_adjusted(&self) -> bool {
        self.opts.hip_adjust && !self.calibrates()
    }

    /// Per-frame smoothness sigmas scaled to the take's frame rate: (rotation, translation).
    pub fn smooth_sigmas(&self) -> (f64, f64) {
        let f = 30.0 / self.fps;
        (
            self.opts.sigma_smooth_rot * f,
            self.opts.sigma_smooth_trans * f,
        )
    }
}

/// The unknowns: per frame (translation, 52 axis-angles), and the betas.
#[derive(Clone, Debug, PartialEq)]
pub struct FitState {
    /// (T, 159).
    pub frames: Array2<f64>,
    /// Shape.
    pub betas: [f64; NUM_BETAS],
}

impl FitState {
    /// The state of a motion (its first betas row).
    pub fn from_motion(m: &Motion) -> Self {
        let t_n = m.frames();
        let mut frames = Array2::zeros((t_n, FRAME_DIM));
        for t in 0..t_n {
            let p = m.full_pose(t);
            let tr = m.trans_at(t);
            for c in 0..3 {
                frames[[t, c]] = tr[c];
            }
            for (i, v) in p.iter().enumerate() {
                frames[[t, 3 + i]] = *v;
            }
        }
        FitState {
            frames,
            betas: m.betas_at(0),
        }
    }

    /// The motion of this state.
    pub fn to_motion(&self) -> Motion {
        let t_n = self.frames.nrows();
        let mut m = Motion::zeros(t_n);
        for t in 0..t_n {
            let row = self.frames.row(t);
            m.set_full_pose(t, &row.as_slice().expect("contiguous")[3..]);
            for c in 0..3 {
                m.trans[[t, c]] = row[c];
            }
        }
        for (l, b) in self.betas.iter().enumerate() {
            m.betas[[0, l]] = *b;
        }
        m
    }

    /// This state moved by `step` (per frame 159, then 16 betas): translations add, rotations
    /// compose on the right, R <- R exp([d]x).
    pub fn apply(&self, step: &[f64]) -> FitState {
        let t_n = self.frames.nrows();
        let mut out = self.clone();
        for t in 0..t_n {
            let d = &step[t * FRAME_DIM..(t + 1) * FRAME_DIM];
            for (o, dc) in out.frames.row_mut(t).iter_mut().zip(&d[..3]) {
                *o += dc;
            }
            for j in 0..NUM_JOINTS {
                let b = 3 * joint_block(j);
                let w = [
                    self.frames[[t, b]],
                    self.frames[[t, b + 1]],
                    self.frames[[t, b + 2]],
                ];
                let r = exp_so3_slice(&w) * exp_so3_slice(&d[b..b + 3]);
                let nw = log_so3(&r);
                for c in 0..3 {
                    out.frames[[t, b + c]] = nw[c];
                }
            }
        }
        let off = t_n * FRAME_DIM;
        for l in 0..BETA_DIM {
            out.betas[l] += step[off + l];
        }
        out
    }

    /// Frame t's parameters.
    pub fn frame(&self, t: usize) -> &[f64] {
        self.frames
            .row(t)
            .to_slice()
            .expect("rows of a standard-layout array are contiguous")
    }
}

impl PosePrior {
    /// Loads a prior npz: `mean` (n,) and `precision` (n, n), n = 63 (body) or 153 (body and
    /// hands), the precision symmetric positive definite.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let mut npz = crate::io::npz::NpzIn::open(path)?;
        let mean = npz.float("mean", &[None])?;
        let n = mean.len();
        if n != 63 && n != 153 {
            return Err(Error::invalid(
                &file,
                "mean",
                format!("shape (63,) or (153,), found ({n},)"),
            ));
        }
        let p = npz.float("precision", &[Some(n), Some(n)])?;
        let pm = nalgebra::DMatrix::from_fn(n, n, |r, c| 0.5 * (p[[r, c]] + p[[c, r]]));
        let chol = pm.cholesky().ok_or_else(|| {
            Error::invalid(&file, "precision", "a symmetric positive definite matrix")
        })?;
        // P = L L^T, so the residual factor is L^T (upper triangular).
        let lt = chol.l().transpose();
        let factor = (0..n * n).map(|i| lt[(i / n, i % n)]).collect();
        Ok(PosePrior {
            mean: mean.iter().copied().collect(),
            factor,
            dim: n,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth;

    /// The observations of the triangulation's points (the truth) in the 4 views of a 2-frame
    /// synthetic take (4K), each `off` px from them (a view seen off as a whole, or as the noise
    /// of detections), and view 0's observations of keypoint 5 at frame 0 moved `near` px
    /// further and of keypoint 6 `far` px, both rejected by the triangulation; whether the fit
    /// problem keeps those two with `opts`.
    fn rejected_kept(opts: &FitOptions, off: f64, near: f64, far: f64) -> (bool, bool) {
        let model = synth::test_model();
        let (take, cams, table) = synth::test_take(2);
        assert_eq!(cams[0].intrinsics.long_side(), 3840);
        let mut kp = Array4::<f32>::zeros((4, 2, NUM_KEYPOINTS, 3));
        let mut tri = TriOutput::empty(2, 4);
        for t in 0..2 {
            for k in 0..NUM_KEYPOINTS {
                let x = Vector3::from_fn(|c, _| take.keypoints3d[[t, k, c]]);
                tri.status[[t, k]] = 0;
                for c in 0..3 {
                    tri.points[[t, k, c]] = x[c] as f32;
                }
                for (v, cam) in cams.iter().enumerate() {
                    tri.inliers[[t, k, v]] = 1;
                    let uv = cam.project(&x).unwrap();
                    let a = (k * 7 + v * 3 + t) as f64;
                    let shift =
                        |k2: usize, d: f64| if (t, v) == (0, 0) && k == k2 { d } else { 0.0 };
                    kp[[v, t, k, 0]] =
                        (uv.x + off * a.cos() + shift(5, near) + shift(6, far)) as f32;
                    kp[[v, t, k, 1]] = (uv.y + off * a.sin()) as f32;
                    kp[[v, t, k, 2]] = 0.9;
                }
            }
        }
        tri.inliers[[0, 5, 0]] = 0;
        tri.inliers[[0, 6, 0]] = 0;
        let data = FitData {
            cameras: &table,
            keypoints: kp.view(),
            tri: Some(&tri),
            head: None,
            fps: 30.0,
        };
        let p = FitProblem::new(model, &data, opts, None).unwrap();
        (p.obs[[0, 0, 5, 2]] > 0.0, p.obs[[0, 0, 6, 2]] > 0.0)
    }

    /// In a view off as a whole (a median of 12 px from the triangulation at 4K, over two 2D
    /// sigmas of 4 px there), a rejected observation is dropped beyond `tri_outlier_spread` times
    /// that median (144 px at the default 12) and kept within it; in a view whose detections sit
    /// on the triangulation as noise does (4 px), at 0, every rejected one is dropped, and
    /// without the mask none.
    #[test]
    fn rejected_observations_are_dropped_beyond_the_views_spread() {
        let o = FitOptions::default();
        assert_eq!(o.tri_outlier_spread, 12.0);
        assert_eq!(rejected_kept(&o, 12.0, 100.0, 300.0), (true, false));
        assert_eq!(rejected_kept(&o, 12.0, 200.0, 300.0), (false, false));
        assert_eq!(rejected_kept(&o, 4.0, 30.0, 300.0), (false, false));
        let all = FitOptions {
            tri_outlier_spread: 0.0,
            ..FitOptions::default()
        };
        assert_eq!(rejected_kept(&all, 12.0, 100.0, 300.0), (false, false));
        let none = FitOptions {
            mask_tri_outliers: false,
            ..FitOptions::default()
        };
        assert_eq!(rejected_kept(&none, 4.0, 30.0, 300.0), (true, true));
        let bad = FitOptions {
            tri_outlier_spread: -1.0,
            ..FitOptions::default()
        };
        assert!(bad.validate().is_err());
    }
}
