//! The body layouts of OpenPose-style `pose_keypoints_2d` arrays (take.json `keypoint_layout`)
//! and where each of their points goes in the 67-point layout.
//!
//! Detectors write the same JSON with different point sets, so a layout is declared, never
//! guessed from the count (BODY_25 and BODY_25B both have 25 points):
//! - OpenPose BODY_25 (the default; also the 67-point Ego-Exo4D-HM arrays and OpenPose's
//!   18-point COCO model, told apart by their lengths);
//! - OpenPose BODY_25B: COCO-17's order, then UpperNeck, HeadTop and the six foot points;
//! - HALPE_26 (AlphaPose, RTMPose through RTMLib: Pose2Sim's default `Body_with_feet`): COCO-17,
//!   then Head, Neck, Hip (the pelvis centre, BODY_25's MidHip) and the feet, big toes, small toes
//!   and heels in pairs;
//! - COCO-17 (ViTPose, RTMPose, YOLO-pose, OpenPifPaf): no neck, mid-hip or feet;
//! - COCO-WholeBody's 133 (RTMPose whole-body: Pose2Sim's `Whole_body` and `Whole_body_wrist`):
//!   COCO-17, the six foot points, 68 face points (not fitted), then the left and the right hand
//!   in OpenPose's hand-21 order, all in `pose_keypoints_2d`;
//! - BlazePose's 33 (MediaPipe Pose and Holistic: Pose2Sim's `BLAZEPOSE`, Caliscope's `POSE` and
//!   `HOLISTIC` trackers): nose, the eyes' inner, centre and outer points, ears, mouth corners,
//!   shoulders, elbows, wrists, three points per hand, hips, knees, ankles, heels and foot tips
//!   (the big toes' place); MediaPipe's hands come in OpenPose's hand-21 order, in the hand arrays.
//!
//! The orders are those of the datasets (COCO, Halpe-FullBody, COCO-WholeBody) and of MediaPipe's
//! pose landmarker, as Pose2Sim's `skeletons.py` lists them. Points without a counterpart among
//! the 67 (UpperNeck, HeadTop, HALPE's Head, the face) are dropped; the 67's points a layout lacks
//! stay missing.

use crate::model::skeleton::{keypoint_name, kp, BODY25_NAMES, HAND21_NAMES, NUM_KEYPOINTS};
use std::sync::LazyLock;

/// The body layout of `pose_keypoints_2d` arrays.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyLayout {
    /// OpenPose BODY_25 (also the 67-point and 18-point COCO arrays, told apart by length).
    #[default]
    Body25,
    /// OpenPose BODY_25B (Pose2Sim's OpenPose model): COCO-17 order, then UpperNeck, HeadTop and
    /// the six foot points; trained on COCO, so its hips sit where COCO's do.
    Body25b,
    /// HALPE_26 (AlphaPose, RTMPose; Pose2Sim's default): COCO-17, Head, Neck, Hip, six feet.
    Halpe26,
    /// COCO-17 (ViTPose, RTMPose, YOLO-pose).
    Coco17,
    /// COCO-WholeBody, 133 points: COCO-17, six feet, 68 face points, left hand, right hand.
    Coco133,
    /// BlazePose-33 (MediaPipe Pose and Holistic): its own order, hands in the hand arrays.
    Blazepose33,
}

/// The layouts other than BODY_25, whose arrays are remapped ([`BodyLayout::to_67`]).
pub const REMAPPED: [BodyLayout; 5] = [
    BodyLayout::Body25b,
    BodyLayout::Halpe26,
    BodyLayout::Coco17,
    BodyLayout::Coco133,
    BodyLayout::Blazepose33,
];

/// COCO-17's points, by their names among the 67 ([`keypoint_name`]).
const COCO17: [&str; 17] = [
    "Nose",
    "LEye",
    "REye",
    "LEar",
    "REar",
    "LShoulder",
    "RShoulder",
    "LElbow",
    "RElbow",
    "LWrist",
    "RWrist",
    "LHip",
    "RHip",
    "LKnee",
    "RKnee",
    "LAnkle",
    "RAnkle",
];

/// HALPE_26's points after COCO-17's, by their names among the 67 where they have one (its feet
/// come in pairs; BODY_25B and COCO-WholeBody have BODY_25's foot order after COCO-17's points and,
/// for BODY_25B, UpperNeck and HeadTop).
const HALPE26_TAIL: [&str; 9] = [
    "Head",
    "Neck",
    "MidHip", // HALPE's "Hip", the pelvis centre
    "LBigToe",
    "RBigToe",
    "LSmallToe",
    "RSmallToe",
    "LHeel",
    "RHeel",
];
/// COCO-WholeBody's face points, none of which the fit uses.
const COCO133_FACE: usize = 68;

/// BlazePose-33's points by their names among the 67 where they have one (`""`: none; its foot
/// index, the tip of the foot, takes the big toe's place, as OpenPose's toes are the foot's tip).
const BLAZEPOSE33: [&str; 33] = [
    "Nose",
    "", // left eye inner
    "LEye",
    "", // left eye outer
    "", // right eye inner
    "REye",
    "", // right eye outer
    "LEar",
    "REar",
    "", // mouth left
    "", // mouth right
    "LShoulder",
    "RShoulder",
    "LElbow",
    "RElbow",
    "LWrist",
    "RWrist",
    "", // left pinky knuckle
    "", // right pinky knuckle
    "", // left index knuckle
    "", // right index knuckle
    "", // left thumb
    "", // right thumb
    "LHip",
    "RHip",
    "LKnee",
    "RKnee",
    "LAnkle",
    "RAnkle",
    "LHeel",
    "RHeel",
    "LBigToe",
    "RBigToe",
];

/// The index among the 67 of the point named `name`, if any.
fn index_67(name: &str) -> Option<usize> {
    (0..NUM_KEYPOINTS).find(|&i| keypoint_name(i) == name)
}

/// Each layout's points as their indices among the 67, in [`REMAPPED`]'s order.
static MAPS: LazyLock<[Vec<Option<usize>>; 5]> = LazyLock::new(|| {
    let names = |tail: &[&str]| -> Vec<Option<usize>> {
        COCO17.iter().chain(tail).map(|n| index_67(n)).collect()
    };
    // BODY_25's foot order: LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe, RHeel.
    let feet = &BODY25_NAMES[kp::FEET..];
    let body25b: Vec<&str> = ["UpperNeck", "HeadTop"]
        .into_iter()
        .chain(feet.iter().copied())
        .collect();
    let mut coco133 = names(feet);
    coco133.extend(std::iter::repeat_n(None, COCO133_FACE));
    for side in ["lhand", "rhand"] {
        coco133.extend((0..21).map(|i| {
            let name = format!("{side}_{}", HAND21_NAMES[i]);
            index_67(&name)
        }));
    }
    let blazepose = BLAZEPOSE33.iter().map(|n| index_67(n)).collect();
    [
        names(&body25b),
        names(&HALPE26_TAIL),
        names(&[]),
        coco133,
        blazepose,
    ]
});

impl BodyLayout {
    /// The name detectors and Pose2Sim give the layout (`BODY_25B`, `HALPE_26`, ...).
    pub fn name(self) -> &'static str {
        match self {
            BodyLayout::Body25 => "BODY_25",
            BodyLayout::Body25b => "BODY_25B",
            BodyLayout::Halpe26 => "HALPE_26",
            BodyLayout::Coco17 => "COCO_17",
            BodyLayout::Coco133 => "COCO_133",
            BodyLayout::Blazepose33 => "BLAZEPOSE",
        }
    }

    /// Its take.json `keypoint_layout` value.
    pub fn key(self) -> &'static str {
        match self {
            BodyLayout::Body25 => "body25",
            BodyLayout::Body25b => "body25b",
            BodyLayout::Halpe26 => "halpe26",
            BodyLayout::Coco17 => "coco17",
            BodyLayout::Coco133 => "coco133",
            BodyLayout::Blazepose33 => "blazepose33",
        }
    }

    /// The value counts (3 per point) `pose_keypoints_2d` may have in this layout.
    pub fn pose_lens(self) -> &'static [usize] {
        match self {
            BodyLayout::Body25 => &[75, 54, 3 * NUM_KEYPOINTS],
            BodyLayout::Body25b => &[75],
            BodyLayout::Halpe26 => &[78],
            BodyLayout::Coco17 => &[51],
            BodyLayout::Coco133 => &[399],
            BodyLayout::Blazepose33 => &[99],
        }
    }

    /// For a remapped layout, each of its points' index among the 67 (`None`: dropped); `None`
    /// for BODY_25, whose arrays are read as they are.
    pub fn to_67(self) -> Option<&'static [Option<usize>]> {
        let i = REMAPPED.iter().position(|&l| l == self)?;
        Some(&MAPS[i])
    }

    /// Whether its pose array carries the hands (then the hand arrays are ignored).
    pub fn pose_has_hands(self, values: usize) -> bool {
        self == BodyLayout::Coco133 || values == 3 * NUM_KEYPOINTS
    }

    /// Whether its hips sit where COCO's annotators put them (every layout but BODY_25: those
    /// trained on COCO's hips, and BlazePose's, which sit like them), which the fit's hip adjustment or the keypoint calibration's hip
    /// offsets correct.
    pub fn coco_hips(self) -> bool {
        self != BodyLayout::Body25
    }

    /// The remapped layout whose pose arrays have `values` values, if one does and BODY_25's
    /// do not (the hint for an undeclared layout).
    pub fn undeclared_for(values: usize) -> Option<BodyLayout> {
        if BodyLayout::Body25.pose_lens().contains(&values) {
            return None;
        }
        REMAPPED
            .into_iter()
            .find(|l| l.pose_lens().contains(&values))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_layout_maps_its_points_by_name() {
        let map = |l: BodyLayout| l.to_67().unwrap();
        for l in REMAPPED {
            assert_eq!(3 * map(l).len(), l.pose_lens()[0], "{}", l.name());
            // No point of the 67 twice.
            let mut seen: Vec<usize> = map(l).iter().flatten().copied().collect();
            let n = seen.len();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), n, "{}", l.name());
            if l == BodyLayout::Blazepose33 {
                continue;
            }
            // COCO-17's order first in every other remapped layout.
            assert_eq!(map(l)[0], Some(kp::NOSE));
            assert_eq!(map(l)[5], Some(kp::L_SHOULDER));
            assert_eq!(map(l)[12], Some(kp::R_HIP));
            assert_eq!(map(l)[16], Some(kp::R_ANKLE));
        }
        let b = map(BodyLayout::Body25b);
        assert_eq!(
            (b[17], b[18], b[19], b[24]),
            (None, None, Some(19), Some(24))
        );
        assert_eq!(b.iter().flatten().count(), 23);
        let h = map(BodyLayout::Halpe26);
        // 17 Head dropped, 18 Neck, 19 Hip = MidHip, then the feet in pairs.
        assert_eq!(
            (h[17], h[18], h[19]),
            (None, Some(kp::NECK), Some(kp::MID_HIP))
        );
        assert_eq!((h[20], h[21]), (Some(kp::FEET), Some(kp::FEET + 3)));
        assert_eq!((h[24], h[25]), (Some(kp::FEET + 2), Some(kp::FEET + 5)));
        assert_eq!(h.iter().flatten().count(), 25);
        assert_eq!(map(BodyLayout::Coco17).iter().flatten().count(), 17);
        let w = map(BodyLayout::Coco133);
        assert_eq!(
            (w[17], w[19], w[22]),
            (Some(kp::FEET), Some(kp::FEET + 2), Some(kp::FEET + 5))
        );
        assert!(
            w[23..91].iter().all(Option::is_none),
            "the face is not fitted"
        );
        assert_eq!(w[91], Some(kp::LEFT_HAND));
        assert_eq!(w[111], Some(kp::LEFT_HAND + 20));
        assert_eq!(w[112], Some(kp::RIGHT_HAND));
        assert_eq!(w[132], Some(kp::RIGHT_HAND + 20));
        // COCO-WholeBody has every point of the 67 but BODY_25's Neck and MidHip.
        assert_eq!(w.iter().flatten().count(), NUM_KEYPOINTS - 2);
        let b = map(BodyLayout::Blazepose33);
        // Heels 29/30 and foot tips 31/32 are BODY_25's LHeel, RHeel, LBigToe, RBigToe.
        for (i, k) in [
            (0, kp::NOSE),
            (2, kp::L_EYE),
            (5, kp::R_EYE),
            (7, kp::L_EAR),
            (8, kp::R_EAR),
            (11, kp::L_SHOULDER),
            (12, kp::R_SHOULDER),
            (15, kp::L_WRIST),
            (16, kp::R_WRIST),
            (23, kp::L_HIP),
            (24, kp::R_HIP),
            (27, kp::L_ANKLE),
            (28, kp::R_ANKLE),
            (29, kp::FEET + 2),
            (30, kp::FEET + 5),
            (31, kp::FEET),
            (32, kp::FEET + 3),
        ] {
            assert_eq!(b[i], Some(k), "BlazePose {i}");
        }
        // The eyes' inner and outer points, the mouth and the three hand points have none.
        assert_eq!(b.iter().flatten().count(), 21);
    }

    #[test]
    fn keys_round_trip_and_counts_hint_the_layout() {
        for l in REMAPPED.into_iter().chain([BodyLayout::Body25]) {
            let v: BodyLayout = serde_json::from_value(serde_json::json!(l.key())).unwrap();
            assert_eq!(v, l);
        }
        assert_eq!(BodyLayout::undeclared_for(78), Some(BodyLayout::Halpe26));
        assert_eq!(BodyLayout::undeclared_for(51), Some(BodyLayout::Coco17));
        assert_eq!(BodyLayout::undeclared_for(399), Some(BodyLayout::Coco133));
        assert_eq!(
            BodyLayout::undeclared_for(99),
            Some(BodyLayout::Blazepose33)
        );
        assert_eq!(
            BodyLayout::undeclared_for(75),
            None,
            "BODY_25B needs declaring"
        );
        assert_eq!(BodyLayout::undeclared_for(6), None);
    }
}
