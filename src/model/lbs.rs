//! Linear blend skinning exactly as smplx's `lbs()` (spec/smplh.md 1.5), in f64: the CPU
//! reference that the GPU kernels are tested against.
//!
//! Per frame: Rodrigues of the 52 joint rotations, the pose feature (R - I) of joints 1..51, the
//! kinematic chain, the skinning transforms; per vertex: shape and pose blend shapes, then the
//! weighted transform. The pose blend shapes of a batch of frames are one blocked matrix product.

use super::{
    Motion, SmplhModel, NUM_BETAS, NUM_JOINTS, NUM_MODEL_JOINTS, NUM_POSE_DIRS, PARENTS,
    VERTEX_KEYPOINTS,
};
use crate::geometry::rotation::exp_so3_slice;
use nalgebra::{Matrix3, Vector3};
use ndarray::{linalg::general_mat_mul, s, Array2, Array3, ArrayViewMut2};
use rayon::prelude::*;

/// The kinematic state of one frame.
#[derive(Clone, Debug)]
pub struct FramePose {
    /// Local rotation of each joint.
    pub local: [Matrix3<f64>; NUM_JOINTS],
    /// World rotation of each joint (before the frame's translation).
    pub global_r: [Matrix3<f64>; NUM_JOINTS],
    /// Posed joint positions (before the frame's translation).
    pub global_t: [Vector3<f64>; NUM_JOINTS],
    /// Rest joints this pose was built on.
    pub rest: [[f64; 3]; NUM_JOINTS],
}

impl FramePose {
    /// Forward kinematics of a full 156-value axis-angle pose on rest joints `rest`.
    pub fn new(rest: &[[f64; 3]; NUM_JOINTS], pose: &[f64]) -> Self {
        let local: [Matrix3<f64>; NUM_JOINTS] =
            std::array::from_fn(|j| exp_so3_slice(&pose[3 * j..3 * j + 3]));
        let mut global_r = [Matrix3::identity(); NUM_JOINTS];
        let mut global_t = [Vector3::zeros(); NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            let jr = Vector3::from(rest[j]);
            if j == 0 {
                global_r[0] = local[0];
                global_t[0] = jr;
            } else {
                let p = PARENTS[j] as usize;
                let rel = jr - Vector3::from(rest[p]);
                global_r[j] = global_r[p] * local[j];
                global_t[j] = global_r[p] * rel + global_t[p];
            }
        }
        FramePose {
            local,
            global_r,
            global_t,
            rest: *rest,
        }
    }

    /// The pose feature: row-major (R_j - I) for j = 1..51.
    pub fn pose_feature(&self) -> [f64; NUM_POSE_DIRS] {
        let mut f = [0.0; NUM_POSE_DIRS];
        for j in 1..NUM_JOINTS {
            let r = &self.local[j];
            for a in 0..3 {
                for b in 0..3 {
                    let id = if a == b { 1.0 } else { 0.0 };
                    f[9 * (j - 1) + 3 * a + b] = r[(a, b)] - id;
                }
            }
        }
        f
    }

    /// Skinning transform of joint j as a row-major 3x4 [R | t - R J_rest].
    pub fn skinning_transform(&self, j: usize) -> [f64; 12] {
        let r = &self.global_r[j];
        let t = self.global_t[j] - r * Vector3::from(self.rest[j]);
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t.x,
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t.y,
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t.z,
        ]
    }
}

/// Skinned output of a motion, in f64.
#[derive(Clone, Debug)]
pub struct SkinnedF64 {
    /// Vertices (T, V, 3), or an empty (0, V, 3) array when not requested.
    pub vertices: Array3<f64>,
    /// The 73 model joints (T, 73, 3): 52 skeleton joints, then the 21 vertex keypoints.
    pub joints: Array3<f64>,
}

/// Frames per matrix product: bounds the temporary (frames x V*3) blend buffer.
pub const CHUNK_FRAMES: usize = 128;

/// Adds to the points `points` (T, K, 3) of `motion` the offsets `offsets` (keypoint, joint,
/// offset in that joint's frame): each turned by the joint's world rotation in every frame.
pub fn add_joint_offsets(
    model: &SmplhModel,
    motion: &Motion,
    points: &mut Array3<f64>,
    offsets: &[(usize, usize, [f64; 3])],
) {
    if offsets.iter().all(|o| o.2 == [0.0; 3]) {
        return;
    }
    for t in 0..motion.frames().min(points.shape()[0]) {
        let pose = FramePose::new(
            &model.rest_joints(&motion.betas_at(t)),
            &motion.full_pose(t),
        );
        for &(k, j, o) in offsets {
            let d = pose.global_r[j] * Vector3::from(o);
            for c in 0..3 {
                points[[t, k, c]] += d[c];
            }
        }
    }
}

/// Skins `motion`; vertices are computed only when `with_vertices` is set (the joints, including
/// the vertex keypoints, always are).
pub fn skin(model: &SmplhModel, motion: &Motion, with_vertices: bool) -> SkinnedF64 {
    let nv = model.num_vertices();
    let mut vertices = Array3::zeros((if with_vertices { motion.frames() } else { 0 }, nv, 3));
    let joints = skin_chunked(model, motion, with_vertices, |range, chunk| {
        vertices
            .slice_mut(s![range, .., ..])
            .into_shape_with_order((chunk.nrows(), nv * 3))
            .expect("contiguous")
            .assign(&chunk);
    });
    SkinnedF64 { vertices, joints }
}

/// Skins `motion` in chunks of [`CHUNK_FRAMES`], handing each chunk's vertices ((frames, V*3),
/// when `with_vertices`) to `sink` with its frame range; returns the joints (T, 73, 3).
pub fn skin_chunked(
    model: &SmplhModel,
    motion: &Motion,
    with_vertices: bool,
    mut sink: impl FnMut(std::ops::Range<usize>, ndarray::ArrayView2<f64>),
) -> Array3<f64> {
    let t = motion.frames();
    let nv = model.num_vertices();
    let mut joints = Array3::zeros((t, NUM_MODEL_JOINTS, 3));
    let mut buf = Array2::zeros((
        if with_vertices {
            CHUNK_FRAMES.min(t)
        } else {
            0
        },
        nv * 3,
    ));
    let mut start = 0;
    while start < t {
        let end = (start + CHUNK_FRAMES).min(t);
        let js = joints.slice_mut(s![start..end, .., ..]);
        if with_vertices {
            let mut view = buf.slice_mut(s![0..end - start, ..]);
            skin_chunk(model, motion, start..end, Some(view.view_mut()), js);
            sink(start..end, view.view());
        } else {
            skin_chunk(model, motion, start..end, None, js);
        }
        start = end;
    }
    joints
}

/// Skins frames `range` into `verts` ((frames, V*3), optional) and `joints` ((frames, 73, 3)).
pub fn skin_chunk(
    model: &SmplhModel,
    motion: &Motion,
    range: std::ops::Range<usize>,
    verts: Option<ArrayViewMut2<f64>>,
    mut joints: ndarray::ArrayViewMut3<f64>,
) {
    let n = range.len();
    let poses: Vec<FramePose> = range
        .clone()
        .into_par_iter()
        .map(|t| {
            FramePose::new(
                &model.rest_joints(&motion.betas_at(t)),
                &motion.full_pose(t),
            )
        })
        .collect();
    let mut feat = Array2::zeros((n, NUM_POSE_DIRS));
    let mut betas = Array2::zeros((n, NUM_BETAS));
    for (i, (p, t)) in poses.iter().zip(range.clone()).enumerate() {
        feat.row_mut(i)
            .assign(&ndarray::ArrayView1::from(&p.pose_feature()));
        betas
            .row_mut(i)
            .assign(&ndarray::ArrayView1::from(&motion.betas_at(t)));
    }
    let xf: Vec<[[f64; 12]; NUM_JOINTS]> = poses
        .iter()
        .map(|p| std::array::from_fn(|j| p.skinning_transform(j)))
        .collect();

    let skin_vertex = |a: &[[f64; 12]; NUM_JOINTS], v: usize, p: [f64; 3], tr: [f64; 3]| {
        let mut m = [0.0; 12];
        for (j, w) in model.weights.row(v) {
            for (mk, ak) in m.iter_mut().zip(&a[j]) {
                *mk += w * ak;
            }
        }
        [
            m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3] + tr[0],
            m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7] + tr[1],
            m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11] + tr[2],
        ]
    };

    // Skeleton joints.
    for (i, (p, t)) in poses.iter().zip(range.clone()).enumerate() {
        let tr = motion.trans_at(t);
        for j in 0..NUM_JOINTS {
            for k in 0..3 {
                joints[[i, j, k]] = p.global_t[j][k] + tr[k];
            }
        }
    }

    match verts {
        Some(mut out) => {
            // Blend shapes of all frames at once: out = feat * P^T + betas * S^T, then skin.
            general_mat_mul(1.0, &feat, &model.posedirs.t(), 0.0, &mut out);
            general_mat_mul(1.0, &betas, &model.shapedirs.t(), 1.0, &mut out);
            out.outer_iter_mut()
                .into_par_iter()
                .zip(range.clone().into_par_iter())
                .enumerate()
                .for_each(|(i, (mut row, t))| {
                    let tr = motion.trans_at(t);
                    let row = row.as_slice_mut().expect("contiguous");
                    for v in 0..model.num_vertices() {
                        let p = [
                            row[3 * v] + model.v_template[[v, 0]],
                            row[3 * v + 1] + model.v_template[[v, 1]],
                            row[3 * v + 2] + model.v_template[[v, 2]],
                        ];
                        let x = skin_vertex(&xf[i], v, p, tr);
                        row[3 * v..3 * v + 3].copy_from_slice(&x);
                    }
                });
            for i in 0..n {
                for (k, (_, vid)) in VERTEX_KEYPOINTS.iter().enumerate() {
                    for c in 0..3 {
                        joints[[i, NUM_JOINTS + k, c]] = out[[i, 3 * vid + c]];
                    }
                }
            }
        }
        None => {
            for (i, (p, t)) in poses.iter().zip(range).enumerate() {
                let tr = motion.trans_at(t);
                let f = p.pose_feature();
                let b = motion.betas_at(t);
                for (k, (_, vid)) in VERTEX_KEYPOINTS.iter().enumerate() {
                    let x = skin_vertex(&xf[i], *vid, blended_vertex(model, *vid, &f, &b), tr);
                    for c in 0..3 {
                        joints[[i, NUM_JOINTS + k, c]] = x[c];
                    }
                }
            }
        }
    }
}

/// Shape- and pose-blended rest position of vertex `v`.
pub fn blended_vertex(
    model: &SmplhModel,
    v: usize,
    feat: &[f64; NUM_POSE_DIRS],
    betas: &[f64; NUM_BETAS],
) -> [f64; 3] {
    let mut p = model.shaped_vertex(v, betas);
    for (c, pc) in p.iter_mut().enumerate() {
        let row = model.posedirs.row(3 * v + c);
        *pc += row.iter().zip(feat.iter()).map(|(a, b)| a * b).sum::<f64>();
    }
    p
}

/// The 67 OpenPose keypoints (T, 67, 3) from the 73 model joints (T, 73, 3).
pub fn openpose_keypoints(joints: &Array3<f64>) -> Array3<f64> {
    let t = joints.shape()[0];
    let mut out = Array3::zeros((t, super::NUM_KEYPOINTS, 3));
    for i in 0..t {
        for (k, &m) in super::OPENPOSE_MAP.iter().enumerate() {
            for c in 0..3 {
                out[[i, k, c]] = joints[[i, m, c]];
            }
        }
    }
    out
}
