// Rotations as axis-angle vectors, f32.

// The skew-symmetric matrix [w]x (WGSL matrices are column-major: these are its columns).
fn skew(w: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(0.0, w.z, -w.y),
        vec3<f32>(-w.z, 0.0, w.x),
        vec3<f32>(w.y, -w.x, 0.0),
    );
}

// Rodrigues: R = I + sin(t)/t [w]x + (1 - cos t)/t^2 [w]x^2, exact at zero (series below t^2 = 1e-6;
// (1 - cos t) is computed as 2 sin^2(t/2) to avoid cancellation).
fn rodrigues(w: vec3<f32>) -> mat3x3<f32> {
    let t2 = dot(w, w);
    var a: f32;
    var b: f32;
    if (t2 < 1e-6) {
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0;
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0;
    } else {
        let t = sqrt(t2);
        let s = sin(0.5 * t);
        a = sin(t) / t;
        b = 2.0 * s * s / t2;
    }
    let k = skew(w);
    let i = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    return i + k * a + (k * k) * b;
}

// The axis-angle vector of rotation r (twin of geometry::rotation::log_so3).
fn log_so3(r: mat3x3<f32>) -> vec3<f32> {
    // r[c][row]
    let tr = r[0].x + r[1].y + r[2].z;
    let cosv = clamp((tr - 1.0) * 0.5, -1.0, 1.0);
    let v = vec3<f32>(r[1].z - r[2].y, r[2].x - r[0].z, r[0].y - r[1].x);
    let sinv = 0.5 * length(v);
    let angle = atan2(sinv, cosv);
    if (angle < 1e-4) {
        return v * 0.5;
    }
    if (3.14159265 - angle > 1e-3) {
        return v * (angle / (2.0 * sinv));
    }
    // Near pi: from the symmetric part.
    let d = vec3<f32>(r[0].x, r[1].y, r[2].z);
    let denom = max(1.0 - cosv, 1e-20);
    var a: vec3<f32>;
    if (d.x >= d.y && d.x >= d.z) {
        a.x = sqrt(max((d.x - cosv) / denom, 0.0));
        a.y = 0.5 * (r[1].x + r[0].y) / (denom * a.x);
        a.z = 0.5 * (r[2].x + r[0].z) / (denom * a.x);
    } else if (d.y >= d.z) {
        a.y = sqrt(max((d.y - cosv) / denom, 0.0));
        a.x = 0.5 * (r[1].x + r[0].y) / (denom * a.y);
        a.z = 0.5 * (r[2].y + r[1].z) / (denom * a.y);
    } else {
        a.z = sqrt(max((d.z - cosv) / denom, 0.0));
        a.x = 0.5 * (r[2].x + r[0].z) / (denom * a.z);
        a.y = 0.5 * (r[2].y + r[1].z) / (denom * a.z);
    }
    a = normalize(a);
    if (dot(a, v) < 0.0) {
        a = -a;
    }
    return a * angle;
}

// The inverse right Jacobian of SO(3) (twin of geometry::rotation::right_jacobian_inv).
fn right_jacobian_inv(w: vec3<f32>) -> mat3x3<f32> {
    let t2 = dot(w, w);
    let k = skew(w);
    var c: f32;
    if (t2 < 1e-4) {
        c = 1.0 / 12.0 + t2 / 720.0;
    } else {
        let t = sqrt(t2);
        c = 1.0 / t2 - (1.0 + cos(t)) / (2.0 * t * sin(t));
    }
    let i = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    return i + k * 0.5 + (k * k) * c;
}
