//! The GPU fitting engine: many takes at once, the device driving the solver.
//!
//! A batch of takes is one block-diagonal system: each take keeps its own betas border, damping,
//! stage and convergence, and all frames of all takes go through the same dispatches. Everything
//! is created once per batch (buffers, bind groups, the uniform); then the host records rounds,
//! each one Levenberg-Marquardt proposal for every take still fitting:
//!
//! 1. `fit/noise` `clear`, `histogram`, `scales` (the views' noise scales, [`crate::fit::noise`])
//!    then `fit/linearize` (frames of the takes that linearise this round) and
//!    `fit/sums:linearized`;
//! 2. the exact solve, `fit/solve` `sweep`, `middle`, `back`, `border_share`, `border`;
//! 3. `fit/step:step` (the candidate), `fit/cost` and `fit/sums:candidate` (its cost);
//! 4. `fit/lm` (one workgroup): the rule of [`crate::fit::lm`] for every take, then the work
//!    lists and indirect dispatch arguments of the next round, so a take that is done costs
//!    nothing; `fit/step:copy` makes accepted candidates the state.
//!
//! Every dispatch is indirect. The host records [`ROUNDS_PER_WAIT`] rounds, submits once and waits
//! once, reading back only the takes' rule states (a few hundred bytes per take, whatever their
//! length). Every per-take reduction sums the take's own frames in a fixed order, so a take's fit
//! does not depend on the other takes of its batch (bit for bit).
//!
//! # Buffers (f32 unless noted; F frames and K takes in the batch)
//! - `state`, `cand`: F * 159 + K * 16: frame f's parameters at f * 159 (take-local translation,
//!   52 axis-angles), take k's betas at F * 159 + 16 k;
//! - `obs`: per take, per frame [`pack::obs_stride`] floats (observations, triangulated points,
//!   head; take-local), then its fit points' offsets ([`pack::pack_offsets`]); `cams`: per take
//!   its cameras ([`GpuCamera`], take-local);
//! - `model`, `tables` (u32): [`pack::pack_model`], [`pack::pack_tables`];
//! - per frame: `jac` (Jacobian scratch, [`pack::jac_layout`]), `hsp` (H_tt, the pattern's pairs,
//!   9 each), `hb` (H_tb, 159 x 16), `grad` (159), `off` (H_{t,t+1}, 53 x 9), `partial`
//!   ([`pack::PARTIAL_STRIDE`]), `inv` (D_t^-1 packed, [`PACKED_DIM`]), `z` (159 x 17);
//! - per take: `takesum` ([`pack::TAKESUM_STRIDE`]), `fail` (u32, [`pack::FAIL_SLOTS`]), `lm`
//!   ([`LmState`]), `noise` (views x 2 scales) and `hist` (u32, views x 2 x
//!   [`crate::fit::noise::BINS`]); per solve unit (2 per take): `work` ([`PACKED_DIM`]);
//! - `takes` ([`TakeInfo`]), `stages` ([`StageInfo`]), `lists` (u32), `args` (u32, indirect).

pub mod pack;

use super::camera::GpuCamera;
use super::context::{GpuContext, Kernel};
use crate::error::{Error, Result};
use crate::fit::engine::{stage_logs, Counters, FitBatch, FitJob, FitOutcome};
use crate::fit::layout::{BETA_DIM, FRAME_DIM, PACKED_DIM};
use crate::fit::lm::HISTORY_LEN;
use crate::fit::noise;
use crate::fit::{FitProblem, FitState};
use crate::progress::Progress;
use nalgebra::Vector3;
use pack::{
    FitParams, LmState, StageInfo, TakeInfo, FAIL_SLOTS, NUM_LISTS, OFF_FLOATS, PARTIAL_STRIDE,
    RHS_FLOATS, TAKESUM_STRIDE,
};
use std::sync::Arc;

pub use pack::wgsl;

/// Every kernel of the engine: (shader, entry points).
pub const KERNELS: &[(&str, &[&str])] = &[
    ("fit/noise.wgsl", &["clear", "histogram", "scales"]),
    ("fit/linearize.wgsl", &["main"]),
    ("fit/sums.wgsl", &["linearized", "candidate"]),
    (
        "fit/solve.wgsl",
        &["sweep", "middle", "back", "border_share", "border"],
    ),
    ("fit/step.wgsl", &["step", "copy"]),
    ("fit/cost.wgsl", &["main"]),
    ("fit/lm.wgsl", &["main"]),
];

/// Rounds recorded per submission (one host wait each).
pub const ROUNDS_PER_WAIT: usize = 4;
/// Default device memory budget of one batch, bytes.
pub const DEFAULT_BUDGET: u64 = 4 << 30;

/// Device bytes one frame of a take with `views` views (and per-frame cameras or not) needs.
pub fn frame_bytes(p: &FitProblem) -> u64 {
    let (jac, _, _) = pack::jac_layout(p.pattern.entries.len());
    let floats = 2 * FRAME_DIM
        + pack::obs_stride(p.views)
        + jac
        + 9 * p.pattern.num_pairs()
        + FRAME_DIM * BETA_DIM
        + FRAME_DIM
        + OFF_FLOATS
        + PARTIAL_STRIDE
        + PACKED_DIM
        + RHS_FLOATS
        + FRAME_DIM;
    let cams = if p.cameras.per_frame {
        p.views * std::mem::size_of::<GpuCamera>()
    } else {
        0
    };
    (floats * 4 + cams) as u64
}

/// Device bytes a take needs besides its frames.
fn take_bytes(p: &FitProblem) -> u64 {
    let cams = if p.cameras.per_frame {
        0
    } else {
        p.views * std::mem::size_of::<GpuCamera>()
    };
    (cams
        + 4 * (BETA_DIM * 2
            + 3 * crate::fit::points::NUM_POINTS
            + TAKESUM_STRIDE
            + FAIL_SLOTS
            + 4 * NUM_LISTS
            + 2 * PACKED_DIM)
        + 4 * noise::len(p.views) * (1 + noise::BINS)
        + std::mem::size_of::<LmState>()
        + std::mem::size_of::<TakeInfo>()) as u64
}

/// Per-frame arrays and their floats per frame: the binding limit caps each.
fn per_frame_arrays(p: &FitProblem) -> [(&'static str, usize); 6] {
    let (jac, _, _) = pack::jac_layout(p.pattern.entries.len());
    [
        ("Jacobian scratch", jac),
        ("frame blocks", 9 * p.pattern.num_pairs()),
        ("inverses", PACKED_DIM),
        ("right-hand sides", RHS_FLOATS),
        ("observations", pack::obs_stride(p.views)),
        ("coupling", OFF_FLOATS),
    ]
}

/// Whether two problems can share a batch (the same model, options, prior and pattern).
fn compatible(a: &FitProblem, b: &FitProblem) -> bool {
    a.model_id == b.model_id
        && a.opts == b.opts
        && a.pattern == b.pattern
        && a.prior.as_ref().map(|p| (&p.mean, &p.factor))
            == b.prior.as_ref().map(|p| (&p.mean, &p.factor))
}

/// Splits `jobs` into batches (runs of compatible jobs in order) within `budget` bytes and the
/// device's binding limits; a job that cannot fit alone gets its error.
fn plan(
    ctx: &GpuContext,
    jobs: &[FitJob],
    budget: u64,
) -> Vec<std::result::Result<Vec<usize>, (usize, Error)>> {
    let max_binding = ctx.max_binding();
    let mut out = Vec::new();
    let mut cur: Vec<usize> = Vec::new();
    let mut frames = 0usize;
    let mut bytes = 0u64;
    for (i, j) in jobs.iter().enumerate() {
        let p = j.problem;
        let b = frame_bytes(p) * p.frames as u64 + take_bytes(p);
        let alone_fits = per_frame_arrays(p)
            .iter()
            .all(|(_, n)| (n * 4 * p.frames) as u64 <= max_binding);
        if !alone_fits {
            let (what, n) = per_frame_arrays(p)
                .into_iter()
                .max_by_key(|(_, n)| *n)
                .unwrap_or(("", 0));
            if !cur.is_empty() {
                out.push(Ok(std::mem::take(&mut cur)));
            }
            out.push(Err((
                i,
                Error::gpu(format!(
                    "a take of {} frames needs a {}-byte binding for its {what}; {} allows {max_binding} (fit it with --backend cpu)",
                    p.frames,
                    n * 4 * p.frames,
                    ctx.info.name
                )),
            )));
            frames = 0;
            bytes = 0;
            continue;
        }
        let fits_binding = per_frame_arrays(p)
            .iter()
            .all(|(_, n)| (n * 4 * (frames + p.frames)) as u64 <= max_binding);
        let joins = !cur.is_empty()
            && compatible(jobs[cur[0]].problem, p)
            && fits_binding
            && bytes + b <= budget;
        if !joins && !cur.is_empty() {
            out.push(Ok(std::mem::take(&mut cur)));
            frames = 0;
            bytes = 0;
        }
        cur.push(i);
        frames += p.frames;
        bytes += b;
    }
    if !cur.is_empty() {
        out.push(Ok(cur));
    }
    out
}

/// Fits `jobs` on the device in batches of at most `budget` bytes.
pub fn fit_batch(
    ctx: &GpuContext,
    jobs: &[FitJob],
    budget: u64,
    progress: &Progress,
) -> Result<FitBatch> {
    let mut fits: Vec<Option<Result<FitOutcome>>> = (0..jobs.len()).map(|_| None).collect();
    let mut counters = Counters::default();
    for group in plan(ctx, jobs, budget) {
        match group {
            Err((i, e)) => fits[i] = Some(Err(e)),
            Ok(idx) => {
                let batch: Vec<&FitJob> = idx.iter().map(|&i| &jobs[i]).collect();
                let engine = Engine::new(ctx, &batch)?;
                let (outs, c) = engine.run(progress)?;
                counters += c;
                for (i, o) in idx.into_iter().zip(outs) {
                    fits[i] = Some(Ok(o));
                }
            }
        }
    }
    Ok(FitBatch {
        fits: fits
            .into_iter()
            .map(|f| f.unwrap_or_else(|| Err(Error::gpu("take not fitted"))))
            .collect(),
        counters,
    })
}

/// One recorded dispatch: a kernel, its bind group, and where its workgroup count is; a stepped
/// pass is recorded once per step with bind group 1 selecting the step.
struct Pass {
    kernel: Arc<Kernel>,
    bind: wgpu::BindGroup,
    /// Byte offset of the (x, y, z) arguments in `args`, or a direct count.
    groups: Groups,
    /// Per step, bind group 1 (`None`: not stepped).
    steps: Option<Vec<wgpu::BindGroup>>,
}

impl Pass {
    /// Records this pass's dispatch at `step` (its bind group 1 where it is stepped); `args`
    /// holds the indirect arguments.
    fn record(&self, cp: &mut wgpu::ComputePass, args: &wgpu::Buffer, step: Option<usize>) {
        cp.set_pipeline(&self.kernel.pipeline);
        cp.set_bind_group(0, &self.bind, &[]);
        if let (Some(s), Some(steps)) = (step, &self.steps) {
            cp.set_bind_group(1, &steps[s], &[]);
        }
        match self.groups {
            Groups::Indirect(off) => cp.dispatch_workgroups_indirect(args, off),
            Groups::Direct(n) => cp.dispatch_workgroups(n, 1, 1),
        }
    }
}

/// What a round records: single passes, and groups of stepped passes recorded step by step
/// (every pass of the group at step 0, then at step 1, ...).
enum Phase {
    Once(Pass),
    Steps(Vec<Pass>),
}

enum Groups {
    Indirect(u64),
    Direct(u32),
}

/// The device buffers of a batch (module docs).
struct Buffers {
    lm: wgpu::Buffer,
    state: wgpu::Buffer,
    cand: wgpu::Buffer,
    hsp: wgpu::Buffer,
    hb: wgpu::Buffer,
    grad: wgpu::Buffer,
    off: wgpu::Buffer,
    takesum: wgpu::Buffer,
    inv: wgpu::Buffer,
    z: wgpu::Buffer,
    fail: wgpu::Buffer,
    args: wgpu::Buffer,
    costs: wgpu::Buffer,
    noise: wgpu::Buffer,
    lm_staging: wgpu::Buffer,
    state_staging: wgpu::Buffer,
}

/// A batch on the device, ready to run.
pub struct Engine<'a> {
    ctx: &'a GpuContext,
    jobs: Vec<&'a FitJob<'a>>,
    origins: Vec<Vector3<f64>>,
    frame0: Vec<usize>,
    /// Per take, the offset of its noise scales.
    noise0: Vec<usize>,
    /// Noise scales in the batch.
    n_noise: usize,
    frames: usize,
    passes: Vec<Phase>,
    n_steps: usize,
    b: Buffers,
    setup: super::context::StatsSnapshot,
    start: super::context::StatsSnapshot,
}

fn arg(i: usize) -> Groups {
    Groups::Indirect((12 * i) as u64)
}

const A_LIN_FRAMES: usize = 0;
const A_LIN_TAKES: usize = 1;
const A_SOLVE_FRAMES: usize = 2;
const A_SOLVE_TAKES: usize = 3;
const A_SOLVE_UNITS: usize = 4;
const A_COPY_FRAMES: usize = 5;

impl<'a> Engine<'a> {
    /// Uploads the batch and builds every dispatch of a round.
    pub fn new(ctx: &'a GpuContext, jobs: &[&'a FitJob<'a>]) -> Result<Self> {
        let start = ctx.stats();
        let first = jobs
            .first()
            .ok_or_else(|| Error::usage("GPU fit: an empty batch"))?
            .problem;
        if ctx.limits.max_storage_buffers_per_shader_stage < 16 {
            return Err(Error::gpu(format!(
                "the GPU fit needs 16 storage buffers per shader stage; {} allows {}",
                ctx.info.name, ctx.limits.max_storage_buffers_per_shader_stage
            )));
        }
        if ctx.limits.max_compute_workgroup_storage_size < 20 * 1024 {
            return Err(Error::gpu(format!(
                "the GPU fit needs 20 KiB of workgroup memory; {} allows {}",
                ctx.info.name, ctx.limits.max_compute_workgroup_storage_size
            )));
        }
        let k_n = jobs.len();
        let mut frame0 = Vec::with_capacity(k_n);
        let mut frames = 0;
        for j in jobs {
            frame0.push(frames);
            frames += j.problem.frames;
        }
        let origins: Vec<Vector3<f64>> = jobs.iter().map(|j| j.problem.cameras.origin()).collect();
        // Takes, their observations and cameras.
        let mut takes = Vec::with_capacity(k_n);
        let mut obs = Vec::new();
        let mut cams = Vec::new();
        let mut noise0 = Vec::with_capacity(k_n);
        let mut n_noise = 0;
        for (i, j) in jobs.iter().enumerate() {
            let p = j.problem;
            if p.views > crate::triangulate::MAX_VIEWS {
                return Err(Error::usage(format!(
                    "GPU fit: at most {} views, the take has {}",
                    crate::triangulate::MAX_VIEWS,
                    p.views
                )));
            }
            noise0.push(n_noise);
            let (s_rot, s_tr) = p.smooth_sigmas();
            takes.push(TakeInfo {
                frame0: frame0[i] as u32,
                frames: p.frames as u32,
                views: p.views as u32,
                data0: obs.len() as u32,
                cam0: cams.len() as u32,
                per_frame_cams: p.cameras.per_frame as u32,
                has_tri: p.tri.is_some() as u32,
                has_head: p.head.is_some() as u32,
                sigma_rot: s_rot as f32,
                sigma_trans: s_tr as f32,
                noise0: n_noise as u32,
                ..Default::default()
            });
            n_noise += noise::len(p.views);
            pack::pack_obs(p, &origins[i], &mut obs);
            takes[i].offsets0 = obs.len() as u32;
            pack::pack_offsets(p, &mut obs);
            cams.extend(pack::pack_cams(p, &origins[i]));
            if obs.len() > u32::MAX as usize {
                return Err(Error::gpu(
                    "GPU fit: the batch's observations exceed 2^32 floats",
                ));
            }
        }
        let pat = &first.pattern;
        let stages: Vec<StageInfo> = first
            .opts
            .stages
            .iter()
            .map(|s| {
                let a = s.scope.active();
                StageInfo {
                    blocks: a.blocks as u32,
                    betas: a.betas as u32,
                    pairs: pat.pairs_below(a.blocks) as u32,
                    point_set: pack::point_set_index(s.points),
                    max_iters: s.max_iters as u32,
                    robust_mult: s.robust_mult as f32,
                    tol: s.tol as f32,
                    estimate_noise: s.estimate_noise as u32,
                }
            })
            .collect();
        let (tables, po) = pack::pack_tables(first)?;
        let model = pack::pack_model(first)?;
        let (jac_stride, jac_beta, jac_dodb) = pack::jac_layout(pat.entries.len());
        let o = &first.opts;
        let list_stride = 2 * k_n + 2;
        let params = FitParams {
            takes: k_n as u32,
            frames: frames as u32,
            stages: stages.len() as u32,
            pairs: pat.num_pairs() as u32,
            entries: pat.entries.len() as u32,
            prior_dim: first.prior.as_ref().map_or(0, |p| p.dim as u32),
            list_stride: list_stride as u32,
            max_groups: ctx.limits.max_compute_workgroups_per_dimension,
            jac_stride: jac_stride as u32,
            jac_beta: jac_beta as u32,
            jac_dodb: jac_dodb as u32,
            t_entries: po.entries as u32,
            t_pairs: po.pairs as u32,
            t_pair_start: po.pair_start as u32,
            t_triples: po.triples as u32,
            t_block_start: po.block_start as u32,
            t_block_entries: po.block_entries as u32,
            t_diag: po.diag as u32,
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
            sigma_pose_body: o.sigma_pose_body as f32,
            sigma_pose_hand: o.sigma_pose_hand as f32,
            sigma_limits: o.sigma_limits as f32,
            sigma_betas: o.sigma_betas as f32,
            noise_scales: o.noise_scales as u32,
            noise_level: o.noise_level as u32,
            ..Default::default()
        };
        // The start states, take-local.
        let n_state = frames * FRAME_DIM + k_n * BETA_DIM;
        let mut x0 = vec![0f32; n_state];
        for (i, j) in jobs.iter().enumerate() {
            let s = &j.start;
            if s.frames.nrows() != j.problem.frames {
                return Err(Error::usage(format!(
                    "fit state has {} frames, the problem {}",
                    s.frames.nrows(),
                    j.problem.frames
                )));
            }
            for t in 0..j.problem.frames {
                for c in 0..FRAME_DIM {
                    let v = s.frames[[t, c]] - if c < 3 { origins[i][c] } else { 0.0 };
                    x0[(frame0[i] + t) * FRAME_DIM + c] = v as f32;
                }
            }
            for l in 0..BETA_DIM {
                x0[frames * FRAME_DIM + i * BETA_DIM + l] = s.betas[l] as f32;
            }
        }
        // The first round: every take linearises and solves.
        let mut lists = vec![0u32; NUM_LISTS * list_stride];
        for l in [0usize, 1] {
            let b = l * list_stride;
            lists[b] = k_n as u32;
            for i in 0..k_n {
                lists[b + 1 + i] = i as u32;
                lists[b + 1 + k_n + i + 1] = (frame0[i] + jobs[i].problem.frames) as u32;
            }
        }
        let mut args = vec![0u32; 18];
        let mut set = |slot: usize, groups: usize| {
            let (x, y) = super::context::grid(
                groups as u32,
                ctx.limits.max_compute_workgroups_per_dimension,
            );
            let (x, y) = if groups == 0 { (0, 1) } else { (x, y) };
            args[3 * slot..3 * slot + 3].copy_from_slice(&[x, y, 1]);
        };
        set(A_LIN_FRAMES, frames);
        set(A_LIN_TAKES, k_n);
        set(A_SOLVE_FRAMES, frames);
        set(A_SOLVE_TAKES, k_n);
        set(A_SOLVE_UNITS, 2 * k_n);
        set(A_COPY_FRAMES, 0);

        let f32s = |n: usize| (n * 4) as u64;
        let storage = |label: &str, n: usize| ctx.storage(label, f32s(n));
        let b_params = ctx.uniform("fit params", &params);
        let b_takes = ctx.upload("fit takes", &takes);
        let b_stages = ctx.upload("fit stages", &stages);
        let b_lm = ctx.upload("fit rule states", &vec![LmState::start(); k_n]);
        let b_lists = ctx.upload("fit work lists", &lists);
        let b_args = ctx.buffer(
            "fit dispatch arguments",
            (args.len() * 4) as u64,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::INDIRECT
                | wgpu::BufferUsages::COPY_DST,
        );
        ctx.write(&b_args, &args);
        let b_model = ctx.upload("fit model", &model);
        let b_tables = ctx.upload("fit tables", &tables);
        let b_state = ctx.upload("fit state", &x0);
        let b_cand = ctx.upload("fit candidate", &x0);
        let b_obs = ctx.upload("fit observations", &obs);
        let b_cams = ctx.upload("fit cameras", &cams);
        let b_jac = storage("fit Jacobian scratch", frames * jac_stride);
        let b_hsp = storage("fit frame blocks", frames * 9 * pat.num_pairs());
        let b_hb = storage("fit border", frames * FRAME_DIM * BETA_DIM);
        let b_grad = storage("fit gradient", frames * FRAME_DIM);
        let b_off = storage("fit coupling", frames * OFF_FLOATS);
        let b_partial = storage("fit partial sums", frames * PARTIAL_STRIDE);
        let b_inv = storage("fit inverses", frames * PACKED_DIM);
        let b_z = storage("fit right-hand sides", frames * RHS_FLOATS);
        let b_scale = storage("fit solve scales", frames * FRAME_DIM);
        let b_work = storage("fit inverse scratch", 2 * k_n * PACKED_DIM);
        let b_takesum = storage("fit take sums", k_n * TAKESUM_STRIDE);
        let b_fail = storage("fit failures", k_n * FAIL_SLOTS);
        let b_costs = storage("fit cost trace", k_n * HISTORY_LEN);
        let mut noise_start: Vec<f32> = jobs
            .iter()
            .flat_map(|j| j.problem.start_noise().into_iter().map(|x| x as f32))
            .collect();
        noise_start.resize(n_noise.max(1), 1.0);
        let b_noise = ctx.upload("fit noise scales", &noise_start);
        let b_hist = storage("fit noise histograms", (n_noise * noise::BINS).max(1));
        let lm_bytes = (k_n * std::mem::size_of::<LmState>()) as u64;
        let lm_staging = ctx.buffer(
            "fit rule readback",
            lm_bytes,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        let state_staging = ctx.buffer(
            "fit state readback",
            f32s(n_state + k_n * HISTORY_LEN + n_noise),
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );

        let head = [&b_params, &b_takes, &b_stages, &b_lm, &b_lists];
        fn with<'b>(head: &[&'b wgpu::Buffer], rest: &[&'b wgpu::Buffer]) -> Vec<&'b wgpu::Buffer> {
            head.iter().copied().chain(rest.iter().copied()).collect()
        }
        // One step per frame of the longest half-take.
        let n_steps = jobs.iter().map(|j| j.problem.frames / 2).max().unwrap_or(0);
        let stride = (ctx.limits.min_storage_buffer_offset_alignment as usize).max(16);
        let mut step_data = vec![0u8; stride * n_steps.max(1)];
        for s in 0..n_steps {
            let v = pack::StepParams {
                step: s as u32,
                ..Default::default()
            };
            step_data[s * stride..s * stride + 16].copy_from_slice(bytemuck::bytes_of(&v));
        }
        let b_steps = ctx.buffer(
            "fit steps",
            step_data.len() as u64,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        ctx.write(&b_steps, &step_data);
        let pass =
            |shader: &str, entry: &str, bufs: Vec<&wgpu::Buffer>, groups: Groups| -> Result<Pass> {
                let kernel = ctx.kernel(shader, entry)?;
                let bind = ctx.bind(&kernel, &bufs);
                Ok(Pass {
                    kernel,
                    bind,
                    groups,
                    steps: None,
                })
            };
        let stepped = |entry: &str, bufs: Vec<&wgpu::Buffer>| -> Result<Pass> {
            let mut p = pass("fit/solve.wgsl", entry, bufs, arg(A_SOLVE_UNITS))?;
            let layout = p.kernel.pipeline.get_bind_group_layout(1);
            p.steps = Some(
                (0..n_steps)
                    .map(|s| {
                        ctx.bind_entries(
                            &layout,
                            &p.kernel.label,
                            &[wgpu::BindGroupEntry {
                                binding: 0,
                                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                                    buffer: &b_steps,
                                    offset: (s * stride) as u64,
                                    size: std::num::NonZeroU64::new(16),
                                }),
                            }],
                        )
                    })
                    .collect(),
            );
            Ok(p)
        };
        let solve = with(
            &head,
            &[
                &b_tables, &b_hsp, &b_hb, &b_grad, &b_off, &b_inv, &b_z, &b_partial, &b_takesum,
                &b_fail, &b_state, &b_cand, &b_scale, &b_work,
            ],
        );
        let once = |p: Result<Pass>| p.map(Phase::Once);
        let noise_bufs = with(
            &head,
            &[
                &b_model, &b_tables, &b_state, &b_obs, &b_cams, &b_jac, &b_noise, &b_hist,
            ],
        );
        let passes = vec![
            once(pass(
                "fit/noise.wgsl",
                "clear",
                noise_bufs.clone(),
                arg(A_LIN_TAKES),
            ))?,
            once(pass(
                "fit/noise.wgsl",
                "histogram",
                noise_bufs.clone(),
                arg(A_LIN_FRAMES),
            ))?,
            once(pass(
                "fit/noise.wgsl",
                "scales",
                noise_bufs,
                arg(A_LIN_TAKES),
            ))?,
            once(pass(
                "fit/linearize.wgsl",
                "main",
                with(
                    &head,
                    &[
                        &b_model, &b_tables, &b_state, &b_obs, &b_cams, &b_jac, &b_hsp, &b_hb,
                        &b_grad, &b_off, &b_partial, &b_noise,
                    ],
                ),
                arg(A_LIN_FRAMES),
            ))?,
            once(pass(
                "fit/sums.wgsl",
                "linearized",
                with(&head, &[&b_state, &b_partial, &b_takesum, &b_fail]),
                arg(A_LIN_TAKES),
            ))?,
            Phase::Steps(vec![stepped("sweep", solve.clone())?]),
            once(pass(
                "fit/solve.wgsl",
                "middle",
                solve.clone(),
                arg(A_SOLVE_TAKES),
            ))?,
            Phase::Steps(vec![stepped("back", solve.clone())?]),
            once(pass(
                "fit/solve.wgsl",
                "border_share",
                solve.clone(),
                arg(A_SOLVE_FRAMES),
            ))?,
            once(pass("fit/solve.wgsl", "border", solve, arg(A_SOLVE_TAKES)))?,
            once(pass(
                "fit/step.wgsl",
                "step",
                with(
                    &head,
                    &[
                        &b_z, &b_takesum, &b_state, &b_cand, &b_scale, &b_grad, &b_partial,
                    ],
                ),
                arg(A_SOLVE_FRAMES),
            ))?,
            once(pass(
                "fit/cost.wgsl",
                "main",
                with(
                    &head,
                    &[
                        &b_model, &b_tables, &b_cand, &b_obs, &b_cams, &b_jac, &b_partial, &b_noise,
                    ],
                ),
                arg(A_SOLVE_FRAMES),
            ))?,
            once(pass(
                "fit/sums.wgsl",
                "candidate",
                with(&head, &[&b_cand, &b_partial, &b_takesum, &b_fail]),
                arg(A_SOLVE_TAKES),
            ))?,
            once(pass(
                "fit/lm.wgsl",
                "main",
                with(&head, &[&b_args, &b_costs]),
                Groups::Direct(1),
            ))?,
            once(pass(
                "fit/step.wgsl",
                "copy",
                with(&head, &[&b_z, &b_takesum, &b_cand, &b_state, &b_scale]),
                arg(A_COPY_FRAMES),
            ))?,
        ];
        ctx.check()?;
        let setup = ctx.stats();
        Ok(Engine {
            ctx,
            jobs: jobs.to_vec(),
            origins,
            frame0,
            noise0,
            n_noise,
            frames,
            passes,
            n_steps,
            b: Buffers {
                lm: b_lm,
                state: b_state,
                cand: b_cand,
                hsp: b_hsp,
                hb: b_hb,
                grad: b_grad,
                off: b_off,
                takesum: b_takesum,
                inv: b_inv,
                z: b_z,
                fail: b_fail,
                args: b_args,
                costs: b_costs,
                noise: b_noise,
                lm_staging,
                state_staging,
            },
            setup,
            start,
        })
    }

    /// Runs one round pass by pass, waiting after each, and adds each kernel's wall time to
    /// `times` (EHM_FIT_PROFILE; on a software adapter this is the kernel's own time).
    fn profile_round(&self, times: &mut Vec<(String, f64, usize)>) -> Result<()> {
        let one = |p: &Pass, step: Option<usize>| -> Result<()> {
            let t0 = std::time::Instant::now();
            let mut enc = self.ctx.encoder();
            {
                let mut cp = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("fit profile"),
                    timestamp_writes: None,
                });
                p.record(&mut cp, &self.b.args, step);
            }
            self.ctx.submit_wait(enc)?;
            let dt = t0.elapsed().as_secs_f64();
            if std::env::var_os("EHM_FIT_PROFILE_EACH").is_some() {
                eprintln!("    {} step {step:?}: {:.3} ms", p.kernel.label, dt * 1e3);
            }
            match times.iter_mut().find(|t| t.0 == p.kernel.label) {
                Some(t) => {
                    t.1 += dt;
                    t.2 += 1;
                }
                None => times.push((p.kernel.label.clone(), dt, 1)),
            }
            Ok(())
        };
        self.each_pass(one)
    }

    /// Calls `f` with every pass of a round in recording order, and its step; stops at its
    /// first error.
    fn each_pass<E, F>(&self, mut f: F) -> std::result::Result<(), E>
    where
        F: FnMut(&Pass, Option<usize>) -> std::result::Result<(), E>,
    {
        for phase in &self.passes {
            match phase {
                Phase::Once(p) => f(p, None)?,
                Phase::Steps(ps) => {
                    for s in 0..self.n_steps {
                        for p in ps {
                            f(p, Some(s))?;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    fn record_round(&self, enc: &mut wgpu::CommandEncoder) {
        let mut cp = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("fit round"),
            timestamp_writes: None,
        });
        let mut n = 0;
        let Ok(()) = self.each_pass::<std::convert::Infallible, _>(|p, step| {
            p.record(&mut cp, &self.b.args, step);
            n += 1;
            Ok(())
        });
        drop(cp);
        self.ctx.count_dispatches(n);
    }

    /// Take `i`'s state from a download of `state` or `cand`.
    fn unpack_state(&self, i: usize, x: &[f32]) -> FitState {
        let p = self.jobs[i].problem;
        let mut frames = ndarray::Array2::zeros((p.frames, FRAME_DIM));
        for t in 0..p.frames {
            for c in 0..FRAME_DIM {
                frames[[t, c]] = x[(self.frame0[i] + t) * FRAME_DIM + c] as f64
                    + if c < 3 { self.origins[i][c] } else { 0.0 };
            }
        }
        let mut betas = [0.0; BETA_DIM];
        for (l, b) in betas.iter_mut().enumerate() {
            *b = x[self.frames * FRAME_DIM + i * BETA_DIM + l] as f64;
        }
        FitState { frames, betas }
    }

    /// Runs one round and waits (tests and diagnostics).
    pub fn round(&self) -> Result<Vec<crate::fit::lm::Lm>> {
        let mut enc = self.ctx.encoder();
        self.record_round(&mut enc);
        let bytes = (self.jobs.len() * std::mem::size_of::<LmState>()) as u64;
        enc.copy_buffer_to_buffer(&self.b.lm, 0, &self.b.lm_staging, 0, bytes);
        self.ctx.submit(enc);
        Ok(self
            .read_lm()?
            .iter()
            .zip(&self.jobs)
            .map(|(s, j)| s.to_lm(j.problem.opts.stages.len()))
            .collect())
    }

    /// Take `i`'s current state, or its last candidate (tests and diagnostics).
    pub fn download_state(&self, i: usize, candidate: bool) -> Result<FitState> {
        let n = (self.frames * FRAME_DIM + self.jobs.len() * BETA_DIM) as u64;
        let buf = if candidate {
            &self.b.cand
        } else {
            &self.b.state
        };
        let x: Vec<f32> = self.ctx.read(buf, 0, n)?;
        Ok(self.unpack_state(i, &x))
    }

    /// Take `i`'s noise scales of its last linearisation (views x 2, then the 2 levels;
    /// tests and diagnostics).
    pub fn download_noise_scales(&self, i: usize) -> Result<Vec<f64>> {
        let n = noise::len(self.jobs[i].problem.views);
        let x: Vec<f32> = self
            .ctx
            .read(&self.b.noise, (self.noise0[i] * 4) as u64, n as u64)?;
        Ok(x.into_iter().map(f64::from).collect())
    }

    /// Take `i`'s normal equations at its last linearisation, as a CPU system (tests and
    /// diagnostics); `active` is the stage's.
    pub fn download_system(
        &self,
        i: usize,
        active: crate::fit::layout::Active,
    ) -> Result<crate::fit::system::System> {
        use crate::fit::system::{FrameBlocks, System};
        let p = self.jobs[i].problem;
        let (f0, t_n) = (self.frame0[i] as u64, p.frames as u64);
        let np = p.pattern.num_pairs() as u64;
        let hsp: Vec<f32> = self.ctx.read(&self.b.hsp, f0 * np * 9, t_n * np * 9)?;
        let hb: Vec<f32> = self.ctx.read(
            &self.b.hb,
            f0 * (FRAME_DIM * BETA_DIM) as u64,
            t_n * (FRAME_DIM * BETA_DIM) as u64,
        )?;
        let g: Vec<f32> =
            self.ctx
                .read(&self.b.grad, f0 * FRAME_DIM as u64, t_n * FRAME_DIM as u64)?;
        let off: Vec<f32> =
            self.ctx
                .read(&self.b.off, f0 * OFF_FLOATS as u64, t_n * OFF_FLOATS as u64)?;
        let ts: Vec<f32> = self.ctx.read(
            &self.b.takesum,
            (i * TAKESUM_STRIDE) as u64,
            TAKESUM_STRIDE as u64,
        )?;
        let d = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
        let npairs = p.pattern.pairs_below(active.blocks);
        let frames = (0..p.frames)
            .map(|t| {
                let mut h = d(&hsp[t * np as usize * 9..(t + 1) * np as usize * 9]);
                h[9 * npairs..].fill(0.0);
                let mut hbt = d(&hb[t * FRAME_DIM * BETA_DIM..(t + 1) * FRAME_DIM * BETA_DIM]);
                if !active.betas {
                    hbt.fill(0.0);
                }
                FrameBlocks {
                    h,
                    hb: hbt,
                    g: d(&g[t * FRAME_DIM..(t + 1) * FRAME_DIM]),
                    cost: 0.0,
                }
            })
            .collect();
        let offs = (0..p.frames.saturating_sub(1))
            .map(|t| {
                std::array::from_fn(|b| {
                    nalgebra::Matrix3::from_fn(|r, c| {
                        off[t * OFF_FLOATS + 9 * b + 3 * r + c] as f64
                    })
                })
            })
            .collect();
        Ok(System {
            frames,
            off: offs,
            hbb: nalgebra::DMatrix::from_fn(BETA_DIM, BETA_DIM, |r, c| ts[r * BETA_DIM + c] as f64),
            gb: nalgebra::DVector::from_fn(BETA_DIM, |r, _| ts[pack::TS_GB + r] as f64),
            cost: ts[pack::TS_LIN_COST] as f64,
            active,
            pattern: p.pattern.clone(),
        })
    }

    /// A whole work buffer by name (`inv`, `z`, `fail` as f32 bits, `takesum`; diagnostics).
    pub fn download_raw(&self, name: &str) -> Result<Vec<f32>> {
        let b = match name {
            "inv" => &self.b.inv,
            "z" => &self.b.z,
            "fail" => &self.b.fail,
            "takesum" => &self.b.takesum,
            _ => return Err(Error::usage(format!("no engine buffer {name}"))),
        };
        self.ctx.read(b, 0, b.size() / 4)
    }

    fn read_lm_now(&self) -> Result<Vec<LmState>> {
        let bytes = (self.jobs.len() * std::mem::size_of::<LmState>()) as u64;
        let mut enc = self.ctx.encoder();
        enc.copy_buffer_to_buffer(&self.b.lm, 0, &self.b.lm_staging, 0, bytes);
        self.ctx.submit(enc);
        self.read_lm()
    }

    fn read_lm(&self) -> Result<Vec<LmState>> {
        let bytes = (self.jobs.len() * std::mem::size_of::<LmState>()) as u64;
        self.ctx.map_read(&self.b.lm_staging, bytes)
    }

    /// Runs every round until every take is done; returns the fits and the counters.
    pub fn run(self, progress: &Progress) -> Result<(Vec<FitOutcome>, Counters)> {
        let trace = std::env::var_os("EHM_FIT_TRACE").is_some();
        let bytes = (self.jobs.len() * std::mem::size_of::<LmState>()) as u64;
        let max_rounds: usize = self
            .jobs
            .iter()
            .map(|j| {
                j.problem
                    .opts
                    .stages
                    .iter()
                    .map(|s| s.max_iters * crate::fit::lm::MAX_PROPOSALS as usize + 1)
                    .sum::<usize>()
            })
            .max()
            .unwrap_or(0);
        let mut rounds = 0;
        let mut seen = 0u64;
        if std::env::var_os("EHM_FIT_PROFILE").is_some() {
            let mut times = Vec::new();
            let t0 = std::time::Instant::now();
            let mut n = 0;
            loop {
                self.profile_round(&mut times)?;
                n += 1;
                let st = self.read_lm_now()?;
                if st.iter().all(|s| s.flags & crate::fit::lm::DONE != 0) || n > max_rounds {
                    break;
                }
            }
            let total = t0.elapsed().as_secs_f64();
            eprintln!("fit profile: {n} rounds in {total:.3} s");
            for (label, t, count) in &times {
                eprintln!(
                    "  {label:<28} {t:>8.3} s  {count:>6} dispatches  {:>8.3} ms each",
                    1e3 * t / *count as f64
                );
            }
        }
        let states = loop {
            let mut enc = self.ctx.encoder();
            for _ in 0..ROUNDS_PER_WAIT {
                self.record_round(&mut enc);
            }
            rounds += ROUNDS_PER_WAIT;
            enc.copy_buffer_to_buffer(&self.b.lm, 0, &self.b.lm_staging, 0, bytes);
            self.ctx.submit(enc);
            let states = self.read_lm()?;
            let lin: u64 = states.iter().map(|s| s.linearizations as u64).sum();
            progress.inc(lin - seen);
            seen = lin;
            if trace {
                let s = &states[0];
                eprintln!(
                    "gpu round {rounds}: take 0 stage {} cost {:.6e} lambda {:.1e} flags {}",
                    s.stage, s.cost, s.lambda, s.flags
                );
            }
            if states.iter().all(|s| s.flags & crate::fit::lm::DONE != 0) {
                break states;
            }
            if rounds > max_rounds + ROUNDS_PER_WAIT {
                return Err(Error::gpu(format!(
                    "the GPU fit did not finish in {rounds} rounds"
                )));
            }
        };
        // The fitted states.
        let n_state = self.frames * FRAME_DIM + self.jobs.len() * BETA_DIM;
        let mut enc = self.ctx.encoder();
        enc.copy_buffer_to_buffer(
            &self.b.state,
            0,
            &self.b.state_staging,
            0,
            (n_state * 4) as u64,
        );
        let n_costs = self.jobs.len() * HISTORY_LEN;
        enc.copy_buffer_to_buffer(
            &self.b.costs,
            0,
            &self.b.state_staging,
            (n_state * 4) as u64,
            (n_costs * 4) as u64,
        );
        enc.copy_buffer_to_buffer(
            &self.b.noise,
            0,
            &self.b.state_staging,
            ((n_state + n_costs) * 4) as u64,
            (self.n_noise * 4) as u64,
        );
        self.ctx.submit(enc);
        let result_bytes = ((n_state + n_costs + self.n_noise) * 4) as u64;
        let mut x: Vec<f32> = self.ctx.map_read(&self.b.state_staging, result_bytes)?;
        let mut costs = x.split_off(n_state);
        let scales = costs.split_off(n_costs);
        let end = self.ctx.stats();
        let mut outs = Vec::with_capacity(self.jobs.len());
        for (i, j) in self.jobs.iter().enumerate() {
            let p = j.problem;
            let lm = states[i].to_lm_with_costs(
                p.opts.stages.len(),
                &costs[i * HISTORY_LEN..(i + 1) * HISTORY_LEN],
            );
            outs.push(FitOutcome {
                state: self.unpack_state(i, &x),
                stages: stage_logs(p, &lm),
                lm,
                noise_scales: scales[self.noise0[i]..self.noise0[i] + noise::len(p.views)]
                    .iter()
                    .map(|&v| v as f64)
                    .collect(),
                offsets: p.offsets.clone(),
                hip_adjusted: p.hip_adjusted(),
            });
        }
        let total = end - self.start;
        let after = end - self.setup;
        let counters = Counters {
            lm_iterations: states.iter().map(|s| s.linearizations as u64).sum(),
            lm_proposals: states.iter().map(|s| s.solves as u64).sum(),
            pcg_iterations: 0,
            dispatches: total.dispatches,
            submits: total.submits,
            host_waits: total.waits,
            bytes_uploaded: total.uploaded,
            bytes_read_back: total.read_back,
            setup_bytes_uploaded: (self.setup - self.start).uploaded,
            result_bytes_read_back: result_bytes,
            setup_buffers: (self.setup - self.start).buffers,
            buffers_created: after.buffers,
            bind_groups_created: after.bind_groups,
            device_bytes: (self.setup - self.start).buffer_bytes,
        };
        Ok((outs, counters))
    }
}
