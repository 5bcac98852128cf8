// Blend shapes of a chunk of frames as one tiled matrix product:
// out (frames x cols) = coeffs (frames x k) * dirs (k x cols), where dirs stacks the pose directions
// and the shape directions. 64 x 64 output tiles, 16-deep k steps, 4 x 4 outputs per thread
// (strided by 16 so that loads, shared-memory reads and stores are coalesced).
// #include skin/params.wgsl

@group(0) @binding(0) var<uniform> params: SkinParams;
@group(0) @binding(1) var<storage, read> coeffs: array<f32>;
@group(0) @binding(2) var<storage, read> dirs: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

const TILE: u32 = 64u;
const DEPTH: u32 = 16u;
var<workgroup> a_tile: array<f32, 1024>; // [k][row]
var<workgroup> b_tile: array<f32, 1024>; // [k][col]

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let m = params.frames;
    let n = params.cols;
    let kdim = params.k;
    let row0 = wg.y * TILE;
    let col0 = wg.x * TILE;
    var acc: array<f32, 16>;
    for (var i = 0u; i < 16u; i++) {
        acc[i] = 0.0;
    }
    for (var k0 = 0u; k0 < kdim; k0 += DEPTH) {
        for (var i = 0u; i < 4u; i++) {
            let e = li + i * 256u;
            let r = e / DEPTH;
            let kk = e % DEPTH;
            let gr = row0 + r;
            let gk = k0 + kk;
            var v = 0.0;
            if (gr < m && gk < kdim) {
                v = coeffs[gr * kdim + gk];
            }
            a_tile[kk * TILE + r] = v;
        }
        for (var i = 0u; i < 4u; i++) {
            let e = li + i * 256u;
            let kk = e / TILE;
            let c = e % TILE;
            let gk = k0 + kk;
            let gc = col0 + c;
            var v = 0.0;
            if (gk < kdim && gc < n) {
                v = dirs[gk * n + gc];
            }
            b_tile[kk * TILE + c] = v;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < DEPTH; kk++) {
            var a: array<f32, 4>;
            var b: array<f32, 4>;
            for (var i = 0u; i < 4u; i++) {
                a[i] = a_tile[kk * TILE + lid.y + 16u * i];
                b[i] = b_tile[kk * TILE + lid.x + 16u * i];
            }
            for (var i = 0u; i < 4u; i++) {
                for (var j = 0u; j < 4u; j++) {
                    acc[i * 4u + j] = fma(a[i], b[j], acc[i * 4u + j]);
                }
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < 4u; i++) {
        let r = row0 + lid.y + 16u * i;
        if (r >= m) {
            continue;
        }
        for (var j = 0u; j < 4u; j++) {
            let c = col0 + lid.x + 16u * j;
            if (c < n) {
                out[r * n + c] = acc[i * 4u + j];
            }
        }
    }
}
