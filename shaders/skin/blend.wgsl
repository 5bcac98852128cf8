// Blend shapes of a chunk of frames as one matrix product:
// out (frames x cols) = coeffs (frames x k) * dirs (k x cols), where dirs stacks the pose directions
// and the shape directions. A workgroup of 64 threads forms ROWS frames by 64 * CPT columns; each
// thread a ROWS x CPT block held in registers (columns strided by 64, so reads of `dirs` are
// contiguous across threads), walking k: per step ROWS + CPT loads feed ROWS * CPT FMAs. No
// workgroup memory, no barriers.
// #include skin/params.wgsl

@group(0) @binding(0) var<uniform> params: SkinParams;
@group(0) @binding(1) var<storage, read> coeffs: array<f32>;
@group(0) @binding(2) var<storage, read> dirs: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

// Frames per workgroup, and columns per thread (a workgroup covers 64 * CPT columns).
const ROWS: u32 = 8u;
const CPT: u32 = 8u;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let m = params.frames;
    let n = params.cols;
    let kdim = params.k;
    let c0 = wg.x * 64u * CPT + li;
    let r0 = wg.y * ROWS;
    // Columns past the end read the last one (no divergent loads) and write nothing; rows past
    // the chunk likewise.
    var cols: array<u32, 8>;
    for (var j = 0u; j < CPT; j++) {
        cols[j] = min(c0 + 64u * j, n - 1u);
    }
    var rows: array<u32, 8>;
    for (var r = 0u; r < ROWS; r++) {
        rows[r] = min(r0 + r, m - 1u) * kdim;
    }
    var acc: array<vec4<f32>, 32>;
    for (var k = 0u; k < kdim; k++) {
        let base = k * n;
        let b0 = vec4<f32>(dirs[base + cols[0]], dirs[base + cols[1]], dirs[base + cols[2]], dirs[base + cols[3]]);
        let b1 = vec4<f32>(dirs[base + cols[4]], dirs[base + cols[5]], dirs[base + cols[6]], dirs[base + cols[7]]);
        for (var r = 0u; r < ROWS; r++) {
            let a = vec4<f32>(coeffs[rows[r] + k]);
            acc[2u * r] = fma(a, b0, acc[2u * r]);
            acc[2u * r + 1u] = fma(a, b1, acc[2u * r + 1u]);
        }
    }
    for (var r = 0u; r < ROWS; r++) {
        let row = r0 + r;
        if (row >= m) {
            continue;
        }
        for (var j = 0u; j < CPT; j++) {
            let col = c0 + 64u * j;
            if (col < n) {
                out[row * n + col] = acc[2u * r + j / 4u][j % 4u];
            }
        }
    }
}
