// PCG setup: per frame (entry `frames`, one workgroup per frame of the chunk, one thread per row)
// and for the betas (entry `betas`, one workgroup), the Cholesky factor L of the damped active
// block into `fac` (row-major, lower triangle; inactive rows and columns the identity), and the
// initial residual r = -g over the active unknowns. A pivot that is not positive sets
// STATUS_NOT_PD (the factor continues with pivot 1).
// #include common.wgsl
// #include fit/system.wgsl
// #include fit/pcg.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
// The chunk's frame blocks (`frames`) or H_bb (`betas`).
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> act: array<u32>;
@group(0) @binding(3) var<storage, read> grad: array<f32>;
// The chunk's factors (FRAME_DIM^2 floats per frame) or the betas' factor (BETA_DIM^2).
@group(0) @binding(4) var<storage, read_write> fac: array<f32>;
@group(0) @binding(5) var<storage, read_write> r: array<f32>;
@group(0) @binding(6) var<storage, read_write> scalars: array<f32>;

var<workgroup> pivot: f32;
var<workgroup> column: array<f32, ROWS>;

// Factors the n x n block src[src_base + i n + j] into fac[fac_base + i n + j]; thread i owns row
// i. Unknown i is active when act[act0 + i * act_step] != 0; its vector entry is vec_base + i.
fn factor(i: u32, n: u32, src_base: u32, fac_base: u32, act0: u32, act_step: u32, vec_base: u32) {
    let own = i < n;
    let ai = own && act[act0 + i * act_step] != 0u;
    if (own) {
        let row = fac_base + i * n;
        for (var j = 0u; j < n; j++) {
            var a = 0.0;
            if (j < i && ai && act[act0 + j * act_step] != 0u) {
                a = src[src_base + i * n + j];
            } else if (j == i) {
                a = select(1.0, src[src_base + i * n + i] * (1.0 + params.lambda) + params.eps, ai);
            }
            fac[row + j] = a;
        }
        r[vec_base + i] = select(0.0, -grad[vec_base + i], ai);
    }
    // Right-looking: at step k thread k takes the pivot, rows below scale column k and update
    // their own rows with it.
    for (var k = 0u; k < n; k++) {
        if (i == k) {
            var d = fac[fac_base + k * n + k];
            if (!(d > 0.0 && d < 3.0e38)) {
                scalars[S_STATUS] = STATUS_NOT_PD;
                d = 1.0;
            }
            d = sqrt(d);
            fac[fac_base + k * n + k] = d;
            pivot = d;
        }
        workgroupBarrier();
        var c = 0.0;
        if (own && i > k) {
            c = fac[fac_base + i * n + k] / pivot;
            fac[fac_base + i * n + k] = c;
            column[i] = c;
        }
        workgroupBarrier();
        if (own && i > k) {
            let row = fac_base + i * n;
            for (var j = k + 1u; j <= i; j++) {
                fac[row + j] -= c * column[j];
            }
        }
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
    factor(li, FRAME_DIM, f * FRAME_FLOATS, f * FRAME_DIM * FRAME_DIM, 0u, 1u, t * FRAME_DIM);
}

@compute @workgroup_size(ROWS)
fn betas(@builtin(local_invocation_index) li: u32) {
    factor(li, BETA_DIM, 0u, 0u, ACTIVE_BETAS, 0u, params.frames * FRAME_DIM);
}
