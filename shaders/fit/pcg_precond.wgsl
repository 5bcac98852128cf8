// PCG preconditioner z = M^-1 r = L^-T L^-1 r with the factors of pcg_setup.wgsl: per frame (entry
// `frames`, one workgroup per frame of the chunk, one thread per row) and for the betas (entry
// `betas`, one workgroup). Inactive entries of z are 0.
// #include common.wgsl
// #include fit/system.wgsl
// #include fit/pcg.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
@group(0) @binding(1) var<storage, read> fac: array<f32>;
@group(0) @binding(2) var<storage, read> act: array<u32>;
@group(0) @binding(3) var<storage, read> r: array<f32>;
@group(0) @binding(4) var<storage, read_write> z: array<f32>;

var<workgroup> fwd: array<f32, ROWS>;
var<workgroup> bwd: array<f32, ROWS>;

// Two triangular solves with the n x n factor at fac[fac_base..]; thread i owns entry i (see
// factor() in pcg_setup.wgsl for act0, act_step and vec_base).
fn precond(i: u32, n: u32, fac_base: u32, act0: u32, act_step: u32, vec_base: u32) {
    let own = i < n;
    let ai = own && act[act0 + i * act_step] != 0u;
    var v = 0.0;
    if (ai) {
        v = r[vec_base + i];
    }
    // L y = r, by columns: y_j is final at step j, then rows below subtract it.
    for (var j = 0u; j < n; j++) {
        if (i == j) {
            v = v / fac[fac_base + j * n + j];
            fwd[j] = v;
        }
        workgroupBarrier();
        if (own && i > j) {
            v -= fac[fac_base + i * n + j] * fwd[j];
        }
    }
    // L^T z = y, from the last row up.
    for (var m = 0u; m < n; m++) {
        let j = n - 1u - m;
        if (i == j) {
            v = v / fac[fac_base + j * n + j];
            bwd[j] = v;
        }
        workgroupBarrier();
        if (i < j) {
            v -= fac[fac_base + j * n + i] * bwd[j];
        }
    }
    if (own) {
        z[vec_base + i] = select(0.0, v, ai);
    }
}

@compute @workgroup_size(ROWS)
fn frames(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = group_index(wg, nwg);
    if (f >= params.count) {
        return;
    }
    let t = params.frame0 + f;
    precond(li, FRAME_DIM, f * FRAME_DIM * FRAME_DIM, 0u, 1u, t * FRAME_DIM);
}

@compute @workgroup_size(ROWS)
fn betas(@builtin(local_invocation_index) li: u32) {
    precond(li, BETA_DIM, 0u, ACTIVE_BETAS, 0u, params.frames * FRAME_DIM);
}
