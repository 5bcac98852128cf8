// The optional Gaussian pose prior: cost (theta - mu)^T P (theta - mu) over the first prior_dim
// values of (body pose, hand pose); its blocks map to block pairs through d theta / d delta.

// Block b holds prior components 3 (b - 2) .. 3 (b - 2) + 3 when that is below prior_dim.
fn in_prior(b: u32) -> bool {
    return b >= 2u && 3u * (b - 2u) < params.prior_dim;
}

fn precision3(bi: u32, bj: u32) -> mat3x3<f32> {
    let n = params.prior_dim;
    var m = Z3;
    for (var c = 0u; c < 3u; c++) {
        for (var r = 0u; r < 3u; r++) {
            m[c][r] = model[MF_PRIOR_PREC + (3u * (bi - 2u) + r) * n + 3u * (bj - 2u) + c];
        }
    }
    return m;
}

fn prior_delta(b: u32) -> vec3<f32> {
    let o = 3u * (b - 2u);
    return wp3(1u, b) - vec3<f32>(model[MF_PRIOR_MEAN + o], model[MF_PRIOR_MEAN + o + 1u], model[MF_PRIOR_MEAN + o + 2u]);
}

// The prior's Hessian block of blocks (bi, bj).
fn prior_pair(bi: u32, bj: u32) -> mat3x3<f32> {
    if (!in_prior(bi) || !in_prior(bj)) {
        return Z3;
    }
    return transpose(right_jacobian_inv(wp3(1u, bi))) * precision3(bi, bj) * right_jacobian_inv(wp3(1u, bj));
}

// The prior's gradient of block b and its share of the cost.
fn prior_grad(b: u32) -> vec4<f32> {
    if (!in_prior(b)) {
        return vec4<f32>(0.0);
    }
    var u = vec3<f32>(0.0);
    for (var bj = 2u; in_prior(bj); bj++) {
        u += precision3(b, bj) * prior_delta(bj);
    }
    let g = transpose(right_jacobian_inv(wp3(1u, b))) * u;
    return vec4<f32>(g, dot(prior_delta(b), u));
}
