// The fit's cost at the current or candidate state, one workgroup per frame: the data terms of the
// 68 fit points, the priors and the smoothness to the next frame (twin of fit::system::cost).
// Writes each frame's cost to partial[t * PARTIAL_STRIDE + 272].
// #include common.wgsl
// #include rotation.wgsl
// #include camera.wgsl
// #include smplh.wgsl
// #include fit/params.wgsl
// #include fit/layout.wgsl
// #include fit/kinematics.wgsl
// #include fit/terms.wgsl
// #include fit/prior.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> state: array<f32>;
@group(0) @binding(2) var<storage, read> model_f: array<f32>;
@group(0) @binding(3) var<storage, read> model_u: array<u32>;
@group(0) @binding(4) var<storage, read> data: array<f32>;
@group(0) @binding(5) var<storage, read> cams: array<Cam>;
@group(0) @binding(6) var<storage, read_write> scratch: array<f32>;
@group(0) @binding(7) var<storage, read_write> partial: array<f32>;


@compute @workgroup_size(128)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let lt = group_index(wg, nwg);
    let live = lt < params.chunk_frames;
    let t = params.chunk_start + min(lt, max(params.chunk_frames, 1u) - 1u);
    kinematics(t, lt, lid, false);
    var cost = 0.0;
    for (var k = lid; k < NUM_POINTS; k += WG) {
        cost += point_info(t, lt, k, point_pos(k)).cost;
    }
    for (var b = lid; b < BLOCKS; b += WG) {
        cost += prior_block(b).cost + prior_grad(b).w;
        if (t + 1u < params.frames) {
            let s = smooth_pair(1u, b);
            cost += dot(s.r, s.r);
        }
    }
    let total = workgroup_sum(lid, cost);
    if (live && lid == 0u) {
        partial[t * PARTIAL_STRIDE + 272u] = total;
    }
}
