// Forward kinematics of one frame by one workgroup (twin of fit/kinematics.rs), parallel over the
// joints of each level of the kinematic tree. Uses the including kernel's `params`, `takes`,
// `model` (f32 model tables), `tables` (u32 tables), `xs` (the parameters evaluated: the state
// or the candidate) and, for d o / d betas, `jac` (per-frame scratch).

const WG: u32 = 128u;

// Parameters of frames t-1, t, t+1 of the take (159 each; zero outside the take), and the betas.
var<workgroup> wg_p: array<f32, 477>;
var<workgroup> wg_beta: array<f32, 16>;
var<workgroup> wg_local: array<mat3x3<f32>, 52>;
var<workgroup> wg_rest: array<vec3<f32>, 52>;
var<workgroup> wg_g: array<mat3x3<f32>, 52>;
var<workgroup> wg_o: array<vec3<f32>, 52>;
// Model joints (52 skeleton, 21 vertex keypoints), take-local, translation included.
var<workgroup> wg_x: array<vec3<f32>, 73>;
// Vertex keypoints: blended rest point and sum of w_i G_i.
var<workgroup> wg_vp: array<vec3<f32>, 21>;
var<workgroup> wg_vm: array<mat3x3<f32>, 21>;

// Parameter i of slot s (0: frame t-1, 1: frame t, 2: frame t+1).
fn wp(s: u32, i: u32) -> f32 {
    return wg_p[s * FRAME_DIM + i];
}

fn wp3(s: u32, b: u32) -> vec3<f32> {
    return vec3<f32>(wp(s, 3u * b), wp(s, 3u * b + 1u), wp(s, 3u * b + 2u));
}

fn trans() -> vec3<f32> {
    return wp3(1u, 0u);
}

// Phase 1: parameters of frame t of take k and its neighbours, the take's betas.
fn kin_load(k: u32, t: u32, lid: u32) {
    let n = takes[k].frames;
    let f0 = takes[k].frame0;
    for (var i = lid; i < 3u * FRAME_DIM; i += WG) {
        let s = i / FRAME_DIM;
        let tt = i32(t) + i32(s) - 1;
        var v = 0.0;
        if (tt >= 0 && u32(tt) < n) {
            v = xs[(f0 + u32(tt)) * FRAME_DIM + i % FRAME_DIM];
        }
        wg_p[i] = v;
    }
    if (lid < BETA_DIM) {
        wg_beta[lid] = xs[betas_base(k) + lid];
    }
}

fn joint_shape(j: u32, c: u32, l: u32) -> f32 {
    return model[MF_JOINT_SHAPE + (j * 3u + c) * 17u + l];
}

fn joint_shape3(j: u32, l: u32) -> vec3<f32> {
    return vec3<f32>(joint_shape(j, 0u, l), joint_shape(j, 1u, l), joint_shape(j, 2u, l));
}

// Phase 2: local rotations and rest joints.
fn kin_local(lid: u32) {
    for (var j = lid; j < NUM_JOINTS; j += WG) {
        wg_local[j] = rodrigues(wp3(1u, 1u + j));
        var p = joint_shape3(j, 0u);
        for (var l = 0u; l < BETA_DIM; l++) {
            p += joint_shape3(j, 1u + l) * wg_beta[l];
        }
        wg_rest[j] = p;
    }
}

fn dodb_index(f: u32, j: u32, l: u32) -> u32 {
    return f * params.jac_stride + params.jac_dodb + (j * BETA_DIM + l) * 3u;
}

fn store_dodb(f: u32, j: u32, l: u32, v: vec3<f32>) {
    let o = dodb_index(f, j, l);
    jac[o] = v.x;
    jac[o + 1u] = v.y;
    jac[o + 2u] = v.z;
}

fn dodb(f: u32, j: u32, l: u32) -> vec3<f32> {
    let o = dodb_index(f, j, l);
    return vec3<f32>(jac[o], jac[o + 1u], jac[o + 2u]);
}

// Phase 3: the kinematic chain, one tree level at a time (the joints of a level in parallel);
// with `with_betas`, also d o_j / d beta_l into the scratch of global frame f.
fn kin_chain(f: u32, lid: u32, with_betas: bool) {
    if (lid == 0u) {
        wg_g[0] = wg_local[0];
        wg_o[0] = wg_rest[0];
    }
    if (with_betas && lid < BETA_DIM) {
        store_dodb(f, 0u, lid, joint_shape3(0u, 1u + lid));
    }
    storageBarrier();
    workgroupBarrier();
    for (var lv = 1u; lv < NUM_LEVELS; lv++) {
        let a = LEVEL_START[lv];
        let n = LEVEL_START[lv + 1u] - a;
        if (lid < n) {
            let j = LEVEL_JOINTS[a + lid];
            let q = u32(PARENTS[j]);
            wg_g[j] = wg_g[q] * wg_local[j];
            wg_o[j] = wg_o[q] + wg_g[q] * (wg_rest[j] - wg_rest[q]);
        }
        if (with_betas) {
            for (var task = lid; task < n * BETA_DIM; task += WG) {
                let j = LEVEL_JOINTS[a + task / BETA_DIM];
                let l = task % BETA_DIM;
                let q = u32(PARENTS[j]);
                let d = dodb(f, q, l) + wg_g[q] * (joint_shape3(j, 1u + l) - joint_shape3(q, 1u + l));
                store_dodb(f, j, l, d);
            }
        }
        storageBarrier();
        workgroupBarrier();
    }
}

fn vert_weight_count(v: u32) -> u32 {
    return tables[TU_WEIGHT_COUNT + v];
}

fn vert_weight_joint(v: u32, i: u32) -> u32 {
    return tables[TU_WEIGHT_JOINT + v * MAX_WEIGHTS + i];
}

fn vert_weight(v: u32, i: u32) -> f32 {
    return model[MF_VERT_WEIGHTS + v * MAX_WEIGHTS + i];
}

fn pose_dir(v: u32, c: u32, m: u32) -> f32 {
    return model[MF_VERT_POSE + (v * 3u + c) * NUM_POSE_DIRS + m];
}

// Phase 4: blended rest points of the vertex keypoints (one thread per coordinate).
fn kin_vertex_points(lid: u32) {
    if (lid >= NUM_VERTEX_KEYPOINTS * 3u) {
        return;
    }
    let v = lid / 3u;
    let c = lid % 3u;
    var s = model[MF_VERT_TEMPLATE + v * 3u + c];
    for (var l = 0u; l < BETA_DIM; l++) {
        s += model[MF_VERT_SHAPE + (v * 3u + c) * BETA_DIM + l] * wg_beta[l];
    }
    for (var j = 1u; j < NUM_JOINTS; j++) {
        let r = wg_local[j];
        let base = 9u * (j - 1u);
        for (var a = 0u; a < 3u; a++) {
            for (var b = 0u; b < 3u; b++) {
                var e = r[b][a];
                if (a == b) {
                    e -= 1.0;
                }
                s += pose_dir(v, c, base + 3u * a + b) * e;
            }
        }
    }
    wg_vp[v][c] = s;
}

// The point moved by joint i of vertex keypoint v (without the translation).
fn vert_moved(v: u32, i: u32) -> vec3<f32> {
    return wg_g[i] * (wg_vp[v] - wg_rest[i]) + wg_o[i];
}

// Phase 5: model joint positions.
fn kin_positions(lid: u32) {
    let tr = trans();
    for (var j = lid; j < NUM_JOINTS; j += WG) {
        wg_x[j] = wg_o[j] + tr;
    }
    if (lid >= 64u && lid < 64u + NUM_VERTEX_KEYPOINTS) {
        let v = lid - 64u;
        var m = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
        var x = vec3<f32>(0.0);
        for (var i = 0u; i < vert_weight_count(v); i++) {
            let ji = vert_weight_joint(v, i);
            let w = vert_weight(v, i);
            m += wg_g[ji] * w;
            x += vert_moved(v, ji) * w;
        }
        wg_vm[v] = m;
        wg_x[NUM_JOINTS + v] = x + tr;
    }
}

// All phases for frame t of take k (global frame f), with the barriers between them; call from
// uniform control flow. d o / d betas goes to the scratch only when `with_betas`.
fn kinematics(k: u32, t: u32, f: u32, lid: u32, with_betas: bool) {
    kin_load(k, t, lid);
    workgroupBarrier();
    kin_local(lid);
    workgroupBarrier();
    kin_chain(f, lid, with_betas);
    kin_vertex_points(lid);
    workgroupBarrier();
    kin_positions(lid);
    workgroupBarrier();
}

var<workgroup> wg_sum: array<f32, WG>;

// The sum of every thread's `x` (the same result in every thread; a fixed-order tree); call from
// uniform control flow.
fn workgroup_sum(lid: u32, x: f32) -> f32 {
    wg_sum[lid] = x;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            wg_sum[lid] += wg_sum[lid + s];
        }
        workgroupBarrier();
    }
    let r = wg_sum[0];
    workgroupBarrier();
    return r;
}
