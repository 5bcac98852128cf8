// The exact solve of the damped normal equations (twin of fit/solve.rs): per take, the frames are
// eliminated from both ends at once (`sweep`, one dispatch per step, one workgroup per take and
// direction: frames 0..m top-down, frames T-1..m+1 bottom-up, m = T / 2), the middle frame
// absorbs both (`middle`), then back-substitution outwards (`back`, one dispatch per step); the
// betas' border through its 16 x 16 Schur complement (`border_share` per frame, `border` per
// take). Frame t's elimination (one dispatch): D_t = damped H_tt (from the sparse pattern
// blocks) - E^T F_p E for the eliminated neighbour p (E = H_{p,t}), R_t = [B_t | -g_t] - E^T Z_p,
// then D_t is factored and inverted in place (F_t, packed in `inv`) and Z_t = F_t R_t goes to `z`
// (n x 17, row-major). Back-substitution overwrites Z_t with X_t = Z_t - F_t (H_{t,q} X_q). A
// block that is not positive definite marks the take's `fail` slot, which makes the round's
// candidate cost infinite (a rejected step).
// #include fit/frame.wgsl
// #include fit/dense.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read> lm: array<LmState>;
@group(0) @binding(4) var<storage, read> lists: array<u32>;
@group(0) @binding(5) var<storage, read> tables: array<u32>;
@group(0) @binding(6) var<storage, read> hsp: array<f32>;
@group(0) @binding(7) var<storage, read> hb: array<f32>;
@group(0) @binding(8) var<storage, read> grad: array<f32>;
@group(0) @binding(9) var<storage, read> off: array<f32>;
@group(0) @binding(10) var<storage, read_write> inv: array<f32>;
@group(0) @binding(11) var<storage, read_write> z: array<f32>;
@group(0) @binding(12) var<storage, read_write> partial: array<f32>;
@group(0) @binding(13) var<storage, read_write> takesum: array<f32>;
@group(0) @binding(14) var<storage, read_write> fail: array<u32>;
@group(0) @binding(15) var<storage, read> xs: array<f32>;
@group(0) @binding(16) var<storage, read_write> ys: array<f32>;
// Per solve unit (2 per take), the inverse's scratch (PACKED_DIM).
@group(0) @binding(18) var<storage, read_write> work: array<f32>;
// Per frame, the scale of every unknown (fit::solve: the square root of its damped diagonal).
@group(0) @binding(17) var<storage, read_write> scale: array<f32>;

// The step of the sweep or back-substitution this dispatch takes (one dispatch per step).
@group(1) @binding(0) var<storage, read> step: StepParams;

// The right-hand sides of the frame being eliminated (n x 17), or H_{t,q} X_q in `back`.
var<workgroup> wg_rhs: array<f32, RHS_FLOATS>;
var<workgroup> wg_take: vec4<u32>;
// The frame's scales while its block is assembled.
var<workgroup> wg_col: array<f32, FRAME_DIM>;

fn z_index(f: u32, i: u32, c: u32) -> u32 {
    return f * RHS_FLOATS + i * RHS_COLS + c;
}

// (frames, first global frame, middle frame, 0) of take k, uniform across the workgroup.
fn uniform_take(k: u32, lid: u32) -> vec4<u32> {
    if (lid == 0u) {
        let tk = takes[k];
        wg_take = vec4<u32>(tk.frames, tk.frame0, tk.frames / 2u, 0u);
    }
    return workgroupUniformLoad(&wg_take);
}

// Block b of the scaled H_{a,c} (entry (r, q) divided by the scales of unknown 3 b + r of frame
// a and 3 b + q of frame c) for neighbouring frames a and c of the take starting at frame f0.
fn coupling(f0: u32, a: u32, c: u32, b: u32) -> mat3x3<f32> {
    var src = f0 + a;
    if (c + 1u == a) {
        src = f0 + c;
    }
    let o = src * OFF_FLOATS + 9u * b;
    // Stored row-major: m[col][row] = off[o + 3 row + col].
    var m = mat3x3<f32>(vec3<f32>(off[o], off[o + 3u], off[o + 6u]), vec3<f32>(off[o + 1u], off[o + 4u], off[o + 7u]),
                        vec3<f32>(off[o + 2u], off[o + 5u], off[o + 8u]));
    if (c + 1u == a) {
        m = transpose(m);
    }
    let sa = vec3<f32>(scale[(f0 + a) * FRAME_DIM + 3u * b], scale[(f0 + a) * FRAME_DIM + 3u * b + 1u],
                       scale[(f0 + a) * FRAME_DIM + 3u * b + 2u]);
    let sc = vec3<f32>(scale[(f0 + c) * FRAME_DIM + 3u * b], scale[(f0 + c) * FRAME_DIM + 3u * b + 1u],
                       scale[(f0 + c) * FRAME_DIM + 3u * b + 2u]);
    return mat3x3<f32>(m[0] / (sa * sc.x), m[1] / (sa * sc.y), m[2] / (sa * sc.z));
}

// The scale of beta a of take k at damping lambda (square root of its damped diagonal).
fn beta_scale(k: u32, a: u32, lambda: f32) -> f32 {
    return damped_scale(takesum[k * TAKESUM_STRIDE + a * BETA_DIM + a], lambda);
}

// D_t -= E^T F_p E and R_t -= E^T Z_p for the eliminated neighbour p of frame t (E = H_{p,t}).
fn absorb(f0: u32, t: u32, p: u32, n: u32, blocks: u32, base: u32, lid: u32) {
    let pbase = (f0 + p) * PACKED_DIM;
    let nbp = blocks * (blocks + 1u) / 2u;
    for (var q = lid; q < nbp; q += WG_D) {
        let bi = tri_row(q);
        let bj = q - bi * (bi + 1u) / 2u;
        var fm = Z3;
        for (var r = 0u; r < 3u; r++) {
            for (var c = 0u; c < 3u; c++) {
                fm[c][r] = sym(pbase, 3u * bi + r, 3u * bj + c);
            }
        }
        let s = transpose(coupling(f0, p, t, bi)) * fm * coupling(f0, p, t, bj);
        for (var r = 0u; r < 3u; r++) {
            for (var c = 0u; c < 3u; c++) {
                let i = 3u * bi + r;
                let j = 3u * bj + c;
                if (j <= i) {
                    inv[base + packed(i, j)] -= s[c][r];
                }
            }
        }
    }
    for (var q = lid; q < blocks * RHS_COLS; q += WG_D) {
        let b = q / RHS_COLS;
        let c = q % RHS_COLS;
        let zp = vec3<f32>(z[z_index(f0 + p, 3u * b, c)], z[z_index(f0 + p, 3u * b + 1u, c)],
                           z[z_index(f0 + p, 3u * b + 2u, c)]);
        let v = transpose(coupling(f0, p, t, b)) * zp;
        for (var r = 0u; r < 3u; r++) {
            wg_rhs[(3u * b + r) * RHS_COLS + c] -= v[r];
        }
    }
    storageBarrier();
}

const NO_FRAME: u32 = 0xffffffffu;

// Eliminates frame t of take k (first global frame f0) after its eliminated neighbours pa and pb
// (NO_FRAME for none); `st` = (blocks, betas, pairs, _): D_t assembled, damped and absorbed, its
// Cholesky factor, then F_t = D_t^-1 in `inv` (scratch slot `unit` of `work`) and Z_t = F_t R_t
// in `z`. False when D_t is not positive definite (F_t and Z_t are then garbage).
fn eliminate(k: u32, f0: u32, t: u32, st: vec4<u32>, pa: u32, pb: u32, unit: u32, lid: u32) -> bool {
    let f = f0 + t;
    let n = 3u * st.x;
    let base = f * PACKED_DIM;
    let lambda = lm[k].lambda;
    for (var q = lid; q < packed(n, 0u); q += WG_D) {
        inv[base + q] = 0.0;
    }
    // The scales: the square roots of the damped diagonal (diagonal blocks are stored pairs).
    for (var i = lid; i < n; i += WG_D) {
        let b = i / 3u;
        let dp = tables[params.t_diag + b];
        let h = hsp[(f * params.pairs + dp) * 9u + 4u * (i % 3u)];
        let sc = damped_scale(h, lambda);
        scale[f * FRAME_DIM + i] = sc;
        wg_col[i] = sc;
    }
    storageBarrier();
    workgroupBarrier();
    // The stage's pattern blocks, into the lower triangle.
    for (var p = lid; p < st.z; p += WG_D) {
        let pr = tables[params.t_pairs + p];
        let bi = pr & 0xffffu;
        let bj = pr >> 16u;
        let o = (f * params.pairs + p) * 9u;
        for (var r = 0u; r < 3u; r++) {
            for (var c = 0u; c < 3u; c++) {
                let i = 3u * bj + c;
                let j = 3u * bi + r;
                if (j < i) {
                    inv[base + packed(i, j)] = hsp[o + 3u * r + c] / (wg_col[i] * wg_col[j]);
                }
            }
        }
    }
    storageBarrier();
    // The scaled damped diagonal is 1.
    for (var i = lid; i < n; i += WG_D) {
        inv[base + packed(i, i)] = 1.0;
    }
    for (var q = lid; q < n * RHS_COLS; q += WG_D) {
        let i = q / RHS_COLS;
        let c = q % RHS_COLS;
        var v = 0.0;
        if (c < BETA_DIM) {
            if (st.y != 0u) {
                v = hb[(f * FRAME_DIM + i) * BETA_DIM + c] / (wg_col[i] * beta_scale(k, c, lambda));
            }
        } else {
            v = -grad[f * FRAME_DIM + i] / wg_col[i];
        }
        wg_rhs[q] = v;
    }
    storageBarrier();
    if (pa != NO_FRAME) {
        absorb(f0, t, pa, n, st.x, base, lid);
    }
    if (pb != NO_FRAME) {
        absorb(f0, t, pb, n, st.x, base, lid);
    }
    let ok = cholesky(lid, n, base);
    invert(lid, n, base, unit * PACKED_DIM);
    for (var q = lid; q < rhs_tiles(n); q += WG_D) {
        let i0 = 4u * (q / RHS_TILE_COLS);
        let c0 = 4u * (q % RHS_TILE_COLS);
        let o = sym_times_rhs(base, n, i0, c0);
        let rows = array<vec4<f32>, 4>(o.r0, o.r1, o.r2, o.r3);
        for (var e = 0u; e < 4u; e++) {
            for (var b = 0u; b < 4u; b++) {
                if (i0 + e < n && c0 + b < RHS_COLS) {
                    z[z_index(f, i0 + e, c0 + b)] = rows[e][b];
                }
            }
        }
    }
    return ok;
}

// The frame step `step.step` of unit u (take slot u / 2, direction u % 2) eliminates, and its
// predecessor: (take, t, predecessor or NO_FRAME, 1 if there is such a step).
fn sweep_frame(u: u32, lid: u32) -> vec4<u32> {
    let ts = uniform_take_slot(LIST_SOLVE, u / 2u, lid);
    if (ts.y == 0u) {
        return vec4<u32>(0u);
    }
    let k = ts.x;
    let down = u % 2u == 1u;
    let tk = uniform_take(k, lid);
    var count = tk.z;
    if (down) {
        count = tk.x - tk.z - 1u;
    }
    let s = step.step;
    if (s >= count) {
        return vec4<u32>(0u);
    }
    var t = s;
    var p = s - 1u;
    if (down) {
        t = tk.x - 1u - s;
        p = t + 1u;
    }
    if (s == 0u) {
        p = NO_FRAME;
    }
    return vec4<u32>(k, t, p, 1u);
}

// Step `step.step` of the sweeps: one workgroup per (take, direction) of the takes being solved
// (unit u = 2 i + direction) eliminates frame s (top-down) or T - 1 - s (bottom-up) after its
// predecessor. One frame per dispatch keeps every workgroup short.
@compute @workgroup_size(WG_D)
fn sweep(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let u = group_index(wg, nwg);
    let sf = sweep_frame(u, lid);
    if (sf.w == 0u) {
        return;
    }
    let k = sf.x;
    let st = uniform_stage(k, lid);
    let tk = uniform_take(k, lid);
    let ok = eliminate(k, tk.y, sf.y, st, sf.z, NO_FRAME, u, lid);
    if (lid == 0u) {
        let slot = FAIL_SLOTS * k + u % 2u;
        if (step.step == 0u) {
            fail[slot] = 0u;
        }
        if (!ok) {
            fail[slot] = 1u;
        }
    }
}

// The middle frame m of take slot g and its neighbours: (take, m, m - 1 or NO_FRAME, m + 1 or
// NO_FRAME), with w = 0 when there is no such take.
fn middle_frame(g: u32, lid: u32) -> vec4<u32> {
    let ts = uniform_take_slot(LIST_SOLVE, g, lid);
    if (ts.y == 0u) {
        return vec4<u32>(0u, 0u, NO_FRAME, NO_FRAME);
    }
    let tk = uniform_take(ts.x, lid);
    let m = tk.z;
    var pa = NO_FRAME;
    if (m > 0u) {
        pa = m - 1u;
    }
    var pb = NO_FRAME;
    if (m + 1u < tk.x) {
        pb = m + 1u;
    }
    return vec4<u32>(ts.x, m, pa, pb);
}

// One workgroup per take being solved, after both sweeps: the middle frame absorbs both and is
// eliminated (Z_m = X_m, the start of the back-substitution).
@compute @workgroup_size(WG_D)
fn middle(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let g = group_index(wg, nwg);
    if (uniform_take_slot(LIST_SOLVE, g, lid).y == 0u) {
        return;
    }
    let mf = middle_frame(g, lid);
    let k = mf.x;
    let st = uniform_stage(k, lid);
    let tk = uniform_take(k, lid);
    let ok = eliminate(k, tk.y, mf.y, st, mf.z, mf.w, 2u * g, lid);
    if (lid == 0u) {
        fail[FAIL_SLOTS * k + FAIL_MIDDLE] = select(1u, 0u, ok);
    }
}

// Step `step.step` of the back-substitution, one workgroup per (take, direction): frame
// m - 1 - s (from m + 1 + s) after its neighbour towards the middle frame m.
@compute @workgroup_size(WG_D)
fn back(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let u = group_index(wg, nwg);
    let ts = uniform_take_slot(LIST_SOLVE, u / 2u, lid);
    if (ts.y == 0u) {
        return;
    }
    let k = ts.x;
    let down = u % 2u == 1u;
    let st = uniform_stage(k, lid);
    let tk = uniform_take(k, lid);
    let n = 3u * st.x;
    let f0 = tk.y;
    var count = tk.z;
    if (down) {
        count = tk.x - tk.z - 1u;
    }
    let s = step.step;
    if (s >= count) {
        return;
    }
    var t = tk.z - 1u - s;
    var q = t + 1u;
    if (down) {
        t = tk.z + 1u + s;
        q = t - 1u;
    }
    for (var e = lid; e < st.x * RHS_COLS; e += WG_D) {
        let b = e / RHS_COLS;
        let c = e % RHS_COLS;
        let xq = vec3<f32>(z[z_index(f0 + q, 3u * b, c)], z[z_index(f0 + q, 3u * b + 1u, c)],
                           z[z_index(f0 + q, 3u * b + 2u, c)]);
        let v = coupling(f0, t, q, b) * xq;
        for (var r = 0u; r < 3u; r++) {
            wg_rhs[(3u * b + r) * RHS_COLS + c] = v[r];
        }
    }
    workgroupBarrier();
    let base = (f0 + t) * PACKED_DIM;
    for (var q = lid; q < rhs_tiles(n); q += WG_D) {
        let i0 = 4u * (q / RHS_TILE_COLS);
        let c0 = 4u * (q % RHS_TILE_COLS);
        let o = sym_times_rhs(base, n, i0, c0);
        let rows = array<vec4<f32>, 4>(o.r0, o.r1, o.r2, o.r3);
        for (var e = 0u; e < 4u; e++) {
            for (var b = 0u; b < 4u; b++) {
                if (i0 + e < n && c0 + b < RHS_COLS) {
                    let zi = z_index(f0 + t, i0 + e, c0 + b);
                    z[zi] = z[zi] - rows[e][b];
                }
            }
        }
    }
}

// One workgroup per frame of the takes being solved: its share B_t^T X_t (16 x 17) of the
// betas' Schur complement and right-hand side.
@compute @workgroup_size(WG_D)
fn border_share(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) lid: u32) {
    let slot = uniform_frame_slot(LIST_SOLVE, wg, nwg, lid);
    if (slot.w == 0u) {
        return;
    }
    let k = slot.x;
    let f = slot.z;
    let st = uniform_stage(k, lid);
    if (st.y == 0u) {
        return;
    }
    let n = 3u * st.x;
    let lambda = lm[k].lambda;
    for (var q = lid; q < BETA_DIM * RHS_COLS; q += WG_D) {
        let a = q / RHS_COLS;
        let c = q % RHS_COLS;
        var s = 0.0;
        for (var i = 0u; i < n; i++) {
            s += hb[(f * FRAME_DIM + i) * BETA_DIM + a] / scale[f * FRAME_DIM + i] * z[z_index(f, i, c)];
        }
        partial[f * PARTIAL_STRIDE + q] = s / beta_scale(k, a, lambda);
    }
}

// Sum over the n frames of the take from global frame f0 of partial slot `idx`, in a fixed order
// (blocks of 64 frames, then the blocks).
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

var<workgroup> wg_s: array<f32, 272>;
var<workgroup> wg_db: array<f32, 16>;

// One workgroup per take being solved: S = H_bb + damping - sum_t B_t^T X_t[:, ..16] and
// r_b = -g_b - sum_t B_t^T X_t[:, 16] (both from the frames' shares), db = S^-1 r_b, and the
// candidate's betas (the state's when the betas are not free).
@compute @workgroup_size(WG_D)
fn border(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let g = group_index(wg, nwg);
    let ts = uniform_take_slot(LIST_SOLVE, g, lid);
    if (ts.y == 0u) {
        return;
    }
    let k = ts.x;
    let st = uniform_stage(k, lid);
    let tk = uniform_take(k, lid);
    let bb = betas_base(k);
    let sb = k * TAKESUM_STRIDE;
    if (st.y == 0u) {
        if (lid < BETA_DIM) {
            takesum[sb + TS_DB + lid] = 0.0;
            ys[bb + lid] = xs[bb + lid];
        }
        if (lid == 0u) {
            fail[FAIL_SLOTS * k + FAIL_BORDER] = 0u;
        }
        return;
    }
    let lambda = lm[k].lambda;
    for (var e = lid; e < 272u; e += WG_D) {
        if (e < 256u) {
            let a = e / BETA_DIM;
            let c = e % BETA_DIM;
            var h = 1.0;
            if (a != c) {
                h = takesum[sb + e] / (beta_scale(k, a, lambda) * beta_scale(k, c, lambda));
            }
            wg_s[e] = h - frame_sum(tk.y, tk.x, a * RHS_COLS + c);
        } else {
            let a = e - 256u;
            wg_s[e] = -takesum[sb + TS_GB + a] / beta_scale(k, a, lambda)
                - frame_sum(tk.y, tk.x, a * RHS_COLS + BETA_DIM);
        }
    }
    workgroupBarrier();
    if (lid == 0u) {
        // Symmetrise, then Cholesky in place (lower) and two triangular solves.
        for (var a = 0u; a < BETA_DIM; a++) {
            for (var c = 0u; c < a; c++) {
                let v = 0.5 * (wg_s[a * BETA_DIM + c] + wg_s[c * BETA_DIM + a]);
                wg_s[a * BETA_DIM + c] = v;
            }
        }
        var ok = true;
        for (var c = 0u; c < BETA_DIM; c++) {
            var d = wg_s[c * BETA_DIM + c];
            for (var m = 0u; m < c; m++) {
                d -= wg_s[c * BETA_DIM + m] * wg_s[c * BETA_DIM + m];
            }
            ok = ok && good_pivot(d);
            let p = select(1.0, sqrt(d), good_pivot(d));
            wg_s[c * BETA_DIM + c] = p;
            for (var i = c + 1u; i < BETA_DIM; i++) {
                var v = wg_s[i * BETA_DIM + c];
                for (var m = 0u; m < c; m++) {
                    v -= wg_s[i * BETA_DIM + m] * wg_s[c * BETA_DIM + m];
                }
                wg_s[i * BETA_DIM + c] = v / p;
            }
        }
        for (var i = 0u; i < BETA_DIM; i++) {
            var v = wg_s[256u + i];
            for (var m = 0u; m < i; m++) {
                v -= wg_s[i * BETA_DIM + m] * wg_db[m];
            }
            wg_db[i] = v / wg_s[i * BETA_DIM + i];
        }
        for (var ii = BETA_DIM; ii > 0u; ii--) {
            let i = ii - 1u;
            var v = wg_db[i];
            for (var m = i + 1u; m < BETA_DIM; m++) {
                v -= wg_s[m * BETA_DIM + i] * wg_db[m];
            }
            wg_db[i] = v / wg_s[i * BETA_DIM + i];
        }
        fail[FAIL_SLOTS * k + FAIL_BORDER] = select(1u, 0u, ok);
    }
    workgroupBarrier();
    // The scaled step drives the frames' step; the betas move by the unscaled one.
    if (lid < BETA_DIM) {
        takesum[sb + TS_DB + lid] = wg_db[lid];
        ys[bb + lid] = xs[bb + lid] + wg_db[lid] / beta_scale(k, lid, lambda);
    }
}

// Rows i0..i0 + 4 and columns c0..c0 + 4 of F R, F the packed symmetric n x n matrix at `base`
// and R the n x RHS_COLS right-hand sides in the including kernel's `wg_rhs` (row-major), one
// row per vector; rows past n and columns past RHS_COLS are clamped (garbage, not to be stored).
fn sym_times_rhs(base: u32, n: u32, i0: u32, c0: u32) -> Panel {
    let l = n - 1u;
    let rs = row_starts(base, n, i0);
    let ii = vec4<u32>(min(i0, l), min(i0 + 1u, l), min(i0 + 2u, l), min(i0 + 3u, l));
    let cs = vec4<u32>(min(c0, RHS_COLS - 1u), min(c0 + 1u, RHS_COLS - 1u), min(c0 + 2u, RHS_COLS - 1u),
                       min(c0 + 3u, RHS_COLS - 1u));
    var o0 = vec4<f32>(0.0);
    var o1 = vec4<f32>(0.0);
    var o2 = vec4<f32>(0.0);
    var o3 = vec4<f32>(0.0);
    // Columns j < i0 of the rows lie in the rows themselves; from i0 on, in the rows of j (the
    // panel's own columns read entry by entry).
    for (var j = 0u; j < min(i0, n); j++) {
        let f = vec4<f32>(inv[rs.x + j], inv[rs.y + j], inv[rs.z + j], inv[rs.w + j]);
        let o = j * RHS_COLS;
        let rj = vec4<f32>(wg_rhs[o + cs.x], wg_rhs[o + cs.y], wg_rhs[o + cs.z], wg_rhs[o + cs.w]);
        o0 = fma(vec4<f32>(f.x), rj, o0);
        o1 = fma(vec4<f32>(f.y), rj, o1);
        o2 = fma(vec4<f32>(f.z), rj, o2);
        o3 = fma(vec4<f32>(f.w), rj, o3);
    }
    for (var j = i0; j < min(i0 + 4u, n); j++) {
        let f = vec4<f32>(sym(base, ii.x, j), sym(base, ii.y, j), sym(base, ii.z, j), sym(base, ii.w, j));
        let o = j * RHS_COLS;
        let rj = vec4<f32>(wg_rhs[o + cs.x], wg_rhs[o + cs.y], wg_rhs[o + cs.z], wg_rhs[o + cs.w]);
        o0 = fma(vec4<f32>(f.x), rj, o0);
        o1 = fma(vec4<f32>(f.y), rj, o1);
        o2 = fma(vec4<f32>(f.z), rj, o2);
        o3 = fma(vec4<f32>(f.w), rj, o3);
    }
    for (var j = i0 + 4u; j < n; j++) {
        let rj0 = base + packed(j, 0u);
        let f = vec4<f32>(inv[rj0 + ii.x], inv[rj0 + ii.y], inv[rj0 + ii.z], inv[rj0 + ii.w]);
        let o = j * RHS_COLS;
        let rj = vec4<f32>(wg_rhs[o + cs.x], wg_rhs[o + cs.y], wg_rhs[o + cs.z], wg_rhs[o + cs.w]);
        o0 = fma(vec4<f32>(f.x), rj, o0);
        o1 = fma(vec4<f32>(f.y), rj, o1);
        o2 = fma(vec4<f32>(f.z), rj, o2);
        o3 = fma(vec4<f32>(f.w), rj, o3);
    }
    return Panel(o0, o1, o2, o3);
}

// The 4-column groups of the right-hand sides, and the tiles of sym_times_rhs for an
// n x RHS_COLS product (row groups times column groups).
const RHS_TILE_COLS: u32 = (RHS_COLS + 3u) / 4u;

fn rhs_tiles(n: u32) -> u32 {
    return (n + 3u) / 4u * RHS_TILE_COLS;
}
