// Buffer layouts of the fit (mirrored by backend/gpu/fit.rs; see its module docs).

const BLOCKS: u32 = 53u;
const FRAME_DIM: u32 = 159u;
const BETA_DIM: u32 = 16u;
// Frame block of the normal equations: H_tt (159 x 159) then H_tb (159 x 16), row-major.
const FRAME_FLOATS: u32 = 27825u;
const NUM_POINTS: u32 = 68u;
const HEAD_POINT: u32 = 67u;
const MAX_WEIGHTS: u32 = 16u;
const NUM_VERTS_KP: u32 = 21u;
// Per-frame partial sums: H_bb (256), g_b (16), cost, padding.
const PARTIAL_STRIDE: u32 = 288u;
// Betas Jacobian scratch per frame: d o_j / d betas, 52 x 3 x 16.
const DODB_STRIDE: u32 = 2496u;

// model_f offsets (f32).
const MF_JOINT_SHAPE: u32 = 0u;      // 52 x 3 x 17: template, 16 shape directions
const MF_VERT_TEMPLATE: u32 = 2652u; // 21 x 3
const MF_VERT_SHAPE: u32 = 2715u;    // 21 x 3 x 16
const MF_VERT_POSE: u32 = 3723u;     // 21 x 3 x 459
const MF_VERT_WEIGHTS: u32 = 32640u; // 21 x 16 x (joint, weight)
const MF_COMBO_COEF: u32 = 33312u;   // 68 x 3
const MF_LIMITS: u32 = 33516u;       // 51 x 3 x (low, high)
const MF_PRIOR_MEAN: u32 = 33822u;   // up to 153
const MF_PRIOR_FACTOR: u32 = 33975u; // dim x dim, row-major

// model_u offsets (u32).
const MU_WEIGHT_COUNT: u32 = 0u;     // 21
const MU_COMBO_JOINT: u32 = 21u;     // 68 x 3
const MU_COMBO_COUNT: u32 = 225u;    // 68
const MU_POINT_DEPS: u32 = 293u;     // 68 x 2 (53-bit block masks)
const MU_JOINT_DEPS: u32 = 429u;     // 73 x 2 (52-bit joint masks)
const MU_VERT_POSE_JOINTS: u32 = 575u; // 21 x 2 (52-bit joint masks)

fn bit64(lo: u32, hi: u32, i: u32) -> bool {
    if (i < 32u) {
        return (lo & (1u << i)) != 0u;
    }
    return (hi & (1u << (i - 32u))) != 0u;
}
