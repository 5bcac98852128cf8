// Test kernel of fit/dense.wgsl (tests/fit_gpu.rs): workgroup m factors (mode sizes[2 m + 1] = 1),
// inverts (2) or both (3) the packed symmetric matrix m of `inv` (PACKED_DIM floats each) of size
// sizes[2 m] (`work` the inverse's scratch, as large as `inv`), and writes whether it was positive
// definite to sizes[2 m + 1].
// #include common.wgsl
// #include gen/fit.wgsl
// #include fit/dense.wgsl

@group(0) @binding(0) var<storage, read_write> inv: array<f32>;
@group(0) @binding(1) var<storage, read_write> sizes: array<u32>;
@group(0) @binding(2) var<storage, read_write> work: array<f32>;

var<workgroup> wg_n: u32;
var<workgroup> wg_mode: u32;

@compute @workgroup_size(WG_D)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    if (lid == 0u) {
        wg_n = sizes[2u * wg.x];
    }
    let n = workgroupUniformLoad(&wg_n);
    if (lid == 0u) {
        wg_mode = sizes[2u * wg.x + 1u];
    }
    let mode = workgroupUniformLoad(&wg_mode);
    let base = wg.x * PACKED_DIM;
    var ok = true;
    if (mode != 2u) {
        ok = cholesky(lid, n, base);
    }
    if (mode != 1u) {
        invert(lid, n, base, base);
    }
    if (lid == 0u) {
        sizes[2u * wg.x + 1u] = select(0u, 1u, ok);
    }
}
