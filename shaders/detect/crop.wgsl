// The crop warp of stage 1 (twin of detect::crop::warp): one thread per (crop, input pixel)
// places the pixel centre in the view's working space (the crop's rotated rectangle), maps it to
// the frame (through the camera model where the crop is undistorted: a pinhole view with the
// calibration's K), samples the frame bilinearly (black outside), normalises the value and writes
// it in the model's layout and channel order.
// #include common.wgsl
// #include camera.wgsl
// #include gen/crop.wgsl

@group(0) @binding(0) var<uniform> params: CropParams;
// The frame, row-major, one pixel per word: red | green << 8 | blue << 16.
@group(0) @binding(1) var<storage, read> frame: array<u32>;
@group(0) @binding(2) var<storage, read> jobs: array<CropJobGpu>;
// Per crop in_h x in_w x 3 values (NCHW or NHWC within the crop).
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

fn texel(x: i32, y: i32) -> vec3<f32> {
    if (x < 0 || y < 0 || x >= i32(params.frame_w) || y >= i32(params.frame_h)) {
        return vec3<f32>(0.0);
    }
    let p = frame[u32(y) * params.frame_w + u32(x)];
    return vec3<f32>(f32(p & 0xffu), f32((p >> 8u) & 0xffu), f32((p >> 16u) & 0xffu));
}

// Bilinear sample at a continuous pixel coordinate (centres at i + 0.5).
fn sample(q: vec2<f32>) -> vec3<f32> {
    let x = q.x - 0.5;
    let y = q.y - 0.5;
    if (!(x > -1.0 && y > -1.0 && x < f32(params.frame_w) && y < f32(params.frame_h))) {
        return vec3<f32>(0.0);
    }
    let x0 = floor(x);
    let y0 = floor(y);
    let fx = x - x0;
    let fy = y - y0;
    let xi = i32(x0);
    let yi = i32(y0);
    return texel(xi, yi) * ((1.0 - fx) * (1.0 - fy)) + texel(xi + 1, yi) * (fx * (1.0 - fy))
        + texel(xi, yi + 1) * ((1.0 - fx) * fy) + texel(xi + 1, yi + 1) * (fx * fy);
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let id = group_index(wg, nwg) * 64u + li;
    let plane = params.in_w * params.in_h;
    if (id >= params.jobs * plane) {
        return;
    }
    let c = id / plane;
    let i = id % plane;
    let j = jobs[c];
    let x = f32(i % params.in_w) + 0.5;
    let y = f32(i / params.in_w) + 0.5;
    let u = (x / f32(params.in_w) - 0.5) * j.roi.z;
    let v = (y / f32(params.in_h) - 0.5) * j.roi.w;
    var p = j.roi.xy + vec2<f32>(j.rot.x * u - j.rot.y * v, j.rot.y * u + j.rot.x * v);
    var rgb = vec3<f32>(0.0);
    var seen = true;
    if (j.rot.z > 0.5) {
        let cam = Cam(j.intr, j.dist, j.extra, vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
        let n = (p - j.intr.zw) / j.intr.xy;
        p = j.intr.xy * cam_distort(cam, n).d + j.intr.zw;
        // Not finite: the camera does not see it (tested on the bits).
        seen = (bitcast<u32>(p.x) & 0x7f800000u) != 0x7f800000u && (bitcast<u32>(p.y) & 0x7f800000u) != 0x7f800000u;
    }
    if (seen) {
        rgb = sample(p);
    }
    let base = c * plane * 3u;
    for (var ch = 0u; ch < 3u; ch++) {
        var src = ch;
        if (params.bgr == 1u) {
            src = 2u - ch;
        }
        let value = (rgb[src] / params.mean.w - params.mean[ch]) / params.sdev[ch];
        if (params.nhwc == 1u) {
            out[base + i * 3u + ch] = value;
        } else {
            out[base + ch * plane + i] = value;
        }
    }
}
