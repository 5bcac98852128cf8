//! The points the fit constrains: the 67 OpenPose keypoints (optionally with SLAHMR's hip
//! adjustment) and the wearer's head, each a linear combination of the 73 model joints.

use crate::model::{joint, kp, NUM_KEYPOINTS, OPENPOSE_MAP};

/// Index of the head point (after the 67 keypoints).
pub const HEAD: usize = NUM_KEYPOINTS;
/// Number of fit points.
pub const NUM_POINTS: usize = NUM_KEYPOINTS + 1;

/// Model joints of the eyes (vertex keypoints 53 and 54: right, left).
const EYES: [usize; 2] = [53, 54];

/// Each fit point as (model joint, coefficient) terms.
pub fn combinations(hip_adjust: bool) -> Vec<Vec<(usize, f64)>> {
    let mut out: Vec<Vec<(usize, f64)>> = OPENPOSE_MAP.iter().map(|&m| vec![(m, 1.0)]).collect();
    if hip_adjust {
        // h <- h + 0.5 (pelvis - h'), h' the other hip (SLAHMR; spec/smplh.md section 3).
        for (k, other) in [(kp::R_HIP, joint::LEFT_HIP), (kp::L_HIP, joint::RIGHT_HIP)] {
            out[k].push((joint::PELVIS, 0.5));
            out[k].push((other, -0.5));
        }
    }
    // The head: midway between the eyes.
    out.push(vec![(EYES[0], 0.5), (EYES[1], 0.5)]);
    out
}
