// Layout of the PCG preconditioner's explicit inverses (written by pcg_setup.wgsl, applied by
// pcg_precond.wgsl). Per chunk, like the frame blocks and in their layout: local frame f from
// f * FRAME_FLOATS holds D_t^-1 (the damped active frame block's inverse, symmetric, inactive rows
// and columns the identity) row-major 159 x 159, then W_t = D_t^-1 B_t row-major 159 x 16. S^-1,
// the inverse of the betas' Schur complement, is one row-major 16 x 16 buffer.
// #include fit/system.wgsl

// D_t^-1[i][j] of local frame f.
fn inv_index(f: u32, i: u32, j: u32) -> u32 {
    return h_index(f, i, j);
}

// W_t[i][a] of local frame f.
fn w_index(f: u32, i: u32, a: u32) -> u32 {
    return hb_index(f, i, a);
}
