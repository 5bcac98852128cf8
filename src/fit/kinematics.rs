//! Forward kinematics of one frame with analytic Jacobians (CPU, f64): the 73 model joints and
//! their derivatives with respect to the frame's unknowns and the betas.
//!
//! For a rotation update R_j <- R_j exp([d]x), a point p moved by joint j's subtree changes by
//! dp/dd = -[p - o_j]x G_j (o_j the joint's posed position, G_j its world rotation). Vertex
//! keypoints sum this over their skinning weights and add the pose blend shapes' derivative
//! through (R_j - I); betas enter linearly through the rest joints and the shape directions.

use super::layout::{joint_block, FRAME_DIM};
use crate::geometry::rotation::{exp_so3_slice, skew};
use crate::model::{
    SmplhModel, NUM_BETAS, NUM_JOINTS, NUM_MODEL_JOINTS, NUM_POSE_DIRS, PARENTS, VERTEX_KEYPOINTS,
};
use nalgebra::{Matrix3, SMatrix, Vector3};

/// A 3 x 16 derivative with respect to the betas.
pub type BetaJac = SMatrix<f64, 3, NUM_BETAS>;

/// The model data the fit needs for one vertex keypoint.
#[derive(Clone, Debug)]
pub struct VertexKeypoint {
    /// Template position.
    pub template: Vector3<f64>,
    /// Shape directions (3 x 16).
    pub shapedirs: BetaJac,
    /// Pose directions: 3 rows of 459.
    pub posedirs: [Vec<f64>; 3],
    /// Skinning weights (joint, weight).
    pub weights: Vec<(usize, f64)>,
    /// Joints (>= 1) whose pose directions move this vertex.
    pub pose_joints: Vec<usize>,
}

/// What the fit needs of the model.
#[derive(Clone, Debug)]
pub struct FitModel {
    /// Template rest joints.
    pub j_template: [Vector3<f64>; NUM_JOINTS],
    /// Their shape directions.
    pub j_shapedirs: [BetaJac; NUM_JOINTS],
    /// The 21 vertex keypoints.
    pub vertices: Vec<VertexKeypoint>,
    /// For each model joint (73), the joints whose rotation moves it, as a bit mask.
    pub depends: [u64; NUM_MODEL_JOINTS],
}

/// Bit mask of joint `j` and its ancestors.
pub fn ancestors(j: usize) -> u64 {
    let mut m = 0u64;
    let mut k = j as i32;
    while k >= 0 {
        m |= 1 << k;
        k = PARENTS[k as usize];
    }
    m
}

impl FitModel {
    /// Extracts the fit's view of `model`.
    pub fn new(model: &SmplhModel) -> Self {
        let j_template = std::array::from_fn(|j| Vector3::from_fn(|c, _| model.j_template[[j, c]]));
        let j_shapedirs =
            std::array::from_fn(|j| BetaJac::from_fn(|c, l| model.j_shapedirs[[j, c, l]]));
        let vertices: Vec<VertexKeypoint> = VERTEX_KEYPOINTS
            .iter()
            .map(|(_, v)| {
                let v = *v;
                let posedirs = [0, 1, 2].map(|c| model.posedirs.row(3 * v + c).to_vec());
                let pose_joints = (1..NUM_JOINTS)
                    .filter(|&j| {
                        (0..3).any(|c| posedirs[c][9 * (j - 1)..9 * j].iter().any(|&x| x != 0.0))
                    })
                    .collect();
                VertexKeypoint {
                    template: Vector3::from_fn(|c, _| model.v_template[[v, c]]),
                    shapedirs: BetaJac::from_fn(|c, l| model.shapedirs[[3 * v + c, l]]),
                    posedirs,
                    weights: model.weights.row(v).collect(),
                    pose_joints,
                }
            })
            .collect();
        let mut depends = [0u64; NUM_MODEL_JOINTS];
        for (j, d) in depends.iter_mut().enumerate().take(NUM_JOINTS) {
            *d = ancestors(j);
        }
        for (k, vk) in vertices.iter().enumerate() {
            let mut m = 0u64;
            for &(j, _) in &vk.weights {
                m |= ancestors(j);
            }
            for &j in &vk.pose_joints {
                m |= 1 << j;
            }
            depends[NUM_JOINTS + k] = m;
        }
        FitModel {
            j_template,
            j_shapedirs,
            vertices,
            depends,
        }
    }

    /// Rest joints for `betas`.
    pub fn rest_joints(&self, betas: &[f64; NUM_BETAS]) -> [Vector3<f64>; NUM_JOINTS] {
        let b = nalgebra::SVector::<f64, NUM_BETAS>::from_column_slice(betas);
        std::array::from_fn(|j| self.j_template[j] + self.j_shapedirs[j] * b)
    }
}

/// The kinematic state of one frame.
#[derive(Clone, Debug)]
pub struct FrameKin {
    /// Local rotations.
    pub local: [Matrix3<f64>; NUM_JOINTS],
    /// World rotations.
    pub g: [Matrix3<f64>; NUM_JOINTS],
    /// Posed joints without the translation.
    pub o: [Vector3<f64>; NUM_JOINTS],
    /// Rest joints.
    pub rest: [Vector3<f64>; NUM_JOINTS],
    /// d o_j / d betas.
    pub do_db: [BetaJac; NUM_JOINTS],
    /// Translation.
    pub trans: Vector3<f64>,
    /// World positions of the 73 model joints.
    pub x: [Vector3<f64>; NUM_MODEL_JOINTS],
    /// Per vertex keypoint: blended rest point p_v, sum of w_i G_i, and each weight joint's
    /// transformed point G_i (p_v - J_i) + o_i (without translation).
    pub vp: Vec<Vector3<f64>>,
    /// Per vertex keypoint: sum of w_i G_i.
    pub vm: Vec<Matrix3<f64>>,
    /// Per vertex keypoint and weight: the point as moved by that joint.
    pub vy: Vec<Vec<Vector3<f64>>>,
}

impl FrameKin {
    /// Forward kinematics of frame parameters `p` (translation, then 52 axis-angles).
    pub fn new(fm: &FitModel, p: &[f64], betas: &[f64; NUM_BETAS]) -> Self {
        debug_assert!(p.len() >= FRAME_DIM);
        let rest = fm.rest_joints(betas);
        let local: [Matrix3<f64>; NUM_JOINTS] =
            std::array::from_fn(|j| exp_so3_slice(&p[3 * joint_block(j)..3 * joint_block(j) + 3]));
        let mut g = [Matrix3::identity(); NUM_JOINTS];
        let mut o = [Vector3::zeros(); NUM_JOINTS];
        let mut do_db = [BetaJac::zeros(); NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            if j == 0 {
                g[0] = local[0];
                o[0] = rest[0];
                do_db[0] = fm.j_shapedirs[0];
            } else {
                let q = PARENTS[j] as usize;
                g[j] = g[q] * local[j];
                o[j] = o[q] + g[q] * (rest[j] - rest[q]);
                do_db[j] = do_db[q] + g[q] * (fm.j_shapedirs[j] - fm.j_shapedirs[q]);
            }
        }
        let trans = Vector3::new(p[0], p[1], p[2]);
        let mut x = [Vector3::zeros(); NUM_MODEL_JOINTS];
        for j in 0..NUM_JOINTS {
            x[j] = o[j] + trans;
        }
        // Pose feature.
        let mut feat = vec![0.0; NUM_POSE_DIRS];
        for j in 1..NUM_JOINTS {
            for a in 0..3 {
                for b in 0..3 {
                    feat[9 * (j - 1) + 3 * a + b] =
                        local[j][(a, b)] - if a == b { 1.0 } else { 0.0 };
                }
            }
        }
        let bv = nalgebra::SVector::<f64, NUM_BETAS>::from_column_slice(betas);
        let mut vp = Vec::with_capacity(fm.vertices.len());
        let mut vm = Vec::with_capacity(fm.vertices.len());
        let mut vy = Vec::with_capacity(fm.vertices.len());
        for (k, vk) in fm.vertices.iter().enumerate() {
            let mut pv = vk.template + vk.shapedirs * bv;
            for c in 0..3 {
                pv[c] += vk.posedirs[c]
                    .iter()
                    .zip(&feat)
                    .map(|(a, b)| a * b)
                    .sum::<f64>();
            }
            let mut m = Matrix3::zeros();
            let mut pos = Vector3::zeros();
            let ys: Vec<Vector3<f64>> = vk
                .weights
                .iter()
                .map(|&(i, w)| {
                    let y = g[i] * (pv - rest[i]) + o[i];
                    m += g[i] * w;
                    pos += y * w;
                    y
                })
                .collect();
            x[NUM_JOINTS + k] = pos + trans;
            vp.push(pv);
            vm.push(m);
            vy.push(ys);
        }
        FrameKin {
            local,
            g,
            o,
            rest,
            do_db,
            trans,
            x,
            vp,
            vm,
            vy,
        }
    }

    /// d x_m / d (block b) for model joint m: 3 x 3 (identity for the translation block).
    pub fn jac_block(&self, fm: &FitModel, m: usize, b: usize) -> Matrix3<f64> {
        if b == 0 {
            return Matrix3::identity();
        }
        let j = b - 1;
        if fm.depends[m] & (1 << j) == 0 {
            return Matrix3::zeros();
        }
        if m < NUM_JOINTS {
            return -skew(&(self.o[m] - self.o[j])) * self.g[j];
        }
        let k = m - NUM_JOINTS;
        let vk = &fm.vertices[k];
        let mut out = Matrix3::zeros();
        let aj = 1u64 << j;
        for (&(i, w), y) in vk.weights.iter().zip(&self.vy[k]) {
            if fm.depends[i] & aj != 0 {
                out -= skew(&(y - self.o[j])) * self.g[j] * w;
            }
        }
        if j >= 1 && vk.pose_joints.contains(&j) {
            // d p_v / d d_c = P_v,j . vec(R_j [e_c]x), then through the blended rotation.
            let r = &self.local[j];
            let mut q = Matrix3::zeros();
            for c in 0..3 {
                let mut e = Vector3::zeros();
                e[c] = 1.0;
                let dr = r * skew(&e);
                for row in 0..3 {
                    let pd = &vk.posedirs[row][9 * (j - 1)..9 * j];
                    q[(row, c)] = (0..9).map(|i| pd[i] * dr[(i / 3, i % 3)]).sum();
                }
            }
            out += self.vm[k] * q;
        }
        out
    }

    /// d x_m / d betas (3 x 16).
    pub fn jac_betas(&self, fm: &FitModel, m: usize) -> BetaJac {
        if m < NUM_JOINTS {
            return self.do_db[m];
        }
        let k = m - NUM_JOINTS;
        let vk = &fm.vertices[k];
        let mut out = BetaJac::zeros();
        for &(i, w) in &vk.weights {
            out += (self.g[i] * (vk.shapedirs - fm.j_shapedirs[i]) + self.do_db[i]) * w;
        }
        out
    }
}
