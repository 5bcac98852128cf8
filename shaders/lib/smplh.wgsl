// SMPL-H constants: the kinematic tree and the vertex keypoint ids (spec/smplh.md 1.3 and 2).

const NUM_JOINTS: u32 = 52u;
const NUM_MODEL_JOINTS: u32 = 73u;
const NUM_VERTEX_KEYPOINTS: u32 = 21u;
const NUM_POSE_DIRS: u32 = 459u;
const NUM_BETAS: u32 = 16u;
// Blend-shape coefficients per frame: the pose feature, then the betas.
const NUM_BLEND: u32 = 475u;
// Per-frame input: full pose (156), translation (3), betas (16).
const FRAME_STRIDE: u32 = 175u;

const PARENTS = array<i32, 52>(
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 22, 23, 20, 25,
    26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49,
    50,
);

const VERTEX_KEYPOINT_IDS = array<u32, 21>(
    332u, 6260u, 2800u, 4071u, 583u, 3216u, 3226u, 3387u, 6617u, 6624u, 6787u,
    2746u, 2319u, 2445u, 2556u, 2673u, 6191u, 5782u, 5905u, 6016u, 6133u,
);
