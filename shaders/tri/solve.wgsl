// Triangulation helpers shared by the hypothesis and refinement kernels: weighted linear
// triangulation, the well-posedness test, inlier scoring and Gauss-Newton refinement (twins of
// triangulate/cpu.rs). Uses the including kernel's `params`, `cams` and `obs` bindings.

// View sets are 64-bit masks (MAX_VIEWS views): x holds views 0..31, y views 32..63.
fn m_has(m: vec2<u32>, v: u32) -> bool {
    return (m[v >> 5u] & (1u << (v & 31u))) != 0u;
}

fn m_bit(v: u32) -> vec2<u32> {
    let b = 1u << (v & 31u);
    return select(vec2<u32>(b, 0u), vec2<u32>(0u, b), v >= 32u);
}

fn m_count(m: vec2<u32>) -> u32 {
    return countOneBits(m.x) + countOneBits(m.y);
}

fn cam_at(v: u32, t: u32) -> Cam {
    if (params.per_frame != 0u) {
        return cams[v * params.frames + t];
    }
    return cams[v];
}

fn obs_base(t: u32, k: u32, v: u32) -> u32 {
    return ((t * NUM_KP + k) * params.views + v) * OBS_STRIDE;
}

fn obs_ok(t: u32, k: u32, v: u32) -> bool {
    return obs[obs_base(t, k, v) + 6u] == OBS_OK;
}

fn inverse3(m: mat3x3<f32>) -> mat3x3<f32> {
    let r0 = cross(m[1], m[2]);
    let r1 = cross(m[2], m[0]);
    let r2 = cross(m[0], m[1]);
    return transpose(mat3x3<f32>(r0, r1, r2)) * (1.0 / dot(m[0], r0));
}

fn outer3(a: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(a * a.x, a * a.y, a * a.z);
}

struct Solved {
    x: vec3<f32>,
    ok: bool,
}

// Weighted inhomogeneous DLT over the views in `mask`.
fn dlt(t: u32, k: u32, mask: vec2<u32>) -> Solved {
    var m = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
    var b = vec3<f32>(0.0);
    for (var v = 0u; v < params.views; v++) {
        if (!m_has(mask, v)) {
            continue;
        }
        let c = cam_at(v, t);
        let o = obs_base(t, k, v);
        let nx = obs[o + 2u];
        let ny = obs[o + 3u];
        let w = obs[o + 4u];
        let row0 = c.r2.xyz * nx - c.r0.xyz;
        let row1 = c.r2.xyz * ny - c.r1.xyz;
        m += outer3(row0) * w + outer3(row1) * w;
        b += row0 * ((c.r0.w - nx * c.r2.w) * w) + row1 * ((c.r1.w - ny * c.r2.w) * w);
    }
    let tr = (m[0].x + m[1].y + m[2].z) / 3.0;
    let det = determinant(m);
    if (!(det > 1e-9 * tr * tr * tr)) {
        return Solved(vec3<f32>(0.0), false);
    }
    let x = inverse3(m) * b;
    return Solved(x, all(abs(x) < vec3<f32>(1e30)));
}

// In front of every camera of `mask`, and seen under enough parallax from some pair.
fn well_posed(t: u32, k: u32, x: vec3<f32>, mask: vec2<u32>) -> bool {
    var dirs: array<vec3<f32>, MAX_VIEWS>;
    var n = 0u;
    for (var v = 0u; v < params.views; v++) {
        if (!m_has(mask, v)) {
            continue;
        }
        let c = cam_at(v, t);
        if (cam_point(c, x).z <= MIN_DEPTH) {
            return false;
        }
        dirs[n] = normalize(x - c.center.xyz);
        n++;
    }
    for (var i = 0u; i < n; i++) {
        for (var j = i + 1u; j < n; j++) {
            if (dot(dirs[i], dirs[j]) < params.min_cos) {
                return true;
            }
        }
    }
    return false;
}

struct Score {
    mask: vec2<u32>,
    cost: f32,
}

// Inlier mask and truncated squared cost of `x` over every usable view.
fn score(t: u32, k: u32, x: vec3<f32>) -> Score {
    var mask = vec2<u32>(0u);
    var cost = 0.0;
    for (var v = 0u; v < params.views; v++) {
        if (!obs_ok(t, k, v)) {
            continue;
        }
        let o = obs_base(t, k, v);
        let thr2 = obs[o + 5u];
        let p = cam_project(cam_at(v, t), x);
        if (p.ok) {
            let d = p.uv - vec2<f32>(obs[o], obs[o + 1u]);
            let e2 = dot(d, d);
            if (e2 < thr2) {
                mask |= m_bit(v);
            }
            cost += min(e2, thr2);
        } else {
            cost += thr2;
        }
    }
    return Score(mask, cost);
}

// Gauss-Newton on the pixel reprojection error of the views in `mask`.
fn refine(t: u32, k: u32, x0: vec3<f32>, mask: vec2<u32>) -> Solved {
    var x = x0;
    for (var it = 0u; it < params.refine_iters; it++) {
        var h = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
        var g = vec3<f32>(0.0);
        for (var v = 0u; v < params.views; v++) {
            if (!m_has(mask, v)) {
                continue;
            }
            let c = cam_at(v, t);
            let p = cam_project(c, x);
            if (!p.ok) {
                return Solved(x, false);
            }
            let o = obs_base(t, k, v);
            let r = p.uv - vec2<f32>(obs[o], obs[o + 1u]);
            var w = obs[o + 4u];
            if (params.huber_px > 0.0) {
                let hub = params.huber_px * cam_long_side(c) / 3840.0;
                let e = length(r);
                if (e > hub) {
                    w *= hub / e;
                }
            }
            let jt = transpose(p.j);
            h += jt * p.j * w;
            g += jt * r * w;
        }
        let damp = 1e-9 * (h[0].x + h[1].y + h[2].z) + 1e-12;
        let hd = h + mat3x3<f32>(vec3<f32>(damp, 0.0, 0.0), vec3<f32>(0.0, damp, 0.0), vec3<f32>(0.0, 0.0, damp));
        if (!(determinant(hd) > 0.0)) {
            return Solved(x, false);
        }
        let step = inverse3(hd) * g;
        x -= step;
        if (length(step) < 1e-5) {
            break;
        }
    }
    return Solved(x, all(abs(x) < vec3<f32>(1e30)));
}

// Whether keypoint k gets RANSAC.
fn ransac_applies(k: u32) -> bool {
    if (params.ransac == 0u) {
        return true;
    }
    if (params.ransac == 1u) {
        return k == 4u || k == 7u || k >= 25u;
    }
    return false;
}
