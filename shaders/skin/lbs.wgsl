// Linear blend skinning, one thread per (frame, vertex): the blended rest vertex
// (template + blend shapes) moved by the weighted sum of the joints' skinning transforms, plus the
// frame's translation.
// #include common.wgsl
// #include gen/smplh.wgsl
// #include skin/params.wgsl
// #include skin/skinning.wgsl

@group(0) @binding(0) var<uniform> params: SkinParams;
@group(0) @binding(1) var<storage, read> blended: array<f32>;
@group(0) @binding(2) var<storage, read> template_v: array<f32>;
// Skinning weights, CSR: row offsets (vertices + 1), then (joint, bitcast weight) pairs.
@group(0) @binding(3) var<storage, read> weight_ptr: array<u32>;
@group(0) @binding(4) var<storage, read> weight_data: array<u32>;
@group(0) @binding(5) var<storage, read> transforms: array<f32>;
@group(0) @binding(6) var<storage, read> frame_in: array<f32>;
@group(0) @binding(7) var<storage, read_write> vertices: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    let nv = params.vertices;
    if (id >= params.frames * nv) {
        return;
    }
    let t = id / nv;
    let v = id % nv;
    let bo = t * params.cols + 3u * v;
    let p = vec4<f32>(
        template_v[3u * v] + blended[bo],
        template_v[3u * v + 1u] + blended[bo + 1u],
        template_v[3u * v + 2u] + blended[bo + 2u],
        1.0,
    );
    let fin = t * FRAME_STRIDE + 156u;
    let o = id * 3u;
    let x = skin_point(t, v, p);
    vertices[o] = x.x + frame_in[fin];
    vertices[o + 1u] = x.y + frame_in[fin + 1u];
    vertices[o + 2u] = x.z + frame_in[fin + 2u];
}
