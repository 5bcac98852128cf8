//! The fit's linear solve on the GPU (f32): preconditioned conjugate gradients over the whole
//! take, the twin of [`crate::fit::pcg`] (same damping, preconditioner, recurrences and stopping
//! rule).
//!
//! # Layout of [`GpuSystem`] (also in `shaders/fit/system.wgsl`)
//! All floats are f32. Per frame 159 unknowns (53 blocks of 3: translation, then the 52 joint
//! rotations), per take 16 betas; a full vector holds T * 159 + 16 floats, frame t's unknown i at
//! `t * 159 + i`, beta a at `T * 159 + a`.
//! - `frames[c]`: frames `[c * chunk_frames, min(T, (c + 1) * chunk_frames))`, each
//!   [`FRAME_FLOATS`] = 159 * 159 + 159 * 16 floats from `f * FRAME_FLOATS` (f the frame's index
//!   within the chunk): H_tt row-major 159 x 159, then H_tb row-major 159 x 16;
//! - `grad`: T * 159 + 16 floats, every g_t then g_b;
//! - `off`: max(T - 1, 1) * 53 * 9 floats; pair (t, t + 1) from `t * 477`, block b from
//!   `t * 477 + 9 b`, row-major 3 x 3: H_{t,t+1} restricted to unknowns 3b..3b+3 of frame t (rows)
//!   and of frame t + 1 (columns);
//! - `hbb`: 16 * 16 floats, H_bb row-major;
//! - `active`: 160 u32: per frame unknown i (0..159) 1 if it is optimised, 0 if held at 0; then the
//!   betas' flag. Inactive rows and columns are ignored but must be finite. Written through
//!   [`GpuSystem::set_active`], which also tells the solver whether the betas take part.
//!
//! The matrices are undamped; [`solve`] damps every active diagonal entry d to
//! d (1 + lambda) + 1e-9.
//!
//! # Preconditioner
//! As in [`crate::fit::pcg`] (the mathematics are there): setup stores explicit inverses
//! (`shaders/fit/pcg_blocks.wgsl`), per frame D_t^-1 and W_t = (M_F^-1 B)_t in chunks laid out
//! like the frame blocks, and S^-1 of the betas' Schur complement, so that applying M^-1 is
//! matrix-vector products, one thread per row and no dependency chain:
//! z_b = S^-1 (r_b - sum_t W_t^T r_t), then z_F = M_F^-1 (r_F - B z_b) by the frames' sweep, one
//! pass of D_t^-1 over every frame ([`Preconditioner::Arrowhead`]) or three over alternate frames
//! ([`Preconditioner::RedBlack`]: even frames alone, odd frames coupled to them, even frames
//! coupled to the odd ones). The border (W, the shares of S, the `border` pass) is left out for
//! [`Preconditioner::BlockJacobi`] and whenever the betas are inactive (W = 0, S = damped H_bb).
//!
//! # Kernels and dispatches (per solve)
//! Frame-block kernels run one dispatch per chunk, one workgroup per frame they take (all, or one
//! parity for a red-black pass; a 2-D grid past the device's per-dimension limit), binding that
//! chunk's buffers with its first frame in the uniform; `betas` entries run one workgroup after
//! the chunks. With c chunks and s sweep passes (1, or 3 for red-black):
//! - Setup (`fit/pcg_setup`, once): `frames`, per frame the damped block's Cholesky factor and its
//!   inverse in place (one thread per row); with the border, s `border` passes forming W by the
//!   sweep on B's 16 columns (reading the neighbouring chunks' W across a chunk edge) and each
//!   frame's share of S; `betas`, S and S^-1 in one workgroup; r = -g. (1 + s) c + 1 dispatches
//!   with the border, c + 1 without.
//! - Iteration: matvec (`fit/pcg_matvec`, c + 1), dot products and scalars (a grid-stride pass of
//!   up to 256 workgroups, `fit/pcg_reduce`, and one workgroup, `fit/pcg_scalars`, that finishes
//!   the sums and updates alpha, beta and the residual on the device), x and r updates
//!   (`fit/pcg_update`, one thread per entry), preconditioner (`fit/pcg_precond`: with the border
//!   `border` per chunk; `betas`; s `frames` passes per chunk), dots and scalars, p update:
//!   9 + (2 + s) c dispatches with the border, 9 + (1 + s) c without, and no readback.
//!
//! # Convergence checks
//! [`PcgOptions::check_every`] iterations are recorded per submission; then one 16-byte readback
//! (relative residual, iterations, status, done) decides whether to go on. Once the residual falls
//! below the tolerance the device sets alpha = beta = 0, so the rest of a batch leaves the step
//! unchanged and the iteration count is exact.

use super::context::{grid, GpuContext, Kernel};
use crate::error::{Error, Result};
use crate::fit::layout::{Active, BETA_DIM, BLOCKS, FRAME_DIM};
use crate::fit::pcg::{PcgOptions, PcgStats, Preconditioner};
use crate::fit::system::System;
use bytemuck::{Pod, Zeroable};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// Floats per frame in a frame-block chunk: H_tt, then H_tb.
pub const FRAME_FLOATS: usize = FRAME_DIM * FRAME_DIM + FRAME_DIM * BETA_DIM;
/// Floats per pair of neighbouring frames in `off`.
pub const OFF_FLOATS: usize = BLOCKS * 9;
/// Entries of `active`.
pub const ACTIVE_LEN: usize = FRAME_DIM + 1;
/// Largest default chunk (frames), whatever the binding limit allows.
pub const MAX_CHUNK_FRAMES: usize = 1024;

/// Floats of a frame's share of the Schur complement (upper triangle of 16 x 16; pcg_setup.wgsl).
const SHARE_FLOATS: usize = BETA_DIM * (BETA_DIM + 1) / 2;
const REDUCE: usize = 256;
// Scalar slots (fit/pcg.wgsl).
const SCALARS: usize = 16;
const S_RES: u64 = 4;
const S_PRED: u64 = 8;
const STATUS_NOT_PD: f32 = 1.0;
// Modes (fit/pcg_scalars.wgsl, fit/pcg_update.wgsl).
const MODE_INIT: u32 = 0;
const MODE_ALPHA: u32 = 1;
const MODE_BETA: u32 = 2;
const MODE_PRED: u32 = 3;
const UPDATE_ADD: u32 = 0;
const UPDATE_SUB: u32 = 1;
const UPDATE_XPBY: u32 = 2;
// Sweep passes (fit/pcg_blocks.wgsl).
const SWEEP_ALONE: u32 = 0;
const SWEEP_COUPLED: u32 = 1;

/// Which frames of each chunk a frame-block dispatch takes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Frames {
    All,
    /// The frames t with t % 2 == parity.
    Parity(usize),
}

/// The passes of the frames' sweep M_F^-1: the frames each takes and its SWEEP_* mode.
fn sweep(precond: Preconditioner) -> &'static [(Frames, u32)] {
    match precond {
        Preconditioner::BlockJacobi | Preconditioner::Arrowhead => &[(Frames::All, SWEEP_ALONE)],
        Preconditioner::RedBlack => &[
            (Frames::Parity(0), SWEEP_ALONE),
            (Frames::Parity(1), SWEEP_COUPLED),
            (Frames::Parity(0), SWEEP_COUPLED),
        ],
    }
}

/// Uniform parameters of the PCG kernels (mirrors `PcgParams` in fit/pcg.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct PcgParams {
    frame0: u32,
    count: u32,
    frames: u32,
    n: u32,
    lambda: f32,
    eps: f32,
    mode: u32,
    groups: u32,
    tol: f32,
    border: u32,
    first: u32,
    step: u32,
    chunk: u32,
    _pad: [u32; 3],
}

/// The normal equations of a take on the device, in the layout of the module docs.
pub struct GpuSystem {
    /// Frames T.
    pub num_frames: usize,
    /// Frames per chunk of `frames`.
    pub chunk_frames: usize,
    /// Frame blocks, in chunks.
    pub frames: Vec<wgpu::Buffer>,
    /// g: T * 159 + 16.
    pub grad: wgpu::Buffer,
    /// H_{t,t+1} blocks: max(T - 1, 1) * 477.
    pub off: wgpu::Buffer,
    /// H_bb: 16 * 16.
    pub hbb: wgpu::Buffer,
    /// 160 flags (u32), written by [`GpuSystem::set_active`].
    pub active: wgpu::Buffer,
    betas: AtomicBool,
    work: Mutex<Option<Workspace>>,
}

/// The solver's device buffers, allocated on the first solve.
struct Workspace {
    /// Per chunk D_t^-1 and W_t (layout of the frame blocks).
    inverses: Vec<wgpu::Buffer>,
    /// S^-1, 16 x 16.
    schur: wgpu::Buffer,
    /// Per frame its share of S (SHARE_FLOATS).
    shares: wgpu::Buffer,
    /// Binds where a chunk has no neighbouring chunk.
    none: wgpu::Buffer,
    r: wgpu::Buffer,
    z: wgpu::Buffer,
    p: wgpu::Buffer,
    q: wgpu::Buffer,
    partial: wgpu::Buffer,
    dots: wgpu::Buffer,
    scalars: wgpu::Buffer,
}

fn bytes(floats: usize) -> u64 {
    (floats * 4) as u64
}

impl GpuSystem {
    /// Zeroed buffers for a take of `frames` frames, chunked to the device's binding limit.
    pub fn new_empty(ctx: &GpuContext, frames: usize) -> Result<Self> {
        let by_binding = (ctx.max_binding() / bytes(FRAME_FLOATS)) as usize;
        Self::with_chunk_frames(ctx, frames, by_binding.clamp(1, MAX_CHUNK_FRAMES))
    }

    /// Zeroed buffers with at most `chunk_frames` frames per chunk (tests force small chunks).
    pub fn with_chunk_frames(ctx: &GpuContext, frames: usize, chunk_frames: usize) -> Result<Self> {
        if frames == 0 || chunk_frames == 0 {
            return Err(Error::usage(format!(
                "GPU system: {frames} frames in chunks of {chunk_frames}: both must be positive"
            )));
        }
        let chunk_frames = chunk_frames.min(frames);
        let n = frames * FRAME_DIM + BETA_DIM;
        let off_floats = frames.saturating_sub(1).max(1) * OFF_FLOATS;
        let largest = bytes(chunk_frames * FRAME_FLOATS)
            .max(bytes(n))
            .max(bytes(off_floats));
        if largest > ctx.max_binding() {
            return Err(Error::gpu(format!(
                "a take of {frames} frames needs a {largest}-byte binding; the device allows {}",
                ctx.max_binding()
            )));
        }
        let frame_bufs = (0..frames.div_ceil(chunk_frames))
            .map(|c| {
                let count = chunk_frames.min(frames - c * chunk_frames);
                ctx.storage("fit frame blocks", bytes(count * FRAME_FLOATS))
            })
            .collect();
        Ok(GpuSystem {
            num_frames: frames,
            chunk_frames,
            frames: frame_bufs,
            grad: ctx.storage("fit gradient", bytes(n)),
            off: ctx.storage("fit coupling", bytes(off_floats)),
            hbb: ctx.storage("fit H_bb", bytes(BETA_DIM * BETA_DIM)),
            active: ctx.storage("fit active", bytes(ACTIVE_LEN)),
            betas: AtomicBool::new(false),
            work: Mutex::new(None),
        })
    }

    /// A device copy of `sys` (default chunks).
    pub fn upload(ctx: &GpuContext, sys: &System) -> Result<Self> {
        let g = Self::new_empty(ctx, sys.frames.len())?;
        g.write(ctx, sys)?;
        Ok(g)
    }

    /// A device copy of `sys` with at most `chunk_frames` frames per chunk.
    pub fn upload_chunked(ctx: &GpuContext, sys: &System, chunk_frames: usize) -> Result<Self> {
        let g = Self::with_chunk_frames(ctx, sys.frames.len(), chunk_frames)?;
        g.write(ctx, sys)?;
        Ok(g)
    }

    /// Frames `[start, end)` of chunk `c`.
    pub fn chunk_range(&self, c: usize) -> std::ops::Range<usize> {
        let start = c * self.chunk_frames;
        start..(start + self.chunk_frames).min(self.num_frames)
    }

    /// Overwrites the device copy with `sys` (same number of frames).
    pub fn write(&self, ctx: &GpuContext, sys: &System) -> Result<()> {
        let t_n = self.num_frames;
        let bad = |field: &str, expected: String| {
            Err(Error::invalid("normal equations", field, expected))
        };
        if sys.frames.len() != t_n {
            return bad(
                "frames",
                format!("{t_n} frames, found {}", sys.frames.len()),
            );
        }
        if sys.off.len() != t_n - 1 {
            return bad("off", format!("{} pairs, found {}", t_n - 1, sys.off.len()));
        }
        if sys.hbb.shape() != (BETA_DIM, BETA_DIM) || sys.gb.len() != BETA_DIM {
            return bad("hbb, gb", format!("{BETA_DIM} x {BETA_DIM} and {BETA_DIM}"));
        }
        for (t, fb) in sys.frames.iter().enumerate() {
            if fb.h.len() != FRAME_DIM * FRAME_DIM
                || fb.hb.len() != FRAME_DIM * BETA_DIM
                || fb.g.len() != FRAME_DIM
            {
                return bad(
                    &format!("frame {t}"),
                    "159 x 159, 159 x 16 and 159 values".into(),
                );
            }
        }
        for (c, buf) in self.frames.iter().enumerate() {
            let data: Vec<f32> = sys.frames[self.chunk_range(c)]
                .iter()
                .flat_map(|fb| fb.h.iter().chain(&fb.hb))
                .map(|&x| x as f32)
                .collect();
            ctx.write(buf, &data);
        }
        let grad: Vec<f32> = sys
            .frames
            .iter()
            .flat_map(|fb| &fb.g)
            .chain(sys.gb.iter())
            .map(|&x| x as f32)
            .collect();
        ctx.write(&self.grad, &grad);
        let row_major = |m: &nalgebra::Matrix3<f64>| {
            let m = *m;
            (0..9).map(move |k| m[(k / 3, k % 3)] as f32)
        };
        let off: Vec<f32> = sys.off.iter().flatten().flat_map(row_major).collect();
        ctx.write(&self.off, &off);
        let hbb: Vec<f32> = (0..BETA_DIM * BETA_DIM)
            .map(|k| sys.hbb[(k / BETA_DIM, k % BETA_DIM)] as f32)
            .collect();
        ctx.write(&self.hbb, &hbb);
        self.set_active(ctx, &sys.active);
        ctx.check()
    }

    /// Writes the `active` flags of `active`, and notes for the solver whether the betas take
    /// part (the preconditioner keeps their border only then).
    pub fn set_active(&self, ctx: &GpuContext, active: &Active) {
        let mut flags: Vec<u32> = (0..FRAME_DIM)
            .map(|i| active.blocks[i / 3] as u32)
            .collect();
        flags.push(active.betas as u32);
        ctx.write(&self.active, &flags);
        self.betas.store(active.betas, Ordering::Relaxed);
    }

    fn vector_len(&self) -> usize {
        self.num_frames * FRAME_DIM + BETA_DIM
    }

    fn workspace(&self, ctx: &GpuContext) -> Workspace {
        let n = self.vector_len();
        let vector = |label| ctx.storage(label, bytes(n));
        Workspace {
            inverses: (0..self.frames.len())
                .map(|c| {
                    ctx.storage(
                        "pcg inverses",
                        bytes(self.chunk_range(c).len() * FRAME_FLOATS),
                    )
                })
                .collect(),
            schur: ctx.storage("pcg Schur inverse", bytes(BETA_DIM * BETA_DIM)),
            shares: ctx.storage("pcg Schur shares", bytes(self.num_frames * SHARE_FLOATS)),
            none: ctx.storage("pcg no chunk", 4),
            r: vector("pcg r"),
            z: vector("pcg z"),
            p: vector("pcg p"),
            q: vector("pcg q"),
            partial: ctx.storage("pcg border shares", bytes(self.num_frames * BETA_DIM)),
            dots: ctx.storage("pcg dots", bytes(2 * REDUCE)),
            scalars: ctx.storage("pcg scalars", bytes(SCALARS)),
        }
    }
}

/// One prepared dispatch.
struct Pass {
    kernel: Arc<Kernel>,
    bind: wgpu::BindGroup,
    grid: (u32, u32),
}

/// Builds passes for one solve: the kernels, the uniforms and their bind groups.
struct Recorder<'a> {
    ctx: &'a GpuContext,
    sys: &'a GpuSystem,
    base: PcgParams,
    sweep: &'static [(Frames, u32)],
}

impl<'a> Recorder<'a> {
    /// Damping d (1 + lambda) + eps, stopping tolerance `tol`, preconditioner `precond` (its
    /// border kept when the betas are active).
    fn new(
        ctx: &'a GpuContext,
        sys: &'a GpuSystem,
        [lambda, eps, tol]: [f32; 3],
        precond: Preconditioner,
    ) -> Self {
        let n = sys.vector_len();
        let border = precond != Preconditioner::BlockJacobi && sys.betas.load(Ordering::Relaxed);
        Recorder {
            ctx,
            sys,
            sweep: sweep(precond),
            base: PcgParams {
                frames: sys.num_frames as u32,
                n: n as u32,
                lambda,
                eps,
                groups: n.div_ceil(REDUCE * 4).clamp(1, REDUCE) as u32,
                tol,
                border: border as u32,
                step: 1,
                chunk: sys.chunk_frames as u32,
                ..Default::default()
            },
        }
    }

    fn uniform(&self, f: impl FnOnce(&mut PcgParams)) -> wgpu::Buffer {
        let mut p = self.base;
        f(&mut p);
        self.ctx.uniform("pcg params", &p)
    }

    /// A dispatch of `groups` workgroups; `buffers[i]` is bound to binding i where the entry uses
    /// it.
    fn pass(
        &self,
        shader: &str,
        entry: &str,
        buffers: &[&wgpu::Buffer],
        groups: usize,
    ) -> Result<Pass> {
        let kernel = self.ctx.kernel(shader, entry)?;
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .filter(|(i, _)| kernel.used.contains(&(*i as u32)))
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bind = self
            .ctx
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(&kernel.label),
                layout: &kernel.layout,
                entries: &entries,
            });
        let grid = grid(
            groups as u32,
            self.ctx.limits.max_compute_workgroups_per_dimension,
        );
        Ok(Pass { kernel, bind, grid })
    }

    /// Frame-block entry `entry` over `frames` of every chunk in mode `mode`, one workgroup per
    /// frame; `per_chunk(c)` gives chunk c's buffers after the uniform.
    fn chunks<'b>(
        &self,
        shader: &str,
        entry: &str,
        (frames, mode): (Frames, u32),
        per_chunk: impl Fn(usize) -> Vec<&'b wgpu::Buffer>,
    ) -> Result<Vec<Pass>> {
        let mut out = Vec::new();
        for c in 0..self.sys.frames.len() {
            let range = self.sys.chunk_range(c);
            let (first, step) = match frames {
                Frames::All => (0, 1),
                Frames::Parity(parity) => ((range.start + parity) % 2, 2),
            };
            let count = range.len().saturating_sub(first).div_ceil(step);
            if count == 0 {
                continue;
            }
            let u = self.uniform(|p| {
                p.frame0 = range.start as u32;
                p.count = count as u32;
                p.first = first as u32;
                p.step = step as u32;
                p.mode = mode;
            });
            let mut bufs = vec![&u];
            bufs.extend(per_chunk(c));
            out.push(self.pass(shader, entry, &bufs, count)?);
        }
        Ok(out)
    }

    /// Entry `entry` as one workgroup with `buffers` after the uniform.
    fn once(&self, shader: &str, entry: &str, buffers: &[&wgpu::Buffer]) -> Result<Pass> {
        let u = self.uniform(|_| ());
        let mut bufs = vec![&u];
        bufs.extend_from_slice(buffers);
        self.pass(shader, entry, &bufs, 1)
    }

    /// Setup: the preconditioner's inverses and r = -g.
    fn setup(&self, w: &Workspace) -> Result<Vec<Pass>> {
        let s = self.sys;
        let shader = "fit/pcg_setup.wgsl";
        let chunk = |c: usize| {
            let prev = c.checked_sub(1).map_or(&w.none, |p| &w.inverses[p]);
            let next = w.inverses.get(c + 1).unwrap_or(&w.none);
            vec![
                &s.frames[c],
                &s.active,
                &s.grad,
                &w.inverses[c],
                &w.r,
                &w.scalars,
                &w.shares,
                &s.off,
                prev,
                next,
            ]
        };
        let mut out = self.chunks(shader, "frames", (Frames::All, SWEEP_ALONE), chunk)?;
        if self.base.border != 0 {
            for &pass in self.sweep {
                out.extend(self.chunks(shader, "border", pass, chunk)?);
            }
        }
        out.push(self.once(
            shader,
            "betas",
            &[
                &s.hbb, &s.active, &s.grad, &w.schur, &w.r, &w.scalars, &w.shares,
            ],
        )?);
        Ok(out)
    }

    /// z = M^-1 r.
    fn precond(&self, w: &Workspace) -> Result<Vec<Pass>> {
        let s = self.sys;
        let shader = "fit/pcg_precond.wgsl";
        let chunk = |c: usize| {
            vec![
                &w.inverses[c],
                &s.active,
                &w.r,
                &w.z,
                &w.partial,
                &s.frames[c],
                &s.off,
            ]
        };
        let mut out = Vec::new();
        if self.base.border != 0 {
            out.extend(self.chunks(shader, "border", (Frames::All, SWEEP_ALONE), chunk)?);
        }
        out.push(self.once(
            shader,
            "betas",
            &[&w.schur, &s.active, &w.r, &w.z, &w.partial],
        )?);
        for &pass in self.sweep {
            out.extend(self.chunks(shader, "frames", pass, chunk)?);
        }
        Ok(out)
    }

    /// q = A x.
    fn matvec(&self, w: &Workspace, x: &wgpu::Buffer) -> Result<Vec<Pass>> {
        let s = self.sys;
        let shader = "fit/pcg_matvec.wgsl";
        let mut out = self.chunks(shader, "frames", (Frames::All, SWEEP_ALONE), |c| {
            vec![&s.frames[c], &s.active, x, &w.q, &w.partial, &s.off]
        })?;
        out.push(self.once(shader, "betas", &[&s.hbb, &s.active, x, &w.q, &w.partial])?);
        Ok(out)
    }

    /// The two dot products (u.v, u.w) into `dots`, then the scalar recurrence `mode`.
    fn dots(&self, ws: &Workspace, mode: u32, [u, v, w]: [&wgpu::Buffer; 3]) -> Result<Vec<Pass>> {
        let groups = self.base.groups as usize;
        let pu = self.uniform(|_| ());
        let pm = self.uniform(|p| p.mode = mode);
        Ok(vec![
            self.pass(
                "fit/pcg_reduce.wgsl",
                "main",
                &[&pu, u, v, w, &ws.dots],
                groups,
            )?,
            self.pass(
                "fit/pcg_scalars.wgsl",
                "main",
                &[&pm, &ws.dots, &ws.scalars],
                1,
            )?,
        ])
    }

    /// y = update(x, y) (UPDATE_*).
    fn update(
        &self,
        ws: &Workspace,
        mode: u32,
        x: &wgpu::Buffer,
        y: &wgpu::Buffer,
    ) -> Result<Pass> {
        let u = self.uniform(|p| p.mode = mode);
        let groups = self.sys.vector_len().div_ceil(REDUCE);
        self.pass(
            "fit/pcg_update.wgsl",
            "main",
            &[&u, &ws.scalars, x, y],
            groups,
        )
    }
}

fn record<'p>(enc: &mut wgpu::CommandEncoder, passes: impl IntoIterator<Item = &'p Pass>) {
    for p in passes {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(&p.kernel.label),
            timestamp_writes: None,
        });
        pass.set_pipeline(&p.kernel.pipeline);
        pass.set_bind_group(0, &p.bind, &[]);
        pass.dispatch_workgroups(p.grid.0, p.grid.1, 1);
    }
}

/// Solves the damped system of `sys` by PCG with `opts.precond` on the device; returns the step (a
/// new buffer of T * 159 + 16 f32, inactive entries 0) and how the iteration ended. One solve per
/// system runs at a time (the solver's buffers live with the system).
pub fn solve(
    ctx: &GpuContext,
    sys: &GpuSystem,
    lambda: f64,
    opts: &PcgOptions,
) -> Result<(wgpu::Buffer, PcgStats)> {
    let mut guard = sys.work.lock().unwrap_or_else(|p| p.into_inner());
    let ws = guard.get_or_insert_with(|| sys.workspace(ctx));
    let x = ctx.storage("pcg step", bytes(sys.vector_len()));
    let rec = Recorder::new(
        ctx,
        sys,
        [lambda as f32, 1e-9, opts.tol as f32],
        opts.precond,
    );
    let setup = rec.setup(ws)?;
    let precond = rec.precond(ws)?;
    let new_p = [rec.update(ws, UPDATE_XPBY, &ws.z, &ws.p)?];
    let init = rec.dots(ws, MODE_INIT, [&ws.r, &ws.z, &ws.r])?;
    let matvec = rec.matvec(ws, &ws.p)?;
    let alpha = rec.dots(ws, MODE_ALPHA, [&ws.p, &ws.q, &ws.q])?;
    let x_r = [
        rec.update(ws, UPDATE_ADD, &ws.p, &x)?,
        rec.update(ws, UPDATE_SUB, &ws.q, &ws.r)?,
    ];
    let beta = rec.dots(ws, MODE_BETA, [&ws.r, &ws.z, &ws.r])?;
    let iteration: Vec<&Pass> = [
        &matvec[..],
        &alpha[..],
        &x_r[..],
        &precond[..],
        &beta[..],
        &new_p[..],
    ]
    .into_iter()
    .flatten()
    .collect();

    // Start: scalars and p zero (beta = 0 makes the first p = z).
    ctx.write(&ws.scalars, &[0f32; SCALARS]);
    let mut enc = ctx.encoder();
    enc.clear_buffer(&ws.p, 0, None);
    record(
        &mut enc,
        [&setup[..], &precond[..], &new_p[..], &init[..]]
            .into_iter()
            .flatten(),
    );
    ctx.queue.submit(Some(enc.finish()));
    let mut recorded = 0;
    let mut state = read_state(ctx, ws)?;
    while state.done == 0.0 && state.status == 0.0 && recorded < opts.max_iters {
        let batch = opts.check_every.max(1).min(opts.max_iters - recorded);
        let mut enc = ctx.encoder();
        for _ in 0..batch {
            record(&mut enc, iteration.iter().copied());
        }
        ctx.queue.submit(Some(enc.finish()));
        recorded += batch;
        state = read_state(ctx, ws)?;
    }
    if state.status != 0.0 {
        return Err(Error::Numerical(if state.status == STATUS_NOT_PD {
            "fit (GPU): a damped block of the normal equations (or the betas' Schur complement) \
             is not positive definite in f32"
                .into()
        } else {
            format!(
                "fit (GPU): PCG breakdown after {} iterations (p.Ap not positive)",
                state.iters
            )
        }));
    }
    Ok((
        x,
        PcgStats {
            iterations: state.iters as usize,
            residual: state.res as f64,
            converged: state.done != 0.0,
        },
    ))
}

/// The device's view of a running solve (slots S_RES..=S_DONE).
struct State {
    res: f32,
    iters: f32,
    status: f32,
    done: f32,
}

fn read_state(ctx: &GpuContext, ws: &Workspace) -> Result<State> {
    let s: Vec<f32> = ctx.read(&ws.scalars, S_RES, 4)?;
    match s[..] {
        [res, iters, status, done] => Ok(State {
            res,
            iters,
            status,
            done,
        }),
        _ => Err(Error::gpu("pcg: short scalar readback")),
    }
}

/// The model's predicted cost decrease -g.x - x.H.x / 2 (undamped H) for a step on the device
/// (T * 159 + 16 f32, zero at inactive unknowns, as [`solve`] returns it): one matvec and two dots.
pub fn predicted_decrease(ctx: &GpuContext, sys: &GpuSystem, step: &wgpu::Buffer) -> Result<f64> {
    let mut guard = sys.work.lock().unwrap_or_else(|p| p.into_inner());
    let ws = guard.get_or_insert_with(|| sys.workspace(ctx));
    let rec = Recorder::new(ctx, sys, [0.0; 3], Preconditioner::BlockJacobi);
    let mut passes = rec.matvec(ws, step)?;
    passes.extend(rec.dots(ws, MODE_PRED, [step, &sys.grad, &ws.q])?);
    let mut enc = ctx.encoder();
    record(&mut enc, &passes);
    ctx.queue.submit(Some(enc.finish()));
    let v: Vec<f32> = ctx.read(&ws.scalars, S_PRED, 1)?;
    v.first()
        .map(|&x| x as f64)
        .ok_or_else(|| Error::gpu("pcg: short scalar readback"))
}
