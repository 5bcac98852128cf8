//! The GPU fitting engine: the problem uploaded once, then per Levenberg-Marquardt iteration the
//! normal equations built by `fit/linearize.wgsl` (one workgroup per frame, per buffer chunk), the
//! per-take sums by `fit/reduce.wgsl`, the damped system solved by PCG
//! ([`super::fit_solve`]), the candidate formed by `fit/update.wgsl` and its cost by
//! `fit/cost.wgsl`. Only the costs come back to the host. Everything is f32 in a take-local frame
//! (world minus the mean camera centre).
//!
//! # Buffers
//! - `state`, `candidate`: T * 159 + 16 floats each: per frame the local translation and the 52
//!   axis-angles, then the betas;
//! - `model_f` / `model_u`: the model's fit view (offsets in shaders/fit/layout.wgsl);
//! - `data[c]`: per frame of chunk c (the system's chunks), V * 67 * (x, y, weight), then the
//!   triangulated points 67 * (x, y, z, valid) and the head (x, y, z, valid), take-local;
//! - `cams`: the observation cameras, take-local;
//! - `scratch`: per frame of a chunk, d o_j / d betas (52 x 3 x 16);
//! - `partial`: per frame H_bb (256), g_b (16) and the cost, summed by the reduction.

use super::camera::GpuCamera;
use super::context::GpuContext;
use super::fit_solve::{self, GpuSystem};
use crate::error::{Error, Result};
use crate::fit::kinematics::FitModel;
use crate::fit::layout::{Active, BETA_DIM, BLOCKS, FRAME_DIM};
use crate::fit::pcg::PcgOptions;
use crate::fit::{FitEngine, FitProblem, FitState, PointSet, Terms};
use crate::model::{NUM_JOINTS, NUM_KEYPOINTS, NUM_POSE_DIRS};
use bytemuck::{Pod, Zeroable};
use nalgebra::Vector3;

const PARTIAL_STRIDE: usize = 288;
const DODB_STRIDE: usize = 2496;
const MAX_WEIGHTS: usize = 16;
const MF_VERT_TEMPLATE: usize = 2652;
const MF_VERT_SHAPE: usize = 2715;
const MF_VERT_POSE: usize = 3723;
const MF_VERT_WEIGHTS: usize = 32640;
const MF_COMBO_COEF: usize = 33312;
const MF_LIMITS: usize = 33516;
const MF_PRIOR_MEAN: usize = 33822;
const MF_PRIOR_FACTOR: usize = 33975;
const MU_COMBO_JOINT: usize = 21;
const MU_COMBO_COUNT: usize = 225;
const MU_POINT_DEPS: usize = 293;
const MU_JOINT_DEPS: usize = 429;
const MU_VERT_POSE_JOINTS: usize = 575;
const MU_LEN: usize = 617;
/// Shared memory the fit kernels need, bytes.
const WORKGROUP_BYTES: u32 = 20 * 1024;

/// Uniform parameters of the fit kernels (mirrors `FitParams` in shaders/fit/params.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct FitParams {
    frames: u32,
    chunk_start: u32,
    chunk_frames: u32,
    views: u32,
    per_frame_cams: u32,
    point_set: u32,
    has_tri: u32,
    has_head: u32,
    prior_dim: u32,
    active_betas: u32,
    active_lo: u32,
    active_hi: u32,
    _pad0: u32,
    cost_only: u32,
    _pad1: u32,
    _pad2: u32,
    robust_mult: f32,
    w_2d: f32,
    sigma_2d_px: f32,
    robust_body_px: f32,
    robust_hand_px: f32,
    w_3d: f32,
    sigma_3d: f32,
    robust_3d: f32,
    w_head: f32,
    sigma_head: f32,
    robust_head: f32,
    smooth_wsq: f32,
    sigma_rot: f32,
    sigma_trans: f32,
    sigma_pose_body: f32,
    sigma_pose_hand: f32,
    sigma_limits: f32,
    sigma_betas: f32,
    _pad3: f32,
    _pad4: f32,
}

fn mask64(bits: impl Iterator<Item = usize>) -> (u32, u32) {
    let mut m = 0u64;
    for b in bits {
        m |= 1 << b;
    }
    (m as u32, (m >> 32) as u32)
}

/// The model's fit view packed for the shaders.
fn pack_model(p: &FitProblem) -> Result<(Vec<f32>, Vec<u32>)> {
    let fm: &FitModel = &p.model;
    let mut f = vec![0f32; MF_PRIOR_FACTOR + p.prior.as_ref().map_or(0, |pr| pr.dim * pr.dim)];
    for j in 0..NUM_JOINTS {
        for c in 0..3 {
            f[(j * 3 + c) * 17] = fm.j_template[j][c] as f32;
            for l in 0..BETA_DIM {
                f[(j * 3 + c) * 17 + 1 + l] = fm.j_shapedirs[j][(c, l)] as f32;
            }
        }
    }
    let mut u = vec![0u32; MU_LEN];
    for (v, vk) in fm.vertices.iter().enumerate() {
        if vk.weights.len() > MAX_WEIGHTS {
            return Err(Error::gpu(format!(
                "the GPU fit supports up to {MAX_WEIGHTS} skinning weights per vertex keypoint; vertex keypoint {v} has {}",
                vk.weights.len()
            )));
        }
        for c in 0..3 {
            f[MF_VERT_TEMPLATE + v * 3 + c] = vk.template[c] as f32;
            for l in 0..BETA_DIM {
                f[MF_VERT_SHAPE + (v * 3 + c) * 16 + l] = vk.shapedirs[(c, l)] as f32;
            }
            for m in 0..NUM_POSE_DIRS {
                f[MF_VERT_POSE + (v * 3 + c) * NUM_POSE_DIRS + m] = vk.posedirs[c][m] as f32;
            }
        }
        for (i, &(j, w)) in vk.weights.iter().enumerate() {
            f[MF_VERT_WEIGHTS + (v * MAX_WEIGHTS + i) * 2] = j as f32;
            f[MF_VERT_WEIGHTS + (v * MAX_WEIGHTS + i) * 2 + 1] = w as f32;
        }
        u[v] = vk.weights.len() as u32;
        let (lo, hi) = mask64(vk.pose_joints.iter().copied());
        u[MU_VERT_POSE_JOINTS + 2 * v] = lo;
        u[MU_VERT_POSE_JOINTS + 2 * v + 1] = hi;
    }
    for (k, combo) in p.combos.iter().enumerate() {
        if combo.len() > 3 {
            return Err(Error::gpu("fit points combine at most 3 model joints"));
        }
        let mut deps = 0u64;
        for (i, &(m, c)) in combo.iter().enumerate() {
            u[MU_COMBO_JOINT + 3 * k + i] = m as u32;
            f[MF_COMBO_COEF + 3 * k + i] = c as f32;
            deps |= fm.depends[m];
        }
        u[MU_COMBO_COUNT + k] = combo.len() as u32;
        let blocks = 1u64 | (deps << 1);
        u[MU_POINT_DEPS + 2 * k] = blocks as u32;
        u[MU_POINT_DEPS + 2 * k + 1] = (blocks >> 32) as u32;
    }
    for (m, d) in fm.depends.iter().enumerate() {
        u[MU_JOINT_DEPS + 2 * m] = *d as u32;
        u[MU_JOINT_DEPS + 2 * m + 1] = (*d >> 32) as u32;
    }
    let lim = crate::model::limits::limits();
    for j in 0..51 {
        for c in 0..3 {
            f[MF_LIMITS + (j * 3 + c) * 2] = lim[j][c].0 as f32;
            f[MF_LIMITS + (j * 3 + c) * 2 + 1] = lim[j][c].1 as f32;
        }
    }
    if let Some(pr) = &p.prior {
        let n = pr.dim;
        for (i, m) in pr.mean.iter().enumerate() {
            f[MF_PRIOR_MEAN + i] = *m as f32;
        }
        // The precision P = L^T L from the residual factor L.
        for a in 0..n {
            for b in 0..n {
                let s: f64 = (0..n)
                    .map(|r| pr.factor[r * n + a] * pr.factor[r * n + b])
                    .sum();
                f[MF_PRIOR_FACTOR + a * n + b] = s as f32;
            }
        }
    }
    Ok((f, u))
}

/// The GPU fitting engine.
pub struct GpuEngine<'a> {
    ctx: &'a GpuContext,
    problem: &'a FitProblem,
    origin: Vector3<f64>,
    sys: GpuSystem,
    state: wgpu::Buffer,
    candidate: wgpu::Buffer,
    model_f: wgpu::Buffer,
    model_u: wgpu::Buffer,
    data: Vec<wgpu::Buffer>,
    cams: wgpu::Buffer,
    scratch: wgpu::Buffer,
    partial: wgpu::Buffer,
    total: wgpu::Buffer,
    active: Active,
    /// PCG settings.
    pub pcg: PcgOptions,
    /// Iterations of the last PCG solve.
    pub last_pcg: Option<crate::fit::pcg::PcgStats>,
}

impl<'a> GpuEngine<'a> {
    /// Uploads `problem` and the start state.
    pub fn new(ctx: &'a GpuContext, problem: &'a FitProblem, start: &FitState) -> Result<Self> {
        Self::with_chunk_frames(ctx, problem, start, None)
    }

    /// Like [`GpuEngine::new`] with at most `chunk_frames` frames per buffer chunk (tests force
    /// small chunks to check that a take split over buffers is still solved as a whole).
    pub fn with_chunk_frames(
        ctx: &'a GpuContext,
        problem: &'a FitProblem,
        start: &FitState,
        chunk_frames: Option<usize>,
    ) -> Result<Self> {
        if ctx.limits.max_compute_workgroup_storage_size < WORKGROUP_BYTES {
            return Err(Error::gpu(format!(
                "the GPU fit needs {WORKGROUP_BYTES} bytes of workgroup memory; {} allows {}",
                ctx.info.name, ctx.limits.max_compute_workgroup_storage_size
            )));
        }
        if ctx.limits.max_storage_buffers_per_shader_stage < 10 {
            return Err(Error::gpu(format!(
                "the GPU fit needs 10 storage buffers per shader stage; {} allows {}",
                ctx.info.name, ctx.limits.max_storage_buffers_per_shader_stage
            )));
        }
        let t_n = problem.frames;
        let origin = problem.cameras.origin();
        let sys = match chunk_frames {
            Some(n) => GpuSystem::with_chunk_frames(ctx, t_n, n)?,
            None => GpuSystem::new_empty(ctx, t_n)?,
        };
        let (mf, mu) = pack_model(problem)?;
        let data = (0..sys.frames.len())
            .map(|c| {
                ctx.upload(
                    "fit data",
                    &Self::pack_data(problem, sys.chunk_range(c), &origin),
                )
            })
            .collect();
        let cams = ctx.upload(
            "fit cameras",
            &GpuCamera::table(&problem.cameras, 0..t_n, &origin),
        );
        let half = t_n * FRAME_DIM + BETA_DIM;
        let engine = GpuEngine {
            ctx,
            problem,
            origin,
            state: ctx.storage("fit state", (half * 4) as u64),
            candidate: ctx.storage("fit candidate", (half * 4) as u64),
            model_f: ctx.upload("fit model", &mf),
            model_u: ctx.upload("fit model indices", &mu),
            data,
            cams,
            scratch: ctx.storage("fit scratch", (sys.chunk_frames * DODB_STRIDE * 4) as u64),
            partial: ctx.storage("fit partial sums", (t_n * PARTIAL_STRIDE * 4) as u64),
            total: ctx.storage("fit cost", 16),
            sys,
            active: Active::all(true),
            pcg: PcgOptions::default(),
            last_pcg: None,
        };
        engine.set_state(start)?;
        ctx.check()?;
        Ok(engine)
    }

    fn pack_data(p: &FitProblem, range: std::ops::Range<usize>, origin: &Vector3<f64>) -> Vec<f32> {
        let stride = p.views * 201 + 272;
        let mut out = vec![0f32; range.len() * stride];
        for (lt, t) in range.enumerate() {
            let base = lt * stride;
            for v in 0..p.views {
                for k in 0..NUM_KEYPOINTS {
                    for c in 0..3 {
                        out[base + (v * 67 + k) * 3 + c] = p.obs[[v, t, k, c]];
                    }
                }
            }
            let b3 = base + p.views * 201;
            if let Some(tri) = &p.tri {
                for k in 0..NUM_KEYPOINTS {
                    let x = Vector3::new(tri[[t, k, 0]], tri[[t, k, 1]], tri[[t, k, 2]]);
                    if x.iter().all(|v| v.is_finite()) {
                        for c in 0..3 {
                            out[b3 + 4 * k + c] = (x[c] - origin[c]) as f32;
                        }
                        out[b3 + 4 * k + 3] = 1.0;
                    }
                }
            }
            if let Some(h) = &p.head {
                let x = Vector3::new(h[[t, 0]], h[[t, 1]], h[[t, 2]]);
                if x.iter().all(|v| v.is_finite()) {
                    for c in 0..3 {
                        out[b3 + 268 + c] = (x[c] - origin[c]) as f32;
                    }
                    out[b3 + 268 + 3] = 1.0;
                }
            }
        }
        out
    }

    /// Uploads a state into the current half.
    pub fn set_state(&self, s: &FitState) -> Result<()> {
        let t_n = self.problem.frames;
        if s.frames.nrows() != t_n {
            return Err(Error::usage(format!(
                "fit state has {} frames, the problem {t_n}",
                s.frames.nrows()
            )));
        }
        let mut v = Vec::with_capacity(t_n * FRAME_DIM + BETA_DIM);
        for t in 0..t_n {
            for i in 0..FRAME_DIM {
                let x = s.frames[[t, i]] - if i < 3 { self.origin[i] } else { 0.0 };
                v.push(x as f32);
            }
        }
        v.extend(s.betas.iter().map(|&b| b as f32));
        self.ctx.write(&self.state, &v);
        Ok(())
    }

    fn params(&self, terms: Terms, chunk: std::ops::Range<usize>, cost_only: bool) -> FitParams {
        let p = self.problem;
        let o = &p.opts;
        let (s_rot, s_tr) = p.smooth_sigmas();
        let (lo, hi) = mask64((0..BLOCKS).filter(|&b| self.active.blocks[b]));
        FitParams {
            frames: p.frames as u32,
            chunk_start: chunk.start as u32,
            chunk_frames: chunk.len() as u32,
            views: p.views as u32,
            per_frame_cams: p.cameras.per_frame as u32,
            point_set: match terms.points {
                PointSet::Torso => 0,
                PointSet::Body => 1,
                PointSet::All => 2,
            },
            has_tri: p.tri.is_some() as u32,
            has_head: p.head.is_some() as u32,
            prior_dim: p.prior.as_ref().map_or(0, |pr| pr.dim as u32),
            active_betas: self.active.betas as u32,
            active_lo: lo,
            active_hi: hi,
            cost_only: cost_only as u32,
            robust_mult: terms.robust_mult as f32,
            w_2d: o.w_2d as f32,
            sigma_2d_px: o.sigma_2d_px as f32,
            robust_body_px: o.robust_body_px as f32,
            robust_hand_px: o.robust_hand_px as f32,
            w_3d: o.w_3d as f32,
            sigma_3d: o.sigma_3d as f32,
            robust_3d: o.robust_3d as f32,
            w_head: o.w_head as f32,
            sigma_head: o.sigma_head as f32,
            robust_head: o.robust_head as f32,
            smooth_wsq: o.w_smooth.sqrt() as f32,
            sigma_rot: s_rot as f32,
            sigma_trans: s_tr as f32,
            sigma_pose_body: o.sigma_pose_body as f32,
            sigma_pose_hand: o.sigma_pose_hand as f32,
            sigma_limits: o.sigma_limits as f32,
            sigma_betas: o.sigma_betas as f32,
            ..Default::default()
        }
    }

    fn chunks(&self) -> usize {
        self.sys.frames.len()
    }

    /// Records the cost kernel over every chunk and the reduction into `total`.
    fn record_cost(
        &self,
        enc: &mut wgpu::CommandEncoder,
        terms: Terms,
        state: &wgpu::Buffer,
    ) -> Result<()> {
        let k = self.ctx.kernel("fit/cost.wgsl", "main")?;
        for c in 0..self.chunks() {
            let r = self.sys.chunk_range(c);
            let u = self
                .ctx
                .uniform("fit params", &self.params(terms, r.clone(), false));
            self.ctx.dispatch(
                enc,
                &k,
                &[
                    &u,
                    state,
                    &self.model_f,
                    &self.model_u,
                    &self.data[c],
                    &self.cams,
                    &self.scratch,
                    &self.partial,
                ],
                r.len() as u32,
            );
        }
        self.record_reduce(enc, terms, state, true)
    }

    fn record_reduce(
        &self,
        enc: &mut wgpu::CommandEncoder,
        terms: Terms,
        state: &wgpu::Buffer,
        cost_only: bool,
    ) -> Result<()> {
        let k = self.ctx.kernel("fit/reduce.wgsl", "main")?;
        let u = self
            .ctx
            .uniform("fit params", &self.params(terms, 0..0, cost_only));
        let groups = if cost_only { 1 } else { 273 };
        self.ctx.dispatch_xy(
            enc,
            &k,
            &[
                &u,
                state,
                &self.partial,
                &self.sys.hbb,
                &self.sys.grad,
                &self.total,
            ],
            groups,
            1,
        );
        Ok(())
    }

    fn read_total(&self) -> Result<f64> {
        Ok(self.ctx.read::<f32>(&self.total, 0, 1)?[0] as f64)
    }

    /// The current normal equations, downloaded as a CPU system (tests and diagnostics).
    pub fn download_system(&self) -> Result<crate::fit::system::System> {
        use crate::fit::system::{FrameBlocks, System};
        use nalgebra::{DMatrix, DVector, Matrix3};
        let t_n = self.problem.frames;
        let mut frames = Vec::with_capacity(t_n);
        for c in 0..self.chunks() {
            let r = self.sys.chunk_range(c);
            let all: Vec<f32> = self.ctx.read(
                &self.sys.frames[c],
                0,
                (r.len() * fit_solve::FRAME_FLOATS) as u64,
            )?;
            for f in all.chunks_exact(fit_solve::FRAME_FLOATS) {
                let (h, hb) = f.split_at(FRAME_DIM * FRAME_DIM);
                frames.push(FrameBlocks {
                    h: h.iter().map(|&x| x as f64).collect(),
                    hb: hb.iter().map(|&x| x as f64).collect(),
                    g: Vec::new(),
                    hbb: vec![0.0; 256],
                    gb: vec![0.0; 16],
                    cost: 0.0,
                });
            }
        }
        let g: Vec<f32> = self
            .ctx
            .read(&self.sys.grad, 0, (t_n * FRAME_DIM + BETA_DIM) as u64)?;
        for (t, fb) in frames.iter_mut().enumerate() {
            fb.g = g[t * FRAME_DIM..(t + 1) * FRAME_DIM]
                .iter()
                .map(|&x| x as f64)
                .collect();
        }
        let offs: Vec<f32> = self.ctx.read(
            &self.sys.off,
            0,
            (t_n.saturating_sub(1).max(1) * BLOCKS * 9) as u64,
        )?;
        let off = (0..t_n.saturating_sub(1))
            .map(|t| {
                std::array::from_fn(|b| {
                    Matrix3::from_fn(|r, c| offs[(t * BLOCKS + b) * 9 + 3 * r + c] as f64)
                })
            })
            .collect();
        let hbb: Vec<f32> = self.ctx.read(&self.sys.hbb, 0, 256)?;
        let cost = self.read_total()?;
        Ok(System {
            frames,
            off,
            hbb: DMatrix::from_fn(16, 16, |r, c| hbb[r * 16 + c] as f64),
            gb: DVector::from_fn(16, |r, _| g[t_n * FRAME_DIM + r] as f64),
            cost,
            active: self.active,
        })
    }
}

impl FitEngine for GpuEngine<'_> {
    fn cost(&mut self, terms: Terms) -> Result<f64> {
        let mut enc = self.ctx.encoder();
        self.record_cost(&mut enc, terms, &self.state)?;
        self.ctx.submit_wait(enc)?;
        self.read_total()
    }

    fn linearize(&mut self, active: &Active, terms: Terms) -> Result<()> {
        self.active = *active;
        self.sys.set_active(self.ctx, active);
        let k = self.ctx.kernel("fit/linearize.wgsl", "main")?;
        let mut enc = self.ctx.encoder();
        for c in 0..self.chunks() {
            let r = self.sys.chunk_range(c);
            let u = self
                .ctx
                .uniform("fit params", &self.params(terms, r.clone(), false));
            self.ctx.dispatch(
                &mut enc,
                &k,
                &[
                    &u,
                    &self.state,
                    &self.model_f,
                    &self.model_u,
                    &self.data[c],
                    &self.cams,
                    &self.scratch,
                    &self.sys.frames[c],
                    &self.sys.grad,
                    &self.sys.off,
                    &self.partial,
                ],
                r.len() as u32,
            );
        }
        self.record_reduce(&mut enc, terms, &self.state, false)?;
        self.ctx.submit_wait(enc)
    }

    fn propose(&mut self, lambda: f64, terms: Terms) -> Result<f64> {
        let (step, stats) = fit_solve::solve(self.ctx, &self.sys, lambda, &self.pcg)?;
        self.last_pcg = Some(stats);
        let k = self.ctx.kernel("fit/update.wgsl", "main")?;
        let mut enc = self.ctx.encoder();
        let u = self
            .ctx
            .uniform("fit params", &self.params(terms, 0..0, false));
        let n = self.problem.frames * BLOCKS + 1;
        self.ctx.dispatch(
            &mut enc,
            &k,
            &[&u, &self.state, &step, &self.candidate],
            n.div_ceil(64) as u32,
        );
        self.record_cost(&mut enc, terms, &self.candidate)?;
        self.ctx.submit_wait(enc)?;
        self.read_total()
    }

    fn accept(&mut self) -> Result<()> {
        let bytes = ((self.problem.frames * FRAME_DIM + BETA_DIM) * 4) as u64;
        let mut enc = self.ctx.encoder();
        enc.copy_buffer_to_buffer(&self.candidate, 0, &self.state, 0, bytes);
        self.ctx.submit_wait(enc)
    }

    fn state(&mut self) -> Result<FitState> {
        let t_n = self.problem.frames;
        let v: Vec<f32> = self
            .ctx
            .read(&self.state, 0, (t_n * FRAME_DIM + BETA_DIM) as u64)?;
        let mut frames = ndarray::Array2::zeros((t_n, FRAME_DIM));
        for t in 0..t_n {
            for i in 0..FRAME_DIM {
                frames[[t, i]] =
                    v[t * FRAME_DIM + i] as f64 + if i < 3 { self.origin[i] } else { 0.0 };
            }
        }
        let mut betas = [0.0; BETA_DIM];
        for (l, b) in betas.iter_mut().enumerate() {
            *b = v[t_n * FRAME_DIM + l] as f64;
        }
        Ok(FitState { frames, betas })
    }
}
