//! What the fit kernels read, packed from the Rust side, with the generated WGSL that describes it
//! (gen/fit.wgsl): the shared structs, the constants of every layout, the model's fit view
//! (`model`, f32) and the integer tables (`tables`, u32: the model's indices, then the pattern).

use crate::backend::gpu::camera::GpuCamera;
use crate::backend::gpu::shared::Consts;
use crate::error::{Error, Result};
use crate::fit::layout::{BETA_DIM, BLOCKS, FRAME_DIM, PACKED_DIM, RHS_COLS};
use crate::fit::pattern::Pattern;
use crate::fit::points::{HEAD, NUM_POINTS};
use crate::fit::{lm, noise};
use crate::fit::{FitProblem, PointSet};
use crate::model::{
    kp, NUM_BODY_JOINTS, NUM_JOINTS, NUM_KEYPOINTS, NUM_MODEL_JOINTS, NUM_POSE_DIRS,
};
use crate::triangulate::MAX_VIEWS;
use nalgebra::Vector3;

/// Most skinning weights per vertex keypoint.
pub const MAX_WEIGHTS: usize = 16;
/// Floats per neighbouring-frame coupling (53 blocks of 3 x 3).
pub const OFF_FLOATS: usize = BLOCKS * 9;
/// Floats of a frame's right-hand sides (159 x 17).
pub const RHS_FLOATS: usize = FRAME_DIM * RHS_COLS;
/// Per-frame partial sums: H_bb share (256), g_b share (16), cost; reused by the solve for the
/// frame's 16 x 17 share of the betas' Schur complement.
pub const PARTIAL_STRIDE: usize = 288;
/// Offset of the g_b share in a frame's partial sums.
pub const PARTIAL_GB: usize = 256;
/// Offset of the cost in a frame's partial sums.
pub const PARTIAL_COST: usize = 272;
/// Offset of the frame's share of the step's model decrease (fit::system::System::model_decrease,
/// twice).
pub const PARTIAL_PRED: usize = 273;
/// Per-take sums: H_bb (256), g_b (16), the betas' step (16), the linearisation's cost, the
/// candidate's cost.
pub const TAKESUM_STRIDE: usize = 320;
/// Offset of g_b in a take's sums.
pub const TS_GB: usize = 256;
/// Offset of the betas' step in a take's sums.
pub const TS_DB: usize = 272;
/// Offset of the linearisation's cost.
pub const TS_LIN_COST: usize = 288;
/// Offset of the candidate's cost.
pub const TS_CAND_COST: usize = 289;
/// Failure slots per take (top sweep, bottom sweep, middle frame, betas).
pub const FAIL_SLOTS: usize = 4;
/// The work lists: takes to linearise, to solve, whose candidate to copy.
pub const NUM_LISTS: usize = 3;
/// Indirect dispatch arguments (x, y, z): frames and takes to linearise, frames, takes and
/// (take, direction) units to solve, frames to copy.
pub const ARGS: [&str; 6] = [
    "ARG_LIN_FRAMES",
    "ARG_LIN_TAKES",
    "ARG_SOLVE_FRAMES",
    "ARG_SOLVE_TAKES",
    "ARG_SOLVE_UNITS",
    "ARG_COPY_FRAMES",
];
pub use crate::fit::solve::DAMP_EPS;

crate::shared_struct! {
    /// The batch's uniform parameters (`FitParams` in gen/fit.wgsl).
    pub struct FitParams {
        /// Takes in the batch.
        pub takes: u32,
        /// Frames in the batch.
        pub frames: u32,
        /// Stages of the fit.
        pub stages: u32,
        /// Pattern block pairs stored per frame.
        pub pairs: u32,
        /// Pattern Jacobian entries.
        pub entries: u32,
        /// Gaussian pose prior dimension (0 none, 63, 153).
        pub prior_dim: u32,
        /// u32s per work list.
        pub list_stride: u32,
        /// Largest workgroup count per grid dimension.
        pub max_groups: u32,
        /// Floats of a frame's Jacobian scratch.
        pub jac_stride: u32,
        /// Offset of the betas' Jacobian blocks in the scratch (68 x 16 x 3).
        pub jac_beta: u32,
        /// Offset of d o / d betas in the scratch (52 x 16 x 3).
        pub jac_dodb: u32,
        /// Offsets of the pattern's tables in `tables`.
        pub t_entries: u32,
        /// Block pairs (bi | bj << 16).
        pub t_pairs: u32,
        /// Per pair, its first triple (pairs + 1).
        pub t_pair_start: u32,
        /// Triples (entry a << 16 | entry c).
        pub t_triples: u32,
        /// Per block, its first entry in `t_block_entries` (blocks + 1).
        pub t_block_start: u32,
        /// Entries grouped by block.
        pub t_block_entries: u32,
        /// Per block, the pair index of its diagonal block.
        pub t_diag: u32,
        /// Whether the views' noise scales are estimated (fit::noise; 0: every scale 1).
        pub noise_scales: u32,
        /// Whether the groups' noise levels are estimated too (fit::noise; 0: levels 1).
        pub noise_level: u32,
        /// Padding.
        pub _pad2: u32,
        /// Weight of the 2D term.
        pub w_2d: f32,
        /// Pixel sigma at a 1920 px long side.
        pub sigma_2d_px: f32,
        /// Geman-McClure scale of body keypoints.
        pub robust_body_px: f32,
        /// Geman-McClure scale of hand keypoints.
        pub robust_hand_px: f32,
        /// Weight of the 3D term.
        pub w_3d: f32,
        /// Sigma of the 3D term.
        pub sigma_3d: f32,
        /// Scale of the 3D term.
        pub robust_3d: f32,
        /// Weight of the head term.
        pub w_head: f32,
        /// Sigma of the head term.
        pub sigma_head: f32,
        /// Scale of the head term.
        pub robust_head: f32,
        /// sqrt(w_smooth).
        pub smooth_wsq: f32,
        /// Body pose magnitude sigma.
        pub sigma_pose_body: f32,
        /// Hand pose magnitude sigma.
        pub sigma_pose_hand: f32,
        /// Joint-limit sigma.
        pub sigma_limits: f32,
        /// Shape prior sigma.
        pub sigma_betas: f32,
    }
}

crate::shared_struct! {
    /// The step of a sweep or back-substitution dispatch (`StepParams` in gen/fit.wgsl; bind
    /// group 1 of those kernels).
    pub struct StepParams {
        /// The step.
        pub step: u32,
        /// Padding.
        pub _pad0: u32,
        /// Padding.
        pub _pad1: u32,
        /// Padding.
        pub _pad2: u32,
    }
}

crate::shared_struct! {
    /// One take of the batch (`TakeInfo` in gen/fit.wgsl).
    pub struct TakeInfo {
        /// Its first frame in the batch.
        pub frame0: u32,
        /// Its frames.
        pub frames: u32,
        /// Its views.
        pub views: u32,
        /// Offset of its observations in `obs`.
        pub data0: u32,
        /// Index of its first camera in `cams`.
        pub cam0: u32,
        /// Whether its cameras are per (view, frame).
        pub per_frame_cams: u32,
        /// Whether it has triangulated points.
        pub has_tri: u32,
        /// Whether it has a head track.
        pub has_head: u32,
        /// Smoothness sigma of rotations at its frame rate.
        pub sigma_rot: f32,
        /// Smoothness sigma of translations at its frame rate.
        pub sigma_trans: f32,
        /// Offset of its noise scales in `noise` (views x NOISE_GROUPS; its histograms at
        /// NOISE_BINS times that in `hist`).
        pub noise0: u32,
        /// Offset of its fit points' calibration offsets in `obs` (NUM_POINTS x 3, each in its
        /// joint's frame; [`pack_offsets`]).
        pub offsets0: u32,
    }
}

crate::shared_struct! {
    /// One stage of the fit (`StageInfo` in gen/fit.wgsl).
    pub struct StageInfo {
        /// Leading free blocks.
        pub blocks: u32,
        /// Whether the betas are free.
        pub betas: u32,
        /// Pattern pairs within the free blocks.
        pub pairs: u32,
        /// Point set (0 torso, 1 body, 2 all).
        pub point_set: u32,
        /// Linearisations allowed.
        pub max_iters: u32,
        /// Robust scale multiplier.
        pub robust_mult: f32,
        /// Relative decrease that ends the stage.
        pub tol: f32,
        /// Whether the stage estimates the views' noise scales at its start.
        pub estimate_noise: u32,
    }
}

crate::shared_struct! {
    /// The rule's state of one take on the device (`LmState` in gen/fit.wgsl; fit::lm::Lm in f32).
    pub struct LmState {
        /// Current stage.
        pub stage: u32,
        /// Linearisations finished in the stage.
        pub iteration: u32,
        /// Rejections in a row.
        pub proposals: u32,
        /// fit::lm flags.
        pub flags: u32,
        /// Damping.
        pub lambda: f32,
        /// Cost of the state.
        pub cost: f32,
        /// Cost of the last candidate.
        pub candidate: f32,
        /// The model decrease the last candidate's step promised.
        pub predicted: f32,
        /// Linearisations in all.
        pub linearizations: u32,
        /// Solves in all.
        pub solves: u32,
        /// Decisions recorded.
        pub history_len: u32,
        /// Padding.
        pub _pad: u32,
        /// Decisions, 2 bits each (fit::lm::Decision::code), decision i at bits 2 (i % 16) of
        /// word i / 16.
        pub history: [u32; 8],
        /// Per stage: accepted steps.
        pub stage_iters: [u32; 8],
        /// Per stage: cost at the start.
        pub stage_cost_start: [f32; 8],
        /// Per stage: cost at the end.
        pub stage_cost_end: [f32; 8],
    }
}

impl LmState {
    /// The state before the first round.
    pub fn start() -> Self {
        LmState {
            flags: lm::NEED_LIN | lm::STAGE_START,
            lambda: lm::LAMBDA_START as f32,
            ..Default::default()
        }
    }

    /// As the CPU rule's state (f64), without the cost trace (see [`LmState::to_lm_with_costs`]).
    pub fn to_lm(&self, stages: usize) -> lm::Lm {
        self.to_lm_with_costs(stages, &[])
    }

    /// As the CPU rule's state (f64), with the take's slice of the cost trace buffer (the cost
    /// after each recorded decision).
    pub fn to_lm_with_costs(&self, stages: usize, costs: &[f32]) -> lm::Lm {
        let n = (self.stage as usize).min(stages);
        let done = self.flags & lm::DONE != 0;
        let started = if done { stages } else { n + 1 }.min(stages);
        lm::Lm {
            stage: self.stage,
            iteration: self.iteration,
            proposals: self.proposals,
            flags: self.flags,
            lambda: self.lambda as f64,
            cost: self.cost as f64,
            linearizations: self.linearizations,
            solves: self.solves,
            stages: (0..started)
                .map(|s| {
                    (
                        self.stage_iters[s],
                        self.stage_cost_start[s] as f64,
                        self.stage_cost_end[s] as f64,
                    )
                })
                .collect(),
            history: (0..(self.history_len as usize).min(lm::HISTORY_LEN))
                .map(|i| lm::Decision::from_code((self.history[i / 16] >> (2 * (i % 16))) & 3))
                .collect(),
            margins: Vec::new(),
            costs: costs
                .iter()
                .take((self.history_len as usize).min(lm::HISTORY_LEN))
                .map(|&c| c as f64)
                .collect(),
        }
    }
}

/// Where the model's fit view lies in `model` (f32).
pub struct ModelLayout {
    /// (name, offset, floats) of each section.
    pub sections: Vec<(&'static str, usize, usize)>,
}

impl ModelLayout {
    /// The layout for a Gaussian pose prior of dimension `prior_dim`.
    pub fn new(prior_dim: usize) -> Self {
        let sizes = [
            ("MF_JOINT_SHAPE", NUM_JOINTS * 3 * 17),
            ("MF_VERT_TEMPLATE", 21 * 3),
            ("MF_VERT_SHAPE", 21 * 3 * BETA_DIM),
            ("MF_VERT_POSE", 21 * 3 * NUM_POSE_DIRS),
            ("MF_VERT_WEIGHTS", 21 * MAX_WEIGHTS),
            ("MF_COMBO_COEF", NUM_POINTS * 3),
            ("MF_LIMITS", 51 * 3 * 2),
            ("MF_PRIOR_MEAN", 153),
            ("MF_PRIOR_PREC", prior_dim * prior_dim),
        ];
        let mut off = 0;
        let sections = sizes
            .iter()
            .map(|&(n, len)| {
                let s = (n, off, len);
                off += len;
                s
            })
            .collect();
        ModelLayout { sections }
    }

    /// Offset of section `name`.
    pub fn at(&self, name: &str) -> usize {
        self.sections
            .iter()
            .find(|s| s.0 == name)
            .map(|s| s.1)
            .expect("model section")
    }

    /// Total floats.
    pub fn len(&self) -> usize {
        self.sections.last().map_or(0, |s| s.1 + s.2)
    }

    /// Whether it is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The fixed sections of `tables` (u32) before the pattern: (name, offset, length).
pub fn table_layout() -> Vec<(&'static str, usize, usize)> {
    let sizes = [
        ("TU_WEIGHT_COUNT", 21),
        ("TU_WEIGHT_JOINT", 21 * MAX_WEIGHTS),
        ("TU_COMBO_JOINT", NUM_POINTS * 3),
        ("TU_COMBO_COUNT", NUM_POINTS),
        ("TU_JOINT_DEPS", NUM_MODEL_JOINTS * 2),
        ("TU_VERT_POSE_JOINTS", 21 * 2),
        ("TU_ATTACH", NUM_POINTS),
    ];
    let mut off = 0;
    sizes
        .iter()
        .map(|&(n, len)| {
            let s = (n, off, len);
            off += len;
            s
        })
        .collect()
}

fn at(layout: &[(&'static str, usize, usize)], name: &str) -> usize {
    layout
        .iter()
        .find(|s| s.0 == name)
        .map(|s| s.1)
        .expect("table section")
}

/// The generated gen/fit.wgsl.
pub fn wgsl() -> String {
    let mut c = Consts::default();
    c.comment("Generated from backend/gpu/fit/pack.rs, fit/layout.rs and fit/lm.rs.")
        .structure::<FitParams>()
        .structure::<StepParams>()
        .structure::<TakeInfo>()
        .structure::<StageInfo>()
        .structure::<LmState>()
        .u("BLOCKS", BLOCKS)
        .u("FRAME_DIM", FRAME_DIM)
        .u("BETA_DIM", BETA_DIM)
        .u("RHS_COLS", RHS_COLS)
        .u("RHS_FLOATS", RHS_FLOATS)
        .u("PACKED_DIM", PACKED_DIM)
        .u("NUM_POINTS", NUM_POINTS)
        .u("HEAD_POINT", HEAD)
        .u("NUM_KEYPOINTS", NUM_KEYPOINTS)
        .u("HAND_FIRST", kp::LEFT_HAND)
        .u("NUM_BODY_JOINTS", NUM_BODY_JOINTS)
        .u("MAX_WEIGHTS", MAX_WEIGHTS)
        .u("OFF_FLOATS", OFF_FLOATS)
        .u("PARTIAL_STRIDE", PARTIAL_STRIDE)
        .u("PARTIAL_GB", PARTIAL_GB)
        .u("PARTIAL_COST", PARTIAL_COST)
        .u("PARTIAL_PRED", PARTIAL_PRED)
        .u("HBB_TASKS", BETA_DIM * (BETA_DIM + 1) / 2)
        .u("TAKESUM_STRIDE", TAKESUM_STRIDE)
        .u("TS_GB", TS_GB)
        .u("TS_DB", TS_DB)
        .u("TS_LIN_COST", TS_LIN_COST)
        .u("TS_CAND_COST", TS_CAND_COST)
        .u("FAIL_SLOTS", FAIL_SLOTS)
        .u("FAIL_MIDDLE", 2)
        .u("FAIL_BORDER", 3)
        .u("LIST_LIN", 0)
        .u("LIST_SOLVE", 1)
        .u("LIST_COPY", 2)
        .u("NUM_LISTS", NUM_LISTS)
        .f("DAMP_EPS", DAMP_EPS)
        .u("NOISE_GROUPS", noise::GROUPS)
        .u("NOISE_BINS", noise::BINS)
        .u("NOISE_MAX_PAIRS", MAX_VIEWS * noise::GROUPS)
        .u("NOISE_MIN_SAMPLES", noise::MIN_SAMPLES as usize)
        .u("NOISE_QUANT", noise::QUANT as usize)
        .f("NOISE_LOG2_MIN", noise::LOG2_MIN)
        .f("NOISE_LOG2_MAX", noise::LOG2_MAX)
        .f("NOISE_E_MIN", noise::E_MIN)
        .f("NOISE_DEADBAND", noise::DEADBAND)
        .f("NOISE_SCALE_MIN", noise::SCALE_MIN)
        .f("NOISE_SCALE_MAX", noise::SCALE_MAX)
        .f("NOISE_LEVEL_DEADBAND", noise::LEVEL_DEADBAND)
        .f("NOISE_LEVEL_MIN", noise::LEVEL_MIN)
        .u("NOISE_HAND_BLOCK0", noise::HAND_BLOCK0)
        .f("NOISE_RAYLEIGH_MEDIAN", noise::RAYLEIGH_MEDIAN);
    for (i, name) in ARGS.iter().enumerate() {
        c.u(name, 3 * i);
    }
    c.comment("The Levenberg-Marquardt rule (fit/lm.rs).")
        .f("LAMBDA_START", lm::LAMBDA_START)
        .f("LAMBDA_MIN", lm::LAMBDA_MIN)
        .f("LAMBDA_DOWN", lm::LAMBDA_DOWN)
        .f("RHO_GOOD", lm::RHO_GOOD)
        .f("RHO_POOR", lm::RHO_POOR)
        .f("LAMBDA_POOR", lm::LAMBDA_POOR)
        .f("LAMBDA_UP", lm::LAMBDA_UP)
        .u("MAX_PROPOSALS", lm::MAX_PROPOSALS as usize)
        .f("STALL", lm::STALL)
        .u("HISTORY_LEN", lm::HISTORY_LEN)
        .u("DECIDE_REJECT", lm::Decision::Reject.code() as usize)
        .u("DECIDE_ACCEPT", lm::Decision::Accept.code() as usize)
        .u("DECIDE_STALL", lm::Decision::Stall.code() as usize)
        .u("NEED_LIN", lm::NEED_LIN as usize)
        .u("STAGE_START", lm::STAGE_START as usize)
        .u("ACCEPTED", lm::ACCEPTED as usize)
        .u("DONE", lm::DONE as usize);
    c.comment("Joints by kinematic-tree level (fit::pattern::Pattern::joint_levels).");
    let levels = Pattern::joint_levels();
    let mut starts = vec![0usize];
    let mut joints = Vec::new();
    for l in &levels {
        joints.extend_from_slice(l);
        starts.push(joints.len());
    }
    c.u("NUM_LEVELS", levels.len())
        .u_array("LEVEL_START", &starts)
        .u_array("LEVEL_JOINTS", &joints);
    c.comment("Fit points of each point set as 3 x 32-bit masks (fit::PointSet::includes).");
    let mut masks = Vec::new();
    for set in [PointSet::Torso, PointSet::Body, PointSet::All] {
        let mut m = [0usize; 3];
        for (k, w) in (0..NUM_POINTS).map(|k| (k, k / 32)) {
            if set.includes(k) {
                m[w] |= 1 << (k % 32);
            }
        }
        masks.extend_from_slice(&m);
    }
    c.u_array("POINT_SETS", &masks);
    c.comment("Sections of `model` (f32) and of the fixed part of `tables` (u32).");
    for (name, off, _) in ModelLayout::new(0).sections {
        c.u(name, off);
    }
    for (name, off, _) in table_layout() {
        c.u(name, off);
    }
    c.text().to_string()
}

/// Index of a point set in POINT_SETS.
pub fn point_set_index(p: PointSet) -> u32 {
    match p {
        PointSet::Torso => 0,
        PointSet::Body => 1,
        PointSet::All => 2,
    }
}

/// The model's fit view and the optional prior, as `model`.
pub fn pack_model(p: &FitProblem) -> Result<Vec<f32>> {
    let fm = &p.model;
    let dim = p.prior.as_ref().map_or(0, |pr| pr.dim);
    let ml = ModelLayout::new(dim);
    let mut f = vec![0f32; ml.len()];
    let js = ml.at("MF_JOINT_SHAPE");
    for j in 0..NUM_JOINTS {
        for c in 0..3 {
            f[js + (j * 3 + c) * 17] = fm.j_template[j][c] as f32;
            for l in 0..BETA_DIM {
                f[js + (j * 3 + c) * 17 + 1 + l] = fm.j_shapedirs[j][(c, l)] as f32;
            }
        }
    }
    let (vt, vs, vp, vw) = (
        ml.at("MF_VERT_TEMPLATE"),
        ml.at("MF_VERT_SHAPE"),
        ml.at("MF_VERT_POSE"),
        ml.at("MF_VERT_WEIGHTS"),
    );
    for (v, vk) in fm.vertices.iter().enumerate() {
        if vk.weights.len() > MAX_WEIGHTS {
            return Err(Error::gpu(format!(
                "the GPU fit supports up to {MAX_WEIGHTS} skinning weights per vertex keypoint; vertex keypoint {v} has {}",
                vk.weights.len()
            )));
        }
        for c in 0..3 {
            f[vt + v * 3 + c] = vk.template[c] as f32;
            for l in 0..BETA_DIM {
                f[vs + (v * 3 + c) * BETA_DIM + l] = vk.shapedirs[(c, l)] as f32;
            }
            for m in 0..NUM_POSE_DIRS {
                f[vp + (v * 3 + c) * NUM_POSE_DIRS + m] = vk.posedirs[c][m] as f32;
            }
        }
        for (i, &(_, w)) in vk.weights.iter().enumerate() {
            f[vw + v * MAX_WEIGHTS + i] = w as f32;
        }
    }
    let cc = ml.at("MF_COMBO_COEF");
    for (k, combo) in p.combos.iter().enumerate() {
        if combo.len() > 3 {
            return Err(Error::gpu("fit points combine at most 3 model joints"));
        }
        for (i, &(_, c)) in combo.iter().enumerate() {
            f[cc + 3 * k + i] = c as f32;
        }
    }
    let lim = crate::model::limits::limits();
    let lo = ml.at("MF_LIMITS");
    for (j, l) in lim.iter().enumerate() {
        for c in 0..3 {
            f[lo + (j * 3 + c) * 2] = l[c].0 as f32;
            f[lo + (j * 3 + c) * 2 + 1] = l[c].1 as f32;
        }
    }
    if let Some(pr) = &p.prior {
        let (pm, pp) = (ml.at("MF_PRIOR_MEAN"), ml.at("MF_PRIOR_PREC"));
        let n = pr.dim;
        for (i, m) in pr.mean.iter().enumerate() {
            f[pm + i] = *m as f32;
        }
        // The precision P = L^T L from the residual factor L.
        for a in 0..n {
            for b in 0..n {
                let s: f64 = (0..n)
                    .map(|r| pr.factor[r * n + a] * pr.factor[r * n + b])
                    .sum();
                f[pp + a * n + b] = s as f32;
            }
        }
    }
    Ok(f)
}

/// Offsets of the pattern's tables within `tables`.
#[derive(Clone, Copy, Debug, Default)]
pub struct PatternOffsets {
    /// Entries.
    pub entries: usize,
    /// Pairs.
    pub pairs: usize,
    /// Pair starts.
    pub pair_start: usize,
    /// Triples.
    pub triples: usize,
    /// Block starts.
    pub block_start: usize,
    /// Block entries.
    pub block_entries: usize,
    /// Diagonal pair of each block.
    pub diag: usize,
}

/// The model's indices and the pattern, as `tables`.
pub fn pack_tables(p: &FitProblem) -> Result<(Vec<u32>, PatternOffsets)> {
    let fm = &p.model;
    let tl = table_layout();
    let end = tl.last().map_or(0, |s| s.1 + s.2);
    let mut u = vec![0u32; end];
    let (wc, wj) = (at(&tl, "TU_WEIGHT_COUNT"), at(&tl, "TU_WEIGHT_JOINT"));
    for (v, vk) in fm.vertices.iter().enumerate() {
        u[wc + v] = vk.weights.len() as u32;
        for (i, &(j, _)) in vk.weights.iter().enumerate().take(MAX_WEIGHTS) {
            u[wj + v * MAX_WEIGHTS + i] = j as u32;
        }
        let m: u64 = vk.pose_joints.iter().fold(0, |m, &j| m | 1 << j);
        let vpj = at(&tl, "TU_VERT_POSE_JOINTS");
        u[vpj + 2 * v] = m as u32;
        u[vpj + 2 * v + 1] = (m >> 32) as u32;
    }
    let (cj, cn) = (at(&tl, "TU_COMBO_JOINT"), at(&tl, "TU_COMBO_COUNT"));
    for (k, combo) in p.combos.iter().enumerate() {
        for (i, &(m, _)) in combo.iter().enumerate().take(3) {
            u[cj + 3 * k + i] = m as u32;
        }
        u[cn + k] = combo.len() as u32;
    }
    let ta = at(&tl, "TU_ATTACH");
    for (k, &a) in p.attach.iter().enumerate() {
        u[ta + k] = a as u32;
    }
    let jd = at(&tl, "TU_JOINT_DEPS");
    for (m, d) in fm.depends.iter().enumerate() {
        u[jd + 2 * m] = *d as u32;
        u[jd + 2 * m + 1] = (*d >> 32) as u32;
    }
    let pat = &p.pattern;
    if pat.entries.len() >= 1 << 16 {
        return Err(Error::gpu("the fit pattern has too many entries"));
    }
    let mut off = PatternOffsets {
        entries: u.len(),
        ..Default::default()
    };
    u.extend(pat.entries.iter().map(|e| e.point | (e.block << 16)));
    off.pairs = u.len();
    u.extend(pat.pairs.iter().map(|&(bi, bj)| bi | (bj << 16)));
    off.pair_start = u.len();
    u.extend_from_slice(&pat.pair_start);
    off.triples = u.len();
    u.extend(pat.triples.iter().map(|&(a, c)| (a << 16) | c));
    off.block_start = u.len();
    u.extend_from_slice(&pat.block_start);
    off.block_entries = u.len();
    u.extend_from_slice(&pat.block_entries);
    off.diag = u.len();
    for b in 0..BLOCKS {
        let p = pat
            .pair(b, b)
            .ok_or_else(|| Error::gpu("the fit pattern lacks a diagonal block"))?;
        u.push(p as u32);
    }
    Ok((u, off))
}

/// Floats per frame of take observations with `views` views: (x, y, weight) per view and
/// keypoint, the triangulated points (x, y, z, valid) and the head (x, y, z, valid).
pub fn obs_stride(views: usize) -> usize {
    views * NUM_KEYPOINTS * 3 + NUM_KEYPOINTS * 4 + 4
}

/// A take's observations in its local frame (world minus `origin`).
pub fn pack_obs(p: &FitProblem, origin: &Vector3<f64>, out: &mut Vec<f32>) {
    let stride = obs_stride(p.views);
    let start = out.len();
    out.resize(start + p.frames * stride, 0.0);
    let dst = &mut out[start..];
    for t in 0..p.frames {
        let base = t * stride;
        for v in 0..p.views {
            for k in 0..NUM_KEYPOINTS {
                for c in 0..3 {
                    dst[base + (v * NUM_KEYPOINTS + k) * 3 + c] = p.obs[[v, t, k, c]];
                }
            }
        }
        let b3 = base + p.views * NUM_KEYPOINTS * 3;
        if let Some(tri) = &p.tri {
            for k in 0..NUM_KEYPOINTS {
                let x = Vector3::new(tri[[t, k, 0]], tri[[t, k, 1]], tri[[t, k, 2]]);
                if x.iter().all(|v| v.is_finite()) {
                    for c in 0..3 {
                        dst[b3 + 4 * k + c] = (x[c] - origin[c]) as f32;
                    }
                    dst[b3 + 4 * k + 3] = 1.0;
                }
            }
        }
        if let Some(h) = &p.head {
            let x = Vector3::new(h[[t, 0]], h[[t, 1]], h[[t, 2]]);
            if x.iter().all(|v| v.is_finite()) {
                let o = b3 + 4 * NUM_KEYPOINTS;
                for c in 0..3 {
                    dst[o + c] = (x[c] - origin[c]) as f32;
                }
                dst[o + 3] = 1.0;
            }
        }
    }
}

/// A take's fit point offsets (NUM_POINTS x 3; rotations only, so the same in its local frame).
pub fn pack_offsets(p: &FitProblem, out: &mut Vec<f32>) {
    out.extend(p.offsets.iter().flat_map(|o| o.iter().map(|&v| v as f32)));
}

/// A take's cameras in its local frame.
pub fn pack_cams(p: &FitProblem, origin: &Vector3<f64>) -> Vec<GpuCamera> {
    GpuCamera::table(&p.cameras, 0..p.frames, origin)
}

/// Floats of a frame's Jacobian scratch for `entries` entries: the entries' 3 x 3 blocks, the
/// points' 3 x 16 betas blocks, d o / d betas (52 x 16 x 3).
pub fn jac_layout(entries: usize) -> (usize, usize, usize) {
    let beta = 9 * entries;
    let dodb = beta + NUM_POINTS * BETA_DIM * 3;
    (dodb + NUM_JOINTS * BETA_DIM * 3, beta, dodb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::gpu::shared::{check_storage, check_uniform};

    #[test]
    fn fit_structs_have_the_same_layout_in_wgsl() {
        check_uniform::<FitParams>();
        check_uniform::<StepParams>();
        check_storage::<TakeInfo>();
        check_storage::<StageInfo>();
        check_storage::<LmState>();
    }
}
