// Blend shapes of a chunk of frames as one matrix product:
// out (frames x cols) = coeffs (frames x k) * dirs (k x cols), where dirs stacks the pose directions
// and the shape directions. A workgroup of 64 threads forms 16 frames by 64 * 8 columns; each thread
// a 16 x 8 block held in registers (columns strided by 64, so reads of `dirs` are contiguous across
// threads), walking k: per step 16 + 8 loads feed 128 FMAs. No workgroup memory, no barriers. The
// tile is written out variable by variable: a per-thread array indexed in a loop lives in scratch
// memory on some drivers (lavapipe among them), which costs more than the FMAs it feeds.
// #include skin/params.wgsl

@group(0) @binding(0) var<uniform> params: SkinParams;
@group(0) @binding(1) var<storage, read> coeffs: array<f32>;
@group(0) @binding(2) var<storage, read> dirs: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

// One row of the tile: columns c0 + 64 j for j in 0..8, those past the end (and rows past the
// chunk) not written.
fn store(row: u32, c0: u32, lo: vec4<f32>, hi: vec4<f32>) {
    let m = params.frames;
    let n = params.cols;
    if (row >= m) {
        return;
    }
    for (var j = 0u; j < 8u; j++) {
        let col = c0 + 64u * j;
        if (col < n) {
            out[row * n + col] = select(hi[j - 4u], lo[j], j < 4u);
        }
    }
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let m = params.frames;
    let n = params.cols;
    let kdim = params.k;
    let c0 = wg.x * 64u * 8u + li;
    let r0 = wg.y * 16u;
    // Columns past the end read the last one (no divergent loads) and write nothing; rows past
    // the chunk likewise.
    let last = n - 1u;
    let c1 = min(c0 + 64u, last);
    let c2 = min(c0 + 128u, last);
    let c3 = min(c0 + 192u, last);
    let c4 = min(c0 + 256u, last);
    let c5 = min(c0 + 320u, last);
    let c6 = min(c0 + 384u, last);
    let c7 = min(c0 + 448u, last);
    let cz = min(c0, last);
    let row0 = min(r0 + 0u, m - 1u) * kdim;
    let row1 = min(r0 + 1u, m - 1u) * kdim;
    let row2 = min(r0 + 2u, m - 1u) * kdim;
    let row3 = min(r0 + 3u, m - 1u) * kdim;
    let row4 = min(r0 + 4u, m - 1u) * kdim;
    let row5 = min(r0 + 5u, m - 1u) * kdim;
    let row6 = min(r0 + 6u, m - 1u) * kdim;
    let row7 = min(r0 + 7u, m - 1u) * kdim;
    let row8 = min(r0 + 8u, m - 1u) * kdim;
    let row9 = min(r0 + 9u, m - 1u) * kdim;
    let row10 = min(r0 + 10u, m - 1u) * kdim;
    let row11 = min(r0 + 11u, m - 1u) * kdim;
    let row12 = min(r0 + 12u, m - 1u) * kdim;
    let row13 = min(r0 + 13u, m - 1u) * kdim;
    let row14 = min(r0 + 14u, m - 1u) * kdim;
    let row15 = min(r0 + 15u, m - 1u) * kdim;
    var acc0a = vec4<f32>(0.0);
    var acc0b = vec4<f32>(0.0);
    var acc1a = vec4<f32>(0.0);
    var acc1b = vec4<f32>(0.0);
    var acc2a = vec4<f32>(0.0);
    var acc2b = vec4<f32>(0.0);
    var acc3a = vec4<f32>(0.0);
    var acc3b = vec4<f32>(0.0);
    var acc4a = vec4<f32>(0.0);
    var acc4b = vec4<f32>(0.0);
    var acc5a = vec4<f32>(0.0);
    var acc5b = vec4<f32>(0.0);
    var acc6a = vec4<f32>(0.0);
    var acc6b = vec4<f32>(0.0);
    var acc7a = vec4<f32>(0.0);
    var acc7b = vec4<f32>(0.0);
    var acc8a = vec4<f32>(0.0);
    var acc8b = vec4<f32>(0.0);
    var acc9a = vec4<f32>(0.0);
    var acc9b = vec4<f32>(0.0);
    var acc10a = vec4<f32>(0.0);
    var acc10b = vec4<f32>(0.0);
    var acc11a = vec4<f32>(0.0);
    var acc11b = vec4<f32>(0.0);
    var acc12a = vec4<f32>(0.0);
    var acc12b = vec4<f32>(0.0);
    var acc13a = vec4<f32>(0.0);
    var acc13b = vec4<f32>(0.0);
    var acc14a = vec4<f32>(0.0);
    var acc14b = vec4<f32>(0.0);
    var acc15a = vec4<f32>(0.0);
    var acc15b = vec4<f32>(0.0);
    for (var k = 0u; k < kdim; k++) {
        let base = k * n;
        let b0 = vec4<f32>(dirs[base + cz], dirs[base + c1], dirs[base + c2], dirs[base + c3]);
        let b1 = vec4<f32>(dirs[base + c4], dirs[base + c5], dirs[base + c6], dirs[base + c7]);
        let a0 = coeffs[row0 + k];
        let a1 = coeffs[row1 + k];
        let a2 = coeffs[row2 + k];
        let a3 = coeffs[row3 + k];
        let a4 = coeffs[row4 + k];
        let a5 = coeffs[row5 + k];
        let a6 = coeffs[row6 + k];
        let a7 = coeffs[row7 + k];
        let a8 = coeffs[row8 + k];
        let a9 = coeffs[row9 + k];
        let a10 = coeffs[row10 + k];
        let a11 = coeffs[row11 + k];
        let a12 = coeffs[row12 + k];
        let a13 = coeffs[row13 + k];
        let a14 = coeffs[row14 + k];
        let a15 = coeffs[row15 + k];
        acc0a = fma(vec4<f32>(a0), b0, acc0a);
        acc0b = fma(vec4<f32>(a0), b1, acc0b);
        acc1a = fma(vec4<f32>(a1), b0, acc1a);
        acc1b = fma(vec4<f32>(a1), b1, acc1b);
        acc2a = fma(vec4<f32>(a2), b0, acc2a);
        acc2b = fma(vec4<f32>(a2), b1, acc2b);
        acc3a = fma(vec4<f32>(a3), b0, acc3a);
        acc3b = fma(vec4<f32>(a3), b1, acc3b);
        acc4a = fma(vec4<f32>(a4), b0, acc4a);
        acc4b = fma(vec4<f32>(a4), b1, acc4b);
        acc5a = fma(vec4<f32>(a5), b0, acc5a);
        acc5b = fma(vec4<f32>(a5), b1, acc5b);
        acc6a = fma(vec4<f32>(a6), b0, acc6a);
        acc6b = fma(vec4<f32>(a6), b1, acc6b);
        acc7a = fma(vec4<f32>(a7), b0, acc7a);
        acc7b = fma(vec4<f32>(a7), b1, acc7b);
        acc8a = fma(vec4<f32>(a8), b0, acc8a);
        acc8b = fma(vec4<f32>(a8), b1, acc8b);
        acc9a = fma(vec4<f32>(a9), b0, acc9a);
        acc9b = fma(vec4<f32>(a9), b1, acc9b);
        acc10a = fma(vec4<f32>(a10), b0, acc10a);
        acc10b = fma(vec4<f32>(a10), b1, acc10b);
        acc11a = fma(vec4<f32>(a11), b0, acc11a);
        acc11b = fma(vec4<f32>(a11), b1, acc11b);
        acc12a = fma(vec4<f32>(a12), b0, acc12a);
        acc12b = fma(vec4<f32>(a12), b1, acc12b);
        acc13a = fma(vec4<f32>(a13), b0, acc13a);
        acc13b = fma(vec4<f32>(a13), b1, acc13b);
        acc14a = fma(vec4<f32>(a14), b0, acc14a);
        acc14b = fma(vec4<f32>(a14), b1, acc14b);
        acc15a = fma(vec4<f32>(a15), b0, acc15a);
        acc15b = fma(vec4<f32>(a15), b1, acc15b);
    }
    store(r0 + 0u, c0, acc0a, acc0b);
    store(r0 + 1u, c0, acc1a, acc1b);
    store(r0 + 2u, c0, acc2a, acc2b);
    store(r0 + 3u, c0, acc3a, acc3b);
    store(r0 + 4u, c0, acc4a, acc4b);
    store(r0 + 5u, c0, acc5a, acc5b);
    store(r0 + 6u, c0, acc6a, acc6b);
    store(r0 + 7u, c0, acc7a, acc7b);
    store(r0 + 8u, c0, acc8a, acc8b);
    store(r0 + 9u, c0, acc9a, acc9b);
    store(r0 + 10u, c0, acc10a, acc10b);
    store(r0 + 11u, c0, acc11a, acc11b);
    store(r0 + 12u, c0, acc12a, acc12b);
    store(r0 + 13u, c0, acc13a, acc13b);
    store(r0 + 14u, c0, acc14a, acc14b);
    store(r0 + 15u, c0, acc15a, acc15b);
}
