// Triangulation, step 2 of 3: one thread per (frame, keypoint, view pair of the pair list)
// triangulates the pair and scores the point on every usable view (inlier mask and truncated
// squared cost).
// #include common.wgsl
// #include camera.wgsl
// #include tri/params.wgsl
// #include tri/solve.wgsl

@group(0) @binding(0) var<uniform> params: TriParams;
@group(0) @binding(1) var<storage, read> cams: array<Cam>;
@group(0) @binding(2) var<storage, read> obs: array<f32>;
// (frames, 67, pairs, HYP_STRIDE): inlier mask (2 words), bitcast cost, HYP_SOME or HYP_NONE.
@group(0) @binding(3) var<storage, read_write> hyps: array<u32>;
// The view pairs (triangulate::ransac_pairs), i | j << 16, i < j.
@group(0) @binding(4) var<storage, read> pair_list: array<u32>;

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
    let o = HYP_STRIDE * id;
    hyps[o] = 0u;
    hyps[o + 1u] = 0u;
    hyps[o + 2u] = 0u;
    hyps[o + 3u] = HYP_NONE;
    if (!ransac_applies(k)) {
        return;
    }
    let i = pair_list[h] & 0xffffu;
    let j = pair_list[h] >> 16u;
    if (!obs_ok(t, k, i) || !obs_ok(t, k, j)) {
        return;
    }
    let pair = m_bit(i) | m_bit(j);
    let s = dlt(t, k, pair);
    if (!s.ok || !well_posed(t, k, s.x, pair)) {
        return;
    }
    let sc = score(t, k, s.x);
    hyps[o] = sc.mask.x;
    hyps[o + 1u] = sc.mask.y;
    hyps[o + 2u] = bitcast<u32>(sc.cost);
    hyps[o + 3u] = HYP_SOME;
}
