// PCG setup: the explicit inverses of the preconditioner (layout in pcg_blocks.wgsl) and the
// initial residual r = -g over the active unknowns.
// - Entry `frames` (one workgroup per frame of the chunk, one thread per row): D_t^-1 of the damped
//   active frame block (Cholesky factor, then its inverse, in place) and r_t.
// - Entry `border` (one workgroup per frame it takes, one thread per row; only when the border is
//   kept): one pass of the frames' sweep on the 16 columns of B, W_t = D_t^-1 (B_t - coupling to
//   the neighbours' W), and the frame's share B_t^T W_t of the Schur complement (upper triangle,
//   SHARE_FLOATS per frame, into `shares`; the frame's last pass leaves the final share).
// - Entry `betas` (one workgroup, after every chunk): S = H_bb + damping - sum_t B_t^T W_t (the
//   identity when the betas are inactive, no shares unless params.border), then S^-1 in place;
//   r_b.
// A pivot that is not positive sets STATUS_NOT_PD (the factor continues with pivot 1).
// #include common.wgsl
// #include fit/system.wgsl
// #include fit/pcg.wgsl
// #include fit/pcg_blocks.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
// The chunk's frame blocks (`frames`, `border`) or H_bb (`betas`).
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> act: array<u32>;
@group(0) @binding(3) var<storage, read> grad: array<f32>;
// The chunk's inverses (`frames`, `border`) or S^-1 (`betas`).
@group(0) @binding(4) var<storage, read_write> inv: array<f32>;
@group(0) @binding(5) var<storage, read_write> r: array<f32>;
@group(0) @binding(6) var<storage, read_write> scalars: array<f32>;
@group(0) @binding(7) var<storage, read_write> shares: array<f32>;
@group(0) @binding(8) var<storage, read> off: array<f32>;
// The inverses of the chunks before and after this one (`border`; a stand-in where none).
@group(0) @binding(9) var<storage, read> inv_prev: array<f32>;
@group(0) @binding(10) var<storage, read> inv_next: array<f32>;

// A frame's share of the Schur complement: the upper triangle of B_t^T W_t, row by row.
const SHARE_FLOATS: u32 = 136u;

// Slot of entry (a, c), a <= c, in a share: row a starts after the 16 + 15 + ... + (17 - a) before.
fn share_index(a: u32, c: u32) -> u32 {
    return a * (2u * BETA_DIM - 1u - a) / 2u + c;
}

// The entry (a, c) of slot k.
fn share_entry(k: u32) -> vec2<u32> {
    var a = 0u;
    var rest = k;
    while (rest >= BETA_DIM - a) {
        rest -= BETA_DIM - a;
        a++;
    }
    return vec2<u32>(a, a + rest);
}

var<workgroup> pivot: f32;
var<workgroup> column: array<f32, ROWS>;
// The right-hand sides of a border pass, 159 x 16 row-major.
var<workgroup> rhs: array<f32, 2544>;

// In place on the n x n row-major block inv[base..]: thread i owns row i (all threads of the
// workgroup call it). Right-looking Cholesky: at step k thread k takes the pivot, rows below scale
// column k and update their own rows with it; the factor L is left in the lower triangle.
fn cholesky(i: u32, n: u32, base: u32) {
    let own = i < n;
    for (var k = 0u; k < n; k++) {
        if (i == k) {
            var d = inv[base + k * n + k];
            if (!(d > 0.0 && d < 3.0e38)) {
                scalars[S_STATUS] = STATUS_NOT_PD;
                d = 1.0;
            }
            d = sqrt(d);
            inv[base + k * n + k] = d;
            pivot = d;
        }
        workgroupBarrier();
        var c = 0.0;
        if (own && i > k) {
            c = inv[base + i * n + k] / pivot;
            inv[base + i * n + k] = c;
            column[i] = c;
        }
        workgroupBarrier();
        if (own && i > k) {
            let row = base + i * n;
            for (var j = k + 1u; j <= i; j++) {
                inv[row + j] -= c * column[j];
            }
        }
    }
    storageBarrier();
}

// (L L^T)^-1 in place from the factor L of cholesky(), both triangles. Thread j forms column j of
// L^-1 by forward substitution into row j of the upper triangle (L's diagonal kept in `column`),
// then thread i forms row i of L^-T L^-1 below the diagonal from those rows, and mirrors it.
fn invert_factor(i: u32, n: u32, base: u32) {
    let own = i < n;
    if (own) {
        column[i] = inv[base + i * n + i];
    }
    workgroupBarrier();
    if (own) {
        // U[j][k] = (L^-1)[k][j], k >= j: U[j][k] = -(sum_{m=j}^{k-1} L[k][m] U[j][m]) / L[k][k].
        let j = i;
        inv[base + j * n + j] = 1.0 / column[j];
        for (var k = j + 1u; k < n; k++) {
            var s = 0.0;
            for (var m = j; m < k; m++) {
                s += inv[base + k * n + m] * inv[base + j * n + m];
            }
            inv[base + j * n + k] = -s / column[k];
        }
    }
    storageBarrier();
    // (L^-T L^-1)[i][j] = sum_{k >= max(i, j)} U[i][k] U[j][k].
    var d = 0.0;
    if (own) {
        for (var j = 0u; j < i; j++) {
            var s = 0.0;
            for (var k = i; k < n; k++) {
                s += inv[base + i * n + k] * inv[base + j * n + k];
            }
            inv[base + i * n + j] = s;
        }
        for (var k = i; k < n; k++) {
            d += inv[base + i * n + k] * inv[base + i * n + k];
        }
    }
    storageBarrier();
    if (own) {
        for (var j = i + 1u; j < n; j++) {
            inv[base + i * n + j] = inv[base + j * n + i];
        }
        inv[base + i * n + i] = d;
    }
    storageBarrier();
}

// The damped active frame block of local frame f into the inverse slot: thread i writes row i
// (inactive rows and columns the identity) and r_t[i].
fn load_frame(i: u32, f: u32, t: u32) {
    let ai = act[i] != 0u;
    let row = inv_index(f, i, 0u);
    for (var j = 0u; j < FRAME_DIM; j++) {
        var a = 0.0;
        if (j == i) {
            a = select(1.0, src[h_index(f, i, i)] * (1.0 + params.lambda) + params.eps, ai);
        } else if (ai && act[j] != 0u) {
            a = src[h_index(f, i, j)];
        }
        inv[row + j] = a;
    }
    r[t * FRAME_DIM + i] = select(0.0, -grad[t * FRAME_DIM + i], ai);
}

// Entry (i, a) of the active border B_t of local frame f (zero where inactive).
fn border_entry(f: u32, i: u32, a: u32) -> f32 {
    let keep = act[ACTIVE_BETAS] != 0u && act[i] != 0u;
    return select(0.0, src[hb_index(f, i, a)], keep);
}

@compute @workgroup_size(ROWS)
fn frames(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = chunk_frame(wg, nwg);
    if (f >= params.chunk) {
        return;
    }
    let t = params.frame0 + f;
    if (li < FRAME_DIM) {
        load_frame(li, f, t);
    }
    let base = inv_index(f, 0u, 0u);
    cholesky(li, FRAME_DIM, base);
    invert_factor(li, FRAME_DIM, base);
}

// W_u[i][a] of frame u of the take, a neighbour of this chunk's frames.
fn neighbour_w(u: u32, i: u32, a: u32) -> f32 {
    if (u < params.frame0) {
        return inv_prev[w_index(params.chunk - 1u, i, a)];
    }
    let f = u - params.frame0;
    if (f >= params.chunk) {
        return inv_next[w_index(0u, i, a)];
    }
    return inv[w_index(f, i, a)];
}

@compute @workgroup_size(ROWS)
fn border(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) li: u32) {
    let f = chunk_frame(wg, nwg);
    if (f >= params.chunk) {
        return;
    }
    let t = params.frame0 + f;
    // Row i of B_t - coupling(W of the neighbours).
    if (li < FRAME_DIM) {
        let i = li;
        let b = i - i % 3u;
        for (var a = 0u; a < BETA_DIM; a++) {
            var y = border_entry(f, i, a);
            if (params.mode == SWEEP_COUPLED) {
                var prev = vec3<f32>(0.0);
                var next = vec3<f32>(0.0);
                for (var c = 0u; c < 3u; c++) {
                    if (t > 0u) {
                        prev[c] = neighbour_w(t - 1u, b + c, a);
                    }
                    if (t + 1u < params.frames) {
                        next[c] = neighbour_w(t + 1u, b + c, a);
                    }
                }
                y -= coupling(t, i / 3u, i % 3u, prev, next);
            }
            rhs[i * BETA_DIM + a] = select(0.0, y, act[i] != 0u);
        }
    }
    workgroupBarrier();
    // W_t[i][a] = sum_j D^-1[j][i] rhs[j][a] (D^-1 symmetric: threads read along rows).
    if (li < FRAME_DIM) {
        var w: array<f32, BETA_DIM>;
        for (var j = 0u; j < FRAME_DIM; j++) {
            let d = inv[inv_index(f, j, li)];
            for (var a = 0u; a < BETA_DIM; a++) {
                w[a] += d * rhs[j * BETA_DIM + a];
            }
        }
        for (var a = 0u; a < BETA_DIM; a++) {
            inv[w_index(f, li, a)] = w[a];
        }
    }
    storageBarrier();
    // Thread k < SHARE_FLOATS: entry (a, c), a <= c, of B_t^T W_t.
    if (li < SHARE_FLOATS) {
        let ac = share_entry(li);
        var s = 0.0;
        for (var i = 0u; i < FRAME_DIM; i++) {
            s += border_entry(f, i, ac.x) * inv[w_index(f, i, ac.y)];
        }
        shares[t * SHARE_FLOATS + li] = s;
    }
}

// Thread (a, c) = (li / 16, li % 16) forms S[a][c], then the workgroup inverts S in place.
@compute @workgroup_size(REDUCE)
fn betas(@builtin(local_invocation_index) li: u32) {
    let a = li / BETA_DIM;
    let c = li % BETA_DIM;
    let ab = act[ACTIVE_BETAS] != 0u;
    var s = select(0.0, src[li], ab);
    if (a == c) {
        s = select(1.0, s * (1.0 + params.lambda) + params.eps, ab);
    }
    if (ab && params.border != 0u) {
        let k = share_index(min(a, c), max(a, c));
        for (var t = 0u; t < params.frames; t++) {
            s -= shares[t * SHARE_FLOATS + k];
        }
    }
    inv[li] = s;
    let nb = params.frames * FRAME_DIM;
    if (li < BETA_DIM) {
        r[nb + li] = select(0.0, -grad[nb + li], ab);
    }
    storageBarrier();
    cholesky(li, BETA_DIM, 0u);
    invert_factor(li, BETA_DIM, 0u);
}
