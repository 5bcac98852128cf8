// PCG preconditioner z = M^-1 r with the explicit inverses of pcg_setup.wgsl (layout in
// pcg_blocks.wgsl): z_b = S^-1 (r_b - sum_t W_t^T r_t), then z_F = M_F^-1 (r_F - B z_b) by the
// frames' sweep (one pass of D_t^-1 over every frame, or red-black: even frames alone, odd
// frames coupled to them, even frames coupled to the odd ones). Entries:
// - `border` (one workgroup per frame of the chunk; only when the border is kept):
//   partial[t][a] = (W_t^T r_t)[a];
// - `betas` (one workgroup, after every chunk): z_b (the shares only when params.border);
// - `frames` (one workgroup per frame the pass takes, one thread per row): one sweep pass,
//   z_t = D_t^-1 (r_t - B_t z_b - coupling to the neighbours' z when SWEEP_COUPLED), B_t dropped
//   unless params.border.
// Inactive entries of z are 0.
// #include common.wgsl
// #include fit/system.wgsl
// #include fit/pcg.wgsl
// #include fit/pcg_blocks.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
// The chunk's inverses (`border`, `frames`) or S^-1 (`betas`).
@group(0) @binding(1) var<storage, read> inv: array<f32>;
@group(0) @binding(2) var<storage, read> act: array<u32>;
@group(0) @binding(3) var<storage, read> r: array<f32>;
@group(0) @binding(4) var<storage, read_write> z: array<f32>;
// T x 16 border shares.
@group(0) @binding(5) var<storage, read_write> partial: array<f32>;
// The chunk's frame blocks (for B_t).
@group(0) @binding(6) var<storage, read> blocks: array<f32>;
@group(0) @binding(7) var<storage, read> off: array<f32>;

// `frames`: the right-hand side of the pass (159), then z_b (16); `betas`: r_b - sum_t W_t^T r_t.
var<workgroup> xs: array<f32, ROWS>;

// Thread (a, lane) = (li / 16, li % 16) sums rows lane, lane + 16, ... of column a.
@compute @workgroup_size(REDUCE)
fn border(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = chunk_frame(wg, nwg);
    if (f >= params.chunk) {
        return;
    }
    let t = params.frame0 + f;
    let a = li / BETA_DIM;
    let lane = li % BETA_DIM;
    var s = 0.0;
    for (var i = lane; i < FRAME_DIM; i += BETA_DIM) {
        s += inv[w_index(f, i, a)] * r[t * FRAME_DIM + i];
    }
    red[li] = vec2<f32>(s, 0.0);
    tree_sum(li, BETA_DIM);
    if (lane == 0u) {
        partial[t * BETA_DIM + a] = red[li].x;
    }
}

// Thread (a, lane) sums frames lane, lane + 16, ... of partial[.][a]; then thread a < 16 forms
// z_b[a] = (S^-1 u)[a].
@compute @workgroup_size(REDUCE)
fn betas(@builtin(local_invocation_index) li: u32) {
    let a = li / BETA_DIM;
    let lane = li % BETA_DIM;
    var s = 0.0;
    if (params.border != 0u) {
        for (var t = lane; t < params.frames; t += BETA_DIM) {
            s += partial[t * BETA_DIM + a];
        }
    }
    red[li] = vec2<f32>(s, 0.0);
    tree_sum(li, BETA_DIM);
    let nb = params.frames * FRAME_DIM;
    if (lane == 0u) {
        xs[a] = r[nb + a] - red[li].x;
    }
    workgroupBarrier();
    if (li < BETA_DIM) {
        var v = 0.0;
        for (var c = 0u; c < BETA_DIM; c++) {
            v += inv[li * BETA_DIM + c] * xs[c];
        }
        z[nb + li] = select(0.0, v, act[ACTIVE_BETAS] != 0u);
    }
}

// z at row i's block in frame u (zero outside the take).
fn neighbour(u: u32, i: u32) -> vec3<f32> {
    var v = vec3<f32>(0.0);
    if (u < params.frames) {
        let b = u * FRAME_DIM + i - i % 3u;
        v = vec3<f32>(z[b], z[b + 1u], z[b + 2u]);
    }
    return v;
}

@compute @workgroup_size(ROWS)
fn frames(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = chunk_frame(wg, nwg);
    if (f >= params.chunk) {
        return;
    }
    let t = params.frame0 + f;
    let nb = params.frames * FRAME_DIM;
    if (li >= FRAME_DIM && li < FRAME_DIM + BETA_DIM) {
        let keep = params.border != 0u && act[ACTIVE_BETAS] != 0u;
        xs[li] = select(0.0, z[nb + li - FRAME_DIM], keep);
    }
    workgroupBarrier();
    // Row i of the right-hand side (a coupled pass reads only the other parity's frames of z).
    if (li < FRAME_DIM) {
        let i = li;
        var y = 0.0;
        if (act[i] != 0u) {
            y = r[t * FRAME_DIM + i];
            for (var a = 0u; a < BETA_DIM; a++) {
                y -= blocks[hb_index(f, i, a)] * xs[FRAME_DIM + a];
            }
            if (params.mode == SWEEP_COUPLED) {
                y -= coupling(t, i / 3u, i % 3u, neighbour(t - 1u, i), neighbour(t + 1u, i));
            }
        }
        xs[i] = y;
    }
    workgroupBarrier();
    // Thread i: z_t[i] = sum_j D^-1[j][i] xs[j] (D^-1 symmetric: threads read along rows).
    if (li < FRAME_DIM) {
        var v = 0.0;
        for (var j = 0u; j < FRAME_DIM; j++) {
            v += inv[inv_index(f, j, li)] * xs[j];
        }
        z[t * FRAME_DIM + li] = select(0.0, v, act[li] != 0u);
    }
}
