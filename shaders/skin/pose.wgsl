// Per-frame kinematics, one thread per frame: Rodrigues of the 52 joints, the blend coefficients
// (pose feature R - I of joints 1..51, then the betas), the skinning transforms [R | t - R J] and the
// posed skeleton joints.
// #include common.wgsl
// #include rotation.wgsl
// #include gen/smplh.wgsl
// #include skin/params.wgsl

@group(0) @binding(0) var<uniform> params: SkinParams;
// Per frame: pose (156), trans (3), betas (16).
@group(0) @binding(1) var<storage, read> frame_in: array<f32>;
// Rest joints and their shape directions: per joint and axis, 1 template value then 16 directions.
@group(0) @binding(2) var<storage, read> joint_shape: array<f32>;
// Out: blend coefficients (frames x NUM_BLEND).
@group(0) @binding(3) var<storage, read_write> blend_coeffs: array<f32>;
// Out: skinning transforms (frames x 52 x 12), row-major 3x4.
@group(0) @binding(4) var<storage, read_write> transforms: array<f32>;
// Out: model joints (frames x 73 x 3); this kernel writes the first 52.
@group(0) @binding(5) var<storage, read_write> joints: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let t = group_index(wg, nwg) * 64u + li;
    if (t >= params.frames) {
        return;
    }
    let fin = t * FRAME_STRIDE;
    var rest: array<vec3<f32>, 52>;
    for (var j = 0u; j < NUM_JOINTS; j++) {
        var p = vec3<f32>(0.0);
        for (var c = 0u; c < 3u; c++) {
            let base = (j * 3u + c) * (NUM_BETAS + 1u);
            var s = joint_shape[base];
            for (var l = 0u; l < NUM_BETAS; l++) {
                s += joint_shape[base + 1u + l] * frame_in[fin + 159u + l];
            }
            p[c] = s;
        }
        rest[j] = p;
    }
    var gr: array<mat3x3<f32>, 52>;
    var gt: array<vec3<f32>, 52>;
    let trans = vec3<f32>(frame_in[fin + 156u], frame_in[fin + 157u], frame_in[fin + 158u]);
    let bc = t * NUM_BLEND;
    for (var j = 0u; j < NUM_JOINTS; j++) {
        let w = vec3<f32>(frame_in[fin + 3u * j], frame_in[fin + 3u * j + 1u], frame_in[fin + 3u * j + 2u]);
        let r = rodrigues(w);
        let p = PARENTS[j];
        if (p < 0) {
            gr[j] = r;
            gt[j] = rest[j];
        } else {
            let pu = u32(p);
            gr[j] = gr[pu] * r;
            gt[j] = gr[pu] * (rest[j] - rest[pu]) + gt[pu];
            // Pose feature, row-major (R - I); r[col][row].
            for (var a = 0u; a < 3u; a++) {
                for (var b = 0u; b < 3u; b++) {
                    var v = r[b][a];
                    if (a == b) {
                        v -= 1.0;
                    }
                    blend_coeffs[bc + 9u * (j - 1u) + 3u * a + b] = v;
                }
            }
        }
        let tr = gt[j] - gr[j] * rest[j];
        let xo = (t * NUM_JOINTS + j) * 12u;
        for (var a = 0u; a < 3u; a++) {
            transforms[xo + 4u * a] = gr[j][0][a];
            transforms[xo + 4u * a + 1u] = gr[j][1][a];
            transforms[xo + 4u * a + 2u] = gr[j][2][a];
            transforms[xo + 4u * a + 3u] = tr[a];
        }
        let jo = (t * NUM_MODEL_JOINTS + j) * 3u;
        joints[jo] = gt[j].x + trans.x;
        joints[jo + 1u] = gt[j].y + trans.y;
        joints[jo + 2u] = gt[j].z + trans.z;
    }
    for (var l = 0u; l < NUM_BETAS; l++) {
        blend_coeffs[bc + NUM_POSE_DIRS + l] = frame_in[fin + 159u + l];
    }
}
