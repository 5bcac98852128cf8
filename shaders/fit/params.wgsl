// Uniform parameters of the fit kernels (144 bytes; mirrors FitParams in backend/gpu/fit.rs).
struct FitParams {
    // Frames of the take, first frame and frame count of this dispatch, views.
    frames: u32,
    chunk_start: u32,
    chunk_frames: u32,
    views: u32,
    // Whether cameras are per (view, frame); the stage's points (0 torso, 1 body, 2 all).
    per_frame_cams: u32,
    point_set: u32,
    has_tri: u32,
    has_head: u32,
    // Gaussian pose prior dimension (0 none, 63, 153); whether the betas are free.
    prior_dim: u32,
    active_betas: u32,
    // Active blocks (translation, 52 joints) as a 53-bit mask.
    active_lo: u32,
    active_hi: u32,
    _pad0: u32,
    // The reduction sums only the cost.
    cost_only: u32,
    _pad1: u32,
    _pad2: u32,
    robust_mult: f32,
    w_2d: f32,
    sigma_2d_px: f32,
    robust_body_px: f32,
    robust_hand_px: f32,
    w_3d: f32,
    sigma_3d: f32,
    robust_3d: f32,
    w_head: f32,
    sigma_head: f32,
    robust_head: f32,
    // sqrt(w_smooth), then the frame-rate scaled sigmas.
    smooth_wsq: f32,
    sigma_rot: f32,
    sigma_trans: f32,
    sigma_pose_body: f32,
    sigma_pose_hand: f32,
    sigma_limits: f32,
    sigma_betas: f32,
    _pad3: f32,
    _pad4: f32,
}
