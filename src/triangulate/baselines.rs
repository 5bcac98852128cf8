//! Reference methods for comparison (README numbers): plain weighted DLT over all confident views,
//! and the released Ego-Exo4D-HM code's method (spec/method.md, stage 2): nonlinear least squares
//! on squared pixel error started at the world origin, and for the wrists and hands the exhaustive
//! view subset with the lowest cost kept if 0.5 sum r^2 < 1000 px^2 (at a 1920 px long side).

use super::cpu::{dlt, prepare, Obs, Prepared};
use super::{RansacScope, TriInput, TriOptions};
use crate::model::NUM_KEYPOINTS;
use nalgebra::{Matrix2x3, Matrix3, Vector2, Vector3};
use ndarray::{Array3, ArrayView3};
use rayon::prelude::*;

/// Usable observations of (t, k).
fn observations<'a>(input: &'a TriInput, t: usize, k: usize, opts: &TriOptions) -> Vec<Obs<'a>> {
    (0..input.cameras.views)
        .filter_map(|v| {
            let o = input.keypoints.slice(ndarray::s![v, t, k, ..]);
            match prepare(v, input.cameras.get(v, t), [o[0], o[1], o[2]], opts) {
                Prepared::Ok(ob) => Some(ob),
                _ => None,
            }
        })
        .collect()
}

fn per_point(
    input: &TriInput,
    f: impl Fn(usize, usize) -> Option<Vector3<f64>> + Sync,
) -> Array3<f32> {
    let t_n = input.cameras.frames;
    let rows: Vec<Vec<Option<Vector3<f64>>>> = (0..t_n)
        .into_par_iter()
        .map(|t| (0..NUM_KEYPOINTS).map(|k| f(t, k)).collect())
        .collect();
    let mut out = Array3::from_elem((t_n, NUM_KEYPOINTS, 3), f32::NAN);
    for (t, row) in rows.iter().enumerate() {
        for (k, x) in row.iter().enumerate() {
            if let Some(x) = x {
                for c in 0..3 {
                    out[[t, k, c]] = x[c] as f32;
                }
            }
        }
    }
    out
}

/// Plain confidence-weighted DLT over all confident views, no RANSAC, no refinement.
pub fn dlt_all(input: &TriInput, opts: &TriOptions) -> Array3<f32> {
    per_point(input, |t, k| {
        let obs = observations(input, t, k, opts);
        (obs.len() >= 2).then(|| dlt(obs.iter())).flatten()
    })
}

/// Pinhole residuals in normalised coordinates scaled by the focal length (the released code works
/// on undistorted pinhole images), without a behind-camera test, as its plain formula has none.
fn residual(o: &Obs, x: &Vector3<f64>) -> (Vector2<f64>, Matrix2x3<f64>) {
    let p = o.cam.pose.r * x + o.cam.pose.t;
    let f = o.cam.intrinsics.fx;
    let z = if p.z.abs() < 1e-9 { 1e-9 } else { p.z };
    let r = Vector2::new(f * (p.x / z - o.n.x), f * (p.y / z - o.n.y));
    let j = Matrix2x3::new(
        f / z,
        0.0,
        -f * p.x / (z * z),
        0.0,
        f / z,
        -f * p.y / (z * z),
    ) * o.cam.pose.r;
    (r, j)
}

/// Levenberg-Marquardt from the world origin on the squared pixel error; returns (point, 0.5 sum r^2).
fn lm_from_origin(obs: &[&Obs]) -> Option<(Vector3<f64>, f64)> {
    let cost = |x: &Vector3<f64>| {
        obs.iter()
            .map(|o| residual(o, x).0.norm_squared())
            .sum::<f64>()
            * 0.5
    };
    let mut x = Vector3::zeros();
    let mut c = cost(&x);
    let mut lambda = 1e-3;
    for _ in 0..100 {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for o in obs {
            let (r, j) = residual(o, &x);
            h += j.transpose() * j;
            g += j.transpose() * r;
        }
        let mut improved = false;
        for _ in 0..10 {
            let hd = h + Matrix3::from_diagonal(&h.diagonal()) * lambda;
            let Some(inv) = hd.try_inverse() else { break };
            let xn = x - inv * g;
            let cn = cost(&xn);
            if cn < c {
                let done = (c - cn) < 1e-10 * c.max(1e-12);
                x = xn;
                c = cn;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if done {
                    return Some((x, c));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    x.iter().all(|v| v.is_finite()).then_some((x, c))
}

/// The released code's triangulation (spec/method.md, stage 2).
pub fn released(input: &TriInput, opts: &TriOptions) -> Array3<f32> {
    per_point(input, |t, k| {
        let obs = observations(input, t, k, opts);
        if obs.len() < 2 {
            return None;
        }
        let all: Vec<&Obs> = obs.iter().collect();
        if !RansacScope::HandsAndWrists.applies(k) {
            return lm_from_origin(&all).map(|r| r.0);
        }
        let n = obs.len();
        let mut best: Option<(Vector3<f64>, f64)> = None;
        for mask in 1u32..(1 << n) {
            if mask.count_ones() < 2 {
                continue;
            }
            let sub: Vec<&Obs> = obs
                .iter()
                .enumerate()
                .filter(|(i, _)| mask & (1 << i) != 0)
                .map(|(_, o)| o)
                .collect();
            if let Some((x, c)) = lm_from_origin(&sub) {
                if best.is_none_or(|b| c < b.1) {
                    best = Some((x, c));
                }
            }
        }
        let scale = obs[0].cam.intrinsics.long_side() as f64 / 1920.0;
        match best {
            Some((x, c)) if c < 1000.0 * scale * scale => Some(x),
            _ => lm_from_origin(&all).map(|r| r.0),
        }
    })
}

/// Median and 95th percentile of the 3D error in mm over points where both are finite, and their
/// count; `gt` is (T, 67, 3) with NaN where unknown.
pub fn error_stats(points: &ArrayView3<f32>, gt: &ArrayView3<f64>) -> (f64, f64, usize) {
    let mut e: Vec<f64> = Vec::new();
    for (p, g) in points.outer_iter().zip(gt.outer_iter()) {
        for (pk, gk) in p.outer_iter().zip(g.outer_iter()) {
            if pk.iter().all(|v| v.is_finite()) && gk.iter().all(|v| v.is_finite()) {
                let d = (0..3)
                    .map(|c| (pk[c] as f64 - gk[c]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                e.push(1000.0 * d);
            }
        }
    }
    if e.is_empty() {
        return (f64::NAN, f64::NAN, 0);
    }
    e.sort_by(f64::total_cmp);
    let q = |p: f64| e[((e.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.95), e.len())
}
