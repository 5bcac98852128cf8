// PCG preconditioner z = M^-1 r with the explicit inverses of pcg_setup.wgsl (layout in
// pcg_inverse.wgsl): z_b = S^-1 (r_b - sum_t W_t^T r_t), then z_t = D_t^-1 r_t - W_t z_b. Entries:
// - `border` (one workgroup per frame of the chunk): partial[t][a] = (W_t^T r_t)[a];
// - `betas` (one workgroup, after every chunk): z_b from the shares (they are left out unless
//   params.border, when W = 0 and the border entry is not run);
// - `frames` (one workgroup per frame of the chunk, one thread per row): z_t.
// Inactive entries of z are 0.
// #include common.wgsl
// #include fit/system.wgsl
// #include fit/pcg.wgsl
// #include fit/pcg_inverse.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
// The chunk's inverses (`border`, `frames`) or S^-1 (`betas`).
@group(0) @binding(1) var<storage, read> inv: array<f32>;
@group(0) @binding(2) var<storage, read> act: array<u32>;
@group(0) @binding(3) var<storage, read> r: array<f32>;
@group(0) @binding(4) var<storage, read_write> z: array<f32>;
// T x 16 border shares.
@group(0) @binding(5) var<storage, read_write> partial: array<f32>;

// r_t (159, zero where inactive), then z_b (16); or u = r_b - sum_t W_t^T r_t (`betas`).
var<workgroup> xs: array<f32, ROWS>;

// Thread (a, lane) = (li / 16, li % 16) sums rows lane, lane + 16, ... of column a.
@compute @workgroup_size(REDUCE)
fn border(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = group_index(wg, nwg);
    if (f >= params.count) {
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

// Thread i: z_t[i] = sum_j D^-1[j][i] r_t[j] - sum_a W_t[i][a] z_b[a] (D^-1 symmetric: threads
// read along rows).
@compute @workgroup_size(ROWS)
fn frames(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = group_index(wg, nwg);
    if (f >= params.count) {
        return;
    }
    let t = params.frame0 + f;
    let nb = params.frames * FRAME_DIM;
    if (li < FRAME_DIM) {
        xs[li] = select(0.0, r[t * FRAME_DIM + li], act[li] != 0u);
    } else if (li < FRAME_DIM + BETA_DIM) {
        xs[li] = z[nb + li - FRAME_DIM];
    }
    workgroupBarrier();
    if (li < FRAME_DIM) {
        var v = 0.0;
        for (var j = 0u; j < FRAME_DIM; j++) {
            v += inv[inv_index(f, j, li)] * xs[j];
        }
        for (var a = 0u; a < BETA_DIM; a++) {
            v -= inv[w_index(f, li, a)] * xs[FRAME_DIM + a];
        }
        z[t * FRAME_DIM + li] = select(0.0, v, act[li] != 0u);
    }
}
