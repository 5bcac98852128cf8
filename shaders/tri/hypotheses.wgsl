// Triangulation, step 2 of 3: one thread per (frame, keypoint, view pair) triangulates the pair
// and scores the point on every usable view (inlier mask and truncated squared cost).
// #include common.wgsl
// #include camera.wgsl
// #include tri/params.wgsl
// #include tri/solve.wgsl

@group(0) @binding(0) var<uniform> params: TriParams;
@group(0) @binding(1) var<storage, read> cams: array<Cam>;
@group(0) @binding(2) var<storage, read> obs: array<f32>;
// (frames, 67, pairs, 2): inlier mask, bitcast cost.
@group(0) @binding(3) var<storage, read_write> hyps: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    if (id >= params.frames * NUM_KP * params.pairs) {
        return;
    }
    let h = id % params.pairs;
    let tk = id / params.pairs;
    let k = tk % NUM_KP;
    let t = tk / NUM_KP;
    hyps[2u * id] = NO_HYPOTHESIS;
    hyps[2u * id + 1u] = 0u;
    if (!ransac_applies(k)) {
        return;
    }
    // Pair h in (i, j) order, i < j.
    var rest = h;
    var i = 0u;
    loop {
        let count = params.views - 1u - i;
        if (rest < count) {
            break;
        }
        rest -= count;
        i++;
    }
    let j = i + 1u + rest;
    if (!obs_ok(t, k, i) || !obs_ok(t, k, j)) {
        return;
    }
    let pair = (1u << i) | (1u << j);
    let s = dlt(t, k, pair);
    if (!s.ok || !well_posed(t, k, s.x, pair)) {
        return;
    }
    let sc = score(t, k, s.x);
    hyps[2u * id] = sc.mask;
    hyps[2u * id + 1u] = bitcast<u32>(sc.cost);
}
