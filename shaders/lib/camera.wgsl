// Camera models in f32 (twins of geometry/camera.rs): pinhole (model 0), OpenCV fisheye KB4 (1)
// and OpenCV radial-tangential (2). Points are in the take-local frame.

// Cam (112 bytes) is generated from backend/gpu/camera.rs.
// #include gen/camera.wgsl

const MIN_DEPTH: f32 = 1e-6;

fn cam_model(c: Cam) -> u32 {
    return u32(c.extra.y + 0.5);
}

// The image's long side in pixels (Intrinsics::long_side), the reference of pixel thresholds.
fn cam_long_side(c: Cam) -> f32 {
    return max(c.extra.z, c.extra.w);
}

// A point in the camera frame.
fn cam_point(c: Cam, x: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(c.r0.xyz, x) + c.r0.w, dot(c.r1.xyz, x) + c.r1.w, dot(c.r2.xyz, x) + c.r2.w);
}

// The rotation as a matrix (columns are R's columns).
fn cam_rotation(c: Cam) -> mat3x3<f32> {
    return transpose(mat3x3<f32>(c.r0.xyz, c.r1.xyz, c.r2.xyz));
}

struct Distorted {
    d: vec2<f32>,
    // d(d)/d(n), columns
    j: mat2x2<f32>,
}

// Distorts normalised coordinates, with the 2x2 Jacobian.
fn cam_distort(c: Cam, n: vec2<f32>) -> Distorted {
    let model = cam_model(c);
    if (model == 1u) {
        let k = c.dist;
        let r2 = dot(n, n);
        let r = sqrt(r2);
        let th = atan(r);
        let t2 = th * th;
        let poly = 1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w)));
        let dpoly = 1.0 + t2 * (3.0 * k.x + t2 * (5.0 * k.y + t2 * (7.0 * k.z + t2 * 9.0 * k.w)));
        var scale: f32;
        var g: f32;
        if (r < 1e-3) {
            scale = 1.0 + r2 * (k.x - 1.0 / 3.0);
            g = 2.0 * (k.x - 1.0 / 3.0);
        } else {
            let thd = th * poly;
            scale = thd / r;
            g = (dpoly / (1.0 + r2) * r - thd) / (r2 * r);
        }
        let j = mat2x2<f32>(vec2<f32>(scale + g * n.x * n.x, g * n.x * n.y), vec2<f32>(g * n.x * n.y, scale + g * n.y * n.y));
        return Distorted(n * scale, j);
    }
    if (model == 2u) {
        let k1 = c.dist.x;
        let k2 = c.dist.y;
        let p1 = c.dist.z;
        let p2 = c.dist.w;
        let k3 = c.extra.x;
        let x = n.x;
        let y = n.y;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let drad = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3);
        let d = vec2<f32>(x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                          y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y);
        let off = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y;
        let j = mat2x2<f32>(vec2<f32>(radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x, off),
                            vec2<f32>(off, radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x));
        return Distorted(d, j);
    }
    return Distorted(n, mat2x2<f32>(vec2<f32>(1.0, 0.0), vec2<f32>(0.0, 1.0)));
}

struct Projection {
    uv: vec2<f32>,
    // d(uv)/d(x) for the take-local point x: 3 columns of 2 rows.
    j: mat3x2<f32>,
    ok: bool,
}

// Projects a take-local point to pixels, with the Jacobian; ok is false at or behind the camera.
fn cam_project(c: Cam, x: vec3<f32>) -> Projection {
    let p = cam_point(c, x);
    if (p.z <= MIN_DEPTH) {
        return Projection(vec2<f32>(0.0), mat3x2<f32>(vec2<f32>(0.0), vec2<f32>(0.0), vec2<f32>(0.0)), false);
    }
    let iz = 1.0 / p.z;
    let n = p.xy * iz;
    let dd = cam_distort(c, n);
    let uv = vec2<f32>(c.intr.x * dd.d.x + c.intr.z, c.intr.y * dd.d.y + c.intr.w);
    // d(n)/d(p): 2x3, columns.
    let jn = mat3x2<f32>(vec2<f32>(iz, 0.0), vec2<f32>(0.0, iz), vec2<f32>(-n.x * iz, -n.y * iz));
    let f = mat2x2<f32>(vec2<f32>(c.intr.x, 0.0), vec2<f32>(0.0, c.intr.y));
    let j = f * dd.j * jn * cam_rotation(c);
    return Projection(uv, j, true);
}

// Pixel to undistorted normalised coordinates; z is 1 when it succeeded, else 0.
fn cam_undistort(c: Cam, uv: vec2<f32>) -> vec3<f32> {
    let d = vec2<f32>((uv.x - c.intr.z) / c.intr.x, (uv.y - c.intr.w) / c.intr.y);
    let model = cam_model(c);
    if (model == 1u) {
        let k = c.dist;
        let thd = length(d);
        if (thd < 1e-9) {
            return vec3<f32>(d, 1.0);
        }
        var th = min(thd, 3.0);
        for (var i = 0; i < 30; i++) {
            let t2 = th * th;
            let f = th * (1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w)))) - thd;
            let df = 1.0 + t2 * (3.0 * k.x + t2 * (5.0 * k.y + t2 * (7.0 * k.z + t2 * 9.0 * k.w)));
            if (df <= 1e-6) {
                return vec3<f32>(0.0);
            }
            th = max(th - f / df, 0.0);
        }
        let t2 = th * th;
        let res = th * (1.0 + t2 * (k.x + t2 * (k.y + t2 * (k.z + t2 * k.w)))) - thd;
        if (abs(res) > 1e-4 * max(thd, 1.0) || th >= 1.5707963 - 1e-4) {
            return vec3<f32>(0.0);
        }
        return vec3<f32>(d * (tan(th) / thd), 1.0);
    }
    if (model == 2u) {
        var n = d;
        for (var i = 0; i < 30; i++) {
            let dd = cam_distort(c, n);
            let det = determinant(dd.j);
            if (abs(det) < 1e-12) {
                return vec3<f32>(0.0);
            }
            let inv = mat2x2<f32>(vec2<f32>(dd.j[1].y, -dd.j[0].y), vec2<f32>(-dd.j[1].x, dd.j[0].x)) * (1.0 / det);
            n = n - inv * (dd.d - d);
        }
        let back = cam_distort(c, n).d;
        if (length(back - d) > 1e-4 * max(length(d), 1.0)) {
            return vec3<f32>(0.0);
        }
        return vec3<f32>(n, 1.0);
    }
    return vec3<f32>(d, 1.0);
}
