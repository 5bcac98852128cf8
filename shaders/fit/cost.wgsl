// The candidate's cost, one workgroup per frame of the takes being solved (twin of
// fit::system::cost): the data terms of the 68 fit points under the stage's terms, the priors and
// the smoothness to the next frame. Writes each frame's share to its partial-sum slot.
// #include rotation.wgsl
// #include camera.wgsl
// #include fit/frame.wgsl
// #include fit/kinematics.wgsl
// #include fit/terms.wgsl
// #include fit/prior.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read> lm: array<LmState>;
@group(0) @binding(4) var<storage, read> lists: array<u32>;
@group(0) @binding(5) var<storage, read> model: array<f32>;
@group(0) @binding(6) var<storage, read> tables: array<u32>;
@group(0) @binding(7) var<storage, read> xs: array<f32>;
@group(0) @binding(8) var<storage, read> obs: array<f32>;
@group(0) @binding(9) var<storage, read> cams: array<Cam>;
@group(0) @binding(10) var<storage, read_write> jac: array<f32>;
@group(0) @binding(11) var<storage, read_write> partial: array<f32>;
@group(0) @binding(12) var<storage, read> noise: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let slot = uniform_frame_slot(LIST_SOLVE, wg, nwg, lid);
    if (slot.w == 0u) {
        return;
    }
    let k = slot.x;
    let t = slot.y;
    let f = slot.z;
    let st = uniform_stage(k, lid);
    let robust = stage_of(k).robust_mult;
    kinematics(k, t, f, lid, false);
    var cost = 0.0;
    for (var kp = lid; kp < NUM_POINTS; kp += WG) {
        cost += point_info(k, t, kp, point_pos(k, kp), st.w, robust).cost;
    }
    for (var b = lid; b < BLOCKS; b += WG) {
        cost += block_cost(k, t, b);
    }
    let sum = workgroup_sum(lid, cost);
    if (lid == 0u) {
        partial[f * PARTIAL_STRIDE + PARTIAL_COST] = sum;
    }
}
