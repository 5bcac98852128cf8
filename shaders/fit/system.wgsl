// The normal equations of a take on the device (f32), as GpuSystem in backend/gpu/fit_solve.rs
// holds them. Any kernel that assembles them writes exactly this layout.
//
// Unknowns: per frame t, FRAME_DIM = 159 (53 blocks of 3: translation, then the 52 joint
// rotations), then BETA_DIM = 16 betas per take. A full vector (gradient, step, PCG vectors) has
// T * 159 + 16 floats: frame t's entry i at t * 159 + i, beta a at T * 159 + a.
//
// Buffers:
// - frame blocks, in chunks of `chunk_frames` frames (chunk c holds frames
//   [c * chunk_frames, min(T, (c + 1) * chunk_frames))); within a chunk, local frame f starts at
//   f * FRAME_FLOATS: H_tt row-major 159 x 159 (H_FLOATS), then H_tb row-major 159 x 16;
// - grad: g_t of every frame, then g_b (a full vector);
// - off: per pair (t, t + 1), t < T - 1, 53 row-major 3 x 3 blocks of H_{t,t+1}: block b couples
//   unknowns 3b..3b+3 of frame t (rows) with the same unknowns of frame t + 1 (columns);
//   max(T - 1, 1) * OFF_FLOATS floats;
// - hbb: H_bb row-major 16 x 16;
// - active: 160 u32, per frame unknown i 1 (optimised) or 0 (held at 0), then the betas' flag at
//   ACTIVE_BETAS. Entries of inactive rows and columns are ignored (they must be finite).
// All matrices hold the undamped H; the solver adds the damping.

const FRAME_DIM: u32 = 159u;
const BETA_DIM: u32 = 16u;
const H_FLOATS: u32 = 25281u;
const FRAME_FLOATS: u32 = 27825u;
const OFF_FLOATS: u32 = 477u;
const ACTIVE_BETAS: u32 = 159u;

// H_tt[i][j] of local frame f of a chunk.
fn h_index(f: u32, i: u32, j: u32) -> u32 {
    return f * FRAME_FLOATS + i * FRAME_DIM + j;
}

// H_tb[i][a] of local frame f of a chunk.
fn hb_index(f: u32, i: u32, a: u32) -> u32 {
    return f * FRAME_FLOATS + H_FLOATS + i * BETA_DIM + a;
}

// Row r, column c of block b of H_{t,t+1}.
fn off_index(t: u32, b: u32, r: u32, c: u32) -> u32 {
    return t * OFF_FLOATS + b * 9u + r * 3u + c;
}
