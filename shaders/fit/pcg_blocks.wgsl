// Shared by the PCG frame-block kernels (pcg_matvec, pcg_setup, pcg_precond): which frame a
// workgroup takes, the smoothness coupling, and the layout of the preconditioner's explicit
// inverses. Uses the including kernel's `params` and `off` bindings.
//
// Inverses (written by pcg_setup.wgsl, applied by pcg_precond.wgsl): per chunk, like the frame
// blocks and in their layout, local frame f from f * FRAME_FLOATS holds D_t^-1 (the inverse of the
// damped active frame block, symmetric, inactive rows and columns the identity) row-major
// 159 x 159, then W_t = (M_F^-1 B)_t row-major 159 x 16 (B the active border, M_F the
// preconditioner's frames part). S^-1, the inverse of the betas' Schur complement, is one
// row-major 16 x 16 buffer.
// #include common.wgsl
// #include fit/system.wgsl

// params.mode of the sweep entries: frames on their own, or coupled to their neighbours' values.
const SWEEP_ALONE: u32 = 0u;
const SWEEP_COUPLED: u32 = 1u;

// The local frame (within the chunk) of this workgroup, params.first + g * params.step, or
// params.chunk (none) past params.count.
fn chunk_frame(wg: vec3<u32>, nwg: vec3<u32>) -> u32 {
    let g = group_index(wg, nwg);
    return select(params.chunk, params.first + g * params.step, g < params.count);
}

// Row e of block b of frame t's smoothness coupling to its neighbours: H_{t,t+1} next +
// H_{t-1,t}^T prev, prev and next the block's unknowns in frames t - 1 and t + 1 (terms for a
// missing neighbour are left out).
fn coupling(t: u32, b: u32, e: u32, prev: vec3<f32>, next: vec3<f32>) -> f32 {
    var s = 0.0;
    if (t + 1u < params.frames) {
        for (var c = 0u; c < 3u; c++) {
            s += off[off_index(t, b, e, c)] * next[c];
        }
    }
    if (t > 0u) {
        for (var c = 0u; c < 3u; c++) {
            s += off[off_index(t - 1u, b, c, e)] * prev[c];
        }
    }
    return s;
}

// D_t^-1[i][j] of local frame f.
fn inv_index(f: u32, i: u32, j: u32) -> u32 {
    return h_index(f, i, j);
}

// W_t[i][a] of local frame f.
fn w_index(f: u32, i: u32, a: u32) -> u32 {
    return hb_index(f, i, a);
}
