//! The normal equations of the whole take (CPU reference, f64) and their exact solution.
//!
//! Per frame: the dense block H_tt (159 x 159), the border H_tb (159 x 16) coupling it to the
//! betas, and the gradient g_t; per pair of neighbouring frames: the smoothness coupling H_t,t+1,
//! which is block-diagonal (53 blocks of 3 x 3); per take: H_bb and g_b. Only the unknowns of the
//! active stage are assembled. The solve is a block-tridiagonal elimination with the betas as a
//! border (Schur complement), exact up to rounding.

use super::kinematics::{FitModel, FrameKin};
use super::layout::{joint_block, Active, BETA_DIM, BLOCKS, FRAME_DIM};
use super::options::{geman_mcclure, Terms};
use super::points::{HEAD, NUM_POINTS};
use super::problem::{FitProblem, FitState};
use crate::error::{Error, Result};
use crate::geometry::rotation::{exp_so3_slice, log_so3, right_jacobian_inv};
use crate::model::limits;
use crate::model::{is_hand_keypoint, NUM_JOINTS, NUM_KEYPOINTS};
use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, Vector3};
use rayon::prelude::*;

type BetaJac = SMatrix<f64, 3, BETA_DIM>;

/// One frame's blocks.
#[derive(Clone, Debug)]
pub struct FrameBlocks {
    /// H_tt, row-major 159 x 159.
    pub h: Vec<f64>,
    /// H_tb, row-major 159 x 16.
    pub hb: Vec<f64>,
    /// g_t.
    pub g: Vec<f64>,
    /// This frame's share of H_bb (16 x 16) and g_b.
    pub hbb: Vec<f64>,
    /// This frame's share of g_b.
    pub gb: Vec<f64>,
    /// This frame's share of the cost.
    pub cost: f64,
}

impl FrameBlocks {
    fn new() -> Self {
        FrameBlocks {
            h: vec![0.0; FRAME_DIM * FRAME_DIM],
            hb: vec![0.0; FRAME_DIM * BETA_DIM],
            g: vec![0.0; FRAME_DIM],
            hbb: vec![0.0; BETA_DIM * BETA_DIM],
            gb: vec![0.0; BETA_DIM],
            cost: 0.0,
        }
    }

    fn add_block(&mut self, bi: usize, bj: usize, m: &Matrix3<f64>) {
        for r in 0..3 {
            for c in 0..3 {
                self.h[(3 * bi + r) * FRAME_DIM + 3 * bj + c] += m[(r, c)];
            }
        }
    }

    fn add_grad(&mut self, bi: usize, v: &Vector3<f64>) {
        for r in 0..3 {
            self.g[3 * bi + r] += v[r];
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
}

/// Position of fit point `k` from the model joints.
pub fn point_position(p: &FitProblem, kin: &FrameKin, k: usize) -> Vector3<f64> {
    p.combos[k].iter().map(|&(m, c)| kin.x[m] * c).sum()
}

/// The data terms (2D, 3D, head) acting on fit point `k` of frame `t` at `x`.
pub fn point_info(p: &FitProblem, t: usize, k: usize, x: &Vector3<f64>, terms: Terms) -> PointInfo {
    let o = &p.opts;
    let robust_mult = terms.robust_mult;
    let mut info = PointInfo {
        m: Matrix3::zeros(),
        b: Vector3::zeros(),
        cost: 0.0,
    };
    if !terms.points.includes(k) {
        return info;
    }
    let add = |info: &mut PointInfo, r: &Vector3<f64>, w: f64, sigma: f64, scale: f64| {
        let e2 = r.norm_squared() / (sigma * sigma);
        let (rho, irls) = geman_mcclure(e2, scale / sigma);
        info.cost += w * rho;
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
            let sigma = o.sigma_2d_px * s;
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

/// The Jacobian of fit point `k`: (block, 3 x 3) for its active dependent blocks, and 3 x 16.
pub fn point_jacobian(
    fm: &FitModel,
    p: &FitProblem,
    kin: &FrameKin,
    k: usize,
    active: &Active,
) -> (Vec<(usize, Matrix3<f64>)>, BetaJac) {
    let mut deps = 0u64;
    for &(m, _) in &p.combos[k] {
        deps |= fm.depends[m];
    }
    let mut blocks = Vec::with_capacity(16);
    if active.blocks[0] {
        let c: f64 = p.combos[k].iter().map(|&(_, c)| c).sum();
        blocks.push((0, Matrix3::identity() * c));
    }
    for j in 0..NUM_JOINTS {
        let b = joint_block(j);
        if deps & (1 << j) == 0 || !active.blocks[b] {
            continue;
        }
        let mut jm = Matrix3::zeros();
        for &(m, c) in &p.combos[k] {
            jm += kin.jac_block(fm, m, b) * c;
        }
        blocks.push((b, jm));
    }
    let mut jb = BetaJac::zeros();
    if active.betas {
        for &(m, c) in &p.combos[k] {
            jb += kin.jac_betas(fm, m) * c;
        }
    }
    (blocks, jb)
}

/// The 3 x 3 factor d theta / d delta of joint j's axis-angle (right Jacobian inverse).
fn dtheta(w: &[f64]) -> Matrix3<f64> {
    right_jacobian_inv(&Vector3::new(w[0], w[1], w[2]))
}

/// Priors of one frame: pose magnitude, joint limits and the optional Gaussian pose prior.
fn priors(p: &FitProblem, params: &[f64], active: &Active, fb: &mut FrameBlocks) {
    let o = &p.opts;
    let lim = limits::limits();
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
        fb.cost += r.norm_squared();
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
            fb.cost += e * e;
            let row = d.row(c).transpose() / o.sigma_limits;
            hinge_h += row * row.transpose();
            hinge_g += row * e;
        }
        if active.blocks[b] {
            fb.add_block(b, b, &(jm.transpose() * jm + hinge_h));
            fb.add_grad(b, &(jm.transpose() * r + hinge_g));
        }
    }
    if let Some(pr) = &p.prior {
        let n = pr.dim;
        let theta: Vec<f64> = (0..n).map(|i| params[6 + i] - pr.mean[i]).collect();
        let r: Vec<f64> = (0..n)
            .map(|a| (0..n).map(|c| pr.factor[a * n + c] * theta[c]).sum())
            .collect();
        fb.cost += r.iter().map(|x| x * x).sum::<f64>();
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
            if !active.blocks[b1] {
                continue;
            }
            fb.g[6 + c1] += (0..n).map(|a| jac[a * n + c1] * r[a]).sum::<f64>();
            for c2 in 0..n {
                if active.blocks[joint_block(1 + c2 / 3)] {
                    fb.h[(6 + c1) * FRAME_DIM + 6 + c2] += (0..n)
                        .map(|a| jac[a * n + c1] * jac[a * n + c2])
                        .sum::<f64>();
                }
            }
        }
    }
}

/// One block's smoothness residual between frames a and a + 1: (block, residual / sigma, J_a, J_b).
pub type SmoothTerm = (usize, Vector3<f64>, Matrix3<f64>, Matrix3<f64>);

/// Smoothness between frames a and b = a + 1, per block.
pub fn smoothness(p: &FitProblem, pa: &[f64], pb: &[f64]) -> Vec<SmoothTerm> {
    let (s_rot, s_tr) = p.smooth_sigmas();
    let wsq = p.opts.w_smooth.sqrt();
    let mut out = Vec::with_capacity(BLOCKS);
    let i3 = Matrix3::identity();
    let dt = Vector3::new(pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]);
    let f = wsq / s_tr;
    out.push((0, dt * f, -i3 * f, i3 * f));
    for j in 0..NUM_JOINTS {
        let b = 3 * joint_block(j);
        let ra = exp_so3_slice(&pa[b..b + 3]);
        let rb = exp_so3_slice(&pb[b..b + 3]);
        let s = log_so3(&(ra.transpose() * rb));
        let f = wsq / s_rot;
        out.push((
            joint_block(j),
            s * f,
            -right_jacobian_inv(&-s) * f,
            right_jacobian_inv(&s) * f,
        ));
    }
    out
}

/// The frame's own terms: data terms of every fit point, priors, and the diagonal parts of the
/// smoothness with both neighbours.
pub fn frame_blocks(
    p: &FitProblem,
    state: &FitState,
    t: usize,
    active: &Active,
    terms: Terms,
) -> FrameBlocks {
    let mut fb = FrameBlocks::new();
    let params = state.frame(t);
    let kin = FrameKin::new(&p.model, params, &state.betas);
    for k in 0..NUM_POINTS {
        let x = point_position(p, &kin, k);
        let info = point_info(p, t, k, &x, terms);
        fb.cost += info.cost;
        if info.m == Matrix3::zeros() {
            continue;
        }
        let (blocks, jb) = point_jacobian(&p.model, p, &kin, k, active);
        for (bi, ji) in &blocks {
            let a = ji.transpose() * info.m;
            for (bj, jj) in &blocks {
                fb.add_block(*bi, *bj, &(a * jj));
            }
            fb.add_grad(*bi, &(ji.transpose() * info.b));
            if active.betas {
                let ab = a * jb;
                for r in 0..3 {
                    for l in 0..BETA_DIM {
                        fb.hb[(3 * bi + r) * BETA_DIM + l] += ab[(r, l)];
                    }
                }
            }
        }
        if active.betas {
            let hbb = jb.transpose() * info.m * jb;
            let gb = jb.transpose() * info.b;
            for a in 0..BETA_DIM {
                fb.gb[a] += gb[a];
                for c in 0..BETA_DIM {
                    fb.hbb[a * BETA_DIM + c] += hbb[(a, c)];
                }
            }
        }
    }
    priors(p, params, active, &mut fb);
    // Smoothness: the pair (t-1, t) contributes through J_b, the pair (t, t+1) through J_a; the
    // pair's cost is counted by its first frame.
    if t > 0 {
        for (b, r, _, jb) in smoothness(p, state.frame(t - 1), params) {
            if active.blocks[b] {
                fb.add_block(b, b, &(jb.transpose() * jb));
                fb.add_grad(b, &(jb.transpose() * r));
            }
        }
    }
    if t + 1 < p.frames {
        for (b, r, ja, _) in smoothness(p, params, state.frame(t + 1)) {
            fb.cost += r.norm_squared();
            if active.blocks[b] {
                fb.add_block(b, b, &(ja.transpose() * ja));
                fb.add_grad(b, &(ja.transpose() * r));
            }
        }
    }
    fb
}

/// The total cost at `state` under `terms`.
pub fn cost(p: &FitProblem, state: &FitState, terms: Terms) -> f64 {
    let none = Active {
        blocks: [false; BLOCKS],
        betas: false,
    };
    let frames: f64 = (0..p.frames)
        .into_par_iter()
        .map(|t| {
            let params = state.frame(t);
            let kin = FrameKin::new(&p.model, params, &state.betas);
            let mut c = 0.0;
            for k in 0..NUM_POINTS {
                c += point_info(p, t, k, &point_position(p, &kin, k), terms).cost;
            }
            let mut fb = FrameBlocks::new();
            priors(p, params, &none, &mut fb);
            c += fb.cost;
            if t + 1 < p.frames {
                c += smoothness(p, params, state.frame(t + 1))
                    .iter()
                    .map(|s| s.1.norm_squared())
                    .sum::<f64>();
            }
            c
        })
        .sum();
    frames + shape_cost(p, &state.betas)
}

fn shape_cost(p: &FitProblem, betas: &[f64]) -> f64 {
    betas.iter().map(|b| (b / p.opts.sigma_betas).powi(2)).sum()
}

/// Assembles the normal equations at `state`.
pub fn build(p: &FitProblem, state: &FitState, active: &Active, terms: Terms) -> System {
    let frames: Vec<FrameBlocks> = (0..p.frames)
        .into_par_iter()
        .map(|t| frame_blocks(p, state, t, active, terms))
        .collect();
    let off: Vec<[Matrix3<f64>; BLOCKS]> = (0..p.frames.saturating_sub(1))
        .into_par_iter()
        .map(|t| {
            let mut o = [Matrix3::zeros(); BLOCKS];
            for (b, _, ja, jb) in smoothness(p, state.frame(t), state.frame(t + 1)) {
                if active.blocks[b] {
                    o[b] = ja.transpose() * jb;
                }
            }
            o
        })
        .collect();
    let mut hbb = DMatrix::zeros(BETA_DIM, BETA_DIM);
    let mut gb = DVector::zeros(BETA_DIM);
    let mut cost = shape_cost(p, &state.betas);
    for fb in &frames {
        cost += fb.cost;
        for a in 0..BETA_DIM {
            gb[a] += fb.gb[a];
            for c in 0..BETA_DIM {
                hbb[(a, c)] += fb.hbb[a * BETA_DIM + c];
            }
        }
    }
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
    }
}

/// One frame's eliminated block: its inverse and its reduced right-hand sides.
struct Eliminated {
    inverse: faer::Mat<f64>,
    rhs: faer::Mat<f64>,
}

/// The active part of a system, for the solve.
struct Reduced<'a> {
    sys: &'a System,
    idx: Vec<usize>,
    blocks: Vec<usize>,
    nb: usize,
    lambda: f64,
}

impl Reduced<'_> {
    fn n(&self) -> usize {
        self.idx.len()
    }

    fn damp(&self, d: f64) -> f64 {
        d * (1.0 + self.lambda) + 1e-9
    }

    /// Block `b` of H_{a,c} for neighbouring frames a and c.
    fn h_block(&self, a: usize, c: usize, b: usize) -> Matrix3<f64> {
        if c == a + 1 {
            self.sys.off[a][b]
        } else {
            self.sys.off[c][b].transpose()
        }
    }

    /// H_{a,c} m for neighbouring frames a and c (block-diagonal coupling).
    fn couple(&self, a: usize, c: usize, m: &faer::Mat<f64>) -> faer::Mat<f64> {
        let mut out = faer::Mat::<f64>::zeros(self.n(), m.ncols());
        for (bi, &b) in self.blocks.iter().enumerate() {
            let h = self.h_block(a, c, b);
            for col in 0..m.ncols() {
                let src = m.col_as_slice(col);
                let dst = out.col_as_slice_mut(col);
                for r in 0..3 {
                    dst[3 * bi + r] = (0..3).map(|e| h[(r, e)] * src[3 * bi + e]).sum();
                }
            }
        }
        out
    }

    /// The damped frame block (column-major) and its right-hand sides [B_t | -g_t].
    fn frame(&self, t: usize) -> (Vec<f64>, faer::Mat<f64>) {
        let n = self.n();
        let fb = &self.sys.frames[t];
        let mut d = vec![0.0; n * n];
        for (c, &ic) in self.idx.iter().enumerate() {
            let row = &fb.h[ic * FRAME_DIM..(ic + 1) * FRAME_DIM];
            let col = &mut d[c * n..(c + 1) * n];
            for (r, &ir) in self.idx.iter().enumerate() {
                col[r] = row[ir];
            }
            col[c] = self.damp(col[c]);
        }
        let nb = self.nb;
        let rhs = faer::Mat::<f64>::from_fn(n, nb + 1, |r, c| {
            if c < nb {
                fb.hb[self.idx[r] * BETA_DIM + c]
            } else {
                -fb.g[self.idx[r]]
            }
        });
        (d, rhs)
    }

    /// Removes an eliminated neighbour `p` from frame `t`: D -= H_{t,p} D_p^{-1} H_{p,t} and
    /// R -= H_{t,p} D_p^{-1} R_p.
    fn absorb(&self, t: usize, p: usize, e: &Eliminated, d: &mut [f64], rhs: &mut faer::Mat<f64>) {
        let n = self.n();
        let ks: Vec<Matrix3<f64>> = self.blocks.iter().map(|&b| self.h_block(p, t, b)).collect();
        for (bj, kj) in ks.iter().enumerate() {
            for (bi, ki) in ks.iter().enumerate() {
                let mut dinv = Matrix3::zeros();
                for c in 0..3 {
                    let col = e.inverse.col_as_slice(3 * bj + c);
                    for r in 0..3 {
                        dinv[(r, c)] = col[3 * bi + r];
                    }
                }
                let sblk = ki.transpose() * dinv * kj;
                for c in 0..3 {
                    let col = &mut d[(3 * bj + c) * n..(3 * bj + c + 1) * n];
                    for r in 0..3 {
                        col[3 * bi + r] -= sblk[(r, c)];
                    }
                }
            }
        }
        let w = &e.inverse * &e.rhs;
        *rhs -= self.couple(t, p, &w);
    }

    /// Factors and inverts a reduced frame block.
    fn eliminate(&self, t: usize, d: Vec<f64>, rhs: faer::Mat<f64>) -> Result<Eliminated> {
        use faer::linalg::solvers::DenseSolveCore;
        let n = self.n();
        let llt = faer::MatRef::from_column_major_slice(&d, n, n)
            .llt(faer::Side::Lower)
            .map_err(|_| {
                Error::Numerical(format!(
                    "fit: the normal equations of frame {t} are not positive definite"
                ))
            })?;
        Ok(Eliminated {
            inverse: llt.inverse(),
            rhs,
        })
    }

    /// Eliminates frames in `order`, each absorbing the one before it.
    fn sweep(&self, order: &[usize]) -> Result<Vec<Eliminated>> {
        let mut out: Vec<Eliminated> = Vec::with_capacity(order.len());
        for (i, &t) in order.iter().enumerate() {
            let (mut d, mut rhs) = self.frame(t);
            if i > 0 {
                self.absorb(t, order[i - 1], &out[i - 1], &mut d, &mut rhs);
            }
            out.push(self.eliminate(t, d, rhs)?);
        }
        Ok(out)
    }

    /// Back-substitution along a sweep, from the frame next to the solved `z_next`.
    fn back(
        &self,
        order: &[usize],
        elim: &[Eliminated],
        next: usize,
        z_next: &faer::Mat<f64>,
    ) -> Vec<faer::Mat<f64>> {
        let mut z: Vec<faer::Mat<f64>> = Vec::with_capacity(order.len());
        let mut q = next;
        let mut zq = z_next.clone();
        for i in (0..order.len()).rev() {
            let t = order[i];
            let r = &elim[i].rhs - self.couple(t, q, &zq);
            let zt = &elim[i].inverse * &r;
            z.push(zt.clone());
            q = t;
            zq = zt;
        }
        z.reverse();
        z
    }
}

impl System {
    /// Solves (H + lambda D) x = -g exactly, D the diagonal of H (floored), over the active
    /// unknowns; returns the full step (per frame 159, then 16 betas; inactive entries zero) and
    /// the predicted cost decrease -g.x - x.H.x/2.
    ///
    /// Block-tridiagonal elimination from both ends of the take at once (one sweep per thread)
    /// meeting in the middle frame: each frame absorbs its eliminated neighbour,
    /// D_t -= H_t,p D_p^{-1} H_p,t (block-diagonal coupling, so O(n^2)), with the right-hand sides
    /// [B_t | -g_t]; then back-substitution outwards, and the 16 x 16 Schur complement of the
    /// betas as a border.
    pub fn solve(&self, lambda: f64) -> Result<(Vec<f64>, f64)> {
        // Frame blocks are small: faer's own threading only adds overhead here.
        faer::set_global_parallelism(faer::Par::Seq);
        let red = Reduced {
            sys: self,
            idx: self.active.frame_indices(),
            blocks: (0..BLOCKS).filter(|&b| self.active.blocks[b]).collect(),
            nb: if self.active.betas { BETA_DIM } else { 0 },
            lambda,
        };
        let t_n = self.frames.len();
        let (n, nb) = (red.n(), red.nb);
        let m = t_n / 2;
        let top: Vec<usize> = (0..m).collect();
        let bottom: Vec<usize> = (m + 1..t_n).rev().collect();
        let (up, down) = rayon::join(|| red.sweep(&top), || red.sweep(&bottom));
        let (up, down) = (up?, down?);
        let (mut d, mut rhs) = red.frame(m);
        if let (Some(&p), Some(e)) = (top.last(), up.last()) {
            red.absorb(m, p, e, &mut d, &mut rhs);
        }
        if let (Some(&p), Some(e)) = (bottom.last(), down.last()) {
            red.absorb(m, p, e, &mut d, &mut rhs);
        }
        let mid = red.eliminate(m, d, rhs)?;
        let zm = &mid.inverse * &mid.rhs;
        let (zt, zb) = rayon::join(
            || red.back(&top, &up, m, &zm),
            || red.back(&bottom, &down, m, &zm),
        );
        let mut z: Vec<faer::Mat<f64>> = vec![faer::Mat::zeros(0, 0); t_n];
        for (t, zz) in top.iter().zip(zt).chain(bottom.iter().zip(zb)) {
            z[*t] = zz;
        }
        z[m] = zm;
        // Border: (H_bb + damp - B^T X) db = -g_b - B^T y; then frames x = y - X db.
        let mut db = DVector::zeros(nb);
        if nb > 0 {
            let mut s = self.hbb.clone();
            for i in 0..nb {
                s[(i, i)] = red.damp(s[(i, i)]);
            }
            let mut rb = -self.gb.clone();
            for (t, zt) in z.iter().enumerate() {
                let fb = &self.frames[t];
                for r in 0..n {
                    let brow = &fb.hb[red.idx[r] * BETA_DIM..(red.idx[r] + 1) * BETA_DIM];
                    for a in 0..nb {
                        rb[a] -= brow[a] * zt[(r, nb)];
                        for c in 0..nb {
                            s[(a, c)] -= brow[a] * zt[(r, c)];
                        }
                    }
                }
            }
            db = s
                .cholesky()
                .ok_or_else(|| {
                    Error::Numerical(
                        "fit: the shape block of the normal equations is not positive definite"
                            .into(),
                    )
                })?
                .solve(&rb);
        }
        let mut step = vec![0.0; t_n * FRAME_DIM + BETA_DIM];
        for (t, zt) in z.iter().enumerate() {
            for (i, &gi) in red.idx.iter().enumerate() {
                let mut x = zt[(i, nb)];
                for l in 0..nb {
                    x -= zt[(i, l)] * db[l];
                }
                step[t * FRAME_DIM + gi] = x;
            }
        }
        for l in 0..nb {
            step[t_n * FRAME_DIM + l] = db[l];
        }
        let pred = self.predicted_decrease(&step);
        Ok((step, pred))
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
                let row = &fb.h[r * FRAME_DIM..(r + 1) * FRAME_DIM];
                xhx += x[r] * row.iter().zip(x).map(|(a, b)| a * b).sum::<f64>();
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
