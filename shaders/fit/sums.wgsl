// Per-take sums over the frames' partial shares, in a fixed order (blocks of 64 frames, then the
// blocks), so a take's result does not depend on the other takes of its batch:
// - `linearized` (takes being linearised): H_bb and g_b with the shape prior, and the cost at the
//   linearisation point; then the rule's bookkeeping of a linearisation (fit::lm::Lm::linearized);
// - `candidate` (takes being solved): the candidate's cost with the shape prior, infinite when
//   the solve failed, and the model decrease its step promised (the frames' shares and the
//   betas').
// #include fit/frame.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read_write> lm: array<LmState>;
@group(0) @binding(4) var<storage, read> lists: array<u32>;
@group(0) @binding(5) var<storage, read> xs: array<f32>;
@group(0) @binding(6) var<storage, read> partial: array<f32>;
@group(0) @binding(7) var<storage, read_write> takesum: array<f32>;
@group(0) @binding(8) var<storage, read> fail: array<u32>;

const WG_S: u32 = 128u;

fn frame_sum(f0: u32, n: u32, idx: u32) -> f32 {
    var total = 0.0;
    var t = 0u;
    while (t < n) {
        let e = min(t + 64u, n);
        var s = 0.0;
        for (var u = t; u < e; u++) {
            s += partial[(f0 + u) * PARTIAL_STRIDE + idx];
        }
        total += s;
        t = e;
    }
    return total;
}

fn shape_cost(k: u32) -> f32 {
    var c = 0.0;
    for (var l = 0u; l < BETA_DIM; l++) {
        let b = xs[betas_base(k) + l] / params.sigma_betas;
        c += b * b;
    }
    return c;
}

var<workgroup> wg_cost: f32;

@compute @workgroup_size(WG_S)
fn linearized(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let ts = uniform_take_slot(LIST_LIN, group_index(wg, nwg), lid);
    if (ts.y == 0u) {
        return;
    }
    let k = ts.x;
    let tk = takes[k];
    let betas = stage_of(k).betas != 0u;
    let inv_s2 = 1.0 / (params.sigma_betas * params.sigma_betas);
    let sb = k * TAKESUM_STRIDE;
    for (var e = lid; e <= PARTIAL_COST; e += WG_S) {
        var s = frame_sum(tk.frame0, tk.frames, e);
        if (e < PARTIAL_GB) {
            if (betas && e / BETA_DIM == e % BETA_DIM) {
                s += inv_s2;
            }
            takesum[sb + e] = s;
        } else if (e < PARTIAL_COST) {
            let l = e - PARTIAL_GB;
            if (betas) {
                s += xs[betas_base(k) + l] * inv_s2;
            }
            takesum[sb + TS_GB + l] = s;
        } else {
            wg_cost = s + shape_cost(k);
        }
    }
    workgroupBarrier();
    if (lid == 0u) {
        let cost = wg_cost;
        var s = lm[k];
        s.linearizations += 1u;
        if ((s.flags & STAGE_START) != 0u) {
            s.cost = cost;
            s.stage_cost_start[s.stage] = cost;
            s.stage_cost_end[s.stage] = cost;
        }
        s.flags &= ~(NEED_LIN | STAGE_START);
        lm[k] = s;
        takesum[sb + TS_LIN_COST] = cost;
    }
}

@compute @workgroup_size(WG_S)
fn candidate(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let ts = uniform_take_slot(LIST_SOLVE, group_index(wg, nwg), lid);
    if (ts.y == 0u || lid != 0u) {
        return;
    }
    let k = ts.x;
    let tk = takes[k];
    var c = frame_sum(tk.frame0, tk.frames, PARTIAL_COST) + shape_cost(k);
    var failed = false;
    for (var i = 0u; i < FAIL_SLOTS; i++) {
        failed = failed || fail[FAIL_SLOTS * k + i] != 0u;
    }
    if (failed) {
        c = bitcast<f32>(0x7f800000u);
    }
    var pred = frame_sum(tk.frame0, tk.frames, PARTIAL_PRED);
    if (stage_of(k).betas != 0u) {
        let lambda = lm[k].lambda;
        let sb = k * TAKESUM_STRIDE;
        for (var a = 0u; a < BETA_DIM; a++) {
            let s = damped_scale(takesum[sb + a * BETA_DIM + a], lambda);
            let x = takesum[sb + TS_DB + a] / s;
            pred += -takesum[sb + TS_GB + a] * x + damping_of(s, lambda) * x * x;
        }
    }
    lm[k].candidate = c;
    lm[k].predicted = 0.5 * pred;
    takesum[k * TAKESUM_STRIDE + TS_CAND_COST] = c;
}
