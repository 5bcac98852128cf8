// Forward kinematics of one frame by one workgroup (twin of fit/kinematics.rs). Uses the including
// kernel's `params`, `state`, `model_f` and `scratch` bindings; the phases are separated by
// barriers in the kernel.

const WG: u32 = 128u;

// Parameters of frames t-1, t, t+1 (159 each; zero outside the take), and the betas.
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

// The bound `state` holds per frame the 159 parameters, then the betas.
fn state_base(t: u32) -> u32 {
    return t * FRAME_DIM;
}

fn betas_base() -> u32 {
    return params.frames * FRAME_DIM;
}

// Parameter i of slot f (0: frame t-1, 1: frame t, 2: frame t+1).
fn wp(f: u32, i: u32) -> f32 {
    return wg_p[f * FRAME_DIM + i];
}

fn wp3(f: u32, b: u32) -> vec3<f32> {
    return vec3<f32>(wp(f, 3u * b), wp(f, 3u * b + 1u), wp(f, 3u * b + 2u));
}

fn trans() -> vec3<f32> {
    return wp3(1u, 0u);
}

// Phase 1: parameters of t and its neighbours, betas.
fn kin_load(t: u32, lid: u32) {
    for (var i = lid; i < 3u * FRAME_DIM; i += WG) {
        let f = i / FRAME_DIM;
        let tt = i32(t) + i32(f) - 1;
        var v = 0.0;
        if (tt >= 0 && u32(tt) < params.frames) {
            v = state[state_base(u32(tt)) + i % FRAME_DIM];
        }
        wg_p[i] = v;
    }
    for (var l = lid; l < BETA_DIM; l += WG) {
        wg_beta[l] = state[betas_base() + l];
    }
}

fn joint_shape(j: u32, c: u32, l: u32) -> f32 {
    return model_f[MF_JOINT_SHAPE + (j * 3u + c) * 17u + l];
}

// Phase 2: local rotations and rest joints.
fn kin_local(lid: u32) {
    for (var j = lid; j < NUM_JOINTS; j += WG) {
        wg_local[j] = rodrigues(wp3(1u, 1u + j));
        var p = vec3<f32>(0.0);
        for (var c = 0u; c < 3u; c++) {
            var s = joint_shape(j, c, 0u);
            for (var l = 0u; l < BETA_DIM; l++) {
                s += joint_shape(j, c, 1u + l) * wg_beta[l];
            }
            p[c] = s;
        }
        wg_rest[j] = p;
    }
}

// Phase 3: the kinematic chain (one thread).
fn kin_chain(lid: u32) {
    if (lid != 0u) {
        return;
    }
    for (var j = 0u; j < NUM_JOINTS; j++) {
        let p = PARENTS[j];
        if (p < 0) {
            wg_g[0] = wg_local[0];
            wg_o[0] = wg_rest[0];
        } else {
            let q = u32(p);
            wg_g[j] = wg_g[q] * wg_local[j];
            wg_o[j] = wg_o[q] + wg_g[q] * (wg_rest[j] - wg_rest[q]);
        }
    }
}

fn dodb_index(lt: u32, j: u32, c: u32, l: u32) -> u32 {
    return lt * DODB_STRIDE + (j * 3u + c) * 16u + l;
}

// Phase 4a: d o_j / d beta_l into the scratch (16 threads, one per beta).
fn kin_dodb(lt: u32, lid: u32) {
    if (lid >= BETA_DIM) {
        return;
    }
    let l = lid;
    var col: array<vec3<f32>, 52>;
    for (var j = 0u; j < NUM_JOINTS; j++) {
        let dj = vec3<f32>(joint_shape(j, 0u, 1u + l), joint_shape(j, 1u, 1u + l), joint_shape(j, 2u, 1u + l));
        let p = PARENTS[j];
        if (p < 0) {
            col[j] = dj;
        } else {
            let q = u32(p);
            let dq = vec3<f32>(joint_shape(q, 0u, 1u + l), joint_shape(q, 1u, 1u + l), joint_shape(q, 2u, 1u + l));
            col[j] = col[q] + wg_g[q] * (dj - dq);
        }
        for (var c = 0u; c < 3u; c++) {
            scratch[dodb_index(lt, j, c, l)] = col[j][c];
        }
    }
}

fn vert_weight_count(v: u32) -> u32 {
    return model_u[MU_WEIGHT_COUNT + v];
}

fn vert_weight_joint(v: u32, i: u32) -> u32 {
    return u32(model_f[MF_VERT_WEIGHTS + (v * MAX_WEIGHTS + i) * 2u] + 0.5);
}

fn vert_weight(v: u32, i: u32) -> f32 {
    return model_f[MF_VERT_WEIGHTS + (v * MAX_WEIGHTS + i) * 2u + 1u];
}

fn pose_dir(v: u32, c: u32, m: u32) -> f32 {
    return model_f[MF_VERT_POSE + (v * 3u + c) * NUM_POSE_DIRS + m];
}

// Phase 4b: blended rest points of the vertex keypoints (63 threads).
fn kin_vertex_points(lid: u32) {
    if (lid >= NUM_VERTS_KP * 3u) {
        return;
    }
    let v = lid / 3u;
    let c = lid % 3u;
    var s = model_f[MF_VERT_TEMPLATE + v * 3u + c];
    for (var l = 0u; l < BETA_DIM; l++) {
        s += model_f[MF_VERT_SHAPE + (v * 3u + c) * 16u + l] * wg_beta[l];
    }
    for (var j = 1u; j < NUM_JOINTS; j++) {
        let r = wg_local[j];
        for (var a = 0u; a < 3u; a++) {
            for (var b = 0u; b < 3u; b++) {
                var f = r[b][a];
                if (a == b) {
                    f -= 1.0;
                }
                s += pose_dir(v, c, 9u * (j - 1u) + 3u * a + b) * f;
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
    if (lid >= 64u && lid < 64u + NUM_VERTS_KP) {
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

// All phases for frame t (lt: its index in the chunk), with the barriers between them; call from
// uniform control flow. d o / d betas goes to the scratch only when `with_betas`.
fn kinematics(t: u32, lt: u32, lid: u32, with_betas: bool) {
    kin_load(t, lid);
    workgroupBarrier();
    kin_local(lid);
    workgroupBarrier();
    kin_chain(lid);
    workgroupBarrier();
    if (with_betas) {
        kin_dodb(lt, lid);
    }
    kin_vertex_points(lid);
    workgroupBarrier();
    kin_positions(lid);
    workgroupBarrier();
}

var<workgroup> wg_sum: array<f32, 128>;

// The sum of every thread's `x` (the same result in every thread); call from uniform control flow.
fn workgroup_sum(lid: u32, x: f32) -> f32 {
    wg_sum[lid] = x;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            wg_sum[lid] += wg_sum[lid + s];
        }
        workgroupBarrier();
    }
    return wg_sum[0];
}
