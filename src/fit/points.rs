//! The points the fit constrains: the 67 OpenPose keypoints (optionally with SLAHMR's hip
//! adjustment) and the wearer's head, each a linear combination of the 73 model joints plus, with
//! keypoint calibration ([`super::calibrate`]), an offset fixed in the frame of the joint the point
//! hangs from ([`attach_joints`]).

use super::kinematics::FitModel;
use crate::model::{joint, kp, NUM_JOINTS, NUM_KEYPOINTS, OPENPOSE_MAP, PARENTS};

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

/// The joint each fit point hangs from, in whose frame its calibration offset is fixed: for a
/// keypoint at a model joint, that joint's parent (the frame that places the joint, so an offset
/// there moves the point as a change of the skeleton's rest joint would; the root keeps its own);
/// for a vertex keypoint, its dominant skinning joint; the head point, the head joint (it has no
/// offset).
pub fn attach_joints(model: &FitModel) -> [usize; NUM_POINTS] {
    let mut out = [joint::HEAD; NUM_POINTS];
    for (k, &m) in OPENPOSE_MAP.iter().enumerate() {
        out[k] = if m < NUM_JOINTS {
            usize::try_from(PARENTS[m]).unwrap_or(m)
        } else {
            model.vertices[m - NUM_JOINTS]
                .weights
                .iter()
                .copied()
                .fold((m, f64::NEG_INFINITY), |best, (j, w)| {
                    if w > best.1 {
                        (j, w)
                    } else {
                        best
                    }
                })
                .0
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_hang_from_the_parent_joint_or_the_dominant_skinning_joint() {
        let fm = FitModel::new(&crate::model::synth::model(0));
        let a = attach_joints(&fm);
        assert_eq!(a[kp::L_HIP], joint::PELVIS);
        assert_eq!(a[kp::L_ANKLE], joint::LEFT_KNEE);
        assert_eq!(a[kp::LEFT_HAND], joint::LEFT_ELBOW);
        assert_eq!(a[HEAD], joint::HEAD);
        for (k, &m) in OPENPOSE_MAP.iter().enumerate() {
            assert!(a[k] < NUM_JOINTS);
            // The offset's joint moves the point: it is among the point's dependencies.
            assert!(fm.depends[m] & (1 << a[k]) != 0, "keypoint {k}");
        }
    }
}
