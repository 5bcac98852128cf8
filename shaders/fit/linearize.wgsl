// The fit's normal equations, one workgroup per frame of the takes the round linearises (twin of
// fit::system::build): forward kinematics, the data terms of the 68 fit points (3 x 3 information
// and gradient on each point's position), then every fit point's Jacobian blocks once into the
// frame's scratch (the pattern's entries, and the 3 x 16 betas block), and from them H_tt in the
// pattern's sparse block layout (each stored block pair sums J_a^T M J_c over its triples), the
// border H_tb, the frame's shares of H_bb and g_b, the gradient, the smoothness coupling to the
// next frame and the frame's cost. Only the stage's active blocks are assembled.
// #include rotation.wgsl
// #include camera.wgsl
// #include fit/frame.wgsl
// #include fit/kinematics.wgsl
// #include fit/terms.wgsl
// #include fit/prior.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read> lm: array<LmState>;
@group(0) @binding(4) var<storage, read> lists: array<u32>;
@group(0) @binding(5) var<storage, read> model: array<f32>;
@group(0) @binding(6) var<storage, read> tables: array<u32>;
@group(0) @binding(7) var<storage, read> xs: array<f32>;
@group(0) @binding(8) var<storage, read> obs: array<f32>;
@group(0) @binding(9) var<storage, read> cams: array<Cam>;
@group(0) @binding(10) var<storage, read_write> jac: array<f32>;
@group(0) @binding(11) var<storage, read_write> hsp: array<f32>;
@group(0) @binding(12) var<storage, read_write> hb: array<f32>;
@group(0) @binding(13) var<storage, read_write> grad: array<f32>;
@group(0) @binding(14) var<storage, read_write> off: array<f32>;
@group(0) @binding(15) var<storage, read_write> partial: array<f32>;
@group(0) @binding(16) var<storage, read> noise: array<f32>;

var<workgroup> wg_md: array<vec3<f32>, NUM_POINTS>;
var<workgroup> wg_mo: array<vec3<f32>, NUM_POINTS>;
var<workgroup> wg_bk: array<vec3<f32>, NUM_POINTS>;

fn has_info(k: u32) -> bool {
    let d = wg_md[k];
    return d.x + d.y + d.z > 0.0;
}

fn m_of(k: u32) -> mat3x3<f32> {
    let d = wg_md[k];
    let o = wg_mo[k];
    return mat3x3<f32>(vec3<f32>(d.x, o.x, o.y), vec3<f32>(o.x, d.y, o.z), vec3<f32>(o.y, o.z, d.z));
}

fn entry_point_of(e: u32) -> u32 {
    return tables[params.t_entries + e] & 0xffffu;
}

fn entry_block(e: u32) -> u32 {
    return tables[params.t_entries + e] >> 16u;
}

fn jac_index(f: u32, e: u32) -> u32 {
    return f * params.jac_stride + 9u * e;
}

fn store_jac(f: u32, e: u32, m: mat3x3<f32>) {
    let o = jac_index(f, e);
    for (var r = 0u; r < 3u; r++) {
        for (var c = 0u; c < 3u; c++) {
            jac[o + 3u * r + c] = m[c][r];
        }
    }
}

fn load_jac(f: u32, e: u32) -> mat3x3<f32> {
    let o = jac_index(f, e);
    return mat3x3<f32>(vec3<f32>(jac[o], jac[o + 3u], jac[o + 6u]), vec3<f32>(jac[o + 1u], jac[o + 4u], jac[o + 7u]),
                       vec3<f32>(jac[o + 2u], jac[o + 5u], jac[o + 8u]));
}

fn jbeta_index(f: u32, k: u32, l: u32) -> u32 {
    return f * params.jac_stride + params.jac_beta + (k * BETA_DIM + l) * 3u;
}

fn load_jbeta(f: u32, k: u32, l: u32) -> vec3<f32> {
    let o = jbeta_index(f, k, l);
    return vec3<f32>(jac[o], jac[o + 1u], jac[o + 2u]);
}

// H_tt block pair p (rows of block bi, columns of bj).
fn task_pair(k: u32, t: u32, f: u32, p: u32) {
    let pr = tables[params.t_pairs + p];
    let bi = pr & 0xffffu;
    let bj = pr >> 16u;
    var acc = Z3;
    let t0 = tables[params.t_pair_start + p];
    let t1 = tables[params.t_pair_start + p + 1u];
    for (var i = t0; i < t1; i++) {
        let tr = tables[params.t_triples + i];
        let ea = tr >> 16u;
        let ec = tr & 0xffffu;
        let kp = entry_point_of(ea);
        if (!has_info(kp)) {
            continue;
        }
        acc += transpose(load_jac(f, ea)) * (m_of(kp) * load_jac(f, ec));
    }
    acc += prior_pair(bi, bj);
    if (bi == bj) {
        acc += prior_block(bi).h;
        if (t > 0u) {
            let s = smooth_pair(k, 0u, bi);
            acc += transpose(s.jb) * s.jb;
        }
        if (t + 1u < takes[k].frames) {
            let s = smooth_pair(k, 1u, bi);
            acc += transpose(s.ja) * s.ja;
        }
    }
    let o = (f * params.pairs + p) * 9u;
    for (var r = 0u; r < 3u; r++) {
        for (var c = 0u; c < 3u; c++) {
            hsp[o + 3u * r + c] = acc[c][r];
        }
    }
}

// Block b's rows of the border, betas l0..l0 + 4.
fn task_border(f: u32, b: u32, l0: u32) {
    var acc: array<vec3<f32>, 4>;
    let e0 = tables[params.t_block_start + b];
    let e1 = tables[params.t_block_start + b + 1u];
    for (var i = e0; i < e1; i++) {
        let e = tables[params.t_block_entries + i];
        let kp = entry_point_of(e);
        if (!has_info(kp)) {
            continue;
        }
        let a = transpose(load_jac(f, e)) * m_of(kp);
        for (var q = 0u; q < 4u; q++) {
            acc[q] += a * load_jbeta(f, kp, l0 + q);
        }
    }
    let o = f * FRAME_DIM * BETA_DIM;
    for (var q = 0u; q < 4u; q++) {
        for (var r = 0u; r < 3u; r++) {
            hb[o + (3u * b + r) * BETA_DIM + l0 + q] = acc[q][r];
        }
    }
}

// Entry (a, c), a <= c, of the frame's share of H_bb (task: the upper triangle in row order).
fn task_hbb(f: u32, task: u32) {
    var rest = task;
    var a = 0u;
    loop {
        let n = BETA_DIM - a;
        if (rest < n) {
            break;
        }
        rest -= n;
        a++;
    }
    let c = a + rest;
    var s = 0.0;
    for (var kp = 0u; kp < NUM_POINTS; kp++) {
        if (has_info(kp)) {
            s += dot(load_jbeta(f, kp, a), m_of(kp) * load_jbeta(f, kp, c));
        }
    }
    partial[f * PARTIAL_STRIDE + a * BETA_DIM + c] = s;
    partial[f * PARTIAL_STRIDE + c * BETA_DIM + a] = s;
}

// The gradient of block b (zero when inactive).
fn task_grad(k: u32, t: u32, f: u32, b: u32, blocks: u32) {
    var g = vec3<f32>(0.0);
    if (b < blocks) {
        let e0 = tables[params.t_block_start + b];
        let e1 = tables[params.t_block_start + b + 1u];
        for (var i = e0; i < e1; i++) {
            let e = tables[params.t_block_entries + i];
            let kp = entry_point_of(e);
            if (has_info(kp)) {
                g += transpose(load_jac(f, e)) * wg_bk[kp];
            }
        }
        g += prior_block(b).g + prior_grad(b).xyz;
        if (t > 0u) {
            let s = smooth_pair(k, 0u, b);
            g += transpose(s.jb) * s.r;
        }
        if (t + 1u < takes[k].frames) {
            let s = smooth_pair(k, 1u, b);
            g += transpose(s.ja) * s.r;
        }
    }
    for (var r = 0u; r < 3u; r++) {
        grad[f * FRAME_DIM + 3u * b + r] = g[r];
    }
}

fn task_grad_beta(f: u32, l: u32) {
    var s = 0.0;
    for (var kp = 0u; kp < NUM_POINTS; kp++) {
        if (has_info(kp)) {
            s += dot(load_jbeta(f, kp, l), wg_bk[kp]);
        }
    }
    partial[f * PARTIAL_STRIDE + PARTIAL_GB + l] = s;
}

// The smoothness coupling H_{t,t+1} of block b (zero when inactive or at the take's end).
fn task_off(k: u32, t: u32, f: u32, b: u32, blocks: u32) {
    var m = Z3;
    if (b < blocks && t + 1u < takes[k].frames) {
        let s = smooth_pair(k, 1u, b);
        m = transpose(s.ja) * s.jb;
    }
    for (var r = 0u; r < 3u; r++) {
        for (var c = 0u; c < 3u; c++) {
            off[f * OFF_FLOATS + 9u * b + 3u * r + c] = m[c][r];
        }
    }
}

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let slot = uniform_frame_slot(LIST_LIN, wg, nwg, lid);
    if (slot.w == 0u) {
        return;
    }
    let k = slot.x;
    let t = slot.y;
    let f = slot.z;
    let st = uniform_stage(k, lid);
    let blocks = st.x;
    let betas = st.y != 0u;
    let robust = stage_of(k).robust_mult;
    kinematics(k, t, f, lid, betas);
    var cost = 0.0;
    for (var kp = lid; kp < NUM_POINTS; kp += WG) {
        let info = point_info(k, t, kp, point_pos(k, kp), st.w, robust);
        wg_md[kp] = info.diag;
        wg_mo[kp] = info.offd;
        wg_bk[kp] = info.b;
        cost += info.cost;
    }
    for (var b = lid; b < BLOCKS; b += WG) {
        cost += block_cost(k, t, b);
    }
    workgroupBarrier();
    // Every Jacobian block once.
    for (var e = lid; e < params.entries; e += WG) {
        let kp = entry_point_of(e);
        let b = entry_block(e);
        if (b < blocks && has_info(kp)) {
            store_jac(f, e, jac_block(k, kp, b));
        }
    }
    if (betas) {
        for (var task = lid; task < NUM_POINTS * BETA_DIM; task += WG) {
            let kp = task / BETA_DIM;
            let l = task % BETA_DIM;
            if (has_info(kp)) {
                let v = jac_point_beta(f, kp, l);
                let o = jbeta_index(f, kp, l);
                jac[o] = v.x;
                jac[o + 1u] = v.y;
                jac[o + 2u] = v.z;
            }
        }
    }
    storageBarrier();
    workgroupBarrier();
    let np = st.z;
    var nb = 0u;
    if (betas) {
        nb = blocks * 4u;
    }
    let nh = select(0u, HBB_TASKS, betas);
    let ng = select(0u, BETA_DIM, betas);
    let total = np + nb + nh + BLOCKS + ng + BLOCKS;
    for (var task = lid; task < total; task += WG) {
        if (task < np) {
            task_pair(k, t, f, task);
        } else if (task < np + nb) {
            let q = task - np;
            task_border(f, q / 4u, 4u * (q % 4u));
        } else if (task < np + nb + nh) {
            task_hbb(f, task - np - nb);
        } else if (task < np + nb + nh + BLOCKS) {
            task_grad(k, t, f, task - np - nb - nh, blocks);
        } else if (task < np + nb + nh + BLOCKS + ng) {
            task_grad_beta(f, task - np - nb - nh - BLOCKS);
        } else {
            task_off(k, t, f, task - np - nb - nh - BLOCKS - ng, blocks);
        }
    }
    let sum = workgroup_sum(lid, cost);
    if (lid == 0u) {
        partial[f * PARTIAL_STRIDE + PARTIAL_COST] = sum;
    }
}
