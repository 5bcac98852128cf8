//! The SMPL-H skeleton, its vertex keypoints and the 67-point OpenPose map, in one place.
//!
//! Facts from spec/smplh.md sections 1.3, 2 and 3 (smplx joint names, the AMASS kintree,
//! smplx's `VertexJointSelector` ids and SLAHMR's `smpl_to_openpose`).

/// Number of vertices of SMPL-H.
pub const NUM_VERTICES: usize = 6890;
/// Number of faces of SMPL-H.
pub const NUM_FACES: usize = 13776;
/// Number of skeleton joints (root, 21 body, 2 x 15 hand).
pub const NUM_JOINTS: usize = 52;
/// Number of body joints after the root.
pub const NUM_BODY_JOINTS: usize = 21;
/// Number of joints per hand.
pub const NUM_HAND_JOINTS: usize = 15;
/// Number of shape coefficients ehm-gpu uses (files with 10 are padded with zero directions).
pub const NUM_BETAS: usize = 16;
/// Number of pose blend-shape directions: 51 non-root joints x 9.
pub const NUM_POSE_DIRS: usize = 459;
/// Skeleton joints plus vertex keypoints.
pub const NUM_MODEL_JOINTS: usize = NUM_JOINTS + VERTEX_KEYPOINTS.len();
/// Number of OpenPose keypoints (BODY_25 + 2 x hand-21).
pub const NUM_KEYPOINTS: usize = 67;

/// The 52 joint names in model order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_index1",
    "left_index2",
    "left_index3",
    "left_middle1",
    "left_middle2",
    "left_middle3",
    "left_pinky1",
    "left_pinky2",
    "left_pinky3",
    "left_ring1",
    "left_ring2",
    "left_ring3",
    "left_thumb1",
    "left_thumb2",
    "left_thumb3",
    "right_index1",
    "right_index2",
    "right_index3",
    "right_middle1",
    "right_middle2",
    "right_middle3",
    "right_pinky1",
    "right_pinky2",
    "right_pinky3",
    "right_ring1",
    "right_ring2",
    "right_ring3",
    "right_thumb1",
    "right_thumb2",
    "right_thumb3",
];

/// Parent of each joint (the root's is -1); parents precede children.
pub const PARENTS: [i32; NUM_JOINTS] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 22, 23, 20, 25,
    26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49,
    50,
];

/// Named joint indices used across the crate.
pub mod joint {
    pub const PELVIS: usize = 0;
    pub const LEFT_HIP: usize = 1;
    pub const RIGHT_HIP: usize = 2;
    pub const SPINE1: usize = 3;
    pub const LEFT_KNEE: usize = 4;
    pub const RIGHT_KNEE: usize = 5;
    pub const SPINE2: usize = 6;
    pub const LEFT_ANKLE: usize = 7;
    pub const RIGHT_ANKLE: usize = 8;
    pub const SPINE3: usize = 9;
    pub const LEFT_FOOT: usize = 10;
    pub const RIGHT_FOOT: usize = 11;
    pub const NECK: usize = 12;
    pub const LEFT_COLLAR: usize = 13;
    pub const RIGHT_COLLAR: usize = 14;
    pub const HEAD: usize = 15;
    pub const LEFT_SHOULDER: usize = 16;
    pub const RIGHT_SHOULDER: usize = 17;
    pub const LEFT_ELBOW: usize = 18;
    pub const RIGHT_ELBOW: usize = 19;
    pub const LEFT_WRIST: usize = 20;
    pub const RIGHT_WRIST: usize = 21;
    /// First joint of the left hand (left_index1).
    pub const LEFT_HAND_FIRST: usize = 22;
    /// First joint of the right hand (right_index1).
    pub const RIGHT_HAND_FIRST: usize = 37;
    /// The body's left-right pairs of joints (left first): hips, knees, ankles, feet, collars,
    /// shoulders, elbows, wrists. The hands pair joint for joint from their first joints.
    pub const BODY_PAIRS: [(usize, usize); 8] = [
        (LEFT_HIP, RIGHT_HIP),
        (LEFT_KNEE, RIGHT_KNEE),
        (LEFT_ANKLE, RIGHT_ANKLE),
        (LEFT_FOOT, RIGHT_FOOT),
        (LEFT_COLLAR, RIGHT_COLLAR),
        (LEFT_SHOULDER, RIGHT_SHOULDER),
        (LEFT_ELBOW, RIGHT_ELBOW),
        (LEFT_WRIST, RIGHT_WRIST),
    ];
}

/// The 21 vertex keypoints appended after the 52 joints (smplx `VertexJointSelector`, 'smplh'
/// ids): face (5), feet (6), left fingertips (5), right fingertips (5).
pub const VERTEX_KEYPOINTS: [(&str, usize); 21] = [
    ("nose", 332),
    ("right_eye", 6260),
    ("left_eye", 2800),
    ("right_ear", 4071),
    ("left_ear", 583),
    ("left_big_toe", 3216),
    ("left_small_toe", 3226),
    ("left_heel", 3387),
    ("right_big_toe", 6617),
    ("right_small_toe", 6624),
    ("right_heel", 6787),
    ("left_thumb_tip", 2746),
    ("left_index_tip", 2319),
    ("left_middle_tip", 2445),
    ("left_ring_tip", 2556),
    ("left_pinky_tip", 2673),
    ("right_thumb_tip", 6191),
    ("right_index_tip", 5782),
    ("right_middle_tip", 5905),
    ("right_ring_tip", 6016),
    ("right_pinky_tip", 6133),
];

/// OpenPose BODY_25 names.
pub const BODY25_NAMES: [&str; 25] = [
    "Nose",
    "Neck",
    "RShoulder",
    "RElbow",
    "RWrist",
    "LShoulder",
    "LElbow",
    "LWrist",
    "MidHip",
    "RHip",
    "RKnee",
    "RAnkle",
    "LHip",
    "LKnee",
    "LAnkle",
    "REye",
    "LEye",
    "REar",
    "LEar",
    "LBigToe",
    "LSmallToe",
    "LHeel",
    "RBigToe",
    "RSmallToe",
    "RHeel",
];

/// OpenPose hand-21 names (0 wrist, then thumb, index, middle, ring, pinky, 4 points each).
pub const HAND21_NAMES: [&str; 21] = [
    "Wrist", "Thumb1", "Thumb2", "Thumb3", "Thumb4", "Index1", "Index2", "Index3", "Index4",
    "Middle1", "Middle2", "Middle3", "Middle4", "Ring1", "Ring2", "Ring3", "Ring4", "Pinky1",
    "Pinky2", "Pinky3", "Pinky4",
];

/// For each of the 67 OpenPose keypoints, its index into the 73 model joints (SLAHMR's
/// `smpl_to_openpose("smplh", "coco25", use_hands=True)`).
pub const OPENPOSE_MAP: [usize; NUM_KEYPOINTS] = [
    // body 25
    52, 12, 17, 19, 21, 16, 18, 20, 0, 2, 5, 8, 1, 4, 7, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62,
    // left hand 21
    20, 34, 35, 36, 63, 22, 23, 24, 64, 25, 26, 27, 65, 31, 32, 33, 66, 28, 29, 30, 67,
    // right hand 21
    21, 49, 50, 51, 68, 37, 38, 39, 69, 40, 41, 42, 70, 46, 47, 48, 71, 43, 44, 45, 72,
];

/// Named OpenPose keypoint indices (into the 67-point layout).
pub mod kp {
    pub const NOSE: usize = 0;
    pub const NECK: usize = 1;
    pub const R_SHOULDER: usize = 2;
    pub const R_ELBOW: usize = 3;
    pub const R_WRIST: usize = 4;
    pub const L_SHOULDER: usize = 5;
    pub const L_ELBOW: usize = 6;
    pub const L_WRIST: usize = 7;
    pub const MID_HIP: usize = 8;
    pub const R_HIP: usize = 9;
    pub const R_KNEE: usize = 10;
    pub const R_ANKLE: usize = 11;
    pub const L_HIP: usize = 12;
    pub const L_KNEE: usize = 13;
    pub const L_ANKLE: usize = 14;
    pub const R_EYE: usize = 15;
    pub const L_EYE: usize = 16;
    pub const R_EAR: usize = 17;
    pub const L_EAR: usize = 18;
    /// The first foot keypoint (LBigToe; then LSmallToe, LHeel, RBigToe, RSmallToe, RHeel).
    pub const FEET: usize = 19;
    /// First keypoint of the left hand block (its wrist).
    pub const LEFT_HAND: usize = 25;
    /// First keypoint of the right hand block (its wrist).
    pub const RIGHT_HAND: usize = 46;
}

/// Name of OpenPose keypoint `i` of the 67, such as `RWrist` or `lhand_Index4`.
pub fn keypoint_name(i: usize) -> String {
    match i {
        0..=24 => BODY25_NAMES[i].to_string(),
        25..=45 => format!("lhand_{}", HAND21_NAMES[i - 25]),
        46..=66 => format!("rhand_{}", HAND21_NAMES[i - 46]),
        _ => format!("keypoint{i}"),
    }
}

/// The groups of the 67 keypoints that evaluations report apart, in report order.
pub const KEYPOINT_GROUPS: [&str; 4] = ["body", "face", "feet", "hands"];

/// The group of keypoint `i` of the 67 ([`KEYPOINT_GROUPS`]): `face` (nose, eyes, ears), `feet`
/// (toes and heels), `hands` (both hand blocks, their wrists included), `body` (the other 14:
/// neck, shoulders, elbows, wrists, the mid-hip and hips, knees, ankles).
pub fn keypoint_group(i: usize) -> &'static str {
    match i {
        kp::NOSE | kp::R_EYE..=kp::L_EAR => "face",
        kp::FEET..kp::LEFT_HAND => "feet",
        0..kp::FEET => "body",
        _ => "hands",
    }
}

/// Whether keypoint `i` of the 67 is a hand keypoint (including the hand-block wrists).
pub fn is_hand_keypoint(i: usize) -> bool {
    (kp::LEFT_HAND..NUM_KEYPOINTS).contains(&i)
}

/// The 17 COCO body joints of the Ego-Exo4D annotations, with their OpenPose keypoint index.
pub const COCO17: [(&str, usize); 17] = [
    ("nose", kp::NOSE),
    ("left-eye", kp::L_EYE),
    ("right-eye", kp::R_EYE),
    ("left-ear", kp::L_EAR),
    ("right-ear", kp::R_EAR),
    ("left-shoulder", kp::L_SHOULDER),
    ("right-shoulder", kp::R_SHOULDER),
    ("left-elbow", kp::L_ELBOW),
    ("right-elbow", kp::R_ELBOW),
    ("left-wrist", kp::L_WRIST),
    ("right-wrist", kp::R_WRIST),
    ("left-hip", kp::L_HIP),
    ("right-hip", kp::R_HIP),
    ("left-knee", kp::L_KNEE),
    ("right-knee", kp::R_KNEE),
    ("left-ankle", kp::L_ANKLE),
    ("right-ankle", kp::R_ANKLE),
];

/// The 42 Ego-Exo4D hand joint names (right hand first), each with its OpenPose keypoint index.
pub fn hand42() -> Vec<(String, usize)> {
    let parts = ["wrist"]
        .into_iter()
        .map(String::from)
        .chain(
            ["thumb", "index", "middle", "ring", "pinky"]
                .iter()
                .flat_map(|f| (1..=4).map(move |k| format!("{f}_{k}"))),
        )
        .collect::<Vec<_>>();
    let mut out = Vec::with_capacity(42);
    for (side, base) in [("right", kp::RIGHT_HAND), ("left", kp::LEFT_HAND)] {
        for (i, p) in parts.iter().enumerate() {
            out.push((format!("{side}_{p}"), base + i));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parents_precede_children() {
        assert_eq!(PARENTS[0], -1);
        for (j, &p) in PARENTS.iter().enumerate().skip(1) {
            assert!(p >= 0 && (p as usize) < j, "joint {j} parent {p}");
        }
    }

    #[test]
    fn keypoint_groups_split_the_67() {
        let count = |g: &str| {
            (0..NUM_KEYPOINTS)
                .filter(|&i| keypoint_group(i) == g)
                .count()
        };
        assert_eq!(KEYPOINT_GROUPS.map(count), [14, 5, 6, 42]);
        assert_eq!(keypoint_group(kp::NECK), "body");
        assert_eq!(keypoint_group(kp::L_EAR), "face");
        assert_eq!(keypoint_name(kp::FEET), "LBigToe");
        assert_eq!(keypoint_group(kp::FEET + 5), "feet");
        assert_eq!(keypoint_group(kp::LEFT_HAND), "hands");
    }

    #[test]
    fn openpose_map_matches_hand_names() {
        // The hand wrists come from the body wrists; each finger ends at its fingertip vertex.
        assert_eq!(OPENPOSE_MAP[kp::LEFT_HAND], joint::LEFT_WRIST);
        assert_eq!(OPENPOSE_MAP[kp::RIGHT_HAND], joint::RIGHT_WRIST);
        assert_eq!(
            VERTEX_KEYPOINTS[OPENPOSE_MAP[kp::LEFT_HAND + 4] - NUM_JOINTS].0,
            "left_thumb_tip"
        );
        assert_eq!(
            VERTEX_KEYPOINTS[OPENPOSE_MAP[kp::RIGHT_HAND + 20] - NUM_JOINTS].0,
            "right_pinky_tip"
        );
        assert_eq!(JOINT_NAMES[OPENPOSE_MAP[kp::LEFT_HAND + 13]], "left_ring1");
        assert_eq!(
            JOINT_NAMES[OPENPOSE_MAP[kp::RIGHT_HAND + 17]],
            "right_pinky1"
        );
        assert!(OPENPOSE_MAP.iter().all(|&i| i < NUM_MODEL_JOINTS));
        let h = hand42();
        assert_eq!(h.len(), 42);
        assert_eq!(h[0], ("right_wrist".to_string(), kp::RIGHT_HAND));
        assert_eq!(h[41], ("left_pinky_4".to_string(), kp::LEFT_HAND + 20));
    }
}
