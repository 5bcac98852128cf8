//! Initialisation from the triangulated points: per frame, the rigid transform that best maps the
//! model's rest torso (hips and shoulders) onto the triangulated torso (weighted Procrustes)
//! gives the root orientation and translation; pose and shape start at zero. Frames without
//! enough torso points take the nearest frame that has them.

use super::kinematics::FrameKin;
use super::layout::FRAME_DIM;
use super::problem::{FitProblem, FitState};
use super::system::point_position;
use crate::error::{Error, Result};
use crate::geometry::rotation::log_so3;
use crate::model::{kp, NUM_BETAS};
use nalgebra::{Matrix3, Vector3};
use ndarray::Array2;

/// Torso keypoints used for the rigid alignment.
const TORSO: [usize; 6] = [
    kp::R_HIP,
    kp::L_HIP,
    kp::R_SHOULDER,
    kp::L_SHOULDER,
    kp::MID_HIP,
    kp::NECK,
];

/// Weighted Kabsch: the rotation R and translation c minimising sum w |R a + c - b|^2.
pub fn procrustes(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    if a.len() < 3 {
        return None;
    }
    let ca = a.iter().sum::<Vector3<f64>>() / a.len() as f64;
    let cb = b.iter().sum::<Vector3<f64>>() / b.len() as f64;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (p - ca) * (q - cb).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    if svd.singular_values[1] < 1e-9 {
        return None;
    }
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    Some((r, cb - r * ca))
}

/// The initial state of the fit.
pub fn initial_state(p: &FitProblem) -> Result<FitState> {
    let tri = p
        .tri
        .as_ref()
        .ok_or_else(|| Error::usage("fit: initialisation needs triangulated points"))?;
    let zero = vec![0.0; FRAME_DIM];
    let betas = [0.0; NUM_BETAS];
    let kin = FrameKin::new(&p.model, &zero, &betas);
    let rest: Vec<Vector3<f64>> = TORSO.iter().map(|&k| point_position(p, &kin, k)).collect();
    let pelvis = kin.o[0];
    let mut found: Vec<Option<(Matrix3<f64>, Vector3<f64>)>> = Vec::with_capacity(p.frames);
    for t in 0..p.frames {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for (i, &k) in TORSO.iter().enumerate() {
            let x = Vector3::new(tri[[t, k, 0]], tri[[t, k, 1]], tri[[t, k, 2]]);
            if x.iter().all(|v| v.is_finite()) {
                a.push(rest[i]);
                b.push(x);
            }
        }
        found.push(procrustes(&a, &b));
    }
    if found.iter().all(|f| f.is_none()) {
        return Err(Error::Numerical(
            "fit: no frame has 3 or more triangulated torso keypoints (hips, shoulders) to start from".into(),
        ));
    }
    let mut frames = Array2::zeros((p.frames, FRAME_DIM));
    for t in 0..p.frames {
        let (r, c) = nearest(&found, t);
        // x = R (p - J0) + J0 + trans must equal R p + c.
        let trans = c + r * pelvis - pelvis;
        let w = log_so3(&r);
        for i in 0..3 {
            frames[[t, i]] = trans[i];
            frames[[t, 3 + i]] = w[i];
        }
    }
    Ok(FitState { frames, betas })
}

fn nearest(
    found: &[Option<(Matrix3<f64>, Vector3<f64>)>],
    t: usize,
) -> (Matrix3<f64>, Vector3<f64>) {
    for d in 0..found.len() {
        for s in [t.checked_sub(d), t.checked_add(d)] {
            if let Some(Some(f)) = s.and_then(|i| found.get(i)) {
                return *f;
            }
        }
    }
    unreachable!("some frame has a transform")
}
