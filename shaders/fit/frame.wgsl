// Shared by every fit kernel: the batch's work lists and which take and frame a workgroup takes.
// Uses the including kernel's `params` (FitParams), `takes` (TakeInfo), `lm` (LmState) and
// `lists` bindings. Layouts (backend/gpu/fit/mod.rs): the state holds frame f's 159 parameters at
// f * FRAME_DIM and take k's betas at params.frames * FRAME_DIM + k * BETA_DIM; list l of `lists`
// starts at l * params.list_stride: [count, take ids (params.takes), frame prefix sums
// (params.takes + 1)].
// #include common.wgsl
// #include gen/smplh.wgsl
// #include gen/fit.wgsl

fn list_base(l: u32) -> u32 {
    return l * params.list_stride;
}

fn list_count(l: u32) -> u32 {
    return lists[list_base(l)];
}

fn list_take(l: u32, i: u32) -> u32 {
    return lists[list_base(l) + 1u + i];
}

fn list_prefix(l: u32, i: u32) -> u32 {
    return lists[list_base(l) + 1u + params.takes + i];
}

// Workgroup `g` of a dispatch over the frames of list `l`: (take, frame within it, global frame,
// 1 if there is such a frame).
fn frame_slot(l: u32, g: u32) -> vec4<u32> {
    let n = list_count(l);
    if (n == 0u || g >= list_prefix(l, n)) {
        return vec4<u32>(0u, 0u, 0u, 0u);
    }
    // The last i with prefix[i] <= g.
    var lo = 0u;
    var hi = n;
    while (hi - lo > 1u) {
        let mid = (lo + hi) / 2u;
        if (list_prefix(l, mid) <= g) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let k = list_take(l, lo);
    let t = g - list_prefix(l, lo);
    return vec4<u32>(k, t, takes[k].frame0 + t, 1u);
}

// Workgroup `g` of a dispatch over the takes of list `l`: (take, 1 if there is one).
fn take_slot(l: u32, g: u32) -> vec2<u32> {
    if (g >= list_count(l)) {
        return vec2<u32>(0u, 0u);
    }
    return vec2<u32>(list_take(l, g), 1u);
}

// The scale of an unknown whose diagonal entry is h, at damping lambda: the square root of its
// damped diagonal (fit::solve::damp).
fn damped_scale(h: f32, lambda: f32) -> f32 {
    return sqrt(h * (1.0 + lambda) + DAMP_EPS);
}

// The damping added to that unknown's diagonal (damp(h) - h), from its scale s.
fn damping_of(s: f32, lambda: f32) -> f32 {
    return (lambda * s * s + DAMP_EPS) / (1.0 + lambda);
}

// The state offset of take k's betas.
fn betas_base(k: u32) -> u32 {
    return params.frames * FRAME_DIM + k * BETA_DIM;
}

var<workgroup> wg_slot: vec4<u32>;

// frame_slot made uniform across the workgroup (call from uniform control flow).
fn uniform_frame_slot(l: u32, wg: vec3<u32>, nwg: vec3<u32>, lid: u32) -> vec4<u32> {
    if (lid == 0u) {
        wg_slot = frame_slot(l, group_index(wg, nwg));
    }
    return workgroupUniformLoad(&wg_slot);
}

var<workgroup> wg_take_slot: vec2<u32>;

// take_slot made uniform across the workgroup.
fn uniform_take_slot(l: u32, g: u32, lid: u32) -> vec2<u32> {
    if (lid == 0u) {
        wg_take_slot = take_slot(l, g);
    }
    return workgroupUniformLoad(&wg_take_slot);
}

// The stage take k is in (only for takes that are not done).
fn stage_of(k: u32) -> StageInfo {
    return stages[min(lm[k].stage, params.stages - 1u)];
}

var<workgroup> wg_stage: vec4<u32>;

// (blocks, betas, pairs, point set) of take k's stage, uniform across the workgroup.
fn uniform_stage(k: u32, lid: u32) -> vec4<u32> {
    if (lid == 0u) {
        let s = stage_of(k);
        wg_stage = vec4<u32>(s.blocks, s.betas, s.pairs, s.point_set);
    }
    return workgroupUniformLoad(&wg_stage);
}
