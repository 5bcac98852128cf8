// The fit's terms and Jacobians for one frame (twin of fit/system.rs), on the workgroup's
// kinematics. Uses the including kernel's `params`, `takes`, `model`, `tables`, `obs`, `cams`,
// `jac` and `noise` bindings.

fn bit64(lo: u32, hi: u32, i: u32) -> bool {
    if (i < 32u) {
        return (lo & (1u << i)) != 0u;
    }
    return (hi & (1u << (i - 32u))) != 0u;
}

// Whether fit point k takes part in point set `set` (PointSet: torso, body, all).
fn point_includes(pset: u32, k: u32) -> bool {
    return (POINT_SETS[pset * 3u + k / 32u] & (1u << (k % 32u))) != 0u;
}

fn combo_count(k: u32) -> u32 {
    return tables[TU_COMBO_COUNT + k];
}

fn combo_joint(k: u32, i: u32) -> u32 {
    return tables[TU_COMBO_JOINT + 3u * k + i];
}

fn combo_coef(k: u32, i: u32) -> f32 {
    return model[MF_COMBO_COEF + 3u * k + i];
}

// The joint fit point kp hangs from (fit/points.rs attach_joints).
fn attach_joint(kp: u32) -> u32 {
    return tables[TU_ATTACH + kp];
}

// Fit point kp's calibration offset in its joint's frame, for take k.
fn point_offset(k: u32, kp: u32) -> vec3<f32> {
    let o = takes[k].offsets0 + 3u * kp;
    return vec3<f32>(obs[o], obs[o + 1u], obs[o + 2u]);
}

// Fit point kp of take k: its combination of model joints plus its offset turned by its joint.
fn point_pos(k: u32, kp: u32) -> vec3<f32> {
    var x = wg_g[attach_joint(kp)] * point_offset(k, kp);
    for (var i = 0u; i < combo_count(kp); i++) {
        x += wg_x[combo_joint(kp, i)] * combo_coef(kp, i);
    }
    return x;
}

fn joint_dep(m: u32, j: u32) -> bool {
    return bit64(tables[TU_JOINT_DEPS + 2u * m], tables[TU_JOINT_DEPS + 2u * m + 1u], j);
}

fn vert_pose_joint(v: u32, j: u32) -> bool {
    return bit64(tables[TU_VERT_POSE_JOINTS + 2u * v], tables[TU_VERT_POSE_JOINTS + 2u * v + 1u], j);
}

// d x_m / d (rotation of joint j) for model joint m.
fn jac_model(m: u32, j: u32) -> mat3x3<f32> {
    if (!joint_dep(m, j)) {
        return Z3;
    }
    if (m < NUM_JOINTS) {
        return (skew(wg_o[m] - wg_o[j]) * wg_g[j]) * -1.0;
    }
    let v = m - NUM_JOINTS;
    var out = Z3;
    for (var i = 0u; i < vert_weight_count(v); i++) {
        let ji = vert_weight_joint(v, i);
        if (joint_dep(ji, j)) {
            out -= skew(vert_moved(v, ji) - wg_o[j]) * wg_g[j] * vert_weight(v, i);
        }
    }
    if (j >= 1u && vert_pose_joint(v, j)) {
        let r = wg_local[j];
        var q = Z3;
        for (var c = 0u; c < 3u; c++) {
            var e = vec3<f32>(0.0);
            e[c] = 1.0;
            let dr = r * skew(e);
            var col = vec3<f32>(0.0);
            for (var row = 0u; row < 3u; row++) {
                var s = 0.0;
                for (var i = 0u; i < 9u; i++) {
                    s += pose_dir(v, row, 9u * (j - 1u) + i) * dr[i % 3u][i / 3u];
                }
                col[row] = s;
            }
            q[c] = col;
        }
        out += wg_vm[v] * q;
    }
    return out;
}

// d (fit point kp of take k) / d (block b); the offset u = G_a o turns with the rotations of its
// joint a and a's ancestors j: d u / d (rotation of j) = -[u]x G_j.
fn jac_block(k: u32, kp: u32, b: u32) -> mat3x3<f32> {
    var out = Z3;
    for (var i = 0u; i < combo_count(kp); i++) {
        let c = combo_coef(kp, i);
        if (b == 0u) {
            out += I3 * c;
        } else {
            out += jac_model(combo_joint(kp, i), b - 1u) * c;
        }
    }
    let a = attach_joint(kp);
    if (b > 0u && joint_dep(a, b - 1u)) {
        out -= skew(wg_g[a] * point_offset(k, kp)) * wg_g[b - 1u];
    }
    return out;
}

// d x_m / d beta_l (frame f's d o / d betas in the scratch).
fn jac_model_beta(f: u32, m: u32, l: u32) -> vec3<f32> {
    if (m < NUM_JOINTS) {
        return dodb(f, m, l);
    }
    let v = m - NUM_JOINTS;
    let sv = vec3<f32>(model[MF_VERT_SHAPE + (v * 3u) * BETA_DIM + l],
                       model[MF_VERT_SHAPE + (v * 3u + 1u) * BETA_DIM + l],
                       model[MF_VERT_SHAPE + (v * 3u + 2u) * BETA_DIM + l]);
    var out = vec3<f32>(0.0);
    for (var i = 0u; i < vert_weight_count(v); i++) {
        let ji = vert_weight_joint(v, i);
        out += (wg_g[ji] * (sv - joint_shape3(ji, 1u + l)) + dodb(f, ji, l)) * vert_weight(v, i);
    }
    return out;
}

fn jac_point_beta(f: u32, k: u32, l: u32) -> vec3<f32> {
    var out = vec3<f32>(0.0);
    for (var i = 0u; i < combo_count(k); i++) {
        out += jac_model_beta(f, combo_joint(k, i), l) * combo_coef(k, i);
    }
    return out;
}

// Geman-McClure (rho, IRLS weight) of a squared normalised residual with scale s.
fn gm(e2: f32, s: f32) -> vec2<f32> {
    let s2 = s * s;
    let d = s2 + e2;
    return vec2<f32>(s2 * e2 / d, s2 * s2 / (d * d));
}

// Information about one fit point from its data terms: M = sum w J^T J (symmetric: diagonal and
// (xy, xz, yz)), b = sum w J^T r (J with respect to the point's position), and the cost.
struct Info {
    diag: vec3<f32>,
    offd: vec3<f32>,
    b: vec3<f32>,
    cost: f32,
}

fn info_m(i: Info) -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(i.diag.x, i.offd.x, i.offd.y), vec3<f32>(i.offd.x, i.diag.y, i.offd.z),
                       vec3<f32>(i.offd.y, i.offd.z, i.diag.z));
}

fn obs_stride(k: u32) -> u32 {
    return takes[k].views * NUM_KEYPOINTS * 3u + NUM_KEYPOINTS * 4u + 4u;
}

fn cam_of(k: u32, v: u32, t: u32) -> Cam {
    let tk = takes[k];
    if (tk.per_frame_cams != 0u) {
        return cams[tk.cam0 + v * tk.frames + t];
    }
    return cams[tk.cam0 + v];
}

fn add_3d(info: ptr<function, Info>, r: vec3<f32>, w: f32, sigma: f32, scale: f32) {
    let e2 = dot(r, r) / (sigma * sigma);
    let g = gm(e2, scale / sigma);
    (*info).cost += w * g.x;
    let ws = w * g.y / (sigma * sigma);
    (*info).diag += vec3<f32>(ws);
    (*info).b += r * ws;
}

// The data terms (2D, 3D, head) of fit point kp of frame t of take k at x, under the stage's
// point set and robust multiplier.
fn point_info(k: u32, t: u32, kp: u32, x: vec3<f32>, pset: u32, robust_mult: f32) -> Info {
    var info = Info(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0), 0.0);
    if (!point_includes(pset, kp)) {
        return info;
    }
    let tk = takes[k];
    let base = tk.data0 + t * obs_stride(k);
    let b3 = base + tk.views * NUM_KEYPOINTS * 3u;
    if (kp < NUM_KEYPOINTS) {
        let hand = kp >= HAND_FIRST;
        for (var v = 0u; v < tk.views; v++) {
            let o = base + (v * NUM_KEYPOINTS + kp) * 3u;
            let w = obs[o + 2u];
            if (w <= 0.0) {
                continue;
            }
            let c = cam_of(k, v, t);
            let p = cam_project(c, x);
            if (!p.ok) {
                continue;
            }
            let r = p.uv - vec2<f32>(obs[o], obs[o + 1u]);
            let s = cam_long_side(c) / 1920.0;
            var scale = params.robust_body_px;
            var g = 0u;
            if (hand) {
                scale = params.robust_hand_px;
                g = 1u;
            }
            let sigma = params.sigma_2d_px * s * noise[tk.noise0 + v * NOISE_GROUPS + g];
            scale *= robust_mult * s;
            let e2 = dot(r, r) / (sigma * sigma);
            let rho = gm(e2, scale / sigma);
            let wt = params.w_2d * w;
            info.cost += wt * rho.x;
            let ws = wt * rho.y / (sigma * sigma);
            // J^T J of the 2 x 3 projection Jacobian (columns of p.j are d uv / d x, y, z).
            let c0 = p.j[0];
            let c1 = p.j[1];
            let c2 = p.j[2];
            info.diag += vec3<f32>(dot(c0, c0), dot(c1, c1), dot(c2, c2)) * ws;
            info.offd += vec3<f32>(dot(c0, c1), dot(c0, c2), dot(c1, c2)) * ws;
            info.b += vec3<f32>(dot(c0, r), dot(c1, r), dot(c2, r)) * ws;
        }
        if (tk.has_tri != 0u && params.w_3d > 0.0) {
            let o = b3 + 4u * kp;
            if (obs[o + 3u] > 0.5) {
                let xt = vec3<f32>(obs[o], obs[o + 1u], obs[o + 2u]);
                add_3d(&info, x - xt, params.w_3d, params.sigma_3d, robust_mult * params.robust_3d);
            }
        }
    } else if (kp == HEAD_POINT && tk.has_head != 0u && params.w_head > 0.0) {
        let o = b3 + NUM_KEYPOINTS * 4u;
        if (obs[o + 3u] > 0.5) {
            let xh = vec3<f32>(obs[o], obs[o + 1u], obs[o + 2u]);
            add_3d(&info, x - xh, params.w_head, params.sigma_head, robust_mult * params.robust_head);
        }
    }
    return info;
}

struct Quad {
    h: mat3x3<f32>,
    g: vec3<f32>,
    cost: f32,
}

// Pose magnitude and joint-limit priors of block b (joint b - 1 >= 1) of frame slot 1.
fn prior_block(b: u32) -> Quad {
    var q = Quad(Z3, vec3<f32>(0.0), 0.0);
    if (b < 2u) {
        return q;
    }
    let j = b - 1u;
    let th = wp3(1u, b);
    let d = right_jacobian_inv(th);
    var sigma = params.sigma_pose_body;
    if (j > NUM_BODY_JOINTS) {
        sigma = params.sigma_pose_hand;
    }
    let jm = d * (1.0 / sigma);
    let r = th / sigma;
    q.cost = dot(r, r);
    q.h = transpose(jm) * jm;
    q.g = transpose(jm) * r;
    for (var c = 0u; c < 3u; c++) {
        let lo = model[MF_LIMITS + ((j - 1u) * 3u + c) * 2u];
        let hi = model[MF_LIMITS + ((j - 1u) * 3u + c) * 2u + 1u];
        var ex = 0.0;
        if (th[c] > hi) {
            ex = th[c] - hi;
        } else if (th[c] < lo) {
            ex = th[c] - lo;
        } else {
            continue;
        }
        let e = ex / params.sigma_limits;
        q.cost += e * e;
        // Row c of d, as a vector.
        let row = vec3<f32>(d[0][c], d[1][c], d[2][c]) / params.sigma_limits;
        q.h += mat3x3<f32>(row * row.x, row * row.y, row * row.z);
        q.g += row * e;
    }
    return q;
}

struct Smooth {
    r: vec3<f32>,
    ja: mat3x3<f32>,
    jb: mat3x3<f32>,
}

// The noise level of the keypoint group block b's smoothness follows (fit::noise::block_group):
// it divides the block's smoothness sigma.
fn smooth_level(k: u32, b: u32) -> f32 {
    var g = 0u;
    if (b >= NOISE_HAND_BLOCK0) {
        g = 1u;
    }
    return noise[takes[k].noise0 + takes[k].views * NOISE_GROUPS + g];
}

// Smoothness of block b between frame slots fa and fa + 1 of take k.
fn smooth_pair(k: u32, fa: u32, b: u32) -> Smooth {
    if (b == 0u) {
        let f = params.smooth_wsq * smooth_level(k, b) / takes[k].sigma_trans;
        return Smooth((wp3(fa + 1u, 0u) - wp3(fa, 0u)) * f, I3 * -f, I3 * f);
    }
    let ra = rodrigues(wp3(fa, b));
    let rb = rodrigues(wp3(fa + 1u, b));
    let s = log_so3(transpose(ra) * rb);
    let f = params.smooth_wsq * smooth_level(k, b) / takes[k].sigma_rot;
    return Smooth(s * f, right_jacobian_inv(-s) * -f, right_jacobian_inv(s) * f);
}

// Frame t's share of the cost from the priors of block b and its smoothness to frame t + 1.
fn block_cost(k: u32, t: u32, b: u32) -> f32 {
    var c = prior_block(b).cost + prior_grad(b).w;
    if (t + 1u < takes[k].frames) {
        let s = smooth_pair(k, 1u, b);
        c += dot(s.r, s.r);
    }
    return c;
}
