// The weighted skinning transform of vertex v at frame t applied to the rest point p (w = 1).
// Uses the including kernel's `weight_ptr`, `weight_data` (CSR (joint, bitcast weight) pairs) and
// `transforms` (frames x 52 x 12, row-major 3x4) bindings.
fn skin_point(t: u32, v: u32, p: vec4<f32>) -> vec3<f32> {
    var m0 = vec4<f32>(0.0);
    var m1 = vec4<f32>(0.0);
    var m2 = vec4<f32>(0.0);
    for (var e = weight_ptr[v]; e < weight_ptr[v + 1u]; e++) {
        let j = weight_data[2u * e];
        let w = bitcast<f32>(weight_data[2u * e + 1u]);
        let xo = (t * NUM_JOINTS + j) * 12u;
        m0 += w * vec4<f32>(transforms[xo], transforms[xo + 1u], transforms[xo + 2u], transforms[xo + 3u]);
        m1 += w * vec4<f32>(transforms[xo + 4u], transforms[xo + 5u], transforms[xo + 6u], transforms[xo + 7u]);
        m2 += w * vec4<f32>(transforms[xo + 8u], transforms[xo + 9u], transforms[xo + 10u], transforms[xo + 11u]);
    }
    return vec3<f32>(dot(m0, p), dot(m1, p), dot(m2, p));
}
