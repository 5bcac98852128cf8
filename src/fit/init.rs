//! Initialisation from the triangulated points. Per frame: the rigid transform that best maps the
//! model's rest torso (hips and shoulders) onto the triangulated torso (Procrustes) gives the root
//! orientation and translation; a frame with fewer than 3 torso points adds the head's (nose,
//! eyes, ears: an upper-body capture at a desk sees no hips, and COCO-style layouts have no neck
//! or mid-hip), and frames without 3 points of either take the nearest frame that has them; then,
//! down the kinematic tree, each limb and finger joint gets the smallest rotation that turns its
//! rest bone towards the triangulated child point (swing only, no twist), clamped to the
//! joint limits. Shape starts at zero.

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

/// Head keypoints added to a frame's alignment when it has fewer than 3 torso points.
const HEAD: [usize; 5] = [kp::NOSE, kp::L_EYE, kp::R_EYE, kp::L_EAR, kp::R_EAR];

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
    // The rest positions of the alignment's points, once; per frame the triangulated ones.
    let rest = |set: &[usize]| -> Vec<(usize, Vector3<f64>)> {
        set.iter()
            .map(|&k| (k, point_position(p, &kin, k)))
            .collect()
    };
    let (torso, head) = (rest(&TORSO), rest(&HEAD));
    let pelvis = kin.o[0];
    let mut found: Vec<Option<(Matrix3<f64>, Vector3<f64>)>> = Vec::with_capacity(p.frames);
    for t in 0..p.frames {
        let seen = |set: &[(usize, Vector3<f64>)]| {
            set.iter()
                .filter_map(|&(k, r)| {
                    let x = Vector3::new(tri[[t, k, 0]], tri[[t, k, 1]], tri[[t, k, 2]]);
                    x.iter().all(|v| v.is_finite()).then_some((r, x))
                })
                .collect::<Vec<_>>()
        };
        let mut pairs = seen(&torso);
        if pairs.len() < 3 {
            pairs.extend(seen(&head));
        }
        let (a, b): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
        found.push(procrustes(&a, &b));
    }
    if found.iter().all(|f| f.is_none()) {
        return Err(Error::Numerical(
            "fit: no frame has 3 or more triangulated torso or head keypoints (hips, shoulders, nose, eyes, ears) to start from".into(),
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
        let pose = swing_pose(&kin, tri, t, &r, &trans);
        for (i, v) in pose.iter().enumerate() {
            frames[[t, 6 + i]] = *v;
        }
    }
    Ok(FitState { frames, betas })
}

/// Joints posed by swing towards a target model joint (73-joint index) in the initialisation.
fn swing_targets() -> Vec<(usize, usize)> {
    use crate::model::joint::*;
    let mut v = vec![
        (LEFT_HIP, LEFT_KNEE),
        (RIGHT_HIP, RIGHT_KNEE),
        (LEFT_KNEE, LEFT_ANKLE),
        (RIGHT_KNEE, RIGHT_ANKLE),
        (LEFT_ANKLE, 57),
        (RIGHT_ANKLE, 60),
        (NECK, 52),
        (LEFT_SHOULDER, LEFT_ELBOW),
        (RIGHT_SHOULDER, RIGHT_ELBOW),
        (LEFT_ELBOW, LEFT_WRIST),
        (RIGHT_ELBOW, RIGHT_WRIST),
        (LEFT_WRIST, LEFT_HAND_FIRST + 3),
        (RIGHT_WRIST, RIGHT_HAND_FIRST + 3),
    ];
    // Fingers (index, middle, pinky, ring, thumb) and their tip vertex keypoints.
    for (first, tips) in [(LEFT_HAND_FIRST, 63), (RIGHT_HAND_FIRST, 68)] {
        for (f, tip) in [(0, 1), (1, 2), (2, 4), (3, 3), (4, 0)] {
            let b = first + 3 * f;
            v.extend([(b, b + 1), (b + 1, b + 2), (b + 2, tips + tip)]);
        }
    }
    v
}

/// The smallest rotation taking unit vector `a` to unit vector `b`.
fn rotation_between(a: &Vector3<f64>, b: &Vector3<f64>) -> Matrix3<f64> {
    let axis = a.cross(b);
    let s = axis.norm();
    let c = a.dot(b);
    if s < 1e-12 {
        return if c > 0.0 {
            Matrix3::identity()
        } else {
            // Half turn about any axis perpendicular to a.
            let p = if a.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let n = a.cross(&p).normalize();
            crate::geometry::rotation::exp_so3(&(n * std::f64::consts::PI))
        };
    }
    crate::geometry::rotation::exp_so3(&(axis / s * s.atan2(c)))
}

/// Body and hand pose (153 values) of frame `t` by swinging bones towards the triangulated points.
fn swing_pose(
    rest_kin: &FrameKin,
    tri: &ndarray::Array3<f64>,
    t: usize,
    root: &Matrix3<f64>,
    trans: &Vector3<f64>,
) -> Vec<f64> {
    use crate::model::{NUM_JOINTS, OPENPOSE_MAP, PARENTS};
    let target_point = |m: usize| -> Option<Vector3<f64>> {
        let k = OPENPOSE_MAP.iter().position(|&x| x == m)?;
        let x = Vector3::new(tri[[t, k, 0]], tri[[t, k, 1]], tri[[t, k, 2]]);
        x.iter().all(|v| v.is_finite()).then_some(x)
    };
    let rest = &rest_kin.rest;
    let rest_of = |m: usize| rest_kin.x[m];
    let targets = swing_targets();
    let mut g = [Matrix3::identity(); NUM_JOINTS];
    let mut o = [Vector3::zeros(); NUM_JOINTS];
    let mut pose = vec![0.0; 153];
    for j in 0..NUM_JOINTS {
        let mut local = Matrix3::identity();
        if j == 0 {
            g[0] = *root;
            o[0] = rest[0] + trans;
            continue;
        }
        let q = PARENTS[j] as usize;
        o[j] = o[q] + g[q] * (rest[j] - rest[q]);
        if let Some(&(_, m)) = targets.iter().find(|(jj, _)| *jj == j) {
            if let Some(x) = target_point(m) {
                let bone = rest_of(m) - rest[j];
                let d = x - o[j];
                if bone.norm() > 1e-6 && d.norm() > 1e-6 {
                    local =
                        rotation_between(&bone.normalize(), &(g[q].transpose() * d).normalize());
                }
            }
        }
        let w = log_so3(&local);
        pose[3 * (j - 1)..3 * j].copy_from_slice(w.as_slice());
        let mut clamped = pose[3 * (j - 1)..3 * j].to_vec();
        // Clamp this joint's components to its limits (the limits index the 153-vector).
        for (c, v) in clamped.iter_mut().enumerate() {
            if let Some((lo, hi)) = crate::model::limits::range_of(3 * (j - 1) + c) {
                *v = v.clamp(lo, hi);
            }
        }
        pose[3 * (j - 1)..3 * j].copy_from_slice(&clamped);
        local = crate::geometry::rotation::exp_so3_slice(&clamped);
        g[j] = g[q] * local;
    }
    pose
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::options::FitOptions;
    use crate::fit::problem::FitData;
    use crate::model::NUM_KEYPOINTS;
    use crate::synth;
    use crate::triangulate::TriOutput;
    use ndarray::Array4;

    /// A frame whose triangulation has the shoulders but no hips, neck or mid-hip (an upper-body
    /// capture) starts from the shoulders and the head: its shoulders and nose land near the
    /// triangulated points; without the head there would be no start at all.
    #[test]
    fn starts_from_the_shoulders_and_head_without_hips() {
        let model = synth::test_model();
        let (take, cams, table) = synth::test_take(2);
        let mut kp = Array4::<f32>::zeros((4, 2, NUM_KEYPOINTS, 3));
        let mut tri = TriOutput::empty(2, 4);
        let kept = [
            kp::R_SHOULDER,
            kp::L_SHOULDER,
            kp::NOSE,
            kp::L_EYE,
            kp::R_EYE,
            kp::L_EAR,
            kp::R_EAR,
        ];
        for t in 0..2 {
            for &k in &kept {
                let x = Vector3::from_fn(|c, _| take.keypoints3d[[t, k, c]]);
                tri.status[[t, k]] = 0;
                for c in 0..3 {
                    tri.points[[t, k, c]] = x[c] as f32;
                }
                for (v, cam) in cams.iter().enumerate() {
                    let uv = cam.project(&x).unwrap();
                    kp[[v, t, k, 0]] = uv.x as f32;
                    kp[[v, t, k, 1]] = uv.y as f32;
                    kp[[v, t, k, 2]] = 0.9;
                }
            }
        }
        let data = FitData {
            cameras: &table,
            keypoints: kp.view(),
            tri: Some(&tri),
            head: None,
            fps: 30.0,
        };
        let p = FitProblem::new(model, &data, &FitOptions::default(), None).unwrap();
        let s = initial_state(&p).expect("a start from the shoulders and the head");
        for t in 0..2 {
            let frame: Vec<f64> = s.frames.row(t).to_vec();
            let kin = FrameKin::new(&p.model, &frame, &s.betas);
            for k in [kp::R_SHOULDER, kp::L_SHOULDER, kp::NOSE] {
                let want = Vector3::from_fn(|c, _| take.keypoints3d[[t, k, c]]);
                let d = (point_position(&p, &kin, k) - want).norm();
                assert!(d < 0.1, "frame {t} keypoint {k}: {d} m off");
            }
        }
        // Without the head's points only the two shoulders remain: no frame can start.
        let mut shoulders = tri.clone();
        for t in 0..2 {
            for &k in &kept[2..] {
                shoulders.status[[t, k]] = 1;
                for c in 0..3 {
                    shoulders.points[[t, k, c]] = f32::NAN;
                }
            }
        }
        let data = FitData {
            tri: Some(&shoulders),
            ..data
        };
        let p = FitProblem::new(model, &data, &FitOptions::default(), None).unwrap();
        let e = initial_state(&p)
            .expect_err("no start from two points")
            .to_string();
        assert!(e.contains("torso or head"), "{e}");
    }
}
