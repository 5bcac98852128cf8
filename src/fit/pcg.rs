//! Preconditioned conjugate gradients on the normal equations (CPU reference, f64): the twin of
//! the GPU solver in `backend/gpu/fit_solve.rs`, step for step.
//!
//! The system is the one [`System::solve`] solves exactly: (H + lambda diag(H) + 1e-9 I) x = -g
//! over the active unknowns, every diagonal entry d damped to d (1 + lambda) + 1e-9; inactive
//! unknowns stay 0. Vectors are full-length (per frame 159, then 16 betas) with zeros at inactive
//! unknowns, which every operator below preserves.
//!
//! The preconditioner M ([`Preconditioner`]) is the system with the smoothness coupling between
//! frames dropped or approximated, the betas border kept: M = [M_F B; B^T H_bb + damping], B the
//! active border (the H_tb). It is held as explicit inverses, as on the GPU: per frame D_t^-1, the
//! inverse of the damped frame block (inactive rows and columns the identity), and
//! W_t = (M_F^-1 B)_t; and S^-1, S = H_bb + damping - B^T W the betas' Schur complement. Then
//! M^-1 r is z_b = S^-1 (r_b - sum_t W_t^T r_t) and z_F = M_F^-1 (r_F - B z_b), where
//! M_F^-1 x is
//! - [`Preconditioner::Arrowhead`]: D_t^-1 x_t per frame (M_F the frame blocks alone; M is then
//!   the block arrowhead matrix, inverted exactly);
//! - [`Preconditioner::RedBlack`] (the default): red-black symmetric block Gauss-Seidel over the
//!   frames, y_t = D_t^-1 x_t for even t, z_t = D_t^-1 (x_t - sum_u H_tu y_u) for odd t
//!   (u = t +- 1), then z_t = D_t^-1 (x_t - sum_u H_tu z_u) for even t. M_F = (D + L) D^-1
//!   (D + L)^T >= A_F (the frames' part of A), so S is at least the true Schur complement of the
//!   betas, positive definite.
//!
//! [`Preconditioner::BlockJacobi`] drops the border too (B = W = 0, S = damped H_bb).
//!
//! Iteration k: q = A p, alpha = (r.z) / (p.q), x += alpha p, r -= alpha q; stop when
//! |r| / |b| < tol; else z = M^-1 r, beta = (r.z)_new / (r.z), p = z + beta p.

use super::layout::{BETA_DIM, BLOCKS, FRAME_DIM};
use super::system::System;
use crate::error::{Error, Result};
use nalgebra::DMatrix;
use rayon::prelude::*;

/// Stopping rule of the PCG solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PcgOptions {
    /// Stop when |r| / |b| falls below this.
    pub tol: f64,
    /// Give up after this many iterations (the step is still returned).
    pub max_iters: usize,
    /// GPU only: iterations recorded between two convergence checks (one small readback each).
    pub check_every: usize,
    /// The preconditioner.
    pub precond: Preconditioner,
}

/// The PCG preconditioner M (both backends).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Preconditioner {
    /// Block Jacobi: M holds the damped frame blocks D_t and H_bb (borders and coupling dropped).
    BlockJacobi,
    /// Block arrowhead: M holds the frame blocks, their borders B_t and H_bb (only the
    /// smoothness coupling between frames is dropped); M^-1 through the betas' Schur complement.
    Arrowhead,
    /// The arrowhead with the frames' part replaced by red-black symmetric block Gauss-Seidel
    /// over the frames, which takes in the smoothness coupling (one forward and one backward
    /// sweep).
    #[default]
    RedBlack,
}

impl Default for PcgOptions {
    fn default() -> Self {
        PcgOptions {
            tol: 1e-6,
            max_iters: 200,
            check_every: 10,
            precond: Preconditioner::default(),
        }
    }
}

/// How a PCG solve ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PcgStats {
    /// Iterations (matrix-vector products) done.
    pub iterations: usize,
    /// Final relative residual |r| / |b| (of the recursively updated residual).
    pub residual: f64,
    /// Whether `residual < tol` was reached.
    pub converged: bool,
}

/// The damped active system as an operator.
struct Damped<'a> {
    sys: &'a System,
    lambda: f64,
    mask: [bool; FRAME_DIM],
}

impl Damped<'_> {
    fn damp(&self, d: f64) -> f64 {
        d * (1.0 + self.lambda) + 1e-9
    }

    fn frames(&self) -> usize {
        self.sys.frames.len()
    }

    /// y = A x (x zero at inactive unknowns; y is then too).
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let (t_n, sys, lambda) = (self.frames(), self.sys, self.lambda);
        let nf = t_n * FRAME_DIM;
        let (xb, betas) = (&x[nf..], sys.active.betas);
        let (yf, yb) = y.split_at_mut(nf);
        yf.par_chunks_mut(FRAME_DIM)
            .enumerate()
            .for_each(|(t, yt)| {
                let fb = &sys.frames[t];
                let xt = &x[t * FRAME_DIM..(t + 1) * FRAME_DIM];
                for (i, yi) in yt.iter_mut().enumerate() {
                    if !self.mask[i] {
                        *yi = 0.0;
                        continue;
                    }
                    let row = &fb.h[i * FRAME_DIM..(i + 1) * FRAME_DIM];
                    let mut s: f64 = row.iter().zip(xt).map(|(a, b)| a * b).sum();
                    s += (lambda * row[i] + 1e-9) * xt[i];
                    let (b, r) = (i / 3, i % 3);
                    if t + 1 < t_n {
                        let xn = &x[(t + 1) * FRAME_DIM + 3 * b..];
                        s += (0..3).map(|c| sys.off[t][b][(r, c)] * xn[c]).sum::<f64>();
                    }
                    if t > 0 {
                        let xp = &x[(t - 1) * FRAME_DIM + 3 * b..];
                        s += (0..3)
                            .map(|c| sys.off[t - 1][b][(c, r)] * xp[c])
                            .sum::<f64>();
                    }
                    if betas {
                        let hb = &fb.hb[i * BETA_DIM..(i + 1) * BETA_DIM];
                        s += hb.iter().zip(xb).map(|(a, b)| a * b).sum::<f64>();
                    }
                    *yi = s;
                }
            });
        yb.fill(0.0);
        if betas {
            for (t, fb) in sys.frames.iter().enumerate() {
                let xt = &x[t * FRAME_DIM..(t + 1) * FRAME_DIM];
                for (i, xi) in xt.iter().enumerate().filter(|(i, _)| self.mask[*i]) {
                    for (a, ya) in yb.iter_mut().enumerate() {
                        *ya += fb.hb[i * BETA_DIM + a] * xi;
                    }
                }
            }
            for (a, ya) in yb.iter_mut().enumerate() {
                for (c, xc) in xb.iter().enumerate() {
                    *ya += sys.hbb[(a, c)] * xc;
                }
                *ya += (lambda * sys.hbb[(a, a)] + 1e-9) * xb[a];
            }
        }
    }

    /// The damped `n` x `n` block `get(i, j)`, inactive rows and columns the identity.
    fn damped_block(
        &self,
        n: usize,
        active: impl Fn(usize) -> bool,
        get: impl Fn(usize, usize) -> f64,
    ) -> DMatrix<f64> {
        DMatrix::from_fn(n, n, |i, j| match (active(i) && active(j), i == j) {
            (true, true) => self.damp(get(i, i)),
            (true, false) => get(i, j),
            (false, true) => 1.0,
            (false, false) => 0.0,
        })
    }
}

/// The preconditioner as explicit inverses (module docs): per frame D_t^-1, B_t (zero where the
/// border is dropped) and W_t = (M_F^-1 B)_t, and S^-1.
struct Inverses<'a> {
    sys: &'a System,
    red_black: bool,
    dinv: Vec<DMatrix<f64>>,
    b: Vec<DMatrix<f64>>,
    w: Vec<DMatrix<f64>>,
    sinv: DMatrix<f64>,
}

impl<'a> Inverses<'a> {
    fn new(op: &Damped<'a>, kind: Preconditioner) -> Result<Self> {
        let sys = op.sys;
        let border = kind != Preconditioner::BlockJacobi && sys.active.betas;
        let dinv = sys
            .frames
            .par_iter()
            .enumerate()
            .map(|(t, fb)| {
                let m = op.damped_block(FRAME_DIM, |i| op.mask[i], |i, j| fb.h[i * FRAME_DIM + j]);
                m.cholesky().map(|c| c.inverse()).ok_or_else(|| {
                    Error::Numerical(format!(
                        "fit: the damped block of frame {t} is not positive definite"
                    ))
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let b: Vec<DMatrix<f64>> = sys
            .frames
            .iter()
            .map(|fb| {
                DMatrix::from_fn(FRAME_DIM, BETA_DIM, |i, a| {
                    if border && op.mask[i] {
                        fb.hb[i * BETA_DIM + a]
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        let mut pre = Inverses {
            sys,
            red_black: kind == Preconditioner::RedBlack,
            dinv,
            w: Vec::new(),
            b,
            sinv: DMatrix::zeros(0, 0),
        };
        let mut s = op.damped_block(BETA_DIM, |_| sys.active.betas, |i, j| sys.hbb[(i, j)]);
        if border {
            pre.w = pre.sweep(&pre.b);
            for (b, w) in pre.b.iter().zip(&pre.w) {
                s -= b.tr_mul(w);
            }
        } else {
            pre.w = vec![DMatrix::zeros(FRAME_DIM, BETA_DIM); pre.dinv.len()];
        }
        pre.sinv = s.cholesky().map(|c| c.inverse()).ok_or_else(|| {
            Error::Numerical("fit: the betas' Schur complement is not positive definite".into())
        })?;
        Ok(pre)
    }

    /// Frame t's smoothness coupling to its neighbours' `z`: sum_{u = t +- 1} H_{t,u} z_u.
    fn couple(&self, t: usize, z: &[DMatrix<f64>]) -> DMatrix<f64> {
        let off = &self.sys.off;
        let mut out = DMatrix::zeros(FRAME_DIM, z[t].ncols());
        for (u, h) in [(t.wrapping_sub(1), false), (t + 1, true)] {
            let Some(zu) = z.get(u) else { continue };
            for b in 0..BLOCKS {
                let m = if h { off[t][b] } else { off[u][b].transpose() };
                for col in 0..zu.ncols() {
                    for r in 0..3 {
                        out[(3 * b + r, col)] += (0..3)
                            .map(|c| m[(r, c)] * zu[(3 * b + c, col)])
                            .sum::<f64>();
                    }
                }
            }
        }
        out
    }

    /// M_F^-1 x per frame (columns of x_t): D_t^-1 x_t, or red-black symmetric Gauss-Seidel
    /// (even frames alone, odd frames, even frames again, each D_t^-1 (x_t - coupling)).
    fn sweep(&self, x: &[DMatrix<f64>]) -> Vec<DMatrix<f64>> {
        let mut z: Vec<DMatrix<f64>> = x
            .par_iter()
            .enumerate()
            .map(|(t, xt)| {
                if self.red_black && t % 2 == 1 {
                    DMatrix::zeros(xt.nrows(), xt.ncols())
                } else {
                    &self.dinv[t] * xt
                }
            })
            .collect();
        if self.red_black {
            for parity in [1, 0] {
                let pass: Vec<DMatrix<f64>> = (parity..x.len())
                    .into_par_iter()
                    .step_by(2)
                    .map(|t| &self.dinv[t] * (&x[t] - self.couple(t, &z)))
                    .collect();
                for (k, zt) in pass.into_iter().enumerate() {
                    z[parity + 2 * k] = zt;
                }
            }
        }
        z
    }

    /// z = M^-1 r: z_b = S^-1 (r_b - sum_t W_t^T r_t), then z_F = M_F^-1 (r_F - B z_b).
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let nf = self.dinv.len() * FRAME_DIM;
        let frame = |t: usize| {
            DMatrix::from_column_slice(FRAME_DIM, 1, &r[t * FRAME_DIM..(t + 1) * FRAME_DIM])
        };
        let mut u = DMatrix::from_column_slice(BETA_DIM, 1, &r[nf..]);
        for (t, w) in self.w.iter().enumerate() {
            u -= w.tr_mul(&frame(t));
        }
        let zb = &self.sinv * u;
        z[nf..].copy_from_slice(zb.as_slice());
        let x: Vec<DMatrix<f64>> = (0..self.dinv.len())
            .into_par_iter()
            .map(|t| frame(t) - &self.b[t] * &zb)
            .collect();
        for (zt, v) in z[..nf].chunks_mut(FRAME_DIM).zip(self.sweep(&x)) {
            zt.copy_from_slice(v.as_slice());
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.par_iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves the damped system of `sys` by PCG with `opts.precond`; returns the full step (per frame
/// 159, then 16 betas; inactive entries 0) and how the iteration ended. A step that did not
/// converge within `opts.max_iters` is returned all the same (`converged` false).
pub fn solve(sys: &System, lambda: f64, opts: &PcgOptions) -> Result<(Vec<f64>, PcgStats)> {
    let t_n = sys.frames.len();
    let mut mask = [false; FRAME_DIM];
    for (i, m) in mask.iter_mut().enumerate() {
        *m = sys.active.blocks[i / 3];
    }
    let op = Damped { sys, lambda, mask };
    let n = t_n * FRAME_DIM + BETA_DIM;
    // b = -g over the active unknowns.
    let mut r = vec![0.0; n];
    for (t, fb) in sys.frames.iter().enumerate() {
        for i in (0..FRAME_DIM).filter(|&i| mask[i]) {
            r[t * FRAME_DIM + i] = -fb.g[i];
        }
    }
    if sys.active.betas {
        for a in 0..BETA_DIM {
            r[t_n * FRAME_DIM + a] = -sys.gb[a];
        }
    }
    let mut x = vec![0.0; n];
    let b_norm = dot(&r, &r).sqrt();
    let mut stats = PcgStats {
        iterations: 0,
        residual: 0.0,
        converged: true,
    };
    if b_norm == 0.0 {
        return Ok((x, stats));
    }
    stats.residual = 1.0;
    stats.converged = false;
    let pre = Inverses::new(&op, opts.precond)?;
    let mut z = vec![0.0; n];
    pre.apply(&r, &mut z);
    let mut p = z.clone();
    let mut q = vec![0.0; n];
    let mut rz = dot(&r, &z);
    for k in 1..=opts.max_iters {
        op.apply(&p, &mut q);
        let pq = dot(&p, &q);
        if !(pq > 0.0 && pq.is_finite()) {
            return Err(Error::Numerical(format!(
                "fit: PCG breakdown at iteration {k} (p.Ap = {pq:e})"
            )));
        }
        let alpha = rz / pq;
        x.par_iter_mut().zip(&p).for_each(|(x, p)| *x += alpha * p);
        r.par_iter_mut().zip(&q).for_each(|(r, q)| *r -= alpha * q);
        stats.iterations = k;
        stats.residual = dot(&r, &r).sqrt() / b_norm;
        if stats.residual < opts.tol {
            stats.converged = true;
            break;
        }
        pre.apply(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        p.par_iter_mut()
            .zip(&z)
            .for_each(|(p, z)| *p = z + beta * *p);
    }
    Ok((x, stats))
}
