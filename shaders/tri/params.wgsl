// Uniform parameters of the triangulation kernels (48 bytes; mirrors TriParams in Rust).
struct TriParams {
    // Frames in this chunk, views, whether cameras are per (view, frame), view pairs.
    frames: u32,
    views: u32,
    per_frame: u32,
    pairs: u32,
    min_conf: f32,
    // Cosine of the smallest allowed parallax angle.
    min_cos: f32,
    refine_iters: u32,
    // Huber scale in pixels at 3840 px width; <= 0 for none.
    huber_px: f32,
    // 0: RANSAC for all keypoints, 1: wrists and hands, 2: none.
    ransac: u32,
    // Inlier threshold in pixels at 3840 px width.
    threshold_px: f32,
    _pad0: u32,
    _pad1: u32,
}

// Floats per prepared observation: uv (2), normalised (2), weight, squared threshold, state, pad.
const OBS_STRIDE: u32 = 8u;
const OBS_UNUSED: f32 = 0.0;
const OBS_OK: f32 = 1.0;
const OBS_BAD: f32 = 2.0;
const NUM_KP: u32 = 67u;
const NO_HYPOTHESIS: u32 = 0xffffffffu;
