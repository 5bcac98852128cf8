// The candidate and the accepted state, one workgroup per frame:
// - `step` (frames of the takes being solved): x_t = X_t[:, 16] - X_t[:, ..16] db over the
//   active unknowns (in the solve's scaled unknowns, then unscaled), the candidate = state moved
//   by x (translations add, rotations compose on the right, R <- R exp([x]x); twin of
//   fit::FitState::apply), and the frame's share -g.x + x.damping.x of the model decrease
//   (fit::system::System::model_decrease); binds xs = state, ys = candidate;
// - `copy` (frames of the takes whose candidate was accepted): state = candidate, the betas with
//   the take's first frame; binds xs = candidate, ys = state.
// #include rotation.wgsl
// #include fit/frame.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read> lm: array<LmState>;
@group(0) @binding(4) var<storage, read> lists: array<u32>;
@group(0) @binding(5) var<storage, read> z: array<f32>;
@group(0) @binding(6) var<storage, read> takesum: array<f32>;
@group(0) @binding(7) var<storage, read> xs: array<f32>;
@group(0) @binding(8) var<storage, read_write> ys: array<f32>;
@group(0) @binding(9) var<storage, read> scale: array<f32>;
@group(0) @binding(10) var<storage, read> grad: array<f32>;
@group(0) @binding(11) var<storage, read_write> partial: array<f32>;

const WG_T: u32 = 64u;

var<workgroup> wg_pred: array<f32, WG_T>;

@compute @workgroup_size(WG_T)
fn step(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let slot = uniform_frame_slot(LIST_SOLVE, wg, nwg, lid);
    if (slot.w == 0u) {
        return;
    }
    let k = slot.x;
    let f = slot.z;
    let st = stage_of(k);
    let lambda = lm[k].lambda;
    let b = lid;
    var pred = 0.0;
    if (b < BLOCKS) {
        var x = vec3<f32>(0.0);
        if (b < st.blocks) {
            for (var r = 0u; r < 3u; r++) {
                let i = f * FRAME_DIM + 3u * b + r;
                let o = f * RHS_FLOATS + (3u * b + r) * RHS_COLS;
                var v = z[o + BETA_DIM];
                if (st.betas != 0u) {
                    for (var l = 0u; l < BETA_DIM; l++) {
                        v -= z[o + l] * takesum[k * TAKESUM_STRIDE + TS_DB + l];
                    }
                }
                let s = scale[i];
                x[r] = v / s;
                pred += -grad[i] * x[r] + damping_of(s, lambda) * x[r] * x[r];
            }
        }
        let o = f * FRAME_DIM + 3u * b;
        let w = vec3<f32>(xs[o], xs[o + 1u], xs[o + 2u]);
        var nw = w + x;
        if (b > 0u) {
            nw = log_so3(rodrigues(w) * rodrigues(x));
        }
        ys[o] = nw.x;
        ys[o + 1u] = nw.y;
        ys[o + 2u] = nw.z;
    }
    wg_pred[lid] = pred;
    workgroupBarrier();
    if (lid == 0u) {
        var total = 0.0;
        for (var q = 0u; q < WG_T; q++) {
            total += wg_pred[q];
        }
        partial[f * PARTIAL_STRIDE + PARTIAL_PRED] = total;
    }
}

@compute @workgroup_size(WG_T)
fn copy(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let slot = uniform_frame_slot(LIST_COPY, wg, nwg, lid);
    if (slot.w == 0u) {
        return;
    }
    let f = slot.z;
    for (var i = lid; i < FRAME_DIM; i += WG_T) {
        ys[f * FRAME_DIM + i] = xs[f * FRAME_DIM + i];
    }
    if (slot.y == 0u && lid < BETA_DIM) {
        let o = betas_base(slot.x) + lid;
        ys[o] = xs[o];
    }
}
