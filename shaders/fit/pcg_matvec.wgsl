// PCG matrix-vector product q = A p with the damped active system. Entry `frames`: one workgroup
// per frame of the chunk; thread i < 159 forms row i (damped frame block, the neighbours'
// block-diagonal coupling and the border), threads 159..175 form the frame's border share
// partial[t][a] = sum_i H_tb[i][a] p_t[i]. Entry `betas` (one workgroup, after every chunk): the
// betas' rows, summing the shares over frames.
// #include common.wgsl
// #include fit/system.wgsl
// #include fit/pcg.wgsl
// #include fit/pcg_blocks.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
// The chunk's frame blocks (`frames`) or H_bb (`betas`).
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> act: array<u32>;
@group(0) @binding(3) var<storage, read> p: array<f32>;
@group(0) @binding(4) var<storage, read_write> q: array<f32>;
// T x 16 border shares.
@group(0) @binding(5) var<storage, read_write> partial: array<f32>;
@group(0) @binding(6) var<storage, read> off: array<f32>;

// This frame's p (159), then the betas' (16), zero where inactive.
var<workgroup> xs: array<f32, ROWS>;

// p[k], or 0 where unknown `unknown` of the frame layout is inactive.
fn masked(k: u32, unknown: u32) -> f32 {
    return select(0.0, p[k], act[unknown] != 0u);
}

// The unknowns of row i's block in frame u (masked; zero outside the take).
fn neighbour(u: u32, i: u32) -> vec3<f32> {
    var v = vec3<f32>(0.0);
    if (u < params.frames) {
        let b = i - i % 3u;
        for (var c = 0u; c < 3u; c++) {
            v[c] = masked(u * FRAME_DIM + b + c, b + c);
        }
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
    if (li < FRAME_DIM) {
        xs[li] = masked(t * FRAME_DIM + li, li);
    } else if (li < FRAME_DIM + BETA_DIM) {
        xs[li] = masked(nb + li - FRAME_DIM, ACTIVE_BETAS);
    }
    workgroupBarrier();
    if (li < FRAME_DIM) {
        let i = li;
        var s = 0.0;
        if (act[i] != 0u) {
            let row = h_index(f, i, 0u);
            for (var j = 0u; j < FRAME_DIM; j++) {
                s += src[row + j] * xs[j];
            }
            s += (params.lambda * src[row + i] + params.eps) * xs[i];
            s += coupling(t, i / 3u, i % 3u, neighbour(t - 1u, i), neighbour(t + 1u, i));
            let hb = hb_index(f, i, 0u);
            for (var a = 0u; a < BETA_DIM; a++) {
                s += src[hb + a] * xs[FRAME_DIM + a];
            }
        }
        q[t * FRAME_DIM + i] = s;
    } else if (li < FRAME_DIM + BETA_DIM) {
        let a = li - FRAME_DIM;
        var s = 0.0;
        for (var i = 0u; i < FRAME_DIM; i++) {
            s += src[hb_index(f, i, a)] * xs[i];
        }
        partial[t * BETA_DIM + a] = s;
    }
}

// Thread (a, lane) = (li / 16, li % 16) sums frames lane, lane + 16, ... of partial[.][a].
@compute @workgroup_size(REDUCE)
fn betas(@builtin(local_invocation_index) li: u32) {
    let a = li / BETA_DIM;
    let lane = li % BETA_DIM;
    var s = 0.0;
    for (var t = lane; t < params.frames; t += BETA_DIM) {
        s += partial[t * BETA_DIM + a];
    }
    red[li] = vec2<f32>(s, 0.0);
    tree_sum(li, BETA_DIM);
    if (lane == 0u) {
        let nb = params.frames * FRAME_DIM;
        var y = 0.0;
        if (act[ACTIVE_BETAS] != 0u) {
            y = red[li].x;
            for (var c = 0u; c < BETA_DIM; c++) {
                y += src[a * BETA_DIM + c] * p[nb + c];
            }
            y += (params.lambda * src[a * BETA_DIM + a] + params.eps) * p[nb + a];
        }
        q[nb + a] = y;
    }
}
