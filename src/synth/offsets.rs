//! Detector-like keypoint offsets for synthetic takes (`synth --keypoint-offsets`): each detector
//! puts some keypoints where its training annotations put them, centimetres from the body
//! model's joints and vertices (hips higher and wider, shoulders higher, ankles and ears off).
//! The offsets are fixed per keypoint in the frame of the joint the keypoint hangs from and are
//! added to the wearer's 3D keypoints, so the detections and the ground truth share them, as
//! annotators share a detector's conventions. The magnitudes (2-5 cm) are illustrative of the
//! published differences between OpenPose, COCO annotations and SMPL joints, not measured.

use crate::model::skeleton::{joint, kp};
use crate::model::{Motion, SmplhModel};
use ndarray::Array3;

/// Which detector's conventions to imitate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum OffsetProfile {
    /// The model's own points (default).
    #[default]
    None,
    /// OpenPose-like.
    Openpose,
    /// COCO-annotation-like (ViTPose and other COCO-trained detectors).
    Coco,
}

/// (keypoint, joint whose frame holds the offset, offset in metres in the SMPL-H rest axes:
/// +x the body's left, +y up, +z forward).
type Entry = (usize, usize, [f64; 3]);

impl OffsetProfile {
    /// The offsets of this profile.
    pub fn entries(self) -> Vec<Entry> {
        let p = joint::PELVIS;
        let s = joint::SPINE3;
        let (hip, shoulder, ankle, ear) = match self {
            OffsetProfile::None => return vec![],
            OffsetProfile::Openpose => (
                [0.02, 0.035, 0.0],
                [0.0, 0.025, -0.01],
                [0.0, 0.01, 0.015],
                [0.0, -0.01, -0.015],
            ),
            OffsetProfile::Coco => (
                [0.03, 0.05, 0.005],
                [0.005, 0.02, -0.015],
                [0.0, 0.02, 0.01],
                [0.005, -0.005, -0.02],
            ),
        };
        let mirror = |o: [f64; 3]| [-o[0], o[1], o[2]];
        vec![
            (kp::L_HIP, p, hip),
            (kp::R_HIP, p, mirror(hip)),
            (kp::L_SHOULDER, s, shoulder),
            (kp::R_SHOULDER, s, mirror(shoulder)),
            (kp::L_ANKLE, joint::LEFT_KNEE, ankle),
            (kp::R_ANKLE, joint::RIGHT_KNEE, ankle),
            (kp::L_EAR, joint::HEAD, ear),
            (kp::R_EAR, joint::HEAD, mirror(ear)),
        ]
    }
}

/// Adds `profile`'s offsets to the world keypoints `points` (T, 67, 3) of `motion` on `model`.
pub fn apply(
    model: &SmplhModel,
    motion: &Motion,
    points: &mut Array3<f64>,
    profile: OffsetProfile,
) {
    crate::model::lbs::add_joint_offsets(model, motion, points, &profile.entries());
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// The offsets are their stated length, move with the joint's frame, and leave the other
    /// keypoints alone.
    #[test]
    fn offsets_follow_their_joints() {
        let model = crate::model::synth::model(0);
        let mut m = Motion::zeros(2);
        m.root_orient[[1, 2]] = std::f64::consts::FRAC_PI_2; // turned 90 degrees about z
        let mut pts = Array3::zeros((2, 67, 3));
        apply(&model, &m, &mut pts, OffsetProfile::Coco);
        let at = |t: usize, k: usize| Vector3::new(pts[[t, k, 0]], pts[[t, k, 1]], pts[[t, k, 2]]);
        let hip = Vector3::new(0.03, 0.05, 0.005);
        assert!((at(0, kp::L_HIP) - hip).norm() < 1e-12);
        assert!((at(0, kp::R_HIP) - Vector3::new(-0.03, 0.05, 0.005)).norm() < 1e-12);
        assert!((at(1, kp::L_HIP).norm() - hip.norm()).abs() < 1e-12);
        assert!(
            (at(1, kp::L_HIP) - hip).norm() > 0.01,
            "turned with the pelvis"
        );
        assert_eq!(at(0, kp::NOSE), Vector3::zeros());
        assert_eq!(at(0, kp::LEFT_HAND + 3), Vector3::zeros());
    }
}
