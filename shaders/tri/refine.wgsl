// Triangulation, step 3 of 3: one thread per (frame, keypoint) picks the largest consensus
// (lowest cost among equals), re-triangulates its inliers, refines by Gauss-Newton, updates the
// inlier set once from the refined point, and writes the point, status, views and error.
// #include common.wgsl
// #include camera.wgsl
// #include tri/params.wgsl
// #include tri/solve.wgsl

@group(0) @binding(0) var<uniform> params: TriParams;
@group(0) @binding(1) var<storage, read> cams: array<Cam>;
@group(0) @binding(2) var<storage, read> obs: array<f32>;
@group(0) @binding(3) var<storage, read> hyps: array<u32>;
// (frames, 67, RESULT_STRIDE) words: x, y, z, error (f32 bits), status, inlier views (2 words),
// bad observations.
@group(0) @binding(4) var<storage, read_write> result: array<u32>;

// The status codes (VALID, TOO_FEW_VIEWS, ...) come from gen/tri.wgsl (triangulate::Status).

fn write(id: u32, x: vec3<f32>, err: f32, status: u32, views: vec2<u32>, bad: u32) {
    let o = id * RESULT_STRIDE;
    result[o] = bitcast<u32>(x.x);
    result[o + 1u] = bitcast<u32>(x.y);
    result[o + 2u] = bitcast<u32>(x.z);
    result[o + 3u] = bitcast<u32>(err);
    result[o + 4u] = status;
    result[o + 5u] = views.x;
    result[o + 6u] = views.y;
    result[o + 7u] = bad;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    if (id >= params.frames * NUM_KP) {
        return;
    }
    let k = id % NUM_KP;
    let t = id / NUM_KP;
    var usable = vec2<u32>(0u);
    var bad = 0u;
    let none = vec2<u32>(0u);
    for (var v = 0u; v < params.views; v++) {
        let st = obs[obs_base(t, k, v) + 6u];
        if (st == OBS_OK) {
            usable |= m_bit(v);
        } else if (st == OBS_BAD) {
            bad++;
        }
    }
    let zero = vec3<f32>(0.0);
    if (m_count(usable) < 2u) {
        write(id, zero, 0.0, TOO_FEW_VIEWS, none, bad);
        return;
    }
    let ransac = ransac_applies(k);
    var mask = usable;
    if (ransac) {
        var found = false;
        var best = none;
        var best_cost = 0.0;
        for (var h = 0u; h < params.pairs; h++) {
            let o = HYP_STRIDE * (id * params.pairs + h);
            if (hyps[o + 3u] != HYP_SOME) {
                continue;
            }
            let m = vec2<u32>(hyps[o], hyps[o + 1u]);
            let c = bitcast<f32>(hyps[o + 2u]);
            if (!found || m_count(m) > m_count(best)
                || (m_count(m) == m_count(best) && c < best_cost)) {
                found = true;
                best = m;
                best_cost = c;
            }
        }
        if (!found) {
            write(id, zero, 0.0, DEGENERATE, none, bad);
            return;
        }
        if (m_count(best) < 2u) {
            write(id, zero, 0.0, NO_CONSENSUS, none, bad);
            return;
        }
        mask = best;
    }
    let s0 = dlt(t, k, mask);
    if (!s0.ok || !well_posed(t, k, s0.x, mask)) {
        write(id, zero, 0.0, DEGENERATE, none, bad);
        return;
    }
    let s1 = refine(t, k, s0.x, mask);
    if (!s1.ok) {
        write(id, zero, 0.0, REFINE_FAILED, none, bad);
        return;
    }
    var x = s1.x;
    if (ransac) {
        let sc = score(t, k, x);
        if (any(sc.mask != mask) && m_count(sc.mask) >= 2u) {
            let s2 = refine(t, k, x, sc.mask);
            if (s2.ok) {
                x = s2.x;
                mask = sc.mask;
            }
        }
    }
    var err = 0.0;
    for (var v = 0u; v < params.views; v++) {
        if (!m_has(mask, v)) {
            continue;
        }
        let p = cam_project(cam_at(v, t), x);
        if (!p.ok) {
            write(id, zero, 0.0, REFINE_FAILED, none, bad);
            return;
        }
        let o = obs_base(t, k, v);
        err += length(p.uv - vec2<f32>(obs[o], obs[o + 1u]));
    }
    write(id, x, err / f32(m_count(mask)), VALID, mask, bad);
}
