// Sums the per-frame partials over the take, one workgroup per entry: H_bb (256) into `hbb`, g_b
// (16) into the tail of `grad`, the cost into `total[0]`; adds the shape prior (its cost always,
// its Hessian and gradient when the betas are free).
// #include fit/params.wgsl
// #include fit/layout.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> state: array<f32>;
@group(0) @binding(2) var<storage, read> partial: array<f32>;
@group(0) @binding(3) var<storage, read_write> hbb: array<f32>;
@group(0) @binding(4) var<storage, read_write> grad: array<f32>;
@group(0) @binding(5) var<storage, read_write> total: array<f32>;

var<workgroup> acc: array<f32, 256>;

fn beta(l: u32) -> f32 {
    return state[params.frames * FRAME_DIM + l];
}

// Entries 0..256: H_bb, 256..272: g_b, 272: the cost; with `cost_only` one workgroup sums the cost.
@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let e = select(wg.x, 272u, params.cost_only != 0u);
    var s = 0.0;
    for (var t = lid; t < params.frames; t += 256u) {
        s += partial[t * PARTIAL_STRIDE + e];
    }
    acc[lid] = s;
    workgroupBarrier();
    for (var w = 128u; w > 0u; w >>= 1u) {
        if (lid < w) {
            acc[lid] += acc[lid + w];
        }
        workgroupBarrier();
    }
    if (lid != 0u) {
        return;
    }
    let inv = 1.0 / (params.sigma_betas * params.sigma_betas);
    let free = params.active_betas != 0u;
    if (e < 256u) {
        var v = acc[0];
        if (free && e / 16u == e % 16u) {
            v += inv;
        }
        hbb[e] = v;
    } else if (e < 272u) {
        var v = acc[0];
        if (free) {
            v += beta(e - 256u) * inv;
        }
        grad[params.frames * FRAME_DIM + e - 256u] = v;
    } else {
        var prior = 0.0;
        for (var l = 0u; l < BETA_DIM; l++) {
            prior += beta(l) * beta(l) * inv;
        }
        total[0] = acc[0] + prior;
    }
}
