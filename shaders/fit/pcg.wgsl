// Shared definitions of the PCG kernels (pcg_*.wgsl): uniform parameters, the scalar slots and
// a workgroup tree sum.

// Uniform parameters (64 bytes; mirrors PcgParams in backend/gpu/fit_solve.rs).
struct PcgParams {
    // Frame-block kernels: the chunk's first frame, and how many of its frames this dispatch
    // takes (local frames first, first + step, ...; see chunk_frame in pcg_blocks.wgsl).
    frame0: u32,
    count: u32,
    // Frames of the take, and the full vector length T * 159 + 16.
    frames: u32,
    n: u32,
    // Damping: diagonal d -> d (1 + lambda) + eps over the active unknowns.
    lambda: f32,
    eps: f32,
    // MODE_* of pcg_scalars.wgsl, UPDATE_* of pcg_update.wgsl or SWEEP_* of pcg_blocks.wgsl.
    mode: u32,
    // Workgroups of the dot-product pass (pairs of partial sums in `dots`).
    groups: u32,
    // Relative residual at which the iteration stops.
    tol: f32,
    // 1: the preconditioner keeps the betas border; 0: it drops it (W = 0, S = damped H_bb).
    border: u32,
    // The frames a frame-block dispatch takes (with count): all (0, 1) or one parity (_, 2).
    first: u32,
    step: u32,
    // Frames per chunk (all chunks but the last are full).
    chunk: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Slots of the scalar buffer (f32; mirrors fit_solve.rs). The host reads RES..DONE (4 floats)
// once per check.
const S_RZ: u32 = 0u;
const S_ALPHA: u32 = 1u;
const S_BETA: u32 = 2u;
const S_BB: u32 = 3u;
const S_RES: u32 = 4u;
const S_ITERS: u32 = 5u;
const S_STATUS: u32 = 6u;
const S_DONE: u32 = 7u;
const S_PRED: u32 = 8u;

// S_STATUS values.
const STATUS_OK: f32 = 0.0;
const STATUS_NOT_PD: f32 = 1.0;
const STATUS_BREAKDOWN: f32 = 2.0;

// Threads of the row-per-thread frame kernels (>= FRAME_DIM + BETA_DIM) and of the reductions.
const ROWS: u32 = 192u;
const REDUCE: u32 = 256u;

var<workgroup> red: array<vec2<f32>, REDUCE>;

// Sums red[] within aligned blocks of `width` threads (a power of two dividing REDUCE); every
// thread of the workgroup must call it with the same width. The sum lands in the block's first slot.
fn tree_sum(lid: u32, width: u32) {
    workgroupBarrier();
    for (var w = width / 2u; w > 0u; w = w / 2u) {
        if (lid % width < w) {
            red[lid] += red[lid + w];
        }
        workgroupBarrier();
    }
}
