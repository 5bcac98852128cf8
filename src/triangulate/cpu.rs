//! The CPU reference of triangulation, in f64, parallel over frames.

use super::{Status, TriInput, TriOptions, TriOutput, MAX_VIEWS};
use crate::geometry::camera::{Camera, MIN_DEPTH};
use crate::model::NUM_KEYPOINTS;
use crate::progress::Progress;
use nalgebra::{Matrix3, Vector2, Vector3};
use rayon::prelude::*;

/// One usable observation of a point in a view.
#[derive(Clone, Copy, Debug)]
pub struct Obs<'a> {
    /// The view's index.
    pub view: usize,
    /// The observation camera.
    pub cam: &'a Camera,
    /// Pixel coordinates.
    pub uv: Vector2<f64>,
    /// Undistorted normalised coordinates (x/z, y/z).
    pub n: Vector2<f64>,
    /// Weight on squared residuals: confidence squared.
    pub w: f64,
    /// Squared inlier threshold, pixels^2.
    pub thr2: f64,
    /// The camera's centre in world coordinates (for the parallax test).
    pub center: Vector3<f64>,
}

/// What an observation slot holds.
pub enum Prepared<'a> {
    /// Below the confidence threshold: not used.
    Unused,
    /// Confident but invalid (non-finite, confidence out of range, not undistortable).
    Bad,
    /// Usable.
    Ok(Obs<'a>),
}

/// Classifies and undistorts one observation.
pub fn prepare<'a>(view: usize, cam: &'a Camera, xyc: [f32; 3], opts: &TriOptions) -> Prepared<'a> {
    let conf = xyc[2] as f64;
    if conf.is_nan() || !(0.0..=1.0).contains(&conf) {
        return Prepared::Bad;
    }
    if conf <= opts.min_conf {
        return Prepared::Unused;
    }
    let uv = Vector2::new(xyc[0] as f64, xyc[1] as f64);
    if !(uv.x.is_finite() && uv.y.is_finite()) {
        return Prepared::Bad;
    }
    match cam.intrinsics.undistort_point(&uv) {
        Some(n) => {
            let thr = opts.threshold_for(cam.intrinsics.long_side());
            Prepared::Ok(Obs {
                view,
                cam,
                uv,
                n,
                w: conf * conf,
                thr2: thr * thr,
                center: cam.center(),
            })
        }
        None => Prepared::Bad,
    }
}

/// Weighted linear triangulation (inhomogeneous DLT) in normalised coordinates; None if singular.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(det > ..)` also rejects NaN
pub fn dlt<'a>(obs: impl Iterator<Item = &'a Obs<'a>>) -> Option<Vector3<f64>> {
    let mut m = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for o in obs {
        let r = &o.cam.pose.r;
        let t = &o.cam.pose.t;
        let r0 = Vector3::new(r[(0, 0)], r[(0, 1)], r[(0, 2)]);
        let r1 = Vector3::new(r[(1, 0)], r[(1, 1)], r[(1, 2)]);
        let r2 = Vector3::new(r[(2, 0)], r[(2, 1)], r[(2, 2)]);
        for (row, rhs) in [
            (r2 * o.n.x - r0, t.x - o.n.x * t.z),
            (r2 * o.n.y - r1, t.y - o.n.y * t.z),
        ] {
            m += row * row.transpose() * o.w;
            b += row * (rhs * o.w);
        }
    }
    let tr = m.trace() / 3.0;
    let det = m.determinant();
    if !(det > 1e-9 * tr * tr * tr) {
        return None;
    }
    let x = m.try_inverse()? * b;
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Whether `x` is in front of every camera of `obs` and seen from two of them under at least
/// `min_cos` parallax (cosine of the smallest allowed angle).
fn well_posed(x: &Vector3<f64>, obs: &[Obs], mask: u64, min_cos: f64) -> bool {
    // The directions on the stack for the usual few views (no 64-entry array to clear per call).
    const FEW: usize = 8;
    let mut few = [Vector3::zeros(); FEW];
    let mut many = Vec::new();
    let n = mask.count_ones() as usize;
    let dirs: &mut [Vector3<f64>] = if n <= FEW {
        &mut few[..n]
    } else {
        many.resize(n, Vector3::zeros());
        &mut many
    };
    for (d, o) in dirs.iter_mut().zip(subset(obs, mask)) {
        if o.cam.to_camera(x).z <= MIN_DEPTH {
            return false;
        }
        *d = (x - o.center).normalize();
    }
    for i in 0..n {
        for j in i + 1..n {
            if dirs[i].dot(&dirs[j]) < min_cos {
                return true;
            }
        }
    }
    false
}

/// Inlier bit mask (over indices into `obs`), truncated squared cost and per-observation squared
/// errors (infinite behind the camera) of point `x`.
fn score(x: &Vector3<f64>, obs: &[Obs]) -> (u64, f64, [f64; MAX_VIEWS]) {
    let mut errs = [f64::INFINITY; MAX_VIEWS];
    let (mask, cost) = score_into(x, obs, &mut errs);
    (mask, cost, errs)
}

/// [`score`] without the per-observation errors (RANSAC's hypotheses), writing them to `errs`
/// when given room (errors stay infinite behind the camera).
fn score_into(x: &Vector3<f64>, obs: &[Obs], errs: &mut [f64]) -> (u64, f64) {
    let mut mask = 0u64;
    let mut cost = 0.0;
    for (i, o) in obs.iter().enumerate() {
        match o.cam.project(x) {
            Some(uv) => {
                let e2 = (uv - o.uv).norm_squared();
                if e2 < o.thr2 {
                    mask |= 1 << i;
                }
                cost += e2.min(o.thr2);
                if let Some(e) = errs.get_mut(i) {
                    *e = e2;
                }
            }
            None => cost += o.thr2,
        }
    }
    (mask, cost)
}

fn subset<'a>(obs: &'a [Obs<'a>], mask: u64) -> impl Iterator<Item = &'a Obs<'a>> {
    obs.iter()
        .enumerate()
        .filter(move |(i, _)| mask & (1 << i) != 0)
        .map(|(_, o)| o)
}

/// Gauss-Newton on the pixel reprojection error of the observations in `mask`.
fn refine(mut x: Vector3<f64>, obs: &[Obs], mask: u64, opts: &TriOptions) -> Option<Vector3<f64>> {
    for _ in 0..opts.refine_iters {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for o in subset(obs, mask) {
            let (uv, j) = o.cam.project_with_jacobian(&x)?;
            let r = uv - o.uv;
            let mut w = o.w;
            if let Some(hub) = opts.huber_px {
                let hub = hub * o.cam.intrinsics.long_side() as f64 / 3840.0;
                let e = r.norm();
                if e > hub {
                    w *= hub / e;
                }
            }
            h += j.transpose() * j * w;
            g += j.transpose() * r * w;
        }
        let damp = 1e-9 * h.trace() + 1e-12;
        let step = (h + Matrix3::identity() * damp).try_inverse()? * g;
        x -= step;
        if step.norm() < 1e-5 {
            break;
        }
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The result for one point.
#[derive(Clone, Copy, Debug)]
pub struct PointResult {
    /// Status.
    pub status: Status,
    /// World position.
    pub x: Vector3<f64>,
    /// Inlier views, as a bit mask over view indices.
    pub views: u64,
    /// Mean reprojection error over the inliers, pixels.
    pub err: f64,
}

impl PointResult {
    fn missing(status: Status) -> Self {
        PointResult {
            status,
            x: Vector3::repeat(f64::NAN),
            views: 0,
            err: f64::NAN,
        }
    }
}

/// Triangulates one point from its usable observations (at most [`MAX_VIEWS`], in view order),
/// drawing RANSAC hypotheses from the view pairs `pairs` ([`super::ransac_pairs`]).
pub fn point(
    obs: &[Obs],
    ransac: bool,
    pairs: &[(usize, usize)],
    opts: &TriOptions,
) -> PointResult {
    let n = obs.len();
    if n < 2 {
        return PointResult::missing(Status::TooFewViews);
    }
    let min_cos = opts.min_parallax_deg.to_radians().cos();
    let all = if n >= 64 { u64::MAX } else { (1u64 << n) - 1 };
    let mask = if ransac {
        // The observation index of each view (usize::MAX where the view has none).
        let mut slot = [usize::MAX; MAX_VIEWS];
        for (i, o) in obs.iter().enumerate() {
            slot[o.view] = i;
        }
        let mut best: Option<(u64, f64)> = None;
        for &(vi, vj) in pairs {
            let (i, j) = (slot[vi], slot[vj]);
            if i == usize::MAX || j == usize::MAX {
                continue;
            }
            {
                let pair = [obs[i], obs[j]];
                let Some(x) = dlt(pair.iter()) else { continue };
                if !well_posed(&x, &pair, 0b11, min_cos) {
                    continue;
                }
                let (m, c) = score_into(&x, obs, &mut []);
                let better = match best {
                    None => true,
                    Some((bm, bc)) => {
                        m.count_ones() > bm.count_ones()
                            || (m.count_ones() == bm.count_ones() && c < bc)
                    }
                };
                if better {
                    best = Some((m, c));
                    if m == all {
                        break;
                    }
                }
            }
        }
        match best {
            Some((m, _)) if m.count_ones() >= 2 => m,
            Some(_) => return PointResult::missing(Status::NoConsensus),
            None => return PointResult::missing(Status::Degenerate),
        }
    } else {
        all
    };
    let Some(x0) = dlt(subset(obs, mask)).filter(|x| well_posed(x, obs, mask, min_cos)) else {
        return PointResult::missing(Status::Degenerate);
    };
    let Some(mut x) = refine(x0, obs, mask, opts) else {
        return PointResult::missing(Status::RefineFailed);
    };
    let mut mask = mask;
    let (m2, _, mut errs) = score(&x, obs);
    if ransac && m2 != mask && m2.count_ones() >= 2 {
        if let Some(x2) = refine(x, obs, m2, opts) {
            x = x2;
            mask = m2;
            errs = score(&x, obs).2;
        }
    }
    let mut err = 0.0;
    let mut views = 0u64;
    for (i, o) in obs.iter().enumerate() {
        if mask & (1 << i) == 0 {
            continue;
        }
        if !errs[i].is_finite() {
            return PointResult::missing(Status::RefineFailed);
        }
        err += errs[i].sqrt();
        views |= 1 << o.view;
    }
    PointResult {
        status: Status::Valid,
        x,
        views,
        err: err / mask.count_ones() as f64,
    }
}

/// Runs the reference over a whole take.
pub fn run(input: &TriInput, opts: &TriOptions, progress: &Progress) -> TriOutput {
    let cams = input.cameras;
    let (v_n, t_n) = (cams.views, cams.frames);
    let mut out = TriOutput::empty(t_n, v_n);
    let pairs = super::ransac_pairs(cams, opts.max_pairs);
    let rows: Vec<(Vec<PointResult>, u64)> = (0..t_n)
        .into_par_iter()
        .map(|t| {
            let mut bad = 0u64;
            let mut res = Vec::with_capacity(NUM_KEYPOINTS);
            let mut obs: Vec<Obs> = Vec::with_capacity(v_n);
            for k in 0..NUM_KEYPOINTS {
                obs.clear();
                for v in 0..v_n {
                    let o = input.keypoints.slice(ndarray::s![v, t, k, ..]);
                    match prepare(v, cams.get(v, t), [o[0], o[1], o[2]], opts) {
                        Prepared::Ok(ob) => obs.push(ob),
                        Prepared::Bad => bad += 1,
                        Prepared::Unused => {}
                    }
                }
                res.push(point(&obs, opts.ransac.applies(k), &pairs, opts));
            }
            if t % 64 == 63 {
                progress.inc(64);
            }
            (res, bad)
        })
        .collect();
    for (t, (res, bad)) in rows.into_iter().enumerate() {
        out.counts.bad_observations += bad;
        for (k, r) in res.into_iter().enumerate() {
            out.status[[t, k]] = r.status as u8;
            if r.status == Status::Valid {
                for c in 0..3 {
                    out.points[[t, k, c]] = r.x[c] as f32;
                }
                out.reproj_px[[t, k]] = r.err as f32;
                out.num_views[[t, k]] = r.views.count_ones() as u8;
                for v in 0..v_n {
                    out.inliers[[t, k, v]] = ((r.views >> v) & 1) as u8;
                }
            }
        }
    }
    out.recount(input, opts);
    out
}
