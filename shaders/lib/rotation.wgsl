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
