// Triangulation, step 1 of 3: one thread per (frame, keypoint, view) classifies the observation
// (unused below the confidence threshold, bad if non-finite, out of [0, 1] or not undistortable)
// and undistorts it to normalised camera coordinates.
// #include common.wgsl
// #include camera.wgsl
// #include tri/params.wgsl

@group(0) @binding(0) var<uniform> params: TriParams;
@group(0) @binding(1) var<storage, read> cams: array<Cam>;
// (frames, 67, views, 3): x, y, confidence.
@group(0) @binding(2) var<storage, read> keypoints: array<f32>;
@group(0) @binding(3) var<storage, read_write> obs: array<f32>;

// Tested on the bits: shader compilers may assume that NaN never occurs in comparisons.
fn finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    if (id >= params.frames * NUM_KP * params.views) {
        return;
    }
    let v = id % params.views;
    let t = id / (NUM_KP * params.views);
    let x = keypoints[3u * id];
    let y = keypoints[3u * id + 1u];
    let conf = keypoints[3u * id + 2u];
    let o = id * OBS_STRIDE;
    for (var i = 0u; i < OBS_STRIDE; i++) {
        obs[o + i] = 0.0;
    }
    if (!finite(conf) || conf < 0.0 || conf > 1.0) {
        obs[o + 6u] = OBS_BAD;
        return;
    }
    if (conf <= params.min_conf) {
        obs[o + 6u] = OBS_UNUSED;
        return;
    }
    if (!finite(x) || !finite(y)) {
        obs[o + 6u] = OBS_BAD;
        return;
    }
    var c: Cam;
    if (params.per_frame != 0u) {
        c = cams[v * params.frames + t];
    } else {
        c = cams[v];
    }
    let n = cam_undistort(c, vec2<f32>(x, y));
    if (n.z < 0.5) {
        obs[o + 6u] = OBS_BAD;
        return;
    }
    let thr = params.threshold_px * cam_long_side(c) / 3840.0;
    obs[o] = x;
    obs[o + 1u] = y;
    obs[o + 2u] = n.x;
    obs[o + 3u] = n.y;
    obs[o + 4u] = conf * conf;
    obs[o + 5u] = thr * thr;
    obs[o + 6u] = OBS_OK;
}
