// The fit's terms and Jacobians for one frame (twin of fit/system.rs), on the workgroup's
// kinematics. Uses the including kernel's `params`, `model_f`, `model_u`, `data`, `cams` and
// `scratch` bindings.

const I3 = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
const Z3 = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));

fn block_active(b: u32) -> bool {
    return bit64(params.active_lo, params.active_hi, b);
}

fn point_includes(k: u32) -> bool {
    if (params.point_set == 0u) {
        // Hips, shoulders, neck, mid-hip.
        return k == 9u || k == 12u || k == 2u || k == 5u || k == 1u || k == 8u;
    }
    if (params.point_set == 1u) {
        return k < 25u || k == HEAD_POINT;
    }
    return true;
}

fn combo_count(k: u32) -> u32 {
    return model_u[MU_COMBO_COUNT + k];
}

fn combo_joint(k: u32, i: u32) -> u32 {
    return model_u[MU_COMBO_JOINT + 3u * k + i];
}

fn combo_coef(k: u32, i: u32) -> f32 {
    return model_f[MF_COMBO_COEF + 3u * k + i];
}

fn point_pos(k: u32) -> vec3<f32> {
    var x = vec3<f32>(0.0);
    for (var i = 0u; i < combo_count(k); i++) {
        x += wg_x[combo_joint(k, i)] * combo_coef(k, i);
    }
    return x;
}

fn point_dep(k: u32, b: u32) -> bool {
    return bit64(model_u[MU_POINT_DEPS + 2u * k], model_u[MU_POINT_DEPS + 2u * k + 1u], b);
}

fn joint_dep(m: u32, j: u32) -> bool {
    return bit64(model_u[MU_JOINT_DEPS + 2u * m], model_u[MU_JOINT_DEPS + 2u * m + 1u], j);
}

fn vert_pose_joint(v: u32, j: u32) -> bool {
    return bit64(model_u[MU_VERT_POSE_JOINTS + 2u * v], model_u[MU_VERT_POSE_JOINTS + 2u * v + 1u], j);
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

// d (fit point k) / d (block b).
fn jac_block(k: u32, b: u32) -> mat3x3<f32> {
    var out = Z3;
    for (var i = 0u; i < combo_count(k); i++) {
        let c = combo_coef(k, i);
        if (b == 0u) {
            out += I3 * c;
        } else {
            out += jac_model(combo_joint(k, i), b - 1u) * c;
        }
    }
    return out;
}

fn dodb(lt: u32, j: u32, l: u32) -> vec3<f32> {
    return vec3<f32>(scratch[dodb_index(lt, j, 0u, l)], scratch[dodb_index(lt, j, 1u, l)], scratch[dodb_index(lt, j, 2u, l)]);
}

// d x_m / d beta_l.
fn jac_model_beta(lt: u32, m: u32, l: u32) -> vec3<f32> {
    if (m < NUM_JOINTS) {
        return dodb(lt, m, l);
    }
    let v = m - NUM_JOINTS;
    let sv = vec3<f32>(model_f[MF_VERT_SHAPE + (v * 3u) * 16u + l], model_f[MF_VERT_SHAPE + (v * 3u + 1u) * 16u + l],
                       model_f[MF_VERT_SHAPE + (v * 3u + 2u) * 16u + l]);
    var out = vec3<f32>(0.0);
    for (var i = 0u; i < vert_weight_count(v); i++) {
        let ji = vert_weight_joint(v, i);
        let dj = vec3<f32>(joint_shape(ji, 0u, 1u + l), joint_shape(ji, 1u, 1u + l), joint_shape(ji, 2u, 1u + l));
        out += (wg_g[ji] * (sv - dj) + dodb(lt, ji, l)) * vert_weight(v, i);
    }
    return out;
}

fn jac_point_beta(lt: u32, k: u32, l: u32) -> vec3<f32> {
    var out = vec3<f32>(0.0);
    for (var i = 0u; i < combo_count(k); i++) {
        out += jac_model_beta(lt, combo_joint(k, i), l) * combo_coef(k, i);
    }
    return out;
}

// Geman-McClure (rho, IRLS weight) of a squared normalised residual with scale s.
fn gm(e2: f32, s: f32) -> vec2<f32> {
    let s2 = s * s;
    let d = s2 + e2;
    return vec2<f32>(s2 * e2 / d, s2 * s2 / (d * d));
}

struct Info {
    m: mat3x3<f32>,
    b: vec3<f32>,
    cost: f32,
}

fn data_stride() -> u32 {
    return params.views * 201u + 272u;
}

fn cam_of(v: u32, t: u32) -> Cam {
    if (params.per_frame_cams != 0u) {
        return cams[v * params.frames + t];
    }
    return cams[v];
}

fn add_3d(info: ptr<function, Info>, r: vec3<f32>, w: f32, sigma: f32, scale: f32) {
    let e2 = dot(r, r) / (sigma * sigma);
    let g = gm(e2, scale / sigma);
    (*info).cost += w * g.x;
    let ws = w * g.y / (sigma * sigma);
    (*info).m += I3 * ws;
    (*info).b += r * ws;
}

// The data terms (2D, 3D, head) of fit point k of frame t (lt: its index in the chunk) at x.
fn point_info(t: u32, lt: u32, k: u32, x: vec3<f32>) -> Info {
    var info = Info(Z3, vec3<f32>(0.0), 0.0);
    if (!point_includes(k)) {
        return info;
    }
    let base = lt * data_stride();
    if (k < 67u) {
        let hand = k >= 25u;
        for (var v = 0u; v < params.views; v++) {
            let o = base + (v * 67u + k) * 3u;
            let w = data[o + 2u];
            if (w <= 0.0) {
                continue;
            }
            let c = cam_of(v, t);
            let p = cam_project(c, x);
            if (!p.ok) {
                continue;
            }
            let r = p.uv - vec2<f32>(data[o], data[o + 1u]);
            let s = cam_width(c) / 1920.0;
            let sigma = params.sigma_2d_px * s;
            var scale = params.robust_body_px;
            if (hand) {
                scale = params.robust_hand_px;
            }
            scale *= params.robust_mult * s;
            let e2 = dot(r, r) / (sigma * sigma);
            let g = gm(e2, scale / sigma);
            let wt = params.w_2d * w;
            info.cost += wt * g.x;
            let ws = wt * g.y / (sigma * sigma);
            let jt = transpose(p.j);
            info.m += jt * p.j * ws;
            info.b += jt * r * ws;
        }
        if (params.has_tri != 0u && params.w_3d > 0.0) {
            let o = base + params.views * 201u + 4u * k;
            if (data[o + 3u] > 0.5) {
                let xt = vec3<f32>(data[o], data[o + 1u], data[o + 2u]);
                add_3d(&info, x - xt, params.w_3d, params.sigma_3d, params.robust_mult * params.robust_3d);
            }
        }
    } else if (k == HEAD_POINT && params.has_head != 0u && params.w_head > 0.0) {
        let o = base + params.views * 201u + 268u;
        if (data[o + 3u] > 0.5) {
            let xh = vec3<f32>(data[o], data[o + 1u], data[o + 2u]);
            add_3d(&info, x - xh, params.w_head, params.sigma_head, params.robust_mult * params.robust_head);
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
    if (j > 21u) {
        sigma = params.sigma_pose_hand;
    }
    let jm = d * (1.0 / sigma);
    let r = th / sigma;
    q.cost = dot(r, r);
    q.h = transpose(jm) * jm;
    q.g = transpose(jm) * r;
    for (var c = 0u; c < 3u; c++) {
        let lo = model_f[MF_LIMITS + ((j - 1u) * 3u + c) * 2u];
        let hi = model_f[MF_LIMITS + ((j - 1u) * 3u + c) * 2u + 1u];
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

// Smoothness of block b between frame slots fa and fa + 1.
fn smooth_pair(fa: u32, b: u32) -> Smooth {
    if (b == 0u) {
        let f = params.smooth_wsq / params.sigma_trans;
        return Smooth((wp3(fa + 1u, 0u) - wp3(fa, 0u)) * f, I3 * -f, I3 * f);
    }
    let ra = rodrigues(wp3(fa, b));
    let rb = rodrigues(wp3(fa + 1u, b));
    let s = log_so3(transpose(ra) * rb);
    let f = params.smooth_wsq / params.sigma_rot;
    return Smooth(s * f, right_jacobian_inv(-s) * -f, right_jacobian_inv(s) * f);
}
