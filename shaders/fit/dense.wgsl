// Dense symmetric matrices of the solve, packed lower triangles in the including kernel's `inv`
// binding (twin of fit/solve.rs): entry (i, j), j <= i, at base + packed(i, j). One workgroup of
// WG_D threads works on one matrix; call every function from uniform control flow.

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

var<workgroup> wg_col: array<f32, FRAME_DIM>;
var<workgroup> wg_ok: u32;

// Whether a pivot is usable: positive and finite.
fn good_pivot(d: f32) -> bool {
    return d > 0.0 && (bitcast<u32>(d) & 0x7f800000u) != 0x7f800000u;
}

// In-place Cholesky factor L (A = L L^T) of the n x n matrix at `base`; false (for the whole
// workgroup) when A is not positive definite in f32. Left-looking by columns: thread i forms
// L_ij = (A_ij - sum_k L_ik L_jk) / L_jj as one sequential dot product over rows i and j
// (contiguous in the packed layout), with the pivot L_jj recomputed by every thread from row j,
// so a column costs one barrier (the diagonal is stored at the end).
fn cholesky(lid: u32, n: u32, base: u32) -> bool {
    if (lid == 0u) {
        wg_ok = 1u;
    }
    for (var j = 0u; j < n; j++) {
        let rj = base + packed(j, 0u);
        for (var i = j + lid; i < n; i += WG_D) {
            let ri = base + packed(i, 0u);
            var dot = 0.0;
            var dd = 0.0;
            for (var k = 0u; k < j; k++) {
                let ljk = inv[rj + k];
                dot += inv[ri + k] * ljk;
                dd += ljk * ljk;
            }
            let d = inv[rj + j] - dd;
            let ok = good_pivot(d);
            let p = select(1.0, sqrt(d), ok);
            if (i == j) {
                // Every thread of this column reads A_jj: the factor's diagonal waits in wg_col.
                wg_col[j] = p;
                if (!ok) {
                    wg_ok = 0u;
                }
            } else {
                inv[ri + j] = (inv[ri + j] - dot) / p;
            }
        }
        storageBarrier();
    }
    workgroupBarrier();
    for (var j = lid; j < n; j += WG_D) {
        inv[base + packed(j, j)] = wg_col[j];
    }
    storageBarrier();
    let ok = wg_ok != 0u;
    workgroupBarrier();
    return ok;
}

// Index of entry (j, m), m >= j, of a packed upper triangle of size n (rows of n - j entries).
fn upper(n: u32, j: u32, m: u32) -> u32 {
    return j * n - j * (j - 1u) / 2u + (m - j);
}

// (L L^T)^-1 from the factor at `base`, written over it (packed). X = L^-T: thread j solves
// L u = e_j for column j of L^-1 (forward substitution, reading rows of L) into row j of the
// upper triangle X in the scratch at `wbase` of the `work` binding; then F_ij = sum_m X_im X_jm
// (i >= j) for each lower entry, a dot product of two contiguous rows of X. Two barriers.
fn invert(lid: u32, n: u32, base: u32, wbase: u32) {
    for (var j = lid; j < n; j += WG_D) {
        let xj = wbase + upper(n, j, j);
        work[xj] = 1.0 / inv[base + packed(j, j)];
        for (var i = j + 1u; i < n; i++) {
            let ri = base + packed(i, 0u);
            var acc = 0.0;
            for (var m = j; m < i; m++) {
                acc += inv[ri + m] * work[xj + (m - j)];
            }
            work[xj + (i - j)] = -acc / inv[ri + i];
        }
    }
    storageBarrier();
    for (var q = lid; q < packed(n, 0u); q += WG_D) {
        let i = tri_row(q);
        let j = q - i * (i + 1u) / 2u;
        let xi = wbase + upper(n, i, i);
        let xj = wbase + upper(n, j, i);
        var acc = 0.0;
        for (var m = 0u; m < n - i; m++) {
            acc += work[xi + m] * work[xj + m];
        }
        inv[base + q] = acc;
    }
    storageBarrier();
}
