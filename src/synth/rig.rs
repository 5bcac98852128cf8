//! A synthetic exo rig: GoPro-like fisheye cameras spread around the working area, looking at it.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Distortion, Intrinsics, Pose};
use crate::geometry::rotation::exp_so3_slice;
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Options of [`gopro_rig`]. Pixel quantities are for a 3840-pixel-wide image and scale with
/// `width`.
#[derive(Clone, Debug, PartialEq)]
pub struct RigOptions {
    /// Image width, pixels (default 3840).
    pub width: u32,
    /// Image height, pixels (default 2160).
    pub height: u32,
    /// Centre of the working area on the floor, world (x, y) (default origin).
    pub center: [f64; 2],
    /// Height of the point the cameras aim at, metres (default 1.0).
    pub target_height: f64,
    /// Random offset of each camera's aim point, metres (default 0.15).
    pub aim_jitter: f64,
    /// Horizontal distance of the cameras from the centre, metres (default 2.6..4.0).
    pub distance: (f64, f64),
    /// Camera heights, metres (default 1.0..2.5).
    pub elevation: (f64, f64),
    /// Random change of each camera's azimuth from even spacing, radians (default 0.25).
    pub azimuth_jitter: f64,
    /// Roll about the optical axis, radians at most (default 0.03).
    pub roll_jitter: f64,
    /// Focal length range, pixels at 3840 width (default 1750..1850); fy = fx within 0.2%.
    pub focal: (f64, f64),
    /// Range of the first KB4 coefficient k1 (default 0.02..0.06); k2..k4 are small.
    pub k1: (f64, f64),
    /// Principal point offset from the image centre, pixels at most (default 6).
    pub principal_offset: f64,
}

impl Default for RigOptions {
    fn default() -> Self {
        RigOptions {
            width: 3840,
            height: 2160,
            center: [0.0, 0.0],
            target_height: 1.0,
            aim_jitter: 0.15,
            distance: (2.6, 4.0),
            elevation: (1.0, 2.5),
            azimuth_jitter: 0.25,
            roll_jitter: 0.03,
            focal: (1750.0, 1850.0),
            k1: (0.02, 0.06),
            principal_offset: 6.0,
        }
    }
}

impl RigOptions {
    /// Checks that every option is usable.
    pub fn validate(&self) -> Result<()> {
        let range = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 <= r.1;
        let ok = self.width > 0
            && self.height > 0
            && self.center.iter().all(|c| c.is_finite())
            && self.target_height.is_finite()
            && [
                self.aim_jitter,
                self.azimuth_jitter,
                self.roll_jitter,
                self.principal_offset,
            ]
            .iter()
            .all(|x| x.is_finite() && *x >= 0.0)
            && range(self.distance)
            && self.distance.0 > 0.0
            && range(self.elevation)
            && range(self.focal)
            && self.focal.0 > 0.0
            && range(self.k1);
        if ok {
            Ok(())
        } else {
            Err(Error::usage(format!(
                "rig options: need a positive image size, finite values, ordered ranges and \
                 positive distances and focal lengths; got {self:?}"
            )))
        }
    }
}

/// Draws from `r`, or returns `r.0` for an empty range.
fn draw(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

/// Cameras per ring of a dome-like rig (takes with more views stack rings).
pub const RING: usize = 8;

/// `views` GoPro-like cameras named `cam01`, `cam02`, ...: KB4 fisheye, roughly evenly spaced
/// in azimuth around the working area, at the given distances and heights, aiming at it. With
/// more than [`RING`] views they form a dome: `ceil(views / RING)` rings at heights spread over
/// the elevation range (each ring's azimuths offset by half a step), up to
/// [`crate::triangulate::MAX_VIEWS`].
pub fn gopro_rig(views: usize, seed: u64, opts: &RigOptions) -> Result<Vec<(String, Camera)>> {
    opts.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scale = opts.width as f64 / 3840.0;
    let az0 = rng.random_range(0.0..2.0 * PI);
    if views > crate::triangulate::MAX_VIEWS {
        return Err(crate::error::Error::usage(format!(
            "a rig of {views} views: at most {}",
            crate::triangulate::MAX_VIEWS
        )));
    }
    let rings = views.div_ceil(RING);
    let mut out = Vec::with_capacity(views);
    for v in 0..views {
        let j = opts.azimuth_jitter;
        let (az, height) = if rings == 1 {
            let az = az0 + 2.0 * PI * v as f64 / views as f64 + draw(&mut rng, (-j, j));
            (az, None)
        } else {
            // Dome: views spread over the rings, ring r at the r-th height step.
            let (ring, slot) = (v % rings, v / rings);
            let per = views.div_ceil(rings);
            let offset = if ring % 2 == 1 { PI / per as f64 } else { 0.0 };
            let az = az0 + 2.0 * PI * slot as f64 / per as f64 + offset + draw(&mut rng, (-j, j));
            let (lo, hi) = opts.elevation;
            (
                az,
                Some(lo + (hi - lo) * (ring as f64 + 0.5) / rings as f64),
            )
        };
        let dist = draw(&mut rng, opts.distance);
        let elevation = draw(&mut rng, opts.elevation);
        let eye = Vector3::new(
            opts.center[0] + dist * az.cos(),
            opts.center[1] + dist * az.sin(),
            height.unwrap_or(elevation),
        );
        let a = opts.aim_jitter;
        let target = Vector3::new(
            opts.center[0] + draw(&mut rng, (-a, a)),
            opts.center[1] + draw(&mut rng, (-a, a)),
            opts.target_height + draw(&mut rng, (-a, a)),
        );
        let look = Pose::look_at(&eye, &target, &Vector3::z());
        let roll = exp_so3_slice(&[
            0.0,
            0.0,
            draw(&mut rng, (-opts.roll_jitter, opts.roll_jitter)),
        ]);
        let r = roll * look.r;
        let pose = Pose { r, t: -(r * eye) };
        let fx = draw(&mut rng, opts.focal) * scale;
        let fy = fx * (1.0 + draw(&mut rng, (-0.002, 0.002)));
        let p = opts.principal_offset * scale;
        let k = [
            draw(&mut rng, opts.k1),
            draw(&mut rng, (-0.02, 0.0)),
            draw(&mut rng, (-0.002, 0.006)),
            draw(&mut rng, (-0.002, 0.0)),
        ];
        let intrinsics = Intrinsics {
            width: opts.width,
            height: opts.height,
            fx,
            fy,
            cx: 0.5 * opts.width as f64 + draw(&mut rng, (-p, p)),
            cy: 0.5 * opts.height as f64 + draw(&mut rng, (-p, p)),
            distortion: Distortion::Fisheye(k),
        };
        out.push((format!("cam{:02}", v + 1), Camera { intrinsics, pose }));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cameras_surround_and_aim_at_the_area() {
        let o = RigOptions::default();
        let rig = gopro_rig(4, 7, &o).expect("rig");
        assert_eq!(rig.len(), 4);
        let names: Vec<&str> = rig.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["cam01", "cam02", "cam03", "cam04"]);
        let mut az = Vec::new();
        for (_, cam) in &rig {
            let c = cam.center();
            let d = c.x.hypot(c.y);
            assert!((o.distance.0..=o.distance.1).contains(&d), "distance {d}");
            assert!(
                (o.elevation.0..=o.elevation.1).contains(&c.z),
                "height {}",
                c.z
            );
            az.push(c.y.atan2(c.x));
            let i = &cam.intrinsics;
            assert!((1750.0..=1850.0).contains(&i.fx) && (i.fy / i.fx - 1.0).abs() < 0.003);
            assert!((i.cx - 1920.0).abs() <= 6.0 && (i.cy - 1080.0).abs() <= 6.0);
            let Distortion::Fisheye(k) = i.distortion else {
                panic!("fisheye expected");
            };
            assert!((0.02..=0.06).contains(&k[0]) && k[1..].iter().all(|x| x.abs() < 0.021));
            // The aim point is near the image centre, the image is upright: a point above the
            // aim point is higher in the image (smaller v), one to the camera's right is right.
            let aim = Vector3::new(0.0, 0.0, 1.0);
            let uv = cam.project(&aim).expect("in front");
            assert!(
                (uv - nalgebra::Vector2::new(1920.0, 1080.0)).norm() < 250.0,
                "{uv}"
            );
            let up = cam.project(&(aim + Vector3::z() * 0.5)).expect("in front");
            assert!(up.y < uv.y - 100.0 && (up.x - uv.x).abs() < 60.0);
            let fwd = (aim - c).normalize();
            let right = fwd.cross(&Vector3::z()).normalize();
            let r = cam.project(&(aim + right * 0.5)).expect("in front");
            assert!(r.x > uv.x + 100.0);
        }
        // Spread around: consecutive azimuths differ by about 90 degrees.
        for k in 0..4 {
            let d = (az[(k + 1) % 4] - az[k]).rem_euclid(2.0 * PI);
            assert!((d - PI / 2.0).abs() < 0.55, "spacing {d}");
        }
        assert_eq!(gopro_rig(4, 7, &o).expect("rig"), rig);
        assert_ne!(gopro_rig(4, 8, &o).expect("rig"), rig);
        // Another image size scales the pixel quantities.
        let small = RigOptions {
            width: 1920,
            height: 1080,
            ..o.clone()
        };
        let s = gopro_rig(4, 7, &small).expect("rig");
        assert!((s[0].1.intrinsics.fx - rig[0].1.intrinsics.fx * 0.5).abs() < 1e-9);
        assert!(gopro_rig(
            2,
            1,
            &RigOptions {
                distance: (3.0, 2.0),
                ..o
            }
        )
        .is_err());
    }
}
