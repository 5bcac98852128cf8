// Dense symmetric matrices of the solve, packed lower triangles in the including kernel's `inv`
// binding (twin of fit/solve.rs): entry (i, j), j <= i, at base + packed(i, j). One workgroup of
// WG_D threads works on one matrix; call every function from uniform control flow.
//
// Every product here runs on 4 x 4 register tiles: per step of a dot product a thread loads 4 + 4
// values and makes 16 FMAs from them (the naive one-entry-per-thread loops load 2 values per FMA,
// and on every adapter a load costs several FMAs). The tiles are written out as vec4 variables:
// a per-thread array indexed in a loop lives in scratch memory on some drivers. Rows past n are
// clamped to row n - 1 on reads and never written, so their values only reach other such rows.

const WG_D: u32 = 64u;

fn packed(i: u32, j: u32) -> u32 {
    return i * (i + 1u) / 2u + j;
}

// Entry (i, j) of the packed symmetric matrix at `base`.
fn sym(base: u32, i: u32, j: u32) -> f32 {
    if (j <= i) {
        return inv[base + packed(i, j)];
    }
    return inv[base + packed(j, i)];
}

// Row r of the packed lower triangle that holds linear index q (r (r + 1) / 2 <= q).
fn tri_row(q: u32) -> u32 {
    var r = u32((sqrt(8.0 * f32(q) + 1.0) - 1.0) * 0.5);
    if ((r + 1u) * (r + 2u) / 2u <= q) {
        r += 1u;
    }
    if (r * (r + 1u) / 2u > q) {
        r -= 1u;
    }
    return r;
}

// The 4 x 4 panels along the diagonal (the last one partly past n).
const PANELS: u32 = (FRAME_DIM + 3u) / 4u;

// The factor's diagonal panels (10 entries each, row by row), stored once the factorisation is
// done (the threads read A's panel entries while it runs).
var<workgroup> wg_tri: array<f32, 400>;
var<workgroup> wg_ok: u32;

// Whether a pivot is usable: positive and finite.
fn good_pivot(d: f32) -> bool {
    return d > 0.0 && (bitcast<u32>(d) & 0x7f800000u) != 0x7f800000u;
}

// Rows i0..i0 + 4 of the packed lower triangle at `base`: the start of each row, rows past n
// clamped to n - 1.
fn row_starts(base: u32, n: u32, i0: u32) -> vec4<u32> {
    let l = n - 1u;
    return vec4<u32>(base + packed(min(i0, l), 0u), base + packed(min(i0 + 1u, l), 0u),
                     base + packed(min(i0 + 2u, l), 0u), base + packed(min(i0 + 3u, l), 0u));
}

// Entries j0..j0 + 4 of a row of `inv` that starts at r, those past the row's own index `i`
// (above the diagonal) as 0.
fn inv_row4(r: u32, i: u32, j0: u32) -> vec4<f32> {
    return vec4<f32>(select(0.0, inv[r + min(j0, i)], j0 <= i), select(0.0, inv[r + min(j0 + 1u, i)], j0 + 1u <= i),
                     select(0.0, inv[r + min(j0 + 2u, i)], j0 + 2u <= i), select(0.0, inv[r + min(j0 + 3u, i)], j0 + 3u <= i));
}

// The same in the scratch `work`.
fn work_row4(r: u32, i: u32, j0: u32) -> vec4<f32> {
    return vec4<f32>(select(0.0, work[r + min(j0, i)], j0 <= i), select(0.0, work[r + min(j0 + 1u, i)], j0 + 1u <= i),
                     select(0.0, work[r + min(j0 + 2u, i)], j0 + 2u <= i), select(0.0, work[r + min(j0 + 3u, i)], j0 + 3u <= i));
}

// The lower triangle of a 4 x 4 panel: rows as vectors (entries above the diagonal unused).
struct Panel {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    r3: vec4<f32>,
}

// Panel (i0, i0) of the packed matrix in `inv` (rows past n clamped).
fn load_panel(base: u32, n: u32, i0: u32) -> Panel {
    let l = n - 1u;
    let rs = row_starts(base, n, i0);
    return Panel(inv_row4(rs.x, min(i0, l), i0), inv_row4(rs.y, min(i0 + 1u, l), i0),
                 inv_row4(rs.z, min(i0 + 2u, l), i0), inv_row4(rs.w, min(i0 + 3u, l), i0));
}

// In-place Cholesky factor L (A = L L^T) of the n x n matrix at `base`; false (for the whole
// workgroup) when A is not positive definite in f32. Left-looking by panels of 4 columns, one
// barrier each: a thread takes a chunk of 4 rows below the panel and forms their 4 x 4 block of
// sum_k L_ik L_jk over the columns k left of the panel, together with the panel's own 4 x 4
// (every thread with a chunk factors the panel itself from it, in registers), then the block's
// entries of L. The last panel has a chunk of rows past n so that someone factors it.
fn cholesky(lid: u32, n: u32, base: u32) -> bool {
    if (lid == 0u) {
        wg_ok = 1u;
    }
    let panels = (n + 3u) / 4u;
    for (var p = 0u; p < panels; p++) {
        let j0 = 4u * p;
        let q = row_starts(base, n, j0);
        let chunks = max(1u, (n - min(n, j0 + 4u) + 3u) / 4u);
        for (var c = lid; c < chunks; c += WG_D) {
            let i0 = j0 + 4u + 4u * c;
            let r = row_starts(base, n, i0);
            var a0 = vec4<f32>(0.0);
            var a1 = vec4<f32>(0.0);
            var a2 = vec4<f32>(0.0);
            var a3 = vec4<f32>(0.0);
            var t0 = vec4<f32>(0.0);
            var t1 = vec4<f32>(0.0);
            var t2 = vec4<f32>(0.0);
            var t3 = vec4<f32>(0.0);
            for (var k = 0u; k < j0; k++) {
                let pk = vec4<f32>(inv[q.x + k], inv[q.y + k], inv[q.z + k], inv[q.w + k]);
                a0 = fma(vec4<f32>(inv[r.x + k]), pk, a0);
                a1 = fma(vec4<f32>(inv[r.y + k]), pk, a1);
                a2 = fma(vec4<f32>(inv[r.z + k]), pk, a2);
                a3 = fma(vec4<f32>(inv[r.w + k]), pk, a3);
                t0 = fma(vec4<f32>(pk.x), pk, t0);
                t1 = fma(vec4<f32>(pk.y), pk, t1);
                t2 = fma(vec4<f32>(pk.z), pk, t2);
                t3 = fma(vec4<f32>(pk.w), pk, t3);
            }
            // The panel: A's entries less the sums, factored.
            let ap = load_panel(base, n, j0);
            let d0 = ap.r0.x - t0.x;
            let p0 = select(1.0, sqrt(d0), good_pivot(d0));
            let l10 = (ap.r1.x - t1.x) / p0;
            let l20 = (ap.r2.x - t2.x) / p0;
            let l30 = (ap.r3.x - t3.x) / p0;
            let d1 = ap.r1.y - t1.y - l10 * l10;
            let p1 = select(1.0, sqrt(d1), good_pivot(d1));
            let l21 = (ap.r2.y - t2.y - l20 * l10) / p1;
            let l31 = (ap.r3.y - t3.y - l30 * l10) / p1;
            let d2 = ap.r2.z - t2.z - l20 * l20 - l21 * l21;
            let p2 = select(1.0, sqrt(d2), good_pivot(d2));
            let l32 = (ap.r3.z - t3.z - l30 * l20 - l31 * l21) / p2;
            let d3 = ap.r3.w - t3.w - l30 * l30 - l31 * l31 - l32 * l32;
            let p3 = select(1.0, sqrt(d3), good_pivot(d3));
            if (c == 0u) {
                let o = 10u * p;
                wg_tri[o] = p0;
                wg_tri[o + 1u] = l10;
                wg_tri[o + 2u] = p1;
                wg_tri[o + 3u] = l20;
                wg_tri[o + 4u] = l21;
                wg_tri[o + 5u] = p2;
                wg_tri[o + 6u] = l30;
                wg_tri[o + 7u] = l31;
                wg_tri[o + 8u] = l32;
                wg_tri[o + 9u] = p3;
                let bad = !good_pivot(d0) || (j0 + 1u < n && !good_pivot(d1))
                    || (j0 + 2u < n && !good_pivot(d2)) || (j0 + 3u < n && !good_pivot(d3));
                if (bad) {
                    wg_ok = 0u;
                }
            }
            // The chunk's rows of L in the panel's columns (forward substitution with the
            // panel's factor).
            let rows = array<vec4<f32>, 4>(a0, a1, a2, a3);
            for (var e = 0u; e < 4u; e++) {
                let i = i0 + e;
                if (i < n) {
                    let ri = base + packed(i, 0u);
                    let x = vec4<f32>(inv[ri + j0], inv[ri + j0 + 1u], inv[ri + j0 + 2u], inv[ri + j0 + 3u]) - rows[e];
                    let y0 = x.x / p0;
                    let y1 = (x.y - y0 * l10) / p1;
                    let y2 = (x.z - y0 * l20 - y1 * l21) / p2;
                    let y3 = (x.w - y0 * l30 - y1 * l31 - y2 * l32) / p3;
                    inv[ri + j0] = y0;
                    inv[ri + j0 + 1u] = y1;
                    inv[ri + j0 + 2u] = y2;
                    inv[ri + j0 + 3u] = y3;
                }
            }
        }
        storageBarrier();
    }
    workgroupBarrier();
    // The panels, row by row: entry (a, b), b <= a, of panel p at 10 p + a (a + 1) / 2 + b.
    for (var e = lid; e < 10u * panels; e += WG_D) {
        let p = e / 10u;
        let a = tri_row(e % 10u);
        let b = e % 10u - a * (a + 1u) / 2u;
        let i = 4u * p + a;
        if (i < n) {
            inv[base + packed(i, 4u * p + b)] = wg_tri[e];
        }
    }
    storageBarrier();
    let ok = wg_ok != 0u;
    workgroupBarrier();
    return ok;
}

// (L L^T)^-1 from the factor at `base`, written over it (packed). First W = L^-1 (lower, packed
// at `wbase` of the `work` binding) by panels of 4 rows, one barrier each: a thread takes a chunk
// of 4 columns left of the panel, forms sum_k L_ik W_kj over the rows between them, then finishes
// the block with the panel's rows of L; the chunk on the diagonal inverts the panel's 4 x 4.
// Then F = W^T W, a thread per 4 x 4 block of the lower triangle: F_ij = sum_k W_ki W_kj over
// k >= i (rows of W are contiguous). One more barrier.
fn invert(lid: u32, n: u32, base: u32, wbase: u32) {
    let panels = (n + 3u) / 4u;
    let l = n - 1u;
    for (var p = 0u; p < panels; p++) {
        let i0 = 4u * p;
        let lp = load_panel(base, n, i0);
        // The panel's diagonal, rows past n as 1.
        let d = vec4<f32>(lp.r0.x, select(1.0, lp.r1.y, i0 + 1u < n), select(1.0, lp.r2.z, i0 + 2u < n),
                          select(1.0, lp.r3.w, i0 + 3u < n));
        let r = row_starts(base, n, i0);
        let wr = row_starts(wbase, n, i0);
        for (var c = lid; c <= p; c += WG_D) {
            let j0 = 4u * c;
            var w0: vec4<f32>;
            var w1: vec4<f32>;
            var w2: vec4<f32>;
            var w3: vec4<f32>;
            if (c == p) {
                // The panel's own inverse (lower triangular).
                let v00 = 1.0 / d.x;
                let v11 = 1.0 / d.y;
                let v22 = 1.0 / d.z;
                let v33 = 1.0 / d.w;
                let v10 = -lp.r1.x * v00 * v11;
                let v21 = -lp.r2.y * v11 * v22;
                let v20 = -(lp.r2.x * v00 + lp.r2.y * v10) * v22;
                let v32 = -lp.r3.z * v22 * v33;
                let v31 = -(lp.r3.y * v11 + lp.r3.z * v21) * v33;
                let v30 = -(lp.r3.x * v00 + lp.r3.y * v10 + lp.r3.z * v20) * v33;
                w0 = vec4<f32>(v00, 0.0, 0.0, 0.0);
                w1 = vec4<f32>(v10, v11, 0.0, 0.0);
                w2 = vec4<f32>(v20, v21, v22, 0.0);
                w3 = vec4<f32>(v30, v31, v32, v33);
            } else {
                var s0 = vec4<f32>(0.0);
                var s1 = vec4<f32>(0.0);
                var s2 = vec4<f32>(0.0);
                var s3 = vec4<f32>(0.0);
                // W_kj = 0 for j > k: only the chunk's own rows need the mask.
                for (var k = j0; k < j0 + 4u; k++) {
                    let wk = work_row4(wbase + packed(k, 0u), k, j0);
                    s0 = fma(vec4<f32>(inv[r.x + k]), wk, s0);
                    s1 = fma(vec4<f32>(inv[r.y + k]), wk, s1);
                    s2 = fma(vec4<f32>(inv[r.z + k]), wk, s2);
                    s3 = fma(vec4<f32>(inv[r.w + k]), wk, s3);
                }
                for (var k = j0 + 4u; k < i0; k++) {
                    let rk = wbase + packed(k, 0u) + j0;
                    let wk = vec4<f32>(work[rk], work[rk + 1u], work[rk + 2u], work[rk + 3u]);
                    s0 = fma(vec4<f32>(inv[r.x + k]), wk, s0);
                    s1 = fma(vec4<f32>(inv[r.y + k]), wk, s1);
                    s2 = fma(vec4<f32>(inv[r.z + k]), wk, s2);
                    s3 = fma(vec4<f32>(inv[r.w + k]), wk, s3);
                }
                // W_ij = -(s_i + sum over the panel's rows m < i of L_im W_mj) / L_ii.
                w0 = -s0 / d.x;
                w1 = -(s1 + lp.r1.x * w0) / d.y;
                w2 = -(s2 + lp.r2.x * w0 + lp.r2.y * w1) / d.z;
                w3 = -(s3 + lp.r3.x * w0 + lp.r3.y * w1 + lp.r3.z * w2) / d.w;
            }
            let ws = array<vec4<f32>, 4>(w0, w1, w2, w3);
            let rw = array<u32, 4>(wr.x, wr.y, wr.z, wr.w);
            for (var e = 0u; e < 4u; e++) {
                let i = i0 + e;
                if (i < n) {
                    for (var b = 0u; b < 4u; b++) {
                        if (j0 + b <= i) {
                            work[rw[e] + j0 + b] = ws[e][b];
                        }
                    }
                }
            }
        }
        storageBarrier();
    }
    let blocks = panels * (panels + 1u) / 2u;
    for (var q = lid; q < blocks; q += WG_D) {
        let bi = tri_row(q);
        let bj = q - bi * (bi + 1u) / 2u;
        let i0 = 4u * bi;
        let j0 = 4u * bj;
        var f0 = vec4<f32>(0.0);
        var f1 = vec4<f32>(0.0);
        var f2 = vec4<f32>(0.0);
        var f3 = vec4<f32>(0.0);
        // Rows k of W from i0 on: entries past k (and rows past n) are 0.
        for (var k = i0; k < min(i0 + 4u, n); k++) {
            let rk = wbase + packed(k, 0u);
            let wi = work_row4(rk, k, i0);
            let wj = work_row4(rk, k, j0);
            f0 = fma(vec4<f32>(wi.x), wj, f0);
            f1 = fma(vec4<f32>(wi.y), wj, f1);
            f2 = fma(vec4<f32>(wi.z), wj, f2);
            f3 = fma(vec4<f32>(wi.w), wj, f3);
        }
        for (var k = i0 + 4u; k < n; k++) {
            let rk = wbase + packed(k, 0u);
            let wi = vec4<f32>(work[rk + i0], work[rk + i0 + 1u], work[rk + i0 + 2u], work[rk + i0 + 3u]);
            let wj = vec4<f32>(work[rk + j0], work[rk + j0 + 1u], work[rk + j0 + 2u], work[rk + j0 + 3u]);
            f0 = fma(vec4<f32>(wi.x), wj, f0);
            f1 = fma(vec4<f32>(wi.y), wj, f1);
            f2 = fma(vec4<f32>(wi.z), wj, f2);
            f3 = fma(vec4<f32>(wi.w), wj, f3);
        }
        let fs = array<vec4<f32>, 4>(f0, f1, f2, f3);
        for (var e = 0u; e < 4u; e++) {
            let i = i0 + e;
            if (i < n) {
                let ri = base + packed(i, 0u);
                for (var b = 0u; b < 4u; b++) {
                    if (j0 + b <= i) {
                        inv[ri + j0 + b] = fs[e][b];
                    }
                }
            }
        }
    }
    storageBarrier();
}
