//! GPU skinning: the model uploaded once, then per chunk of frames four dispatches
//! (pose kinematics, blend-shape matrix product, per-vertex skinning, vertex keypoints).

use super::context::GpuContext;
use crate::backend::{SkinOutput, Skinned};
use crate::error::Result;
use crate::model::{Motion, SmplhModel, NUM_BETAS, NUM_JOINTS, NUM_MODEL_JOINTS, NUM_POSE_DIRS};
use ndarray::Array3;

/// Blend coefficients per frame: pose feature then betas.
pub const NUM_BLEND: usize = NUM_POSE_DIRS + NUM_BETAS;
/// Per-frame input floats: full pose (156), translation (3), betas (16).
pub const FRAME_STRIDE: usize = 156 + 3 + NUM_BETAS;
/// Upper bound on the device memory one chunk's per-frame buffers take.
const CHUNK_BYTES: u64 = 768 << 20;

crate::shared_struct! {
    /// Uniform parameters of the skinning kernels (`SkinParams` in the generated gen/skin.wgsl).
    pub struct SkinParams {
        /// Frames in the chunk.
        pub frames: u32,
        /// Model vertices.
        pub vertices: u32,
        /// Blend matrix columns (vertices * 3).
        pub cols: u32,
        /// Blend matrix rows (NUM_BLEND).
        pub k: u32,
        /// Padding to 32 bytes (scalars: uniform arrays need a 16-byte stride).
        pub _pad0: u32,
        /// Padding.
        pub _pad1: u32,
        /// Padding.
        pub _pad2: u32,
        /// Padding.
        pub _pad3: u32,
    }
}

/// The generated WGSL of the skinning kernels: their parameters and per-frame layout.
pub fn wgsl() -> String {
    let mut c = super::shared::Consts::default();
    c.comment("Generated from backend/gpu/skin.rs.")
        .structure::<SkinParams>()
        .comment("Blend-shape coefficients per frame: the pose feature, then the betas.")
        .u("NUM_BLEND", NUM_BLEND)
        .comment("Per-frame input: full pose (156), translation (3), betas (16).")
        .u("FRAME_STRIDE", FRAME_STRIDE);
    c.text().to_string()
}

/// An SMPL-H model resident on the GPU, in f32.
pub struct GpuModel {
    /// The host model's id.
    pub id: u64,
    /// Vertices.
    pub vertices: usize,
    /// Pose then shape directions, (NUM_BLEND x V*3) row-major.
    pub dirs: wgpu::Buffer,
    /// Template vertices (V x 3).
    pub template: wgpu::Buffer,
    /// Skinning weight CSR offsets (V + 1).
    pub weight_ptr: wgpu::Buffer,
    /// Skinning weight CSR (joint, bitcast weight) pairs.
    pub weight_data: wgpu::Buffer,
    /// Per joint and axis: the template joint then its 16 shape directions.
    pub joint_shape: wgpu::Buffer,
}

impl GpuModel {
    /// Uploads `model`.
    pub fn upload(ctx: &GpuContext, model: &SmplhModel) -> Result<Self> {
        let nv = model.num_vertices();
        let cols = nv * 3;
        let mut dirs = vec![0f32; NUM_BLEND * cols];
        for r in 0..cols {
            for m in 0..NUM_POSE_DIRS {
                dirs[m * cols + r] = model.posedirs[[r, m]] as f32;
            }
            for l in 0..NUM_BETAS {
                dirs[(NUM_POSE_DIRS + l) * cols + r] = model.shapedirs[[r, l]] as f32;
            }
        }
        let template: Vec<f32> = model.v_template.iter().map(|&x| x as f32).collect();
        let weight_ptr: Vec<u32> = model.weights.indptr.clone();
        let weight_data: Vec<u32> = model
            .weights
            .indices
            .iter()
            .zip(&model.weights.values)
            .flat_map(|(&j, &w)| [j, (w as f32).to_bits()])
            .collect();
        let mut joint_shape = Vec::with_capacity(NUM_JOINTS * 3 * (NUM_BETAS + 1));
        for j in 0..NUM_JOINTS {
            for c in 0..3 {
                joint_shape.push(model.j_template[[j, c]] as f32);
                for l in 0..NUM_BETAS {
                    joint_shape.push(model.j_shapedirs[[j, c, l]] as f32);
                }
            }
        }
        let gm = GpuModel {
            id: model.id,
            vertices: nv,
            dirs: ctx.upload("blend dirs", &dirs),
            template: ctx.upload("template", &template),
            weight_ptr: ctx.upload("weight ptr", &weight_ptr),
            weight_data: ctx.upload("weight data", &weight_data),
            joint_shape: ctx.upload("joint shape", &joint_shape),
        };
        ctx.check()?;
        Ok(gm)
    }
}

/// Per-frame kernel input for frames `range` of `motion`.
pub fn frame_input(motion: &Motion, range: std::ops::Range<usize>) -> Vec<f32> {
    let mut out = Vec::with_capacity(range.len() * FRAME_STRIDE);
    for t in range {
        out.extend(motion.full_pose(t).iter().map(|&x| x as f32));
        out.extend(motion.trans_at(t).iter().map(|&x| x as f32));
        out.extend(motion.betas_at(t).iter().map(|&x| x as f32));
    }
    out
}

/// Frames per chunk for a model of `vertices`, within the device's binding and memory limits.
pub fn chunk_frames(ctx: &GpuContext, vertices: usize) -> usize {
    let per_frame = (vertices * 3 * 4) as u64;
    let by_binding = ctx.max_binding() / per_frame;
    let by_memory = CHUNK_BYTES / (2 * per_frame);
    let n = by_binding.min(by_memory).max(1) as usize;
    if n >= 64 {
        n / 64 * 64
    } else {
        n
    }
}

/// Skins `motion` on the GPU.
pub fn skin(
    ctx: &GpuContext,
    gm: &GpuModel,
    motion: &Motion,
    output: SkinOutput,
) -> Result<Skinned> {
    let t_all = motion.frames();
    let nv = gm.vertices;
    let cols = nv * 3;
    let full_mesh = !matches!(output, SkinOutput::Joints);
    let chunk = chunk_frames(ctx, nv).min(t_all.max(1));
    let k_pose = ctx.kernel("skin/pose.wgsl", "main")?;
    let k_blend = ctx.kernel("skin/blend.wgsl", "main")?;
    let k_lbs = ctx.kernel("skin/lbs.wgsl", "main")?;
    let k_kp = ctx.kernel("skin/keypoints.wgsl", "main")?;

    let f32s = |n: usize| (n * 4) as u64;
    let frame_buf = ctx.storage("frame input", f32s(chunk * FRAME_STRIDE));
    let coeff_buf = ctx.storage("blend coefficients", f32s(chunk * NUM_BLEND));
    let xf_buf = ctx.storage("transforms", f32s(chunk * NUM_JOINTS * 12));
    let joint_buf = ctx.storage("joints", f32s(chunk * NUM_MODEL_JOINTS * 3));
    let (blend_buf, vert_buf) = if full_mesh {
        (
            ctx.storage("blended", f32s(chunk * cols)),
            ctx.storage("vertices", f32s(chunk * cols)),
        )
    } else {
        (
            ctx.storage("blended (unused)", 4),
            ctx.storage("vertices (unused)", 4),
        )
    };

    let mut joints = Array3::<f32>::zeros((t_all, NUM_MODEL_JOINTS, 3));
    let mut vertices =
        matches!(output, SkinOutput::Vertices).then(|| Array3::<f32>::zeros((t_all, nv, 3)));
    let mut start = 0;
    while start < t_all {
        let end = (start + chunk).min(t_all);
        let n = end - start;
        ctx.write(&frame_buf, &frame_input(motion, start..end));
        let params = ctx.uniform(
            "skin params",
            &SkinParams {
                frames: n as u32,
                vertices: nv as u32,
                cols: cols as u32,
                k: NUM_BLEND as u32,
                ..Default::default()
            },
        );
        let mut enc = ctx.encoder();
        ctx.dispatch(
            &mut enc,
            &k_pose,
            &[
                &params,
                &frame_buf,
                &gm.joint_shape,
                &coeff_buf,
                &xf_buf,
                &joint_buf,
            ],
            n.div_ceil(64) as u32,
        );
        if full_mesh {
            ctx.dispatch_xy(
                &mut enc,
                &k_blend,
                &[&params, &coeff_buf, &gm.dirs, &blend_buf],
                cols.div_ceil(64 * 8) as u32,
                n.div_ceil(16) as u32,
            );
            ctx.dispatch(
                &mut enc,
                &k_lbs,
                &[
                    &params,
                    &blend_buf,
                    &gm.template,
                    &gm.weight_ptr,
                    &gm.weight_data,
                    &xf_buf,
                    &frame_buf,
                    &vert_buf,
                ],
                (n * nv).div_ceil(64) as u32,
            );
        }
        ctx.dispatch(
            &mut enc,
            &k_kp,
            &[
                &params,
                &coeff_buf,
                &gm.dirs,
                &gm.template,
                &gm.weight_ptr,
                &gm.weight_data,
                &xf_buf,
                &frame_buf,
                &joint_buf,
            ],
            (n * 21).div_ceil(64) as u32,
        );
        ctx.submit_wait(enc)?;
        let js: Vec<f32> = ctx.read(&joint_buf, 0, (n * NUM_MODEL_JOINTS * 3) as u64)?;
        joints.as_slice_mut().expect("standard layout")
            [start * NUM_MODEL_JOINTS * 3..end * NUM_MODEL_JOINTS * 3]
            .copy_from_slice(&js);
        if let Some(v) = vertices.as_mut() {
            let vs: Vec<f32> = ctx.read(&vert_buf, 0, (n * cols) as u64)?;
            v.as_slice_mut().expect("standard layout")[start * cols..end * cols]
                .copy_from_slice(&vs);
        }
        start = end;
    }
    Ok(Skinned { vertices, joints })
}
