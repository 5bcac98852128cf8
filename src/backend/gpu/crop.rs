//! GPU crop warp of stage 1 (twin of [`crate::detect::crop::warp`]): per frame one dispatch over
//! (crop, input pixel), the frame uploaded once as packed RGB words, every crop of it read back
//! in one copy, in one submission and one wait. The buffers (frame, crops, jobs, parameters,
//! read-back) are kept between frames ([`CropBuffers`]) and grown only when a frame or a crop
//! batch needs more.

use super::camera::GpuCamera;
use super::context::GpuContext;
use super::shared::Vec4;
use crate::detect::config::{Colour, ModelConfig, TensorLayout};
use crate::detect::crop::{CropJob, PixelSpace};
use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Pose};
use image::RgbImage;

crate::shared_struct! {
    /// Uniform parameters (`CropParams` in the generated gen/crop.wgsl).
    pub struct CropParams {
        /// Frame width, pixels.
        pub frame_w: u32,
        /// Frame height.
        pub frame_h: u32,
        /// Model input width.
        pub in_w: u32,
        /// Model input height.
        pub in_h: u32,
        /// Crops in this dispatch.
        pub jobs: u32,
        /// 1: NHWC, 0: NCHW.
        pub nhwc: u32,
        /// 1: BGR, 0: RGB.
        pub bgr: u32,
        /// Padding to 32 bytes.
        pub _pad0: u32,
        /// Per-channel mean (in the model's channel order), then the pixel divisor.
        pub mean: Vec4,
        /// Per-channel standard deviation, then padding.
        pub sdev: Vec4,
    }
}

crate::shared_struct! {
    /// One crop (`CropJobGpu` in gen/crop.wgsl): its rectangle and the working space's camera.
    pub struct CropJobGpu {
        /// Centre x, y; width, height (working-space pixels).
        pub roi: Vec4,
        /// cos and sin of the rotation; 1 for an undistorted (pinhole) working space; padding.
        pub rot: Vec4,
        /// fx, fy, cx, cy of the calibration at the frame's size.
        pub intr: Vec4,
        /// Distortion coefficients, as in `Cam`.
        pub dist: Vec4,
        /// Radial-tangential k3, model, width, height, as in `Cam`.
        pub extra: Vec4,
    }
}

/// The generated WGSL of the crop kernel.
pub fn wgsl() -> String {
    let mut c = super::shared::Consts::default();
    c.comment("Generated from backend/gpu/crop.rs.")
        .structure::<CropParams>()
        .structure::<CropJobGpu>();
    c.text().to_string()
}

fn pack_job(job: &CropJob) -> CropJobGpu {
    let (s, c) = job.roi.rotation.sin_cos();
    let f = |x: f64| x as f32;
    let (pinhole, cam) = match job.space {
        PixelSpace::Frame => (0.0, GpuCamera::default()),
        PixelSpace::Pinhole { calib } => (
            1.0,
            GpuCamera::new(
                &Camera {
                    intrinsics: calib,
                    pose: Pose::identity(),
                },
                &nalgebra::Vector3::zeros(),
            ),
        ),
    };
    CropJobGpu {
        roi: Vec4([
            f(job.roi.center.x),
            f(job.roi.center.y),
            f(job.roi.size.x),
            f(job.roi.size.y),
        ]),
        rot: Vec4([f(c), f(s), pinhole, 0.0]),
        intr: cam.intr,
        dist: cam.dist,
        extra: cam.extra,
    }
}

/// The crop warp's device buffers, kept between calls.
pub struct CropBuffers {
    frame: wgpu::Buffer,
    jobs: wgpu::Buffer,
    out: wgpu::Buffer,
    staging: wgpu::Buffer,
    params: wgpu::Buffer,
}

impl CropBuffers {
    fn new(ctx: &GpuContext, frame_bytes: u64, jobs: usize, out_bytes: u64) -> CropBuffers {
        CropBuffers {
            frame: ctx.storage("frame", frame_bytes),
            jobs: ctx.storage(
                "crop jobs",
                (jobs * std::mem::size_of::<CropJobGpu>()) as u64,
            ),
            out: ctx.storage("crops", out_bytes),
            staging: ctx.buffer(
                "crops readback",
                out_bytes,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            ),
            params: ctx.uniform("crop params", &CropParams::default()),
        }
    }

    /// Whether these buffers hold a frame of `frame_bytes`, `jobs` crops and `out_bytes` of
    /// output.
    fn fits(&self, frame_bytes: u64, jobs: usize, out_bytes: u64) -> bool {
        self.frame.size() >= frame_bytes
            && self.jobs.size() >= (jobs * std::mem::size_of::<CropJobGpu>()) as u64
            && self.out.size() >= out_bytes
    }
}

/// The crops `jobs` of `frame` as `model`'s inputs, one after another, in `buffers` (created or
/// grown as needed).
pub fn run(
    ctx: &GpuContext,
    buffers: &mut Option<CropBuffers>,
    frame: &RgbImage,
    jobs: &[CropJob],
    model: &ModelConfig,
) -> Result<Vec<f32>> {
    let [iw, ih] = model.size;
    let per = (iw * ih * 3) as usize;
    if jobs.is_empty() {
        return Ok(vec![]);
    }
    let frame_bytes = frame.width() as u64 * frame.height() as u64 * 4;
    if frame_bytes > ctx.max_binding() || per as u64 * 4 > ctx.max_binding() {
        return Err(Error::gpu(format!(
            "a {}x{} frame or a {iw}x{ih} crop is larger than the device's {} B storage binding; use the CPU crop warp",
            frame.width(),
            frame.height(),
            ctx.max_binding()
        )));
    }
    let packed: Vec<u32> = frame
        .pixels()
        .map(|p| p.0[0] as u32 | (p.0[1] as u32) << 8 | (p.0[2] as u32) << 16)
        .collect();
    let kernel = ctx.kernel("detect/crop.wgsl", "main")?;
    let chunk = ((ctx.max_binding() / (per as u64 * 4)) as usize).clamp(1, jobs.len());
    let out_bytes = (chunk * per * 4) as u64;
    if !buffers
        .as_ref()
        .is_some_and(|b| b.fits(frame_bytes, chunk, out_bytes))
    {
        // Grow to what this call needs and at least what the old buffers held.
        let (f, j, o) = buffers.as_ref().map_or((0, 0, 0), |b| {
            (
                b.frame.size(),
                b.jobs.size() as usize / std::mem::size_of::<CropJobGpu>(),
                b.out.size(),
            )
        });
        *buffers = Some(CropBuffers::new(
            ctx,
            frame_bytes.max(f),
            chunk.max(j),
            out_bytes.max(o),
        ));
    }
    let b = buffers.as_ref().expect("buffers made above");
    ctx.write(&b.frame, &packed);
    let mut out = Vec::with_capacity(jobs.len() * per);
    for part in jobs.chunks(chunk) {
        let packed_jobs: Vec<CropJobGpu> = part.iter().map(pack_job).collect();
        ctx.write(&b.jobs, &packed_jobs);
        let m = &model.mean;
        let s = &model.std;
        ctx.write(
            &b.params,
            std::slice::from_ref(&CropParams {
                frame_w: frame.width(),
                frame_h: frame.height(),
                in_w: iw,
                in_h: ih,
                jobs: part.len() as u32,
                nhwc: (model.layout == TensorLayout::Nhwc) as u32,
                bgr: (model.colour == Colour::Bgr) as u32,
                mean: Vec4([m[0], m[1], m[2], model.scale]),
                sdev: Vec4([s[0], s[1], s[2], 1.0]),
                ..Default::default()
            }),
        );
        let bytes = (part.len() * per * 4) as u64;
        let mut enc = ctx.encoder();
        ctx.dispatch(
            &mut enc,
            &kernel,
            &[&b.params, &b.frame, &b.jobs, &b.out],
            (part.len() * (iw * ih) as usize).div_ceil(64) as u32,
        );
        enc.copy_buffer_to_buffer(&b.out, 0, &b.staging, 0, bytes);
        ctx.submit(enc);
        out.extend(ctx.map_read::<f32>(&b.staging, bytes)?);
    }
    Ok(out)
}
