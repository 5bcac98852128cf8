// The 21 vertex keypoints without the full mesh, one thread per (frame, keypoint): blend shapes of
// just that vertex (3 dot products of length NUM_BLEND), then skinning as in lbs.wgsl.
// #include common.wgsl
// #include gen/smplh.wgsl
// #include skin/params.wgsl
// #include skin/skinning.wgsl

@group(0) @binding(0) var<uniform> params: SkinParams;
@group(0) @binding(1) var<storage, read> blend_coeffs: array<f32>;
@group(0) @binding(2) var<storage, read> dirs: array<f32>;
@group(0) @binding(3) var<storage, read> template_v: array<f32>;
@group(0) @binding(4) var<storage, read> weight_ptr: array<u32>;
@group(0) @binding(5) var<storage, read> weight_data: array<u32>;
@group(0) @binding(6) var<storage, read> transforms: array<f32>;
@group(0) @binding(7) var<storage, read> frame_in: array<f32>;
@group(0) @binding(8) var<storage, read_write> joints: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    if (id >= params.frames * NUM_VERTEX_KEYPOINTS) {
        return;
    }
    let t = id / NUM_VERTEX_KEYPOINTS;
    let k = id % NUM_VERTEX_KEYPOINTS;
    let v = VERTEX_KEYPOINT_IDS[k];
    var p = vec4<f32>(template_v[3u * v], template_v[3u * v + 1u], template_v[3u * v + 2u], 1.0);
    let bc = t * NUM_BLEND;
    for (var c = 0u; c < params.k; c++) {
        let f = blend_coeffs[bc + c];
        let row = c * params.cols + 3u * v;
        p += f * vec4<f32>(dirs[row], dirs[row + 1u], dirs[row + 2u], 0.0);
    }
    let fin = t * FRAME_STRIDE + 156u;
    let o = (t * NUM_MODEL_JOINTS + NUM_JOINTS + k) * 3u;
    let x = skin_point(t, v, p);
    joints[o] = x.x + frame_in[fin];
    joints[o + 1u] = x.y + frame_in[fin + 1u];
    joints[o + 2u] = x.z + frame_in[fin + 2u];
}
