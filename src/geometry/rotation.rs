//! Rotations as axis-angle vectors: the exponential map (Rodrigues), the log map, and the
//! derivatives the solvers need. f64, nalgebra.

use nalgebra::{Matrix3, Vector3};

/// The skew-symmetric matrix [w]x with [w]x v = w x v.
pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// sin(t)/t and (1 - cos t)/t^2 for t = |w|, with Taylor series near zero.
fn rodrigues_coeffs(t2: f64) -> (f64, f64) {
    if t2 < 1e-8 {
        // Series to t^4: error below 1e-17 for t < 1e-4.
        (
            1.0 - t2 / 6.0 + t2 * t2 / 120.0,
            0.5 - t2 / 24.0 + t2 * t2 / 720.0,
        )
    } else {
        let t = t2.sqrt();
        (t.sin() / t, (1.0 - t.cos()) / t2)
    }
}

/// The rotation matrix of axis-angle `w`: R = I + sin(t)/t [w]x + (1 - cos t)/t^2 [w]x^2.
/// Exact for every angle, including zero (no epsilon is added).
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b) = rodrigues_coeffs(w.norm_squared());
    let k = skew(w);
    Matrix3::identity() + k * a + k * k * b
}

/// Rodrigues of a slice of three values.
pub fn exp_so3_slice(w: &[f64]) -> Matrix3<f64> {
    exp_so3(&Vector3::new(w[0], w[1], w[2]))
}

/// The axis-angle vector of rotation `r`, angle in [0, pi].
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let cos = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let sin = 0.5 * v.norm();
    let angle = sin.atan2(cos);
    if angle < 1e-6 {
        // R ~ I + [w]x
        return v * 0.5;
    }
    if std::f64::consts::PI - angle > 1e-4 {
        return v * (angle / (2.0 * sin));
    }
    // Near pi: from the symmetric part, R + R^T = 2 cos I + 2 (1 - cos) a a^T.
    let s = (r + r.transpose()) * 0.5;
    let d = Vector3::new(s[(0, 0)], s[(1, 1)], s[(2, 2)]);
    let i = d.imax();
    let mut a = Vector3::zeros();
    let denom = (1.0 - cos).max(1e-300);
    a[i] = ((d[i] - cos) / denom).max(0.0).sqrt();
    for j in 0..3 {
        if j != i {
            a[j] = s[(i, j)] / (denom * a[i]);
        }
    }
    let a = a.normalize();
    // Choose the sign that matches the antisymmetric part.
    let sign = if a.dot(&v) < 0.0 { -1.0 } else { 1.0 };
    a * (angle * sign)
}

/// The right Jacobian of SO(3): exp(w + d) ~ exp(w) exp(J_r(w) d) for small d.
pub fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = w.norm_squared();
    let k = skew(w);
    let (a, b) = if t2 < 1e-8 {
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t = t2.sqrt();
        ((1.0 - t.cos()) / t2, (t - t.sin()) / (t2 * t))
    };
    Matrix3::identity() - k * a + k * k * b
}

/// The inverse of the right Jacobian: for R = exp(w), log(R exp(d)) ~ w + J_r^{-1}(w) d.
pub fn right_jacobian_inv(w: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = w.norm_squared();
    let k = skew(w);
    let c = if t2 < 1e-8 {
        1.0 / 12.0 + t2 / 720.0
    } else {
        let t = t2.sqrt();
        1.0 / t2 - (1.0 + t.cos()) / (2.0 * t * t.sin())
    };
    Matrix3::identity() + k * 0.5 + k * k * c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_log_round_trip() {
        for w in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1e-9, -2e-9, 3e-9),
            Vector3::new(0.3, -0.2, 0.9),
            Vector3::new(3.1, 0.01, -0.02),
            Vector3::new(0.0, std::f64::consts::PI - 1e-7, 0.0),
        ] {
            let r = exp_so3(&w);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            let back = exp_so3(&log_so3(&r));
            assert!((back - r).norm() < 1e-9, "{w:?}");
        }
    }

    #[test]
    fn right_jacobian_matches_finite_difference() {
        let w = Vector3::new(0.4, -0.7, 0.2);
        let jr = right_jacobian(&w);
        let r = exp_so3(&w);
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = 1e-6;
            let fd = log_so3(&(r.transpose() * exp_so3(&(w + d)))) / 1e-6;
            assert!((fd - jr.column(i)).norm() < 1e-5);
        }
        assert!((right_jacobian_inv(&w) * jr - Matrix3::identity()).norm() < 1e-12);
    }
}
