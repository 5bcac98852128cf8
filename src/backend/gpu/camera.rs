//! Cameras packed for the WGSL camera library (shaders/lib/camera.wgsl), in a take-local frame.

use super::shared::Vec4;
use crate::geometry::camera::{Camera, CameraTable, Distortion};
use nalgebra::Vector3;

crate::shared_struct! {
    /// One camera as the shaders read it (112 bytes; `Cam` in the generated gen/camera.wgsl).
    pub struct Cam {
        /// fx, fy, cx, cy.
        pub intr: Vec4,
        /// Fisheye k1..k4, or radial-tangential k1, k2, p1, p2.
        pub dist: Vec4,
        /// Radial-tangential k3, model (0 pinhole, 1 fisheye, 2 radtan), width, height.
        pub extra: Vec4,
        /// Rows of world-to-camera [R | t] in the local frame.
        pub r0: Vec4,
        /// Second row.
        pub r1: Vec4,
        /// Third row.
        pub r2: Vec4,
        /// Camera centre in the local frame, then padding.
        pub center: Vec4,
    }
}

/// The cameras' packed form.
pub type GpuCamera = Cam;

impl GpuCamera {
    /// Packs `cam` for a frame whose origin is `origin` (world), so that p_local = p_world - origin.
    pub fn new(cam: &Camera, origin: &Vector3<f64>) -> Self {
        let i = &cam.intrinsics;
        let (model, dist, k3) = match i.distortion {
            Distortion::None => (0.0, [0.0; 4], 0.0),
            Distortion::Fisheye(k) => (1.0, k, 0.0),
            Distortion::RadTan([k1, k2, p1, p2, k3]) => (2.0, [k1, k2, p1, p2], k3),
        };
        let r = &cam.pose.r;
        let t = cam.pose.t + r * origin;
        let c = cam.center() - origin;
        let f = |x: f64| x as f32;
        let row = |a: usize| Vec4([f(r[(a, 0)]), f(r[(a, 1)]), f(r[(a, 2)]), f(t[a])]);
        Cam {
            intr: Vec4([f(i.fx), f(i.fy), f(i.cx), f(i.cy)]),
            dist: Vec4(dist.map(f)),
            extra: Vec4([f(k3), model, i.width as f32, i.height as f32]),
            r0: row(0),
            r1: row(1),
            r2: row(2),
            center: Vec4([f(c.x), f(c.y), f(c.z), 0.0]),
        }
    }

    /// Packs frames `range` of a camera table, view-major (all cameras if the table is static).
    pub fn table(
        cams: &CameraTable,
        range: std::ops::Range<usize>,
        origin: &Vector3<f64>,
    ) -> Vec<GpuCamera> {
        if cams.per_frame {
            (0..cams.views)
                .flat_map(|v| range.clone().map(move |t| (v, t)))
                .map(|(v, t)| GpuCamera::new(cams.get(v, t), origin))
                .collect()
        } else {
            cams.cams
                .iter()
                .map(|c| GpuCamera::new(c, origin))
                .collect()
        }
    }
}
