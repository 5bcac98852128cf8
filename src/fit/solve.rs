//! The exact solve of the damped normal equations (CPU reference, f64; the GPU kernels in
//! `shaders/fit/solve_*.wgsl` do the same steps in f32).
//!
//! (H + lambda diag(H) + 1e-9 I) x = -g over the active unknowns: every active diagonal entry d is
//! damped to d (1 + lambda) + 1e-9; inactive unknowns stay 0. The frames form a block-tridiagonal
//! system (the smoothness couples neighbours through 3 x 3 blocks) with the 16 betas as a border.
//! It is eliminated from both ends of the take at once, meeting in the middle frame
//! m = T / 2 (frames 0..m top-down, frames T-1..m+1 bottom-up):
//! - frame t's damped block D_t absorbs its eliminated neighbour p: D_t -= E^T F_p E and
//!   R_t -= E^T Z_p, with E = H_{p,t} (block-diagonal), F_p = D_p^-1 and R the right-hand sides
//!   [B_t | -g_t] (the 16 border columns, then the gradient);
//! - D_t is factored (Cholesky), inverted, F_t = D_t^-1, and Z_t = F_t R_t;
//! - the middle frame absorbs both neighbours; then back-substitution outwards,
//!   X_t = Z_t - F_t (H_{t,q} X_q) with q the neighbour towards the middle;
//! - the betas: S = H_bb + damping - sum_t B_t^T X_t[:, ..16], db = S^-1 (-g_b - sum_t B_t^T
//!   X_t[:, 16]), and the frames x_t = X_t[:, 16] - X_t[:, ..16] db.
//!
//! Everything is solved in scaled unknowns: each unknown is divided by the square root of its
//! damped diagonal (frame t's s_t, the betas' s_b), so every frame block has a unit diagonal,
//! which keeps the GPU's f32 accurate on blocks that mix metres and finger rotations; the step is
//! unscaled at the end. F_t is kept packed (lower triangle, [`packed`]) and Z_t, X_t row-major
//! n x 17, as on the GPU. A block that is not positive definite ends the solve with `None`:
//! Levenberg-Marquardt treats that as a rejected step and raises the damping.
//!
//! [`solve_bordered`] solves the same system with a wider border of its own (the keypoint
//! offsets of [`super::joint`], the betas held), coupled to each frame sparsely: it factors the
//! frames once and eliminates the border's right-hand sides 15 columns per pass through the same
//! factors, so its memory stays that of a plain solve (CPU only).

use super::layout::{packed, Active, BETA_DIM, FRAME_DIM, PACKED_DIM, RHS_COLS};
use super::system::System;
use nalgebra::{DMatrix, DVector, Matrix3};

/// Damping added to every diagonal entry besides the relative damping (keeps a zero diagonal
/// entry, an unknown no term reaches, solvable).
pub const DAMP_EPS: f64 = 1e-9;

/// Damping of a diagonal entry.
pub fn damp(d: f64, lambda: f64) -> f64 {
    d * (1.0 + lambda) + DAMP_EPS
}

/// Storage of the solve, per frame slot t: F_t = D_t^-1 packed ([`PACKED_DIM`] floats, the active
/// leading block used) and Z_t = F_t R_t, later X_t (n x 17, row-major). Allocated once per fit
/// and reused by every proposal, in two contiguous buffers, so the memory of a fit is its frames
/// times a fixed amount, without per-frame allocations.
pub struct SolveBuffers {
    inv: Vec<f64>,
    z: Vec<f64>,
}

const Z_DIM: usize = FRAME_DIM * RHS_COLS;

impl SolveBuffers {
    /// Buffers for a take of `frames` frames.
    pub fn new(frames: usize) -> Self {
        SolveBuffers {
            inv: vec![0.0; frames * PACKED_DIM],
            z: vec![0.0; frames * Z_DIM],
        }
    }

    fn frames(&self) -> usize {
        self.z.len() / Z_DIM
    }
}

/// One frame slot of [`SolveBuffers`].
struct Slot<'a> {
    inv: &'a mut [f64],
    z: &'a mut [f64],
}

/// The slots of consecutive frames.
fn slots<'a>(inv: &'a mut [f64], z: &'a mut [f64]) -> Vec<Slot<'a>> {
    inv.chunks_exact_mut(PACKED_DIM)
        .zip(z.chunks_exact_mut(Z_DIM))
        .map(|(inv, z)| Slot { inv, z })
        .collect()
}

/// The damped active system of `sys` for the solve, with its scales.
struct Damped<'a> {
    sys: &'a System,
    active: Active,
    /// Per frame, the scales of its active unknowns.
    scale: Vec<Vec<f64>>,
    /// The betas' scales.
    beta_scale: Vec<f64>,
}

impl Damped<'_> {
    fn n(&self) -> usize {
        self.active.n()
    }

    /// The scaled damped frame block D_t (packed n, unit diagonal) and its scaled right-hand
    /// sides R_t (n x 17).
    fn frame(&self, t: usize) -> (Vec<f64>, Vec<f64>) {
        let n = self.n();
        let fb = &self.sys.frames[t];
        let pat = &self.sys.pattern;
        let s = &self.scale[t];
        let mut d = vec![0.0; packed(n, 0)];
        for (p, &(bi, bj)) in pat.pairs[..pat.pairs_below(self.active.blocks)]
            .iter()
            .enumerate()
        {
            let (bi, bj) = (bi as usize, bj as usize);
            let blk = &fb.h[9 * p..9 * p + 9];
            // Rows of block bj (the larger index), columns of bi: the lower triangle.
            for r in 0..3 {
                for c in 0..3 {
                    let (i, j) = (3 * bj + c, 3 * bi + r);
                    if j < i {
                        d[packed(i, j)] = blk[3 * r + c] / (s[i] * s[j]);
                    }
                }
            }
        }
        for i in 0..n {
            d[packed(i, i)] = 1.0;
        }
        let nb = self.active.nb();
        let mut rhs = vec![0.0; n * RHS_COLS];
        for i in 0..n {
            for a in 0..nb {
                rhs[i * RHS_COLS + a] = fb.hb[i * BETA_DIM + a] / (s[i] * self.beta_scale[a]);
            }
            rhs[i * RHS_COLS + BETA_DIM] = -fb.g[i] / s[i];
        }
        (d, rhs)
    }

    /// Block b of the scaled H_{a,c} for neighbouring frames a and c.
    fn coupling(&self, a: usize, c: usize, b: usize) -> Matrix3<f64> {
        let m = self.sys.coupling(a, c, b);
        let (sa, sc) = (&self.scale[a], &self.scale[c]);
        Matrix3::from_fn(|r, q| m[(r, q)] / (sa[3 * b + r] * sc[3 * b + q]))
    }

    /// Frame t absorbs its eliminated neighbour p: D_t -= E^T F_p E, R_t -= E^T Z_p, E = H_{p,t}.
    fn absorb(&self, t: usize, p: usize, e: &Slot, d: &mut [f64], rhs: &mut [f64]) {
        let blocks = self.active.blocks;
        let es: Vec<Matrix3<f64>> = (0..blocks).map(|b| self.coupling(p, t, b)).collect();
        for bi in 0..blocks {
            for bj in 0..=bi {
                let f = Matrix3::from_fn(|r, c| sym(e.inv, 3 * bi + r, 3 * bj + c));
                let s = es[bi].transpose() * f * es[bj];
                for r in 0..3 {
                    for c in 0..3 {
                        let (i, j) = (3 * bi + r, 3 * bj + c);
                        if j <= i {
                            d[packed(i, j)] -= s[(r, c)];
                        }
                    }
                }
            }
        }
        self.absorb_rhs(&es, e, rhs);
    }

    /// R_t -= E^T Z_p for the couplings `es` (the blocks of E = H_{p,t}) of the eliminated
    /// neighbour p.
    fn absorb_rhs(&self, es: &[Matrix3<f64>], e: &Slot, rhs: &mut [f64]) {
        for (b, eb) in es.iter().enumerate() {
            for col in 0..RHS_COLS {
                let zb = nalgebra::Vector3::from_fn(|r, _| e.z[(3 * b + r) * RHS_COLS + col]);
                let v = eb.transpose() * zb;
                for r in 0..3 {
                    rhs[(3 * b + r) * RHS_COLS + col] -= v[r];
                }
            }
        }
    }

    /// Factors and inverts a damped, absorbed block into `out` (F_t, then Z_t = F_t R_t);
    /// `None` if it is not positive definite.
    fn eliminate(&self, d: &[f64], rhs: &[f64], out: &mut Slot) -> Option<()> {
        use faer::linalg::solvers::DenseSolveCore;
        let n = self.n();
        let dense = faer::Mat::<f64>::from_fn(n, n, |i, j| sym(d, i, j));
        let inverse = dense.llt(faer::Side::Lower).ok()?.inverse();
        for i in 0..n {
            for j in 0..=i {
                out.inv[packed(i, j)] = 0.5 * (inverse[(i, j)] + inverse[(j, i)]);
            }
        }
        let z = &mut out.z[..n * RHS_COLS];
        sym_mul(out.inv, n, rhs, z);
        z.iter().all(|v| v.is_finite()).then_some(())
    }

    /// Frame t after its eliminated neighbours `prev` (slot and frame), into `out`: with
    /// [`Pass::Factor`] its damped block absorbs theirs and is factored and inverted (F_t) and
    /// Z_t = F_t R_t; with [`Pass::Rhs`] only the right-hand sides are eliminated, through the F_t
    /// a factoring pass left in `out`.
    fn eliminate_after(
        &self,
        t: usize,
        prev: &[(usize, &Slot)],
        out: &mut Slot,
        pass: &Pass,
    ) -> Option<()> {
        match pass {
            Pass::Factor => {
                let (mut d, mut rhs) = self.frame(t);
                for &(p, e) in prev {
                    self.absorb(t, p, e, &mut d, &mut rhs);
                }
                self.eliminate(&d, &rhs, out)
            }
            Pass::Rhs(rhs_of) => {
                let n = self.n();
                let mut rhs = vec![0.0; n * RHS_COLS];
                rhs_of(t, &mut rhs);
                for &(p, e) in prev {
                    let es: Vec<Matrix3<f64>> = (0..self.active.blocks)
                        .map(|b| self.coupling(p, t, b))
                        .collect();
                    self.absorb_rhs(&es, e, &mut rhs);
                }
                let z = &mut out.z[..n * RHS_COLS];
                sym_mul(out.inv, n, &rhs, z);
                z.iter().all(|v| v.is_finite()).then_some(())
            }
        }
    }

    /// Eliminates frames in `order` into their `slots` (slot i for `order[i]`), each absorbing
    /// the one before it.
    fn sweep(&self, order: &[usize], slots: &mut [Slot], pass: &Pass) -> Option<()> {
        for (i, &t) in order.iter().enumerate() {
            let (done, rest) = slots.split_at_mut(i);
            let prev = done.last().map(|s| (order[i - 1], s));
            self.eliminate_after(t, prev.as_slice(), &mut rest[0], pass)?;
        }
        Some(())
    }

    /// Back-substitution along a sweep, outwards from the solved `x_next` of frame `next`:
    /// X_t = Z_t - F_t (H_{t,q} X_q), written over Z_t.
    fn back(&self, order: &[usize], slots: &mut [Slot], next: usize, x_next: &[f64]) {
        let n = self.n();
        let mut q = next;
        let mut y = vec![0.0; n * RHS_COLS];
        let mut fy = vec![0.0; n * RHS_COLS];
        for i in (0..order.len()).rev() {
            let t = order[i];
            let (head, tail) = slots.split_at_mut(i + 1);
            let xq: &[f64] = match tail.first() {
                Some(s) => s.z,
                None => x_next,
            };
            for b in 0..self.active.blocks {
                let eb = self.coupling(t, q, b);
                for col in 0..RHS_COLS {
                    let v =
                        eb * nalgebra::Vector3::from_fn(|r, _| xq[(3 * b + r) * RHS_COLS + col]);
                    for r in 0..3 {
                        y[(3 * b + r) * RHS_COLS + col] = v[r];
                    }
                }
            }
            let e = &mut head[i];
            sym_mul(e.inv, n, &y, &mut fy);
            for (z, f) in e.z.iter_mut().zip(&fy) {
                *z -= f;
            }
            q = t;
        }
    }
}

/// Entry (i, j) of a packed symmetric matrix.
#[inline]
pub fn sym(a: &[f64], i: usize, j: usize) -> f64 {
    if j <= i {
        a[packed(i, j)]
    } else {
        a[packed(j, i)]
    }
}

/// y = A x for a packed symmetric n x n matrix A and n x 17 row-major x and y.
fn sym_mul(a: &[f64], n: usize, x: &[f64], y: &mut [f64]) {
    y[..n * RHS_COLS].fill(0.0);
    for i in 0..n {
        let row = &a[packed(i, 0)..packed(i, 0) + i + 1];
        let (xi, yi) = (i * RHS_COLS, i * RHS_COLS);
        for (j, &aij) in row.iter().enumerate() {
            let xj = j * RHS_COLS;
            for c in 0..RHS_COLS {
                y[yi + c] += aij * x[xj + c];
            }
            if j < i {
                for c in 0..RHS_COLS {
                    y[xj + c] += aij * x[xi + c];
                }
            }
        }
    }
}

/// What a pass of [`run`] eliminates: the frames' blocks with their right-hand sides
/// ([`Damped::frame`]), or only right-hand sides (filled per frame by the function, n x 17
/// scaled), through the factors a factoring pass left in the buffers.
enum Pass<'a> {
    Factor,
    Rhs(&'a (dyn Fn(usize, &mut [f64]) + Sync)),
}

impl<'a> Damped<'a> {
    /// The damped system of `sys` at `lambda` with its scales.
    fn new(sys: &'a System, lambda: f64) -> Self {
        let active = sys.active;
        let n = active.n();
        let diag_pairs: Vec<usize> = (0..active.blocks)
            .map(|b| sys.pattern.pair(b, b).expect("diagonal blocks are stored"))
            .collect();
        let scale = sys
            .frames
            .iter()
            .map(|fb| {
                (0..n)
                    .map(|i| damp(fb.h[9 * diag_pairs[i / 3] + 4 * (i % 3)], lambda).sqrt())
                    .collect()
            })
            .collect();
        let beta_scale = (0..active.nb())
            .map(|a| damp(sys.hbb[(a, a)], lambda).sqrt())
            .collect();
        Damped {
            sys,
            active,
            scale,
            beta_scale,
        }
    }

    /// One pass over the take's frames: both sweeps at once, the middle frame, and the
    /// back-substitution, leaving X_t in each slot's Z (and, after [`Pass::Factor`], F_t).
    fn run(&self, buf: &mut SolveBuffers, pass: &Pass) -> Option<()> {
        let t_n = self.sys.frames.len();
        let m = t_n / 2;
        let top: Vec<usize> = (0..m).collect();
        let bottom: Vec<usize> = (m + 1..t_n).rev().collect();
        // Slot t is frame t's; the bottom sweep's slots in its (descending) order.
        let mut all = slots(&mut buf.inv[..t_n * PACKED_DIM], &mut buf.z[..t_n * Z_DIM]);
        let mut bottom_slots = all.split_off(m + 1);
        bottom_slots.reverse();
        let mut mid = all.pop().expect("a take has a frame");
        let mut top_slots = all;
        let (up, down) = rayon::join(
            || self.sweep(&top, &mut top_slots, pass),
            || self.sweep(&bottom, &mut bottom_slots, pass),
        );
        up?;
        down?;
        let mut prev = Vec::new();
        if let (Some(&p), Some(e)) = (top.last(), top_slots.last()) {
            prev.push((p, e));
        }
        if let (Some(&p), Some(e)) = (bottom.last(), bottom_slots.last()) {
            prev.push((p, e));
        }
        self.eliminate_after(m, &prev, &mut mid, pass)?;
        let x_mid: &[f64] = mid.z;
        rayon::join(
            || self.back(&top, &mut top_slots, m, x_mid),
            || self.back(&bottom, &mut bottom_slots, m, x_mid),
        );
        Some(())
    }
}

/// Solves the damped system of `sys` (see the module docs) with buffers of its own; returns the
/// full step (per frame 159, then 16 betas; inactive entries zero), or `None` when a block is not
/// positive definite. A fit solving many times uses [`solve_in`].
pub fn solve(sys: &System, lambda: f64) -> Option<Vec<f64>> {
    solve_in(sys, lambda, &mut SolveBuffers::new(sys.frames.len()))
}

/// Checks that `buf` holds the frames of `sys`, and runs the solve single-threaded inside faer.
fn prepare(sys: &System, buf: &SolveBuffers) {
    // Frame blocks are small: faer's own threading only adds overhead here.
    faer::set_global_parallelism(faer::Par::Seq);
    let t_n = sys.frames.len();
    assert!(
        buf.frames() >= t_n,
        "solve buffers for {} frames, system of {t_n}",
        buf.frames()
    );
}

/// [`solve`] in `buf` (of at least the system's frame count).
pub fn solve_in(sys: &System, lambda: f64, buf: &mut SolveBuffers) -> Option<Vec<f64>> {
    prepare(sys, buf);
    let (n, nb) = (sys.active.n(), sys.active.nb());
    let t_n = sys.frames.len();
    let dmp = Damped::new(sys, lambda);
    dmp.run(buf, &Pass::Factor)?;
    // X_t per frame: slot t's Z_t, now solved.
    let x = |t: usize| &buf.z[t * Z_DIM..t * Z_DIM + n * RHS_COLS];
    // Border (scaled): (H_bb + damp - B^T X) db = -g_b - B^T x_g; then frames x = x_g - X db.
    let bs = &dmp.beta_scale;
    let mut db = DVector::zeros(nb);
    if nb > 0 {
        let mut s = DMatrix::from_fn(nb, nb, |a, c| {
            if a == c {
                1.0
            } else {
                sys.hbb[(a, c)] / (bs[a] * bs[c])
            }
        });
        let mut rb = DVector::from_fn(nb, |a, _| -sys.gb[a] / bs[a]);
        for t in 0..t_n {
            let (fb, xt) = (&sys.frames[t], x(t));
            let st = &dmp.scale[t];
            for r in 0..n {
                let brow = &fb.hb[r * BETA_DIM..(r + 1) * BETA_DIM];
                let xr = &xt[r * RHS_COLS..(r + 1) * RHS_COLS];
                for a in 0..nb {
                    let b = brow[a] / (st[r] * bs[a]);
                    rb[a] -= b * xr[BETA_DIM];
                    for c in 0..nb {
                        s[(a, c)] -= b * xr[c];
                    }
                }
            }
        }
        let s = DMatrix::from_fn(nb, nb, |a, c| 0.5 * (s[(a, c)] + s[(c, a)]));
        db = s.cholesky()?.solve(&rb);
    }
    let mut step = vec![0.0; t_n * FRAME_DIM + BETA_DIM];
    for t in 0..t_n {
        let xt = x(t);
        for i in 0..n {
            let xr = &xt[i * RHS_COLS..(i + 1) * RHS_COLS];
            let mut v = xr[BETA_DIM];
            for l in 0..nb {
                v -= xr[l] * db[l];
            }
            step[t * FRAME_DIM + i] = v / dmp.scale[t][i];
        }
    }
    for l in 0..nb {
        step[t_n * FRAME_DIM + l] = db[l] / bs[l];
    }
    step.iter().all(|v| v.is_finite()).then_some(step)
}

/// Unknowns of a take beside its frames and betas, coupled to each frame sparsely: the keypoint
/// offsets of [`super::joint`] (3 columns per offset). Their share of the normal equations:
/// per frame the nonzero 3 x 3 blocks of H_{t,w} (frame block `b`, border columns
/// `3 col .. 3 col + 3`), and per take H_ww (dense) and g_w.
pub struct Border {
    /// The border's unknowns.
    pub width: usize,
    /// Per frame, its coupling blocks.
    pub coupling: Vec<Coupling>,
    /// H_ww.
    pub h: DMatrix<f64>,
    /// g_w.
    pub g: DVector<f64>,
}

/// A frame's nonzero blocks of H_{t,w}: (frame block, border column group, the 3 x 3 block).
pub type Coupling = Vec<(usize, usize, Matrix3<f64>)>;

/// Border columns per right-hand-side pass of [`solve_bordered`] (whole groups of 3 within the
/// 16 border slots of a frame's right-hand sides).
const PASS_COLS: usize = 15;

/// Solves the damped system of `sys` (its betas inactive) with the extra border `w` exactly:
/// the frames are factored once (with the gradient); then per pass of [`PASS_COLS`] border
/// columns their right-hand sides H_{t,w} are eliminated through those factors and folded into
/// the border's Schur complement S = H_ww + damping - sum_t H_{w,t} A^-1 H_{t,w} (the passes
/// keep the memory of a plain solve: 17 columns per frame); S dw = -g_w - H_{w,t} x_g; and one
/// last pass gives the frames' step x = x_g - A^-1 H_{t,w} dw. Returns the full step (as
/// [`solve`]) and the border's, or `None` where a block is not positive definite.
pub fn solve_bordered(
    sys: &System,
    w: &Border,
    lambda: f64,
    buf: &mut SolveBuffers,
) -> Option<(Vec<f64>, Vec<f64>)> {
    assert!(!sys.active.betas, "a bordered solve holds the betas");
    prepare(sys, buf);
    let n = sys.active.n();
    let t_n = sys.frames.len();
    let dmp = Damped::new(sys, lambda);
    dmp.run(buf, &Pass::Factor)?;
    let ws: Vec<f64> = (0..w.width)
        .map(|a| damp(w.h[(a, a)], lambda).sqrt())
        .collect();
    // The scaled H_{t,w} blocks, once for every pass.
    let coupling: Vec<Coupling> = w
        .coupling
        .iter()
        .zip(&dmp.scale)
        .map(|(c, st)| {
            c.iter()
                .map(|&(b, g, ref m)| {
                    let sm = Matrix3::from_fn(|r, q| m[(r, q)] / (st[3 * b + r] * ws[3 * g + q]));
                    (b, g, sm)
                })
                .collect()
        })
        .collect();
    let x_g: Vec<Vec<f64>> = (0..t_n)
        .map(|t| {
            (0..n)
                .map(|i| buf.z[t * Z_DIM + i * RHS_COLS + BETA_DIM])
                .collect()
        })
        .collect();
    let mut s = DMatrix::from_fn(w.width, w.width, |a, c| {
        if a == c {
            1.0
        } else {
            w.h[(a, c)] / (ws[a] * ws[c])
        }
    });
    let mut rw = DVector::from_fn(w.width, |a, _| -w.g[a] / ws[a]);
    for (ct, xt) in coupling.iter().zip(&x_g) {
        for &(b, g, ref sm) in ct {
            let v = sm.transpose() * nalgebra::Vector3::from_fn(|r, _| xt[3 * b + r]);
            for q in 0..3 {
                rw[3 * g + q] -= v[q];
            }
        }
    }
    for c0 in (0..w.width).step_by(PASS_COLS) {
        let cols = PASS_COLS.min(w.width - c0);
        let fill = |t: usize, rhs: &mut [f64]| {
            for &(b, g, ref sm) in &coupling[t] {
                if 3 * g < c0 || 3 * g >= c0 + cols {
                    continue;
                }
                for r in 0..3 {
                    for q in 0..3 {
                        rhs[(3 * b + r) * RHS_COLS + 3 * g + q - c0] = sm[(r, q)];
                    }
                }
            }
        };
        dmp.run(buf, &Pass::Rhs(&fill))?;
        for (t, ct) in coupling.iter().enumerate() {
            let xt = &buf.z[t * Z_DIM..t * Z_DIM + n * RHS_COLS];
            for &(b, g, ref sm) in ct {
                for c in 0..cols {
                    let xb = nalgebra::Vector3::from_fn(|r, _| xt[(3 * b + r) * RHS_COLS + c]);
                    let v = sm.transpose() * xb;
                    for q in 0..3 {
                        s[(3 * g + q, c0 + c)] -= v[q];
                    }
                }
            }
        }
    }
    let s = DMatrix::from_fn(w.width, w.width, |a, c| 0.5 * (s[(a, c)] + s[(c, a)]));
    let dw = s.cholesky()?.solve(&rw);
    let push = |t: usize, rhs: &mut [f64]| {
        for &(b, g, ref sm) in &coupling[t] {
            let v = sm * nalgebra::Vector3::new(dw[3 * g], dw[3 * g + 1], dw[3 * g + 2]);
            for r in 0..3 {
                rhs[(3 * b + r) * RHS_COLS] += v[r];
            }
        }
    };
    dmp.run(buf, &Pass::Rhs(&push))?;
    let mut step = vec![0.0; t_n * FRAME_DIM + BETA_DIM];
    for t in 0..t_n {
        for i in 0..n {
            let y = buf.z[t * Z_DIM + i * RHS_COLS];
            step[t * FRAME_DIM + i] = (x_g[t][i] - y) / dmp.scale[t][i];
        }
    }
    let sw: Vec<f64> = (0..w.width).map(|a| dw[a] / ws[a]).collect();
    (step.iter().chain(&sw).all(|v| v.is_finite())).then_some((step, sw))
}
