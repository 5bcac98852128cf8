// The candidate state: current state moved by the step, one thread per (frame, block):
// translations add, rotations compose on the right (R <- R exp([d]x)); the last thread moves the
// betas (twin of fit::FitState::apply).
// #include common.wgsl
// #include rotation.wgsl
// #include fit/params.wgsl
// #include fit/layout.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> state: array<f32>;
@group(0) @binding(2) var<storage, read> step: array<f32>;
@group(0) @binding(3) var<storage, read_write> next: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    let n = params.frames * BLOCKS;
    if (id == n) {
        for (var l = 0u; l < BETA_DIM; l++) {
            let o = params.frames * FRAME_DIM + l;
            next[o] = state[o] + step[o];
        }
        return;
    }
    if (id > n) {
        return;
    }
    let t = id / BLOCKS;
    let b = id % BLOCKS;
    let o = t * FRAME_DIM + 3u * b;
    let w = vec3<f32>(state[o], state[o + 1u], state[o + 2u]);
    let d = vec3<f32>(step[o], step[o + 1u], step[o + 2u]);
    var nw: vec3<f32>;
    if (b == 0u) {
        nw = w + d;
    } else {
        nw = log_so3(rodrigues(w) * rodrigues(d));
    }
    next[o] = nw.x;
    next[o + 1u] = nw.y;
    next[o + 2u] = nw.z;
}
