//! Preconditioned conjugate gradients on the normal equations (CPU reference, f64): the twin of
//! the GPU solver in `backend/gpu/fit_solve.rs`, step for step.
//!
//! The system is the one [`System::solve`] solves exactly: (H + lambda diag(H) + 1e-9 I) x = -g
//! over the active unknowns, every diagonal entry d damped to d (1 + lambda) + 1e-9; inactive
//! unknowns stay 0. Vectors are full-length (per frame 159, then 16 betas) with zeros at inactive
//! unknowns, which every operator below preserves.
//!
//! The preconditioner ([`Preconditioner`]) is held as explicit inverses, as on the GPU: per frame
//! D_t^-1, the inverse of the damped frame block H_tt (inactive rows and columns the identity),
//! and W_t = D_t^-1 B_t, B_t the active border H_tb; and S^-1, S = H_bb + damping -
//! sum_t B_t^T W_t the betas' Schur complement. M^-1 r is then z_b = S^-1 (r_b - sum_t W_t^T r_t),
//! z_t = D_t^-1 r_t - W_t z_b: the exact inverse of the system without the smoothness coupling
//! between frames ([`Preconditioner::Arrowhead`]). [`Preconditioner::BlockJacobi`] drops the border
//! too (W = 0, S = damped H_bb).
//!
//! Iteration k: q = A p, alpha = (r.z) / (p.q), x += alpha p, r -= alpha q; stop when
//! |r| / |b| < tol; else z = M^-1 r, beta = (r.z)_new / (r.z), p = z + beta p.

use super::layout::{BETA_DIM, FRAME_DIM};
use super::system::System;
use crate::error::{Error, Result};
use nalgebra::{DMatrix, DVector};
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
    #[default]
    Arrowhead,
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

/// The preconditioner as explicit inverses: per frame D_t^-1 (the damped frame block, inactive
/// rows and columns the identity) and W_t = D_t^-1 B_t (B_t the active border, zero where the
/// border is dropped), and S^-1, S = H_bb + damping - sum_t B_t^T W_t (the identity when the betas
/// are inactive).
struct Arrowhead {
    dinv: Vec<DMatrix<f64>>,
    w: Vec<DMatrix<f64>>,
    sinv: DMatrix<f64>,
}

impl Arrowhead {
    fn new(op: &Damped, kind: Preconditioner) -> Result<Self> {
        let sys = op.sys;
        let border = kind == Preconditioner::Arrowhead && sys.active.betas;
        let (dinv, w): (Vec<_>, Vec<_>) = sys
            .frames
            .par_iter()
            .enumerate()
            .map(|(t, fb)| {
                let m = op.damped_block(FRAME_DIM, |i| op.mask[i], |i, j| fb.h[i * FRAME_DIM + j]);
                let dinv = m.cholesky().map(|c| c.inverse()).ok_or_else(|| {
                    Error::Numerical(format!(
                        "fit: the damped block of frame {t} is not positive definite"
                    ))
                })?;
                let b = DMatrix::from_fn(FRAME_DIM, BETA_DIM, |i, a| {
                    if border && op.mask[i] {
                        fb.hb[i * BETA_DIM + a]
                    } else {
                        0.0
                    }
                });
                let w = &dinv * b;
                Ok((dinv, w))
            })
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .unzip();
        let mut s = op.damped_block(BETA_DIM, |_| sys.active.betas, |i, j| sys.hbb[(i, j)]);
        if border {
            for (fb, w) in sys.frames.iter().zip(&w) {
                for a in 0..BETA_DIM {
                    for c in 0..BETA_DIM {
                        s[(a, c)] -= (0..FRAME_DIM)
                            .filter(|&i| op.mask[i])
                            .map(|i| fb.hb[i * BETA_DIM + a] * w[(i, c)])
                            .sum::<f64>();
                    }
                }
            }
        }
        let sinv = s.cholesky().map(|c| c.inverse()).ok_or_else(|| {
            Error::Numerical("fit: the damped shape block is not positive definite".into())
        })?;
        Ok(Arrowhead { dinv, w, sinv })
    }

    /// z = M^-1 r: z_b = S^-1 (r_b - sum_t W_t^T r_t), then z_t = D_t^-1 r_t - W_t z_b.
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        let nf = self.dinv.len() * FRAME_DIM;
        let frame = |t: usize| DVector::from_column_slice(&r[t * FRAME_DIM..(t + 1) * FRAME_DIM]);
        let mut rb = DVector::from_column_slice(&r[nf..]);
        for (t, w) in self.w.iter().enumerate() {
            rb -= w.tr_mul(&frame(t));
        }
        let zb = &self.sinv * rb;
        z[nf..].copy_from_slice(zb.as_slice());
        z[..nf]
            .par_chunks_mut(FRAME_DIM)
            .enumerate()
            .for_each(|(t, zt)| {
                let v = &self.dinv[t] * frame(t) - &self.w[t] * &zb;
                zt.copy_from_slice(v.as_slice());
            });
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
    let pre = Arrowhead::new(&op, opts.precond)?;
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
