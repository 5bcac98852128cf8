// The fit's normal equations, one workgroup per frame: forward kinematics, the data terms of the
// 68 fit points (as 3 x 3 information and gradient on each point's position), then
// J^T M J and J^T b for every pair of active blocks, the border to the betas, the frame's share of
// H_bb and g_b, priors and smoothness (twin of fit::system::frame_blocks). Writes the layout of
// backend/gpu/fit_solve.rs.
// #include common.wgsl
// #include rotation.wgsl
// #include camera.wgsl
// #include smplh.wgsl
// #include fit/params.wgsl
// #include fit/layout.wgsl
// #include fit/kinematics.wgsl
// #include fit/terms.wgsl
// #include fit/prior.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> state: array<f32>;
@group(0) @binding(2) var<storage, read> model_f: array<f32>;
@group(0) @binding(3) var<storage, read> model_u: array<u32>;
@group(0) @binding(4) var<storage, read> data: array<f32>;
@group(0) @binding(5) var<storage, read> cams: array<Cam>;
@group(0) @binding(6) var<storage, read_write> scratch: array<f32>;
// This chunk's frame blocks.
@group(0) @binding(7) var<storage, read_write> blocks: array<f32>;
@group(0) @binding(8) var<storage, read_write> grad: array<f32>;
@group(0) @binding(9) var<storage, read_write> off: array<f32>;
@group(0) @binding(10) var<storage, read_write> partial: array<f32>;

var<workgroup> wg_px: array<vec3<f32>, 68>;
var<workgroup> wg_m: array<mat3x3<f32>, 68>;
var<workgroup> wg_b: array<vec3<f32>, 68>;

const PAIRS: u32 = 1431u;      // 53 * 54 / 2
const BORDER_TASKS: u32 = 212u; // 53 blocks x 4 groups of 4 betas
const HBB_TASKS: u32 = 136u;    // 16 * 17 / 2
const GRAD_TASKS: u32 = 69u;    // 53 blocks + 16 betas
const OFF_TASKS: u32 = 53u;

fn has_info(k: u32) -> bool {
    let m = wg_m[k];
    return dot(m[0], m[0]) + dot(m[1], m[1]) + dot(m[2], m[2]) > 0.0;
}

fn write_block(lt: u32, bi: u32, bj: u32, m: mat3x3<f32>) {
    let base = lt * FRAME_FLOATS;
    for (var r = 0u; r < 3u; r++) {
        for (var c = 0u; c < 3u; c++) {
            blocks[base + (3u * bi + r) * FRAME_DIM + 3u * bj + c] = m[c][r];
            blocks[base + (3u * bj + c) * FRAME_DIM + 3u * bi + r] = m[c][r];
        }
    }
}

// (pair index) -> (bi, bj) with bi <= bj.
fn pair_of(p: u32) -> vec2<u32> {
    var rest = p;
    var bi = 0u;
    loop {
        let n = BLOCKS - bi;
        if (rest < n) {
            break;
        }
        rest -= n;
        bi++;
    }
    return vec2<u32>(bi, bi + rest);
}

fn task_pair(t: u32, lt: u32, p: u32) -> f32 {
    let ij = pair_of(p);
    let bi = ij.x;
    let bj = ij.y;
    var acc = Z3;
    var cost = 0.0;
    if (block_active(bi) && block_active(bj)) {
        for (var k = 0u; k < NUM_POINTS; k++) {
            if (!point_dep(k, bi) || !point_dep(k, bj) || !has_info(k)) {
                continue;
            }
            acc += transpose(jac_block(k, bi)) * wg_m[k] * jac_block(k, bj);
        }
        acc += prior_pair(bi, bj);
        if (bi == bj) {
            let q = prior_block(bi);
            acc += q.h;
            cost += q.cost;
            if (t > 0u) {
                let s = smooth_pair(0u, bi);
                acc += transpose(s.jb) * s.jb;
            }
            if (t + 1u < params.frames) {
                let s = smooth_pair(1u, bi);
                acc += transpose(s.ja) * s.ja;
            }
        }
    } else if (bi == bj) {
        cost += prior_block(bi).cost;
    }
    write_block(lt, bi, bj, acc);
    return cost;
}

fn task_border(lt: u32, task: u32) {
    let b = task / 4u;
    let l0 = 4u * (task % 4u);
    var acc: array<vec3<f32>, 4>;
    if (block_active(b) && params.active_betas != 0u) {
        for (var k = 0u; k < NUM_POINTS; k++) {
            if (!point_dep(k, b) || !has_info(k)) {
                continue;
            }
            let a = transpose(jac_block(k, b)) * wg_m[k];
            for (var i = 0u; i < 4u; i++) {
                acc[i] += a * jac_point_beta(lt, k, l0 + i);
            }
        }
    }
    let base = lt * FRAME_FLOATS + FRAME_DIM * FRAME_DIM;
    for (var i = 0u; i < 4u; i++) {
        for (var r = 0u; r < 3u; r++) {
            blocks[base + (3u * b + r) * BETA_DIM + l0 + i] = acc[i][r];
        }
    }
}

fn task_hbb(t: u32, lt: u32, task: u32) {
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
    if (params.active_betas != 0u) {
        for (var k = 0u; k < NUM_POINTS; k++) {
            if (!has_info(k)) {
                continue;
            }
            s += dot(jac_point_beta(lt, k, a), wg_m[k] * jac_point_beta(lt, k, c));
        }
    }
    let base = t * PARTIAL_STRIDE;
    partial[base + a * BETA_DIM + c] = s;
    partial[base + c * BETA_DIM + a] = s;
}

fn task_grad(t: u32, lt: u32, task: u32) -> f32 {
    var cost = 0.0;
    if (task < BLOCKS) {
        let b = task;
        var g = vec3<f32>(0.0);
        if (block_active(b)) {
            for (var k = 0u; k < NUM_POINTS; k++) {
                if (!point_dep(k, b) || !has_info(k)) {
                    continue;
                }
                g += transpose(jac_block(k, b)) * wg_b[k];
            }
            g += prior_block(b).g;
            if (t > 0u) {
                let s = smooth_pair(0u, b);
                g += transpose(s.jb) * s.r;
            }
            if (t + 1u < params.frames) {
                let s = smooth_pair(1u, b);
                g += transpose(s.ja) * s.r;
            }
        }
        let pg = prior_grad(b);
        cost += pg.w;
        if (!block_active(b)) {
            g = vec3<f32>(0.0);
        } else {
            g += pg.xyz;
        }
        for (var r = 0u; r < 3u; r++) {
            grad[t * FRAME_DIM + 3u * b + r] = g[r];
        }
    } else {
        let l = task - BLOCKS;
        var s = 0.0;
        if (params.active_betas != 0u) {
            for (var k = 0u; k < NUM_POINTS; k++) {
                if (has_info(k)) {
                    s += dot(jac_point_beta(lt, k, l), wg_b[k]);
                }
            }
        }
        partial[t * PARTIAL_STRIDE + 256u + l] = s;
    }
    return cost;
}

fn task_off(t: u32, b: u32) -> f32 {
    if (t + 1u >= params.frames) {
        return 0.0;
    }
    let s = smooth_pair(1u, b);
    var m = Z3;
    if (block_active(b)) {
        m = transpose(s.ja) * s.jb;
    }
    for (var r = 0u; r < 3u; r++) {
        for (var c = 0u; c < 3u; c++) {
            off[(t * BLOCKS + b) * 9u + 3u * r + c] = m[c][r];
        }
    }
    return dot(s.r, s.r);
}

@compute @workgroup_size(128)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let lt = group_index(wg, nwg);
    // Uniform control flow: every thread of a workgroup sees the same lt.
    let live = lt < params.chunk_frames;
    let t = params.chunk_start + min(lt, max(params.chunk_frames, 1u) - 1u);
    kinematics(t, lt, lid, live);
    var cost = 0.0;
    for (var k = lid; k < NUM_POINTS; k += WG) {
        let x = point_pos(k);
        wg_px[k] = x;
        let info = point_info(t, lt, k, x);
        wg_m[k] = info.m;
        wg_b[k] = info.b;
        cost += info.cost;
    }
    storageBarrier();
    workgroupBarrier();
    if (live) {
        for (var task = lid; task < PAIRS + BORDER_TASKS + HBB_TASKS + GRAD_TASKS + OFF_TASKS; task += WG) {
            if (task < PAIRS) {
                cost += task_pair(t, lt, task);
            } else if (task < PAIRS + BORDER_TASKS) {
                task_border(lt, task - PAIRS);
            } else if (task < PAIRS + BORDER_TASKS + HBB_TASKS) {
                task_hbb(t, lt, task - PAIRS - BORDER_TASKS);
            } else if (task < PAIRS + BORDER_TASKS + HBB_TASKS + GRAD_TASKS) {
                cost += task_grad(t, lt, task - PAIRS - BORDER_TASKS - HBB_TASKS);
            } else {
                cost += task_off(t, task - PAIRS - BORDER_TASKS - HBB_TASKS - GRAD_TASKS);
            }
        }
    }
    let total = workgroup_sum(lid, cost);
    if (live && lid == 0u) {
        partial[t * PARTIAL_STRIDE + 272u] = total;
    }
}
