//! The crop warp: a model's input cut out of a frame (a rotated rectangle, resampled bilinearly,
//! normalised, in the model's layout and colour order), with fisheye and radial-tangential
//! frames undistorted inside the warp, and the inverse map from the model's input pixels back
//! to the frame.
//!
//! Crops live in a view's working space ([`PixelSpace`]): the frame's own pixels for a camera
//! without distortion (or without a calibration), else a pinhole view with the calibration's K
//! in which the detector sees straight lines, as the paper's detectors saw undistorted images.
//! Pixel coordinates are continuous with pixel centres at i + 0.5.

use image::RgbImage;
use nalgebra::Vector2;

use super::config::{Colour, ModelConfig, TensorLayout};
use crate::geometry::camera::Intrinsics;

/// A rotated rectangle in a view's working space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Roi {
    /// Centre.
    pub center: Vector2<f64>,
    /// Width and height.
    pub size: Vector2<f64>,
    /// Rotation (radians): the crop's x axis is (cos, sin) in the working space.
    pub rotation: f64,
}

impl Roi {
    /// The square about the centre of a `w` x `h` frame that holds all of it.
    pub fn whole(w: f64, h: f64) -> Roi {
        let s = w.max(h);
        Roi {
            center: Vector2::new(w / 2.0, h / 2.0),
            size: Vector2::new(s, s),
            rotation: 0.0,
        }
    }

    /// An axis-aligned box `[x0, y0, x1, y1]` scaled by `scale` about its centre and padded to
    /// the aspect `w / h`.
    pub fn boxed(b: [f64; 4], scale: f64, aspect: f64) -> Roi {
        let (mut w, mut h) = ((b[2] - b[0]).abs() * scale, (b[3] - b[1]).abs() * scale);
        if w > aspect * h {
            h = w / aspect;
        } else {
            w = h * aspect;
        }
        Roi {
            center: Vector2::new((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0),
            size: Vector2::new(w.max(1.0), h.max(1.0)),
            rotation: 0.0,
        }
    }

    /// A square of side `side` centred at `center`, rotated so that `up` (a direction in the
    /// working space) points straight up in the crop.
    pub fn square_up(center: Vector2<f64>, side: f64, up: Vector2<f64>) -> Roi {
        Roi {
            center,
            size: Vector2::new(side, side),
            rotation: up.x.atan2(-up.y),
        }
    }

    /// Whether every number is finite and the size positive.
    pub fn is_valid(&self) -> bool {
        self.center.iter().all(|v| v.is_finite())
            && self.size.iter().all(|v| v.is_finite() && *v > 0.0)
            && self.rotation.is_finite()
    }

    /// The working-space point of input pixel coordinate `(x, y)` of a `iw` x `ih` input.
    pub fn to_work(&self, x: f64, y: f64, iw: u32, ih: u32) -> Vector2<f64> {
        let u = (x / iw as f64 - 0.5) * self.size.x;
        let v = (y / ih as f64 - 0.5) * self.size.y;
        let (s, c) = self.rotation.sin_cos();
        self.center + Vector2::new(c * u - s * v, s * u + c * v)
    }

    /// Keypoints (x, y, confidence) in input pixel coordinates to the working space.
    pub fn points_to_work(&self, points: &[[f64; 3]], iw: u32, ih: u32) -> Vec<[f64; 3]> {
        points
            .iter()
            .map(|p| {
                let w = self.to_work(p[0], p[1], iw, ih);
                [w.x, w.y, p[2]]
            })
            .collect()
    }

    /// The input pixel coordinate of working-space point `p` (the inverse of [`Roi::to_work`]).
    pub fn from_work(&self, p: Vector2<f64>, iw: u32, ih: u32) -> Vector2<f64> {
        let d = p - self.center;
        let (s, c) = self.rotation.sin_cos();
        let (u, v) = (c * d.x + s * d.y, -s * d.x + c * d.y);
        Vector2::new(
            (u / self.size.x + 0.5) * iw as f64,
            (v / self.size.y + 0.5) * ih as f64,
        )
    }
}

/// A view's working space for crops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PixelSpace {
    /// The frame's pixels.
    Frame,
    /// A pinhole view with the calibration's K (at the frame's size): crops are undistorted.
    Pinhole {
        /// The calibration at the frame's size.
        calib: Intrinsics,
    },
}

impl PixelSpace {
    /// The working space of a frame of `w` x `h` from a camera calibrated as `calib` (scaled to
    /// the frame size; a camera without distortion works in frame pixels).
    pub fn for_frame(calib: Option<&Intrinsics>, w: u32, h: u32) -> PixelSpace {
        match calib {
            Some(c) if !c.distortion.is_identity() => PixelSpace::Pinhole {
                calib: if c.width == w && c.height == h {
                    *c
                } else {
                    c.scaled(w, h)
                },
            },
            _ => PixelSpace::Frame,
        }
    }

    /// The frame pixel of working-space point `p` (`None` where the camera cannot see it).
    pub fn to_frame(&self, p: Vector2<f64>) -> Option<Vector2<f64>> {
        match self {
            PixelSpace::Frame => Some(p),
            PixelSpace::Pinhole { calib: c } => {
                let n = Vector2::new((p.x - c.cx) / c.fx, (p.y - c.cy) / c.fy);
                let d = c.distortion.distort_point(n);
                let q = Vector2::new(c.fx * d.x + c.cx, c.fy * d.y + c.cy);
                q.iter().all(|v| v.is_finite()).then_some(q)
            }
        }
    }

    /// The working-space point of frame pixel `q`.
    pub fn from_frame(&self, q: Vector2<f64>) -> Option<Vector2<f64>> {
        match self {
            PixelSpace::Frame => Some(q),
            PixelSpace::Pinhole { calib: c } => {
                let n = c.undistort_point(&q)?;
                Some(Vector2::new(c.fx * n.x + c.cx, c.fy * n.y + c.cy))
            }
        }
    }
}

/// Bilinear sample of `img` at continuous pixel coordinate `q` (centres at i + 0.5); black
/// outside the image.
fn sample(img: &RgbImage, q: Vector2<f64>) -> [f32; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x, y) = (q.x - 0.5, q.y - 0.5);
    if !(x > -1.0 && y > -1.0 && x < w as f64 && y < h as f64) {
        return [0.0; 3];
    }
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let mut out = [0.0f32; 3];
    for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
            let (xi, yi) = (x0 + dx, y0 + dy);
            if xi < 0 || yi < 0 || xi >= w || yi >= h {
                continue;
            }
            let p = img.get_pixel(xi as u32, yi as u32).0;
            let wgt = wx * wy;
            for c in 0..3 {
                out[c] += wgt * p[c] as f32;
            }
        }
    }
    out
}

/// Writes the crop `roi` of `frame` (in `space`) into `out` (one input of `model`: height x
/// width x 3 values in the model's layout, colour order and normalisation).
pub fn warp(frame: &RgbImage, space: &PixelSpace, roi: &Roi, model: &ModelConfig, out: &mut [f32]) {
    let [iw, ih] = model.size;
    let plane = (iw * ih) as usize;
    debug_assert_eq!(out.len(), plane * 3);
    let order = match model.colour {
        Colour::Rgb => [0, 1, 2],
        Colour::Bgr => [2, 1, 0],
    };
    for y in 0..ih {
        for x in 0..iw {
            let p = roi.to_work(x as f64 + 0.5, y as f64 + 0.5, iw, ih);
            let rgb = space.to_frame(p).map_or([0.0; 3], |q| sample(frame, q));
            let i = (y * iw + x) as usize;
            for (c, &src) in order.iter().enumerate() {
                let v = (rgb[src] / model.scale - model.mean[c]) / model.std[c];
                match model.layout {
                    TensorLayout::Nhwc => out[i * 3 + c] = v,
                    TensorLayout::Nchw => out[c * plane + i] = v,
                }
            }
        }
    }
}

/// One crop of a frame: where, in which working space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropJob {
    /// The view's working space.
    pub space: PixelSpace,
    /// The crop.
    pub roi: Roi,
}

/// The crops `jobs` of `frame` as `model`'s inputs, one after another (the CPU backend's crop
/// warp; crops in parallel).
pub fn warp_jobs(frame: &RgbImage, jobs: &[CropJob], model: &ModelConfig) -> Vec<f32> {
    use rayon::prelude::*;
    let per = (model.size[0] * model.size[1] * 3) as usize;
    let mut out = vec![0.0f32; per * jobs.len()];
    out.par_chunks_mut(per.max(1))
        .zip(jobs)
        .for_each(|(slot, j)| warp(frame, &j.space, &j.roi, model, slot));
    out
}

/// The frame pixel of input pixel coordinate `(x, y)` of `model`'s crop `roi` in `space`.
pub fn input_to_frame(
    space: &PixelSpace,
    roi: &Roi,
    model: &ModelConfig,
    x: f64,
    y: f64,
) -> Option<Vector2<f64>> {
    space.to_frame(roi.to_work(x, y, model.size[0], model.size[1]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::Distortion;

    #[test]
    fn roi_maps_invert() {
        let r = Roi::square_up(Vector2::new(300.0, 200.0), 120.0, Vector2::new(1.0, -2.0));
        for (x, y) in [(0.0, 0.0), (17.5, 200.25), (256.0, 256.0)] {
            let p = r.to_work(x, y, 256, 256);
            let b = r.from_work(p, 256, 256);
            assert!((b - Vector2::new(x, y)).norm() < 1e-9);
        }
        // `up` points up in the crop: a point along it sits above the centre.
        let above = r.from_work(
            r.center + Vector2::new(1.0, -2.0).normalize() * 30.0,
            256,
            256,
        );
        assert!((above.x - 128.0).abs() < 1e-9 && above.y < 128.0 - 60.0);
    }

    #[test]
    fn fisheye_space_round_trips() {
        let calib = Intrinsics {
            width: 3840,
            height: 2160,
            fx: 1800.0,
            fy: 1800.0,
            cx: 1920.0,
            cy: 1080.0,
            distortion: Distortion::Fisheye([0.02, -0.01, 0.003, -0.0005]),
        };
        let s = PixelSpace::for_frame(Some(&calib), 1920, 1080);
        for q in [
            Vector2::new(100.0, 80.0),
            Vector2::new(960.0, 540.0),
            Vector2::new(1800.0, 1000.0),
        ] {
            let w = s.from_frame(q).unwrap();
            assert!((s.to_frame(w).unwrap() - q).norm() < 1e-6, "{q:?}");
        }
    }

    #[test]
    fn warp_resamples_a_pixel_to_where_the_inverse_map_says() {
        let mut img = RgbImage::new(64, 48);
        img.put_pixel(40, 10, image::Rgb([255, 0, 0]));
        let cfg = crate::detect::config::Config::read(None).unwrap().pose;
        // A crop exactly on the pixel grid: 16 x 16 frame pixels into the 256 x 256 input.
        let roi = Roi {
            center: Vector2::new(40.5, 10.5),
            size: Vector2::new(16.0, 16.0),
            rotation: 0.0,
        };
        let mut out = vec![0.0; 256 * 256 * 3];
        warp(&img, &PixelSpace::Frame, &roi, &cfg, &mut out);
        let (mut best, mut at) = (0.0, 0);
        for i in 0..256 * 256 {
            if out[i * 3] > best {
                best = out[i * 3];
                at = i;
            }
        }
        let (x, y) = ((at % 256) as f64 + 0.5, (at / 256) as f64 + 0.5);
        let q = input_to_frame(&PixelSpace::Frame, &roi, &cfg, x, y).unwrap();
        assert!((q - Vector2::new(40.5, 10.5)).norm() < 0.1, "{q:?}");
        // Input pixel centres fall 1/32 of a frame pixel off the pixel's centre at best.
        assert!(best > 0.9 && out[at * 3 + 1] == 0.0, "{best}");
    }
}
