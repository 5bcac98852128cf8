//! The normal equations of the whole take (CPU reference, f64).
//!
//! Per frame: H_tt in the sparse block layout of [`Pattern`] (3 x 3 blocks of the pairs of blocks
//! that share a fit point, the diagonal, and the pose prior's pairs), the border H_tb (159 x 16)
//! coupling it to the betas, and the gradient g_t; per pair of neighbouring frames: the smoothness
//! coupling H_t,t+1, which is block-diagonal (53 blocks of 3 x 3); per take: H_bb and g_b. Only the
//! unknowns of the active stage are assembled. Each fit point's Jacobian blocks are computed once
//! per linearisation and reused for every product. The exact solve is in [`super::solve`].

use super::kinematics::FrameKin;
use super::layout::{joint_block, Active, BETA_DIM, BLOCKS, FRAME_DIM};
use super::options::{geman_mcclure, Terms};
use super::pattern::Pattern;
use super::points::{HEAD, NUM_POINTS};
use super::problem::{FitProblem, FitState};
use crate::geometry::rotation::{exp_so3_slice, log_so3, right_jacobian_inv, skew};
use crate::model::limits;
use crate::model::{is_hand_keypoint, NUM_JOINTS, NUM_KEYPOINTS};
use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, Vector3};
use rayon::prelude::*;
use std::sync::Arc;

type BetaJac = SMatrix<f64, 3, BETA_DIM>;

/// One frame's blocks.
#[derive(Clone, Debug)]
pub struct FrameBlocks {
    /// H_tt: pair p of the pattern at `9 p`, row-major 3 x 3 (rows of block bi, columns of bj).
    pub h: Vec<f64>,
    /// H_tb, row-major 159 x 16 (zero unless the betas are active).
    pub hb: Vec<f64>,
    /// g_t (zero at inactive unknowns).
    pub g: Vec<f64>,
    /// This frame's share of the cost.
    pub cost: f64,
}

impl FrameBlocks {
    /// Zero blocks for `pattern`.
    fn zeros(pattern: &Pattern) -> Self {
        FrameBlocks {
            h: vec![0.0; 9 * pattern.num_pairs()],
            hb: vec![0.0; FRAME_DIM * BETA_DIM],
            g: vec![0.0; FRAME_DIM],
            cost: 0.0,
        }
    }

    /// Zeroes the blocks, keeping their storage.
    fn clear(&mut self) {
        self.h.fill(0.0);
        self.hb.fill(0.0);
        self.g.fill(0.0);
        self.cost = 0.0;
    }
}

/// A frame's blocks as they are assembled, with its shares of H_bb and g_b.
struct Assembly<'a> {
    pattern: &'a Pattern,
    fb: FrameBlocks,
    hbb: SMatrix<f64, BETA_DIM, BETA_DIM>,
    gb: nalgebra::SVector<f64, BETA_DIM>,
}

impl Assembly<'_> {
    /// Adds `m` to the block of rows `bi`, columns `bj` (a stored pair in either order).
    fn add_block(&mut self, bi: usize, bj: usize, m: &Matrix3<f64>) {
        let p = self
            .pattern
            .pair(bi, bj)
            .expect("block pair in the pattern");
        let dst = &mut self.fb.h[9 * p..9 * p + 9];
        for r in 0..3 {
            for c in 0..3 {
                // Stored with the smaller block as rows.
                let v = if bi <= bj { m[(r, c)] } else { m[(c, r)] };
                dst[3 * r + c] += v;
            }
        }
    }

    fn add_grad(&mut self, bi: usize, v: &Vector3<f64>) {
        for r in 0..3 {
            self.fb.g[3 * bi + r] += v[r];
        }
    }
}

/// The assembled normal equations of a take.
#[derive(Clone, Debug)]
pub struct System {
    /// Per-frame blocks.
    pub frames: Vec<FrameBlocks>,
    /// Smoothness coupling of frames t and t+1: 53 blocks of 3 x 3 (row: frame t).
    pub off: Vec<[Matrix3<f64>; BLOCKS]>,
    /// H_bb.
    pub hbb: DMatrix<f64>,
    /// g_b.
    pub gb: DVector<f64>,
    /// Total cost at the linearisation point.
    pub cost: f64,
    /// What is active.
    pub active: Active,
    /// The layout of the frame blocks.
    pub pattern: Arc<Pattern>,
}

impl System {
    /// Entry (i, j) of H_tt (zero outside the pattern).
    pub fn h(&self, t: usize, i: usize, j: usize) -> f64 {
        let (bi, bj) = (i / 3, j / 3);
        match self.pattern.pair(bi, bj) {
            None => 0.0,
            Some(p) => {
                let (r, c) = if bi <= bj {
                    (i % 3, j % 3)
                } else {
                    (j % 3, i % 3)
                };
                self.frames[t].h[9 * p + 3 * r + c]
            }
        }
    }

    /// The 3 x 3 block `b` of H_{a,c} for neighbouring frames a and c.
    pub fn coupling(&self, a: usize, c: usize, b: usize) -> Matrix3<f64> {
        if c == a + 1 {
            self.off[a][b]
        } else {
            self.off[c][b].transpose()
        }
    }

    /// The damped model's decrease -g.x - x.(H + damping).x / 2 for a full step: the quantity the
    /// exact solve maximises at damping `lambda` (fit::solve::damp on every active diagonal entry).
    pub fn damped_decrease(&self, step: &[f64], lambda: f64) -> f64 {
        let t_n = self.frames.len();
        let mut extra = 0.0;
        for t in 0..t_n {
            for i in 0..self.active.n() {
                let d = self.h(t, i, i);
                let x = step[t * FRAME_DIM + i];
                extra += (super::solve::damp(d, lambda) - d) * x * x;
            }
        }
        for a in 0..self.active.nb() {
            let d = self.hbb[(a, a)];
            let x = step[t_n * FRAME_DIM + a];
            extra += (super::solve::damp(d, lambda) - d) * x * x;
        }
        self.predicted_decrease(step) - 0.5 * extra
    }

    /// The model's decrease -g.x - x.H.x / 2 for the solution x of the damped system at
    /// `lambda` ((H + damping) x = -g), from the gradient and the damping alone:
    /// (-g.x + x.damping.x) / 2. The rule's convergence test (fit::lm) uses it; the GPU computes
    /// the same sum (fit/step.wgsl, fit/sums.wgsl).
    pub fn model_decrease(&self, step: &[f64], lambda: f64) -> f64 {
        let t_n = self.frames.len();
        let extra = |d: f64| super::solve::damp(d, lambda) - d;
        let mut s = 0.0;
        for (t, fb) in self.frames.iter().enumerate() {
            for i in 0..self.active.n() {
                let x = step[t * FRAME_DIM + i];
                s += -fb.g[i] * x + extra(self.h(t, i, i)) * x * x;
            }
        }
        for a in 0..self.active.nb() {
            let x = step[t_n * FRAME_DIM + a];
            s += -self.gb[a] * x + extra(self.hbb[(a, a)]) * x * x;
        }
        0.5 * s
    }

    /// -g.x - x.H.x / 2 for a full step (the model's predicted cost decrease; positive is good).
    pub fn predicted_decrease(&self, step: &[f64]) -> f64 {
        let t_n = self.frames.len();
        let xb = &step[t_n * FRAME_DIM..];
        let mut gx = 0.0;
        let mut xhx = 0.0;
        for (t, fb) in self.frames.iter().enumerate() {
            let x = &step[t * FRAME_DIM..(t + 1) * FRAME_DIM];
            for r in 0..FRAME_DIM {
                if x[r] == 0.0 {
                    continue;
                }
                gx += fb.g[r] * x[r];
                xhx += x[r] * (0..FRAME_DIM).map(|c| self.h(t, r, c) * x[c]).sum::<f64>();
                xhx += 2.0
                    * x[r]
                    * (0..BETA_DIM)
                        .map(|l| fb.hb[r * BETA_DIM + l] * xb[l])
                        .sum::<f64>();
            }
            if t + 1 < t_n {
                let xn = &step[(t + 1) * FRAME_DIM..(t + 2) * FRAME_DIM];
                for b in 0..BLOCKS {
                    let a = Vector3::new(x[3 * b], x[3 * b + 1], x[3 * b + 2]);
                    let c = Vector3::new(xn[3 * b], xn[3 * b + 1], xn[3 * b + 2]);
                    xhx += 2.0 * a.dot(&(self.off[t][b] * c));
                }
            }
        }
        for a in 0..BETA_DIM {
            gx += self.gb[a] * xb[a];
            for c in 0..BETA_DIM {
                xhx += xb[a] * self.hbb[(a, c)] * xb[c];
            }
        }
        -gx - 0.5 * xhx
    }
}

/// Information about one fit point from its data terms: the cost, M = sum w J^T J and
/// b = sum w J^T r (J with respect to the point's position).
#[derive(Clone, Copy, Debug)]
pub struct PointInfo {
    /// 3 x 3 information.
    pub m: Matrix3<f64>,
    /// Gradient with respect to the position.
    pub b: Vector3<f64>,
    /// Cost.
    pub cost: f64,
    /// Residual components that contributed (2 per 2D observation, 3 per 3D or head term).
    pub residuals: f64,
}

/// Position of fit point `k`: its combination of model joints, plus its offset turned by the
/// world rotation of the joint it hangs from.
pub fn point_position(p: &FitProblem, kin: &FrameKin, k: usize) -> Vector3<f64> {
    p.combos[k]
        .iter()
        .map(|&(m, c)| kin.x[m] * c)
        .sum::<Vector3<f64>>()
        + kin.g[p.attach[k]] * p.offsets[k]
}

/// The data terms (2D, 3D, head) acting on fit point `k` of frame `t` at `x`.
pub fn point_info(p: &FitProblem, t: usize, k: usize, x: &Vector3<f64>, terms: Terms) -> PointInfo {
    let o = &p.opts;
    let robust_mult = terms.robust_mult;
    let mut info = PointInfo {
        m: Matrix3::zeros(),
        b: Vector3::zeros(),
        cost: 0.0,
        residuals: 0.0,
    };
    if !terms.points.includes(k) {
        return info;
    }
    let add = |info: &mut PointInfo, r: &Vector3<f64>, w: f64, sigma: f64, scale: f64| {
        let e2 = r.norm_squared() / (sigma * sigma);
        let (rho, irls) = geman_mcclure(e2, scale / sigma);
        info.cost += w * rho;
        info.residuals += 3.0;
        let ws = w * irls / (sigma * sigma);
        info.m += Matrix3::identity() * ws;
        info.b += r * ws;
    };
    if k < NUM_KEYPOINTS {
        let hand = is_hand_keypoint(k);
        for v in 0..p.views {
            let w = p.obs[[v, t, k, 2]] as f64;
            if w <= 0.0 {
                continue;
            }
            let Some((uv, j)) = p.cameras.get(v, t).project_with_jacobian(x) else {
                continue;
            };
            let r = nalgebra::Vector2::new(
                uv.x - p.obs[[v, t, k, 0]] as f64,
                uv.y - p.obs[[v, t, k, 1]] as f64,
            );
            let s = p.view_scale[v];
            let sigma = o.sigma_2d_px * s * terms.noise_scale(v, usize::from(hand));
            let scale = robust_mult
                * s
                * if hand {
                    o.robust_hand_px
                } else {
                    o.robust_body_px
                };
            let e2 = r.norm_squared() / (sigma * sigma);
            let (rho, irls) = geman_mcclure(e2, scale / sigma);
            let wt = o.w_2d * w;
            info.cost += wt * rho;
            info.residuals += 2.0;
            let ws = wt * irls / (sigma * sigma);
            info.m += j.transpose() * j * ws;
            info.b += j.transpose() * r * ws;
        }
        if let Some(tri) = &p.tri {
            let xt = Vector3::new(tri[[t, k, 0]], tri[[t, k, 1]], tri[[t, k, 2]]);
            if xt.iter().all(|v| v.is_finite()) && o.w_3d > 0.0 {
                add(
                    &mut info,
                    &(x - xt),
                    o.w_3d,
                    o.sigma_3d,
                    robust_mult * o.robust_3d,
                );
            }
        }
    } else if k == HEAD {
        if let Some(h) = &p.head {
            let xh = Vector3::new(h[[t, 0]], h[[t, 1]], h[[t, 2]]);
            if xh.iter().all(|v| v.is_finite()) && o.w_head > 0.0 {
                add(
                    &mut info,
                    &(x - xh),
                    o.w_head,
                    o.sigma_head,
                    robust_mult * o.robust_head,
                );
            }
        }
    }
    info
}

/// d (fit point k) / d (block b): 3 x 3 (the combination's coefficient sum times the identity for
/// the translation). The offset u = G_a o (a the point's joint) turns with every rotation above
/// it: d u / d (rotation of joint j) = -[u]x G_j for j = a or an ancestor of a.
pub fn point_block(p: &FitProblem, kin: &FrameKin, k: usize, b: usize) -> Matrix3<f64> {
    let mut out: Matrix3<f64> = p.combos[k]
        .iter()
        .map(|&(m, c)| kin.jac_block(&p.model, m, b) * c)
        .sum();
    let a = p.attach[k];
    if b > 0 && p.model.depends[a] & (1 << (b - 1)) != 0 && p.offsets[k] != Vector3::zeros() {
        out -= skew(&(kin.g[a] * p.offsets[k])) * kin.g[b - 1];
    }
    out
}

/// d (fit point k) / d betas: 3 x 16.
pub fn point_betas(p: &FitProblem, kin: &FrameKin, k: usize) -> BetaJac {
    p.combos[k]
        .iter()
        .map(|&(m, c)| kin.jac_betas(&p.model, m) * c)
        .sum()
}

/// The 3 x 3 factor d theta / d delta of joint j's axis-angle (right Jacobian inverse).
fn dtheta(w: &[f64]) -> Matrix3<f64> {
    right_jacobian_inv(&Vector3::new(w[0], w[1], w[2]))
}

/// Priors of one frame: pose magnitude, joint limits and the optional Gaussian pose prior. The
/// cost always; H and g for the active blocks when `asm` is given.
fn priors(p: &FitProblem, params: &[f64], active: &Active, mut asm: Option<&mut Assembly>) -> f64 {
    let o = &p.opts;
    let lim = limits::limits();
    let mut cost = 0.0;
    for j in 1..NUM_JOINTS {
        let b = joint_block(j);
        let w = &params[3 * b..3 * b + 3];
        let th = Vector3::new(w[0], w[1], w[2]);
        let d = dtheta(w);
        let sigma = if j <= 21 {
            o.sigma_pose_body
        } else {
            o.sigma_pose_hand
        };
        let r = th / sigma;
        cost += r.norm_squared();
        let jm = d / sigma;
        // Joint limits as hinges on the axis-angle components.
        let mut hinge_h = Matrix3::zeros();
        let mut hinge_g = Vector3::zeros();
        for c in 0..3 {
            let (lo, hi) = lim[j - 1][c];
            let ex = if th[c] > hi {
                th[c] - hi
            } else if th[c] < lo {
                th[c] - lo
            } else {
                continue;
            };
            let e = ex / o.sigma_limits;
            cost += e * e;
            let row = d.row(c).transpose() / o.sigma_limits;
            hinge_h += row * row.transpose();
            hinge_g += row * e;
        }
        if let Some(asm) = asm.as_deref_mut().filter(|_| active.block(b)) {
            asm.add_block(b, b, &(jm.transpose() * jm + hinge_h));
            asm.add_grad(b, &(jm.transpose() * r + hinge_g));
        }
    }
    if let Some(pr) = &p.prior {
        let n = pr.dim;
        let theta: Vec<f64> = (0..n).map(|i| params[6 + i] - pr.mean[i]).collect();
        let r: Vec<f64> = (0..n)
            .map(|a| (0..n).map(|c| pr.factor[a * n + c] * theta[c]).sum())
            .collect();
        cost += r.iter().map(|x| x * x).sum::<f64>();
        if let Some(asm) = asm {
            // J = L * blockdiag(d theta / d delta) over joints 1..
            let ds: Vec<Matrix3<f64>> = (0..n / 3)
                .map(|i| dtheta(&params[6 + 3 * i..9 + 3 * i]))
                .collect();
            let mut jac = vec![0.0; n * n];
            for a in 0..n {
                for c in 0..n {
                    let (ji, cc) = (c / 3, c % 3);
                    jac[a * n + c] = (0..3)
                        .map(|e| pr.factor[a * n + 3 * ji + e] * ds[ji][(e, cc)])
                        .sum();
                }
            }
            for c1 in 0..n {
                let b1 = joint_block(1 + c1 / 3);
                if !active.block(b1) {
                    continue;
                }
                asm.fb.g[6 + c1] += (0..n).map(|a| jac[a * n + c1] * r[a]).sum::<f64>();
                for c2 in 0..n {
                    let b2 = joint_block(1 + c2 / 3);
                    if b2 < b1 || !active.block(b2) {
                        continue;
                    }
                    let v: f64 = (0..n).map(|a| jac[a * n + c1] * jac[a * n + c2]).sum();
                    let q = asm.pattern.pair(b1, b2).expect("prior pairs are stored");
                    asm.fb.h[9 * q + 3 * (c1 % 3) + c2 % 3] += v;
                }
            }
        }
    }
    cost
}

/// One block's smoothness residual between frames a and a + 1: (block, residual / sigma, J_a, J_b).
pub type SmoothTerm = (usize, Vector3<f64>, Matrix3<f64>, Matrix3<f64>);

/// Smoothness between frames a and b = a + 1, per block, with the keypoint groups' noise levels
/// in `noise` (laid out as [`super::noise::scales_from`]'s; empty: levels 1) dividing the
/// sigmas of the blocks that follow them ([`super::noise::block_group`]).
pub fn smoothness(p: &FitProblem, pa: &[f64], pb: &[f64], noise: &[f64]) -> Vec<SmoothTerm> {
    let (s_rot, s_tr) = p.smooth_sigmas();
    let level = |b: usize| super::noise::level(noise, super::noise::block_group(b));
    let wsq = p.opts.w_smooth.sqrt();
    let mut out = Vec::with_capacity(BLOCKS);
    let i3 = Matrix3::identity();
    let dt = Vector3::new(pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]);
    let f = wsq * level(0) / s_tr;
    out.push((0, dt * f, -i3 * f, i3 * f));
    for j in 0..NUM_JOINTS {
        let b = 3 * joint_block(j);
        let ra = exp_so3_slice(&pa[b..b + 3]);
        let rb = exp_so3_slice(&pb[b..b + 3]);
        let s = log_so3(&(ra.transpose() * rb));
        let f = wsq * level(joint_block(j)) / s_rot;
        out.push((
            joint_block(j),
            s * f,
            -right_jacobian_inv(&-s) * f,
            right_jacobian_inv(&s) * f,
        ));
    }
    out
}

/// The frame's own terms: data terms of every fit point (each point's Jacobian blocks computed
/// once), priors, and the diagonal parts of the smoothness with both neighbours. Returns the blocks
/// and the frame's shares of H_bb and g_b, assembled in `fb`'s storage.
fn frame_blocks(
    p: &FitProblem,
    state: &FitState,
    t: usize,
    active: &Active,
    terms: Terms,
    mut fb: FrameBlocks,
) -> (
    FrameBlocks,
    SMatrix<f64, BETA_DIM, BETA_DIM>,
    nalgebra::SVector<f64, BETA_DIM>,
) {
    let pat = &*p.pattern;
    fb.clear();
    let mut asm = Assembly {
        pattern: pat,
        fb,
        hbb: SMatrix::zeros(),
        gb: nalgebra::SVector::zeros(),
    };
    let params = state.frame(t);
    let kin = FrameKin::new(&p.model, params, &state.betas);
    let mut jac: Vec<(usize, Matrix3<f64>)> = Vec::with_capacity(BLOCKS);
    for k in 0..NUM_POINTS {
        let x = point_position(p, &kin, k);
        let info = point_info(p, t, k, &x, terms);
        asm.fb.cost += info.cost;
        if info.m == Matrix3::zeros() {
            continue;
        }
        jac.clear();
        for e in pat.point(k) {
            let b = pat.entries[e].block as usize;
            if active.block(b) {
                jac.push((b, point_block(p, &kin, k, b)));
            }
        }
        let jb = active.betas.then(|| point_betas(p, &kin, k));
        for (i, (bi, ji)) in jac.iter().enumerate() {
            let a = ji.transpose() * info.m;
            for (bj, jj) in &jac[i..] {
                asm.add_block(*bi, *bj, &(a * jj));
            }
            asm.add_grad(*bi, &(ji.transpose() * info.b));
            if let Some(jb) = &jb {
                let ab = a * jb;
                for r in 0..3 {
                    for l in 0..BETA_DIM {
                        asm.fb.hb[(3 * bi + r) * BETA_DIM + l] += ab[(r, l)];
                    }
                }
            }
        }
        if let Some(jb) = &jb {
            asm.hbb += jb.transpose() * info.m * jb;
            asm.gb += jb.transpose() * info.b;
        }
    }
    asm.fb.cost += priors(p, params, active, Some(&mut asm));
    // Smoothness: the pair (t-1, t) contributes through J_b, the pair (t, t+1) through J_a; the
    // pair's cost is counted by its first frame.
    if t > 0 {
        for (b, r, _, jb) in smoothness(p, state.frame(t - 1), params, terms.noise) {
            if active.block(b) {
                asm.add_block(b, b, &(jb.transpose() * jb));
                asm.add_grad(b, &(jb.transpose() * r));
            }
        }
    }
    if t + 1 < p.frames {
        for (b, r, ja, _) in smoothness(p, params, state.frame(t + 1), terms.noise) {
            asm.fb.cost += r.norm_squared();
            if active.block(b) {
                asm.add_block(b, b, &(ja.transpose() * ja));
                asm.add_grad(b, &(ja.transpose() * r));
            }
        }
    }
    (asm.fb, asm.hbb, asm.gb)
}

/// Frame t's share of the cost at `state` under `terms`.
fn frame_cost(p: &FitProblem, state: &FitState, t: usize, terms: Terms) -> f64 {
    let params = state.frame(t);
    let kin = FrameKin::new(&p.model, params, &state.betas);
    let mut c = 0.0;
    for k in 0..NUM_POINTS {
        c += point_info(p, t, k, &point_position(p, &kin, k), terms).cost;
    }
    c += priors(p, params, &Active::none(), None);
    if t + 1 < p.frames {
        c += smoothness(p, params, state.frame(t + 1), terms.noise)
            .iter()
            .map(|s| s.1.norm_squared())
            .sum::<f64>();
    }
    c
}

/// The total cost at `state` under `terms`. The frames' shares are summed in frame order, so the
/// result does not depend on the thread count or scheduling.
pub fn cost(p: &FitProblem, state: &FitState, terms: Terms) -> f64 {
    let shares: Vec<f64> = (0..p.frames)
        .into_par_iter()
        .map(|t| frame_cost(p, state, t, terms))
        .collect();
    shares.iter().sum::<f64>() + shape_cost(p, &state.betas)
}

fn shape_cost(p: &FitProblem, betas: &[f64]) -> f64 {
    betas.iter().map(|b| (b / p.opts.sigma_betas).powi(2)).sum()
}

/// Assembles the normal equations at `state` (frame shares summed in frame order).
pub fn build(p: &FitProblem, state: &FitState, active: &Active, terms: Terms) -> System {
    rebuild(p, state, active, terms, None)
}

/// [`build`] in the storage of `old`, a system of the same problem that is no longer needed (a
/// fit keeps one system's memory, not two).
pub fn rebuild(
    p: &FitProblem,
    state: &FitState,
    active: &Active,
    terms: Terms,
    old: Option<System>,
) -> System {
    let mut spare = old.map(|s| s.frames).unwrap_or_default();
    spare.truncate(p.frames);
    spare.resize_with(p.frames, || FrameBlocks::zeros(&p.pattern));
    let parts: Vec<_> = spare
        .into_par_iter()
        .enumerate()
        .map(|(t, fb)| frame_blocks(p, state, t, active, terms, fb))
        .collect();
    let off: Vec<[Matrix3<f64>; BLOCKS]> = (0..p.frames.saturating_sub(1))
        .into_par_iter()
        .map(|t| {
            let mut o = [Matrix3::zeros(); BLOCKS];
            for (b, _, ja, jb) in smoothness(p, state.frame(t), state.frame(t + 1), terms.noise) {
                if active.block(b) {
                    o[b] = ja.transpose() * jb;
                }
            }
            o
        })
        .collect();
    let mut hbb = DMatrix::zeros(BETA_DIM, BETA_DIM);
    let mut gb = DVector::zeros(BETA_DIM);
    let mut cost = 0.0;
    let mut frames = Vec::with_capacity(p.frames);
    for (fb, fh, fg) in parts {
        cost += fb.cost;
        hbb += fh;
        gb += fg;
        frames.push(fb);
    }
    cost += shape_cost(p, &state.betas);
    if active.betas {
        let s2 = p.opts.sigma_betas * p.opts.sigma_betas;
        for a in 0..BETA_DIM {
            hbb[(a, a)] += 1.0 / s2;
            gb[a] += state.betas[a] / s2;
        }
    }
    System {
        frames,
        off,
        hbb,
        gb,
        cost,
        active: *active,
        pattern: p.pattern.clone(),
    }
}
