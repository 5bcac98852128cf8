//! The wearer's box in an exo view from the Aria head, as Ego-Exo4D's automatic pipeline
//! proposes it (spec/method.md, stage 1): a vertical cylinder of radius 0.3 m reaching 1.5 m
//! below the head, 100 points on its surface (10 rings of 10) projected through the real camera
//! model; the box of the projections, clipped to the image, is rejected when it covers less
//! than 0.5% of the image or its height over width is outside 0.5..5. `detect` starts its search
//! for the person there instead of the whole frame, so the wearer is the person found.

use nalgebra::{Vector2, Vector3};

use crate::geometry::camera::Camera;

/// Cylinder radius, metres.
pub const RADIUS_M: f64 = 0.3;
/// How far the cylinder reaches below the head, metres.
pub const HEIGHT_M: f64 = 1.5;
/// Rings and points per ring (10 x 10 = 100 points).
pub const RINGS: usize = 10;
/// Smallest box, as a share of the image area.
pub const MIN_AREA: f64 = 0.005;
/// Allowed height / width of the box.
pub const ASPECT: (f64, f64) = (0.5, 5.0);

/// The cylinder's surface points below `head` (world, Z up): rings from the head's height down
/// to 1.5 m below it, each at angles k x 36 degrees.
pub fn cylinder_points(head: &[f64; 3]) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(RINGS * RINGS);
    for r in 0..RINGS {
        let z = head[2] - HEIGHT_M * r as f64 / (RINGS - 1) as f64;
        for a in 0..RINGS {
            let th = std::f64::consts::TAU * a as f64 / RINGS as f64;
            out.push(Vector3::new(
                head[0] + RADIUS_M * th.cos(),
                head[1] + RADIUS_M * th.sin(),
                z,
            ));
        }
    }
    out
}

/// The proposal box `[x0, y0, x1, y1]` (pixels of `cam`, clipped to its image) and the
/// projected points it bounds, or `None` when it is rejected or no point projects.
pub fn proposal(cam: &Camera, head: &[f64; 3]) -> Option<([f64; 4], Vec<Vector2<f64>>)> {
    let pts: Vec<Vector2<f64>> = cylinder_points(head)
        .iter()
        .filter_map(|p| cam.project(p))
        .filter(|q| q.iter().all(|v| v.is_finite()))
        .collect();
    if pts.is_empty() {
        return None;
    }
    let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for q in &pts {
        b = [b[0].min(q.x), b[1].min(q.y), b[2].max(q.x), b[3].max(q.y)];
    }
    let b = [b[0].max(0.0), b[1].max(0.0), b[2].min(w), b[3].min(h)];
    let (bw, bh) = (b[2] - b[0], b[3] - b[1]);
    if bw <= 0.0 || bh <= 0.0 || bw * bh < MIN_AREA * w * h {
        return None;
    }
    let aspect = bh / bw;
    (ASPECT.0..=ASPECT.1).contains(&aspect).then_some((b, pts))
}

/// Whether the point `uv` lies in the box `b`.
pub fn contains(b: &[f64; 4], uv: &Vector2<f64>) -> bool {
    uv.x >= b[0] && uv.x <= b[2] && uv.y >= b[1] && uv.y <= b[3]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::{Distortion, Intrinsics, Pose};

    /// A camera 4 m from the origin along -Y at 1 m height, looking along +Y (world Z up).
    fn camera(distortion: Distortion) -> Camera {
        Camera {
            intrinsics: Intrinsics {
                width: 1920,
                height: 1080,
                fx: 1000.0,
                fy: 1000.0,
                cx: 960.0,
                cy: 540.0,
                distortion,
            },
            pose: Pose::look_at(
                &Vector3::new(0.0, -4.0, 1.0),
                &Vector3::new(0.0, 0.0, 1.0),
                &Vector3::new(0.0, 0.0, 1.0),
            ),
        }
    }

    #[test]
    fn the_pinhole_box_is_the_hand_computed_one() {
        // Head at (0, 0, 1.7): the rings' points at angles 0 and 180 degrees are 0.3 m to the
        // sides at 4 m depth (x = 960 +- 1000 x 0.3 / 4 = 885, 1035); the nearest points (angles
        // 252 and 288, d = 4 - 0.3 sin 72 = 3.7147 m deep) bound the top ring at 540 - 1000 x
        // 0.7 / d = 351.56 and the bottom ring (1.5 m lower, z = 0.2) at 540 + 1000 x 0.8 / d =
        // 755.36.
        let (b, pts) = proposal(&camera(Distortion::None), &[0.0, 0.0, 1.7]).unwrap();
        assert_eq!(pts.len(), 100);
        let d = 4.0 - 0.3 * 72f64.to_radians().sin();
        let want = [885.0, 540.0 - 700.0 / d, 1035.0, 540.0 + 800.0 / d];
        for (g, w) in b.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{b:?} vs {want:?}");
        }
    }

    #[test]
    fn the_fisheye_box_bounds_the_distorted_extremes() {
        let k = [0.05, -0.02, 0.004, -0.001];
        let cam = camera(Distortion::Fisheye(k));
        let (b, _) = proposal(&cam, &[0.0, 0.0, 1.7]).unwrap();
        // By hand: the same extreme points through KB4, theta_d = theta (1 + k1 t^2 + ...).
        let kb = |x: f64, y: f64| {
            let r = (x * x + y * y).sqrt();
            let th = r.atan();
            let t2 = th * th;
            let thd =
                th * (1.0 + k[0] * t2 + k[1] * t2 * t2 + k[2] * t2.powi(3) + k[3] * t2.powi(4));
            (960.0 + 1000.0 * x * thd / r, 540.0 + 1000.0 * y * thd / r)
        };
        // The leftmost point: angle 180 on the ring nearest the camera's height (ring 4, z =
        // 1.7 - 1.5 x 4 / 9), as off-axis rows are pulled in further.
        let (x0, _) = kb(-0.3 / 4.0, -(1.7 - 1.5 * 4.0 / 9.0 - 1.0) / 4.0);
        let d = 4.0 - 0.3 * 72f64.to_radians().sin();
        let xn = 0.3 * 72f64.to_radians().cos() / d;
        let (_, y0) = kb(xn, -0.7 / d);
        let (_, y1) = kb(xn, 0.8 / d);
        assert!(
            (b[0] - x0).abs() < 1e-6 && (b[1] - y0).abs() < 1e-6 && (b[3] - y1).abs() < 1e-6,
            "{b:?}"
        );
        // Fisheye pulls the box in: it is smaller than the pinhole's.
        let (p, _) = proposal(&camera(Distortion::None), &[0.0, 0.0, 1.7]).unwrap();
        assert!(b[1] > p[1] && b[3] < p[3]);
    }

    #[test]
    fn far_boxes_and_unseen_heads_are_rejected() {
        let cam = camera(Distortion::None);
        // 60 m away: the box is far under 0.5% of the image.
        assert!(proposal(&cam, &[0.0, 56.0, 1.7]).is_none());
        // Behind the camera.
        assert!(proposal(&cam, &[0.0, -8.0, 1.7]).is_none());
        // The wearer's box holds the projected head; a bystander's 1.5 m aside does not.
        let (b, _) = proposal(&cam, &[0.0, 0.0, 1.7]).unwrap();
        let head = cam.project(&Vector3::new(0.0, 0.0, 1.7)).unwrap();
        let other = cam.project(&Vector3::new(1.5, 0.0, 1.7)).unwrap();
        assert!(contains(&b, &head) && !contains(&b, &other));
    }
}
