// PCG vector updates, one thread per entry of y (n entries), the coefficient from the scalars:
// UPDATE_ADD y += alpha x, UPDATE_SUB y -= alpha x, UPDATE_XPBY y = x + beta y.
// #include common.wgsl
// #include fit/pcg.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
@group(0) @binding(1) var<storage, read> scalars: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read_write> y: array<f32>;

const UPDATE_ADD: u32 = 0u;
const UPDATE_SUB: u32 = 1u;
const UPDATE_XPBY: u32 = 2u;

@compute @workgroup_size(REDUCE)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let i = group_index(wg, nwg) * REDUCE + li;
    if (i >= params.n) {
        return;
    }
    switch params.mode {
        case UPDATE_ADD: {
            y[i] += scalars[S_ALPHA] * x[i];
        }
        case UPDATE_SUB: {
            y[i] -= scalars[S_ALPHA] * x[i];
        }
        default: {
            y[i] = x[i] + scalars[S_BETA] * y[i];
        }
    }
}
