//! Camera models: pinhole, OpenCV fisheye (Kannala-Brandt KB4, as in `gopro_calibs.csv`) and
//! OpenCV radial-tangential (k1, k2, p1, p2, k3).
//!
//! For each: projection with its analytic 2x3 Jacobian, undistortion of pixels to normalised
//! coordinates (Newton inversion), unprojection to rays, the new camera matrix for undistorted
//! images (OpenCV's `fisheye::estimateNewCameraMatrixForUndistortRectify` and
//! `getOptimalNewCameraMatrix`) and rescaling. Extrinsics are world-to-camera `[R | t]`: camera
//! +z is the optical axis, +x image right, +y image down. A point at or behind the image plane
//! (z <= [`MIN_DEPTH`]) is reported as [`None`], never projected.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

/// Smallest camera-frame depth (metres) of a point that is projected.
pub const MIN_DEPTH: f64 = 1e-6;

/// Lens distortion of a camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Distortion {
    /// No distortion.
    None,
    /// OpenCV fisheye / Kannala-Brandt: theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8).
    Fisheye([f64; 4]),
    /// OpenCV radial-tangential: [k1, k2, p1, p2, k3].
    RadTan([f64; 5]),
}

impl Distortion {
    /// A short name: `pinhole`, `fisheye` or `radtan`.
    pub fn name(&self) -> &'static str {
        match self {
            Distortion::None => "pinhole",
            Distortion::Fisheye(_) => "fisheye",
            Distortion::RadTan(_) => "radtan",
        }
    }

    /// Whether this is [`Distortion::None`] or has all-zero coefficients.
    pub fn is_identity(&self) -> bool {
        match self {
            Distortion::None => true,
            Distortion::Fisheye(_) => false,
            Distortion::RadTan(k) => k.iter().all(|&c| c == 0.0),
        }
    }

    /// Distorts normalised coordinates (x/z, y/z).
    pub fn distort_point(&self, n: Vector2<f64>) -> Vector2<f64> {
        match *self {
            Distortion::None => n,
            Distortion::Fisheye(k) => n * fisheye_point_scale(&k, n.norm_squared()),
            Distortion::RadTan(_) => self.distort(n).0,
        }
    }

    /// Distorts normalised coordinates (x/z, y/z); returns the distorted normalised point and its
    /// 2x2 Jacobian.
    pub fn distort(&self, n: Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        match *self {
            Distortion::None => (n, Matrix2::identity()),
            Distortion::Fisheye(k) => {
                let (scale, g) = fisheye_scale(&k, n.norm_squared());
                let j = Matrix2::identity() * scale + n * n.transpose() * g;
                (n * scale, j)
            }
            Distortion::RadTan([k1, k2, p1, p2, k3]) => {
                let (x, y) = (n.x, n.y);
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let drad = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3); // d radial / d r2
                let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                let j = Matrix2::new(
                    radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x,
                    2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y,
                    2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y,
                    radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x,
                );
                (Vector2::new(xd, yd), j)
            }
        }
    }

    /// Inverts [`Distortion::distort`] by Newton's method. For the fisheye model the result is
    /// the ray direction's tangent-plane coordinates, `None` at or past 90 degrees off axis or where
    /// the inversion does not converge.
    pub fn undistort(&self, d: Vector2<f64>) -> Option<Vector2<f64>> {
        match *self {
            Distortion::None => Some(d),
            Distortion::Fisheye(k) => {
                let thd = d.norm();
                if thd < 1e-12 {
                    return Some(d);
                }
                let th = fisheye_theta(&k, thd)?;
                if th >= std::f64::consts::FRAC_PI_2 - 1e-9 {
                    return None;
                }
                Some(d * (th.tan() / thd))
            }
            Distortion::RadTan(_) => {
                let mut n = d;
                for _ in 0..50 {
                    let (f, j) = self.distort(n);
                    let step = j.try_inverse()? * (f - d);
                    n -= step;
                    if step.norm() < 1e-14 {
                        break;
                    }
                }
                let (f, _) = self.distort(n);
                ((f - d).norm() < 1e-9 && n.iter().all(|v| v.is_finite())).then_some(n)
            }
        }
    }
}

/// The KB4 polynomial at theta^2 = t2: poly = theta_d / theta, and d theta_d / d theta.
fn kb_poly(k: &[f64; 4], t2: f64) -> (f64, f64) {
    let poly = kb_value(k, t2);
    let dpoly = 1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])));
    (poly, dpoly)
}

/// The Kannala-Brandt polynomial 1 + k1 t2 + k2 t2^2 + k3 t2^3 + k4 t2^4 at t2 = theta^2.
#[inline]
fn kb_value(k: &[f64; 4], t2: f64) -> f64 {
    1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))
}

/// The scale of [`fisheye_scale`] alone (the same arithmetic, so the same value), for projections
/// that need no Jacobian.
fn fisheye_point_scale(k: &[f64; 4], r2: f64) -> f64 {
    let r = r2.sqrt();
    if r < 1e-6 {
        return 1.0 + r2 * (k[0] - 1.0 / 3.0);
    }
    let th = r.atan();
    th * kb_value(k, th * th) / r
}

/// For a normalised point at squared radius r2: scale = theta_d / r and g = (d scale / d r) / r,
/// both smooth at r = 0.
fn fisheye_scale(k: &[f64; 4], r2: f64) -> (f64, f64) {
    let r = r2.sqrt();
    if r < 1e-6 {
        return (1.0 + r2 * (k[0] - 1.0 / 3.0), 2.0 * (k[0] - 1.0 / 3.0));
    }
    let th = r.atan();
    let (poly, dpoly) = kb_poly(k, th * th);
    let thd = th * poly;
    let dthd_dr = dpoly / (1.0 + r2);
    (thd / r, (dthd_dr * r - thd) / (r2 * r))
}

/// Solves theta_d = theta (1 + k1 theta^2 + ...) for theta in [0, pi), by Newton's method.
fn fisheye_theta(k: &[f64; 4], thd: f64) -> Option<f64> {
    let mut th = thd.min(3.0);
    for _ in 0..50 {
        let (poly, df) = kb_poly(k, th * th);
        let f = th * poly - thd;
        if df <= 1e-12 {
            return None;
        }
        let step = f / df;
        th = (th - step).max(0.0);
        if step.abs() < 1e-15 {
            break;
        }
    }
    let f = th * kb_poly(k, th * th).0 - thd;
    (f.abs() < 1e-10 && th.is_finite() && th < std::f64::consts::PI).then_some(th)
}

/// Intrinsics: image size, focal lengths, principal point and distortion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
}

impl Intrinsics {
    /// The image's long side in pixels, which every pixel threshold and noise scale is relative
    /// to (a portrait camera is a landscape one turned, with the same pixel scale).
    pub fn long_side(&self) -> u32 {
        self.width.max(self.height)
    }

    /// A pinhole camera from a 3x3 matrix `K` (zero skew).
    pub fn pinhole(k: &Matrix3<f64>, width: u32, height: u32) -> Self {
        Intrinsics {
            width,
            height,
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
            distortion: Distortion::None,
        }
    }

    /// The 3x3 matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a camera-frame point to pixels; `None` if it is not in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z <= MIN_DEPTH {
            return None;
        }
        let n = Vector2::new(p.x / p.z, p.y / p.z);
        let d = self.distortion.distort_point(n);
        Some(Vector2::new(
            self.fx * d.x + self.cx,
            self.fy * d.y + self.cy,
        ))
    }

    /// Projects a camera-frame point and returns the 2x3 Jacobian of the pixel with respect to it.
    pub fn project_with_jacobian(
        &self,
        p: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        if p.z <= MIN_DEPTH {
            return None;
        }
        let iz = 1.0 / p.z;
        let n = Vector2::new(p.x * iz, p.y * iz);
        let (d, jd) = self.distortion.distort(n);
        let jn = Matrix2x3::new(iz, 0.0, -n.x * iz, 0.0, iz, -n.y * iz);
        let f = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        Some((
            Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy),
            f * jd * jn,
        ))
    }

    /// Pixel to undistorted normalised coordinates (x/z, y/z); `None` where the pixel's ray is at or
    /// past 90 degrees off axis or the inversion fails.
    pub fn undistort_point(&self, uv: &Vector2<f64>) -> Option<Vector2<f64>> {
        let d = Vector2::new((uv.x - self.cx) / self.fx, (uv.y - self.cy) / self.fy);
        self.distortion.undistort(d)
    }

    /// Pixel to a unit ray in the camera frame.
    pub fn unproject(&self, uv: &Vector2<f64>) -> Option<Vector3<f64>> {
        let d = Vector2::new((uv.x - self.cx) / self.fx, (uv.y - self.cy) / self.fy);
        match self.distortion {
            Distortion::Fisheye(k) => {
                let thd = d.norm();
                if thd < 1e-12 {
                    return Some(Vector3::new(0.0, 0.0, 1.0));
                }
                let th = fisheye_theta(&k, thd)?;
                let s = th.sin() / thd;
                Some(Vector3::new(d.x * s, d.y * s, th.cos()))
            }
            _ => {
                let n = self.distortion.undistort(d)?;
                Some(Vector3::new(n.x, n.y, 1.0).normalize())
            }
        }
    }

    /// The same camera for an image of `width` x `height` pixels: focal lengths and principal
    /// point scale with the image (distortion coefficients are unitless).
    pub fn scaled(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
            distortion: self.distortion,
        }
    }

    /// Pinhole intrinsics for undistorted images of `new_size` (default: the same size).
    ///
    /// Fisheye: OpenCV's `fisheye::estimateNewCameraMatrixForUndistortRectify` with R = I and
    /// `balance` in [0, 1] (1 keeps every source pixel, 0 only valid ones). Radial-tangential:
    /// OpenCV's `getOptimalNewCameraMatrix` with alpha = `balance`. Pinhole: unchanged K.
    pub fn new_camera_matrix(
        &self,
        balance: f64,
        new_size: Option<(u32, u32)>,
    ) -> Option<Intrinsics> {
        let (nw, nh) = new_size.unwrap_or((self.width, self.height));
        let balance = balance.clamp(0.0, 1.0);
        let out = match self.distortion {
            Distortion::None => *self,
            Distortion::Fisheye(_) => {
                let (w, h) = (self.width as f64, self.height as f64);
                let (wi, hi) = ((self.width / 2) as f64, (self.height / 2) as f64);
                let pts = [
                    Vector2::new(wi, 0.0),
                    Vector2::new(w, hi),
                    Vector2::new(wi, h),
                    Vector2::new(0.0, hi),
                ];
                let aspect = self.fx / self.fy;
                let mut und = [Vector2::zeros(); 4];
                for (u, p) in und.iter_mut().zip(&pts) {
                    *u = self.undistort_point(p)?;
                }
                let mut cn = und.iter().sum::<Vector2<f64>>() / 4.0;
                for u in und.iter_mut() {
                    u.y *= aspect;
                }
                cn.y *= aspect;
                let minx = und.iter().map(|u| u.x).fold(f64::INFINITY, f64::min);
                let maxx = und.iter().map(|u| u.x).fold(f64::NEG_INFINITY, f64::max);
                let miny = und.iter().map(|u| u.y).fold(f64::INFINITY, f64::min);
                let maxy = und.iter().map(|u| u.y).fold(f64::NEG_INFINITY, f64::max);
                let fs = [
                    w * 0.5 / (cn.x - minx),
                    w * 0.5 / (maxx - cn.x),
                    h * 0.5 * aspect / (cn.y - miny),
                    h * 0.5 * aspect / (maxy - cn.y),
                ];
                let fmin = fs.iter().copied().fold(f64::INFINITY, f64::min);
                let fmax = fs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                let f = balance * fmin + (1.0 - balance) * fmax;
                let ncx = -cn.x * f + w * 0.5;
                let ncy = (-cn.y * f + h * aspect * 0.5) / aspect;
                Intrinsics {
                    width: self.width,
                    height: self.height,
                    fx: f,
                    fy: f / aspect,
                    cx: ncx,
                    cy: ncy,
                    distortion: Distortion::None,
                }
            }
            Distortion::RadTan(_) => self.optimal_new_camera_matrix(balance)?,
        };
        if !(out.fx.is_finite() && out.fy.is_finite() && out.fx > 0.0 && out.fy > 0.0) {
            return None;
        }
        Some(if (nw, nh) != (self.width, self.height) {
            out.scaled(nw, nh)
        } else {
            out
        })
    }

    /// OpenCV `getOptimalNewCameraMatrix` (centerPrincipalPoint = false), same image size.
    fn optimal_new_camera_matrix(&self, alpha: f64) -> Option<Intrinsics> {
        const N: usize = 9;
        let (w, h) = (self.width as f64, self.height as f64);
        let mut pts = vec![[Vector2::zeros(); N]; N];
        for (y, row) in pts.iter_mut().enumerate() {
            for (x, p) in row.iter_mut().enumerate() {
                let uv = Vector2::new(
                    x as f64 * (w - 1.0) / (N - 1) as f64,
                    y as f64 * (h - 1.0) / (N - 1) as f64,
                );
                *p = self.undistort_point(&uv)?;
            }
        }
        let (mut ox0, mut oy0, mut ox1, mut oy1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        let (mut ix0, mut iy0, mut ix1, mut iy1) = (f64::MIN, f64::MIN, f64::MAX, f64::MAX);
        for (y, row) in pts.iter().enumerate() {
            for (x, p) in row.iter().enumerate() {
                ox0 = ox0.min(p.x);
                ox1 = ox1.max(p.x);
                oy0 = oy0.min(p.y);
                oy1 = oy1.max(p.y);
                if x == 0 {
                    ix0 = ix0.max(p.x);
                }
                if x == N - 1 {
                    ix1 = ix1.min(p.x);
                }
                if y == 0 {
                    iy0 = iy0.max(p.y);
                }
                if y == N - 1 {
                    iy1 = iy1.min(p.y);
                }
            }
        }
        // Inner rectangle: only valid pixels; outer: every source pixel.
        let fx0 = (w - 1.0) / (ix1 - ix0);
        let fy0 = (h - 1.0) / (iy1 - iy0);
        let cx0 = -fx0 * ix0;
        let cy0 = -fy0 * iy0;
        let fx1 = (w - 1.0) / (ox1 - ox0);
        let fy1 = (h - 1.0) / (oy1 - oy0);
        let cx1 = -fx1 * ox0;
        let cy1 = -fy1 * oy0;
        let lerp = |a: f64, b: f64| a * (1.0 - alpha) + b * alpha;
        Some(Intrinsics {
            width: self.width,
            height: self.height,
            fx: lerp(fx0, fx1),
            fy: lerp(fy0, fy1),
            cx: lerp(cx0, cx1),
            cy: lerp(cy0, cy1),
            distortion: Distortion::None,
        })
    }
}

/// A rigid world-to-camera transform: p_cam = R p_world + t.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation world to camera.
    pub r: Matrix3<f64>,
    /// Translation world to camera.
    pub t: Vector3<f64>,
}

impl Pose {
    /// The identity.
    pub fn identity() -> Self {
        Pose {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// Applies the transform.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }

    /// From a camera-to-world rotation (a unit quaternion x, y, z, w) and position.
    pub fn from_camera_to_world_quat(q: [f64; 4], position: Vector3<f64>) -> Self {
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[3], q[0], q[1], q[2],
        ));
        let r_wc = uq.to_rotation_matrix().into_inner();
        Pose {
            r: r_wc,
            t: position,
        }
        .inverse()
    }

    /// A camera at `eye` looking at `target` with image up roughly along `up` (world).
    pub fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, up: &Vector3<f64>) -> Self {
        let z = (target - eye).normalize();
        // Image +x right (forward x up), +y down (forward x right).
        let x = z.cross(up).normalize();
        let y = z.cross(&x);
        let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Pose { r, t: -(r * eye) }
    }
}

/// A calibrated camera: intrinsics and world-to-camera extrinsics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// World to camera.
    pub pose: Pose,
}

impl Camera {
    /// A world point in the camera frame.
    pub fn to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.pose.apply(p)
    }

    /// Projects a world point to pixels; `None` if it is not in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.intrinsics.project(&self.to_camera(p))
    }

    /// Projects a world point, with the 2x3 Jacobian of the pixel with respect to the world point.
    pub fn project_with_jacobian(
        &self,
        p: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let (uv, j) = self.intrinsics.project_with_jacobian(&self.to_camera(p))?;
        Some((uv, j * self.pose.r))
    }

    /// The camera centre in world coordinates.
    pub fn center(&self) -> Vector3<f64> {
        -(self.pose.r.transpose() * self.pose.t)
    }

    /// The optical axis in world coordinates.
    pub fn axis(&self) -> Vector3<f64> {
        self.pose.r.row(2).transpose()
    }

    /// Whether a pixel lies inside the image.
    pub fn in_image(&self, uv: &Vector2<f64>) -> bool {
        uv.x >= 0.0
            && uv.y >= 0.0
            && uv.x < self.intrinsics.width as f64
            && uv.y < self.intrinsics.height as f64
    }
}

/// The cameras of a take: one per view, or one per view and frame when extrinsics move.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraTable {
    /// Number of views.
    pub views: usize,
    /// Number of frames.
    pub frames: usize,
    /// Whether `cams` holds one camera per (view, frame) (view-major) or one per view.
    pub per_frame: bool,
    /// The cameras.
    pub cams: Vec<Camera>,
}

impl CameraTable {
    /// Static cameras, one per view, for `frames` frames.
    pub fn fixed(cams: Vec<Camera>, frames: usize) -> Self {
        CameraTable {
            views: cams.len(),
            frames,
            per_frame: false,
            cams,
        }
    }

    /// The camera of `view` at `frame`.
    pub fn get(&self, view: usize, frame: usize) -> &Camera {
        if self.per_frame {
            &self.cams[view * self.frames + frame]
        } else {
            &self.cams[view]
        }
    }

    /// The mean camera centre: a take-local origin that keeps f32 coordinates small.
    pub fn origin(&self) -> Vector3<f64> {
        if self.cams.is_empty() {
            return Vector3::zeros();
        }
        self.cams.iter().map(|c| c.center()).sum::<Vector3<f64>>() / self.cams.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cams() -> Vec<Intrinsics> {
        let base = Intrinsics {
            width: 3840,
            height: 2160,
            fx: 1800.0,
            fy: 1795.0,
            cx: 1921.3,
            cy: 1079.2,
            distortion: Distortion::None,
        };
        vec![
            base,
            Intrinsics {
                distortion: Distortion::Fisheye([0.03, -0.01, 0.002, -0.0005]),
                ..base
            },
            Intrinsics {
                distortion: Distortion::RadTan([-0.12, 0.03, 0.001, -0.0007, -0.002]),
                ..base
            },
        ]
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        for c in cams() {
            for p in [
                Vector3::new(0.3, -0.2, 2.0),
                Vector3::new(1e-9, 0.0, 1.0),
                Vector3::new(-1.1, 0.7, 1.5),
            ] {
                let (uv, j) = c.project_with_jacobian(&p).unwrap();
                assert!((uv - c.project(&p).unwrap()).norm() < 1e-9);
                for k in 0..3 {
                    let mut dp = Vector3::zeros();
                    dp[k] = 1e-6;
                    let fd = (c.project(&(p + dp)).unwrap() - c.project(&(p - dp)).unwrap()) / 2e-6;
                    assert!(
                        (fd - j.column(k)).norm() < 1e-4 * (1.0 + fd.norm()),
                        "{:?} {k}: {fd} vs {}",
                        c.distortion,
                        j.column(k)
                    );
                }
            }
        }
    }

    #[test]
    fn undistort_inverts_projection() {
        for c in cams() {
            for p in [
                Vector3::new(0.3, -0.2, 2.0),
                Vector3::new(0.0, 0.0, 1.0),
                Vector3::new(-1.1, 0.5, 1.5),
            ] {
                let uv = c.project(&p).unwrap();
                let n = c.undistort_point(&uv).unwrap();
                assert!(
                    (n - Vector2::new(p.x / p.z, p.y / p.z)).norm() < 1e-9,
                    "{:?}",
                    c.distortion
                );
                let ray = c.unproject(&uv).unwrap();
                assert!((ray - p.normalize()).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn behind_camera_is_not_projected() {
        for c in cams() {
            assert!(c.project(&Vector3::new(0.1, 0.1, -1.0)).is_none());
            assert!(c.project(&Vector3::new(0.1, 0.1, 0.0)).is_none());
        }
    }

    #[test]
    fn new_camera_matrix_matches_opencv() {
        // Values printed by OpenCV 4 (cv2.fisheye.estimateNewCameraMatrixForUndistortRectify and
        // cv2.getOptimalNewCameraMatrix) for the same K and distortion.
        let c = cams();
        let cases: [(&Intrinsics, f64, [f64; 4]); 6] = [
            (
                &c[1],
                0.0,
                [
                    1592.2794654781096,
                    1587.8564669628927,
                    1922.8063781097496,
                    1078.9245113848704,
                ],
            ),
            (
                &c[1],
                0.8,
                [
                    1213.356075569049,
                    1209.9856420258016,
                    1922.138529073341,
                    1079.180451250132,
                ],
            ),
            (
                &c[1],
                1.0,
                [
                    1118.6252280917838,
                    1115.517935791529,
                    1921.9715668142387,
                    1079.2444362164476,
                ],
            ),
            (
                &c[2],
                0.0,
                [
                    1588.5188532996822,
                    1718.1284368877534,
                    1915.1305114230795,
                    1081.484963127822,
                ],
            ),
            (
                &c[2],
                0.5,
                [
                    1570.172617769757,
                    1632.5154700026233,
                    1914.7406236259374,
                    1083.1875135888286,
                ],
            ),
            (
                &c[2],
                1.0,
                [
                    1551.826382239832,
                    1546.902503117493,
                    1914.3507358287952,
                    1084.890064049835,
                ],
            ),
        ];
        for (cam, b, want) in cases {
            let k = cam.new_camera_matrix(b, None).unwrap();
            let got = [k.fx, k.fy, k.cx, k.cy];
            // OpenCV undistorts radial-tangential points with 5 fixed-point iterations, which is
            // off by ~1e-5 relative; ours converges, so allow that much there.
            let tol = if matches!(cam.distortion, Distortion::RadTan(_)) {
                0.05
            } else {
                1e-3
            };
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (g - w).abs() < tol,
                    "{:?} balance {b}: {got:?} vs {want:?}",
                    cam.distortion
                );
            }
        }
    }

    #[test]
    fn look_at_is_upright() {
        // Looking along +X with Z up: world up is image up (-v), world right (-Y) is image +u.
        let eye = Vector3::new(-3.0, 0.0, 1.0);
        let p = Pose::look_at(&eye, &Vector3::new(0.0, 0.0, 1.0), &Vector3::z());
        assert!((p.r.determinant() - 1.0).abs() < 1e-12);
        let up = p.apply(&Vector3::new(0.0, 0.0, 2.0));
        let right = p.apply(&Vector3::new(0.0, -1.0, 1.0));
        assert!(up.y < -0.9 && up.x.abs() < 1e-12 && up.z > 0.0);
        assert!(right.x > 0.9 && right.y.abs() < 1e-12);
        assert!((p.apply(&eye)).norm() < 1e-12);
    }
}
