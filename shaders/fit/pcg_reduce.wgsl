// PCG dot products, first pass: workgroup g of `groups` (one dimension, at most REDUCE) sums
// (u.v, u.w) over a grid-stride range of the n entries into dots[2g], dots[2g + 1]
// (pcg_scalars.wgsl finishes the sum).
// #include fit/pcg.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
@group(0) @binding(1) var<storage, read> u: array<f32>;
@group(0) @binding(2) var<storage, read> v: array<f32>;
@group(0) @binding(3) var<storage, read> w: array<f32>;
@group(0) @binding(4) var<storage, read_write> dots: array<f32>;

@compute @workgroup_size(REDUCE)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    var s = vec2<f32>(0.0);
    for (var i = wg.x * REDUCE + li; i < params.n; i += nwg.x * REDUCE) {
        s += u[i] * vec2<f32>(v[i], w[i]);
    }
    red[li] = s;
    tree_sum(li, REDUCE);
    if (li == 0u) {
        dots[2u * wg.x] = red[0].x;
        dots[2u * wg.x + 1u] = red[0].y;
    }
}
