//! GPU triangulation: per chunk of frames, three dispatches over (frame, keypoint, view),
//! (frame, keypoint, view pair of [`crate::triangulate::ransac_pairs`]) and (frame, keypoint), in
//! f32 in a take-local frame; view sets are 64-bit masks (two words).

use super::camera::GpuCamera;
use super::context::GpuContext;
use crate::error::Result;
use crate::model::NUM_KEYPOINTS;
use crate::progress::Progress;
use crate::triangulate::{RansacScope, Status, TriInput, TriOptions, TriOutput};

crate::shared_struct! {
    /// Uniform parameters (`TriParams` in the generated gen/tri.wgsl).
    pub struct TriParams {
        /// Frames in this chunk.
        pub frames: u32,
        /// Views.
        pub views: u32,
        /// Whether cameras are per (view, frame).
        pub per_frame: u32,
        /// View pairs in the pair list.
        pub pairs: u32,
        /// Confidence threshold.
        pub min_conf: f32,
        /// Cosine of the smallest allowed parallax angle.
        pub min_cos: f32,
        /// Gauss-Newton iterations.
        pub refine_iters: u32,
        /// Huber scale in pixels at a 3840 px long side; <= 0 for none.
        pub huber_px: f32,
        /// 0: RANSAC for all keypoints, 1: wrists and hands, 2: none.
        pub ransac: u32,
        /// Inlier threshold in pixels at a 3840 px long side.
        pub threshold_px: f32,
        /// Padding to 48 bytes.
        pub _pad0: u32,
        /// Padding.
        pub _pad1: u32,
    }
}

/// The generated WGSL of the triangulation kernels.
pub fn wgsl() -> String {
    let mut c = super::shared::Consts::default();
    c.comment("Generated from backend/gpu/triangulate.rs.")
        .structure::<TriParams>()
        .comment("Floats per prepared observation: uv (2), normalised (2), weight, squared threshold, state, pad.")
        .u("OBS_STRIDE", OBS_STRIDE)
        .u("RESULT_STRIDE", RESULT_STRIDE)
        .comment("Words per RANSAC hypothesis: inlier mask (2), cost bits, HYP_SOME / HYP_NONE.")
        .u("HYP_STRIDE", HYP_STRIDE)
        .u("NUM_KP", NUM_KEYPOINTS)
        .u("MAX_VIEWS", crate::triangulate::MAX_VIEWS)
        .comment("Point status codes (triangulate::Status).");
    for s in Status::ALL {
        c.u(&s.name().to_ascii_uppercase(), s as usize);
    }
    c.text().to_string()
}

const OBS_STRIDE: usize = 8;
const RESULT_STRIDE: usize = 8;
const HYP_STRIDE: usize = 4;

/// Triangulates `input` on the GPU.
pub fn run(
    ctx: &GpuContext,
    input: &TriInput,
    opts: &TriOptions,
    progress: &Progress,
) -> Result<TriOutput> {
    let cams = input.cameras;
    let (v_n, t_n) = (cams.views, cams.frames);
    let origin = cams.origin();
    let mut out = TriOutput::empty(t_n, v_n);
    if t_n == 0 || v_n == 0 {
        return Ok(out);
    }
    let pair_list: Vec<u32> = crate::triangulate::ransac_pairs(cams, opts.max_pairs)
        .into_iter()
        .map(|(i, j)| i as u32 | (j as u32) << 16)
        .collect();
    let pairs = pair_list.len().max(1);
    // Frames per chunk: the observation buffer is the largest binding.
    let per_frame_bytes =
        (NUM_KEYPOINTS * v_n * OBS_STRIDE * 4).max(NUM_KEYPOINTS * pairs * HYP_STRIDE * 4) as u64;
    let chunk = ((ctx.max_binding() / per_frame_bytes) as usize)
        .clamp(1, 16384)
        .min(t_n);
    let k_prep = ctx.kernel("tri/prepare.wgsl", "main")?;
    let k_hyp = ctx.kernel("tri/hypotheses.wgsl", "main")?;
    let k_ref = ctx.kernel("tri/refine.wgsl", "main")?;
    let kp_buf = ctx.storage("keypoints", (chunk * NUM_KEYPOINTS * v_n * 3 * 4) as u64);
    let obs_buf = ctx.storage(
        "observations",
        (chunk * NUM_KEYPOINTS * v_n * OBS_STRIDE * 4) as u64,
    );
    let hyp_buf = ctx.storage(
        "hypotheses",
        (chunk * NUM_KEYPOINTS * pairs * HYP_STRIDE * 4) as u64,
    );
    let pair_buf = ctx.upload("view pairs", &pair_list);
    let res_buf = ctx.storage(
        "results",
        (chunk * NUM_KEYPOINTS * RESULT_STRIDE * 4) as u64,
    );
    let static_cams =
        (!cams.per_frame).then(|| ctx.upload("cameras", &GpuCamera::table(cams, 0..t_n, &origin)));
    let mut start = 0;
    while start < t_n {
        let end = (start + chunk).min(t_n);
        let n = end - start;
        let frame_cams = match &static_cams {
            Some(_) => None,
            None => Some(ctx.upload("cameras", &GpuCamera::table(cams, start..end, &origin))),
        };
        let cam_buf = static_cams
            .as_ref()
            .or(frame_cams.as_ref())
            .expect("one of the two");
        // (frames, 67, views, 3) from (views, frames, 67, 3).
        let mut kp = Vec::with_capacity(n * NUM_KEYPOINTS * v_n * 3);
        for t in start..end {
            for k in 0..NUM_KEYPOINTS {
                for v in 0..v_n {
                    for c in 0..3 {
                        kp.push(input.keypoints[[v, t, k, c]]);
                    }
                }
            }
        }
        ctx.write(&kp_buf, &kp);
        let params = ctx.uniform(
            "tri params",
            &TriParams {
                frames: n as u32,
                views: v_n as u32,
                per_frame: cams.per_frame as u32,
                pairs: pair_list.len() as u32,
                min_conf: opts.min_conf as f32,
                min_cos: opts.min_parallax_deg.to_radians().cos() as f32,
                refine_iters: opts.refine_iters as u32,
                huber_px: opts.huber_px.unwrap_or(0.0) as f32,
                ransac: match opts.ransac {
                    RansacScope::All => 0,
                    RansacScope::HandsAndWrists => 1,
                    RansacScope::Off => 2,
                },
                threshold_px: opts.threshold_px as f32,
                ..Default::default()
            },
        );
        let mut enc = ctx.encoder();
        ctx.dispatch(
            &mut enc,
            &k_prep,
            &[&params, cam_buf, &kp_buf, &obs_buf],
            (n * NUM_KEYPOINTS * v_n).div_ceil(64) as u32,
        );
        ctx.dispatch(
            &mut enc,
            &k_hyp,
            &[&params, cam_buf, &obs_buf, &hyp_buf, &pair_buf],
            (n * NUM_KEYPOINTS * pair_list.len()).div_ceil(64) as u32,
        );
        ctx.dispatch(
            &mut enc,
            &k_ref,
            &[&params, cam_buf, &obs_buf, &hyp_buf, &res_buf],
            (n * NUM_KEYPOINTS).div_ceil(64) as u32,
        );
        ctx.submit_wait(enc)?;
        let res: Vec<u32> = ctx.read(&res_buf, 0, (n * NUM_KEYPOINTS * RESULT_STRIDE) as u64)?;
        for (i, r) in res.chunks_exact(RESULT_STRIDE).enumerate() {
            let (t, k) = (start + i / NUM_KEYPOINTS, i % NUM_KEYPOINTS);
            let status = r[4] as u8;
            out.status[[t, k]] = status;
            out.counts.bad_observations += r[7] as u64;
            if status == Status::Valid as u8 {
                for c in 0..3 {
                    out.points[[t, k, c]] = (f32::from_bits(r[c]) as f64 + origin[c]) as f32;
                }
                out.reproj_px[[t, k]] = f32::from_bits(r[3]);
                let views = r[5] as u64 | (r[6] as u64) << 32;
                out.num_views[[t, k]] = views.count_ones() as u8;
                for v in 0..v_n {
                    out.inliers[[t, k, v]] = ((views >> v) & 1) as u8;
                }
            }
        }
        progress.inc(n as u64);
        start = end;
    }
    out.recount(input, opts);
    Ok(out)
}
