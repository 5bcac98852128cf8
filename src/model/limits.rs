//! Anatomical joint limits for the 51 non-root SMPL-H joints, as per-axis ranges (radians) of each
//! joint's local axis-angle vector (x, y, z), and hinge penalties for a least-squares fitter.
//!
//! Frame: the model's rest frame (T-pose, Y up, facing +Z, the subject's left on +X); a joint's
//! local axes are these axes. Sign conventions, checked by forward kinematics in the tests:
//! - legs: +x flexes the knee (the foot moves back, -Z), -x flexes the hip (the knee moves
//!   forward), +x plantarflexes the ankle (toes down);
//! - arms (left; the T-pose palm faces -Y): -y flexes the elbow (the hand moves forward), -z lowers
//!   the arm at the shoulder, -z flexes the wrist toward the palm;
//! - fingers (left): -z curls toward the palm; the thumb's outer joints flex about
//!   ~(0.86, 0.5, 0.1), its base opposes about ~(0.45, 0.45, -0.34);
//! - spine, neck, head: +x bends forward, +y turns left, +z bends the top toward the subject's
//!   right.
//!
//! Right-side joints are the mirror images (x -> -x) of the left: an axis-angle vector (x, y, z)
//! of a left joint mirrors to (x, -y, -z), so right ranges keep x and negate and swap y and z.
//! A box on the axis-angle vector is only an approximation of a joint's cone of motion: the ranges
//! are wide enough for everyday motion and tight where anatomy is (knee, elbow, finger hinges).

use super::skeleton::joint::{
    BODY_PAIRS, LEFT_HAND_FIRST as LEFT_HAND, RIGHT_HAND_FIRST as RIGHT_HAND,
};
use super::NUM_JOINTS;
use std::sync::LazyLock;

/// A closed range (low, high) in radians.
pub type Range = (f64, f64);

/// Number of joints with limits: every joint but the root.
pub const NUM_LIMITED: usize = NUM_JOINTS - 1;

/// Length of the pose vector the limits apply to: body (63) then left and right hand (45 each),
/// as in `Motion::pose_body` followed by `Motion::pose_hand`.
pub const POSE_LEN: usize = 3 * NUM_LIMITED;

/// The joint that mirrors joint `j` across the body's midplane (itself for central joints).
pub fn mirrored_joint(j: usize) -> usize {
    if (LEFT_HAND..RIGHT_HAND).contains(&j) {
        return j + (RIGHT_HAND - LEFT_HAND);
    }
    if (RIGHT_HAND..NUM_JOINTS).contains(&j) {
        return j - (RIGHT_HAND - LEFT_HAND);
    }
    for (l, r) in BODY_PAIRS {
        if j == l {
            return r;
        }
        if j == r {
            return l;
        }
    }
    j
}

/// The mirror image (x -> -x) of a local axis-angle vector.
pub fn mirror_axis_angle(w: [f64; 3]) -> [f64; 3] {
    [w[0], -w[1], -w[2]]
}

/// Limits of the left-side and central joints: (joint, [x, y, z] ranges).
const LEFT_AND_CENTRE: [(usize, [Range; 3]); 20] = [
    // left_hip: x flexion (-, ~120 deg) / extension (+, ~30 deg); y rotation about the femur
    // (+ turns the toes out); z abduction (+, leg out to +X) / adduction (-).
    (1, [(-2.1, 0.5), (-0.7, 0.8), (-0.45, 0.9)]),
    // spine1: x forward (+) / backward bend; y twist; z side bend.
    (3, [(-0.45, 0.8), (-0.45, 0.45), (-0.4, 0.4)]),
    // left_knee: a hinge: x flexion (+, ~140 deg, slight hyperextension); small y (tibial
    // rotation) and z.
    (4, [(-0.05, 2.4), (-0.35, 0.35), (-0.15, 0.15)]),
    // spine2.
    (6, [(-0.35, 0.6), (-0.4, 0.4), (-0.3, 0.3)]),
    // left_ankle: x plantarflexion (+, ~50 deg) / dorsiflexion (-, ~35 deg); y toe out/in;
    // z inversion/eversion.
    (7, [(-0.6, 0.9), (-0.45, 0.45), (-0.45, 0.45)]),
    // spine3.
    (9, [(-0.3, 0.5), (-0.4, 0.4), (-0.3, 0.3)]),
    // left_foot (toes): x toes up (-) / down (+).
    (10, [(-0.8, 0.4), (-0.2, 0.2), (-0.2, 0.2)]),
    // neck: x chin down (+) / up; y turn; z tilt.
    (12, [(-0.55, 0.7), (-0.75, 0.75), (-0.45, 0.45)]),
    // left_collar: x roll; y protraction (-) / retraction (+); z elevation (+, shrug).
    (13, [(-0.3, 0.3), (-0.35, 0.35), (-0.3, 0.55)]),
    // head: on top of the neck.
    (15, [(-0.5, 0.6), (-0.8, 0.8), (-0.45, 0.45)]),
    // left_shoulder, wide: x twist about the upper arm; y horizontal flexion (-, forward and
    // across the body) / extension (+, backward); z lowering (-, -pi/2 = arm down) / raising (+).
    (16, [(-1.8, 1.5), (-2.2, 1.0), (-1.75, 1.5)]),
    // left_elbow: a hinge: y flexion (-, ~150 deg); x forearm twist; small z.
    (18, [(-0.9, 0.9), (-2.6, 0.05), (-0.35, 0.35)]),
    // left_wrist: x pronation / supination share; y radial (-) / ulnar (+) deviation; z flexion
    // toward the palm (-, ~70 deg) / extension (+, ~60 deg).
    (20, [(-1.3, 1.3), (-0.45, 0.7), (-1.25, 1.0)]),
    // Left fingers, index/middle/pinky/ring; z curl toward the palm (-), y spread, x twist.
    // Knuckles (MCP): ~95 deg curl, ~25 deg hyperextension.
    (22, FINGER_MCP),
    (25, FINGER_MCP),
    (28, FINGER_MCP),
    (31, FINGER_MCP),
    // Left thumb: CMC wide in all axes; MCP (~65 deg) and IP (~80 deg) flex about
    // ~(0.86, 0.5, 0.1), toward the palm and across it.
    (34, [(-0.7, 1.0), (-0.8, 0.8), (-0.9, 0.7)]),
    (35, [(-0.3, 1.0), (-0.4, 0.65), (-0.4, 0.4)]),
    (36, [(-0.3, 1.2), (-0.4, 0.75), (-0.4, 0.4)]),
];

/// Finger knuckle (MCP) ranges.
const FINGER_MCP: [Range; 3] = [(-0.3, 0.3), (-0.45, 0.45), (-1.7, 0.45)];
/// Finger middle joint (PIP) ranges: a hinge, ~110 deg.
const FINGER_PIP: [Range; 3] = [(-0.2, 0.2), (-0.2, 0.2), (-1.95, 0.1)];
/// Finger end joint (DIP) ranges: a hinge, ~85 deg.
const FINGER_DIP: [Range; 3] = [(-0.2, 0.2), (-0.2, 0.2), (-1.5, 0.15)];

static LIMITS: LazyLock<[[Range; 3]; NUM_LIMITED]> = LazyLock::new(build);

fn build() -> [[Range; 3]; NUM_LIMITED] {
    let mut out = [[(0.0, 0.0); 3]; NUM_LIMITED];
    for (j, r) in LEFT_AND_CENTRE {
        out[j - 1] = r;
    }
    for first in [22, 25, 28, 31] {
        out[first] = FINGER_PIP;
        out[first + 1] = FINGER_DIP;
    }
    for j in 1..NUM_JOINTS {
        let m = mirrored_joint(j);
        if m > j {
            let [x, y, z] = out[j - 1];
            out[m - 1] = [x, (-y.1, -y.0), (-z.1, -z.0)];
        }
    }
    out
}

/// Per-axis ranges of the local axis-angle vectors of joints 1..51; entry `j - 1` is joint `j`.
pub fn limits() -> &'static [[Range; 3]; NUM_LIMITED] {
    &LIMITS
}

/// The range of pose-vector component `i` (joint `i / 3 + 1`, axis `i % 3`); `None` past 153.
pub fn range_of(i: usize) -> Option<Range> {
    LIMITS.get(i / 3).map(|r| r[i % 3])
}

/// One pose component outside its range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Violation {
    /// Index into the pose vector (body 63, then hands 90).
    pub index: usize,
    /// How far outside the range it is (> 0).
    pub excess: f64,
    /// d excess / d pose[index]: +1 above the range, -1 below it.
    pub derivative: f64,
}

/// Hinge residuals of a pose vector (body 63 then hands 90; a shorter vector, such as the body
/// alone, checks only its components and longer ones ignore the rest): one entry per component
/// outside its range. A fitter adds `weight * excess` as residuals with Jacobian
/// `weight * derivative` in column `index`.
pub fn hinge(pose: &[f64]) -> Vec<Violation> {
    pose.iter()
        .enumerate()
        .filter_map(|(index, &v)| {
            let (lo, hi) = range_of(index)?;
            if v > hi {
                Some(Violation {
                    index,
                    excess: v - hi,
                    derivative: 1.0,
                })
            } else if v < lo {
                Some(Violation {
                    index,
                    excess: lo - v,
                    derivative: -1.0,
                })
            } else {
                None
            }
        })
        .collect()
}

/// The largest excess of any component of `pose` (0 when all are within range).
pub fn max_excess(pose: &[f64]) -> f64 {
    hinge(pose).iter().fold(0.0, |m, v| m.max(v.excess))
}

/// Projects a pose vector into the limits, component by component.
pub fn clamp(pose: &mut [f64]) {
    for (i, v) in pose.iter_mut().enumerate() {
        if let Some((lo, hi)) = range_of(i) {
            *v = v.clamp(lo, hi);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::lbs::FramePose;
    use crate::model::motion::FULL_POSE;
    use crate::model::{joint, synth, NUM_BETAS};
    use nalgebra::Vector3;

    /// World positions of the 52 joints for a pose given as (joint, axis-angle) entries.
    fn fk(entries: &[(usize, [f64; 3])]) -> Vec<Vector3<f64>> {
        let model = synth::model(3);
        let rest = model.rest_joints(&[0.0; NUM_BETAS]);
        let mut p = [0.0; FULL_POSE];
        for (j, w) in entries {
            p[3 * j..3 * j + 3].copy_from_slice(w);
        }
        FramePose::new(&rest, &p).global_t.to_vec()
    }

    #[test]
    fn table_is_complete_and_mirrored() {
        let l = limits();
        for (j, r) in l.iter().enumerate() {
            for (lo, hi) in r {
                assert!(lo < hi, "joint {} range {lo} {hi}", j + 1);
                assert!(
                    *lo <= 0.0 && *hi >= 0.0,
                    "rest pose inside for joint {}",
                    j + 1
                );
            }
        }
        for j in 1..NUM_JOINTS {
            let m = mirrored_joint(j);
            assert_eq!(mirrored_joint(m), j);
            let (a, b) = (l[j - 1], l[m - 1]);
            assert_eq!(a[0], b[0]);
            assert_eq!(a[1], (-b[1].1, -b[1].0));
            assert_eq!(a[2], (-b[2].1, -b[2].0));
        }
        // Knee and elbow hinges: the flexion axis is the wide one.
        assert!(l[joint::LEFT_KNEE - 1][0].1 > 2.0);
        assert!(l[joint::LEFT_ELBOW - 1][1].0 < -2.0);
        assert!(l[joint::RIGHT_ELBOW - 1][1].1 > 2.0);
        // Fingers: left curls negative z, right positive z.
        assert!(l[22 - 1][2].0 < -1.5 && l[37 - 1][2].1 > 1.5);
    }

    #[test]
    fn knee_and_hip_signs() {
        // A flexed knee puts the ankle behind the knee (the subject faces +Z).
        for (knee, ankle) in [
            (joint::LEFT_KNEE, joint::LEFT_ANKLE),
            (joint::RIGHT_KNEE, joint::RIGHT_ANKLE),
        ] {
            let j = fk(&[(knee, [1.0, 0.0, 0.0])]);
            assert!(j[ankle].z < j[knee].z - 0.25, "{knee}");
        }
        // Hip flexion (-x) moves the knee forward; ankle plantarflexion (+x) moves the toes down.
        let j = fk(&[(joint::LEFT_HIP, [-1.0, 0.0, 0.0])]);
        assert!(j[joint::LEFT_KNEE].z > j[joint::LEFT_HIP].z + 0.25);
        let rest = fk(&[]);
        let j = fk(&[(joint::LEFT_ANKLE, [0.6, 0.0, 0.0])]);
        assert!(j[joint::LEFT_FOOT].y < rest[joint::LEFT_FOOT].y - 0.03);
        // Left hip +z abducts (the knee moves to +X); the mirrored value does so on the right.
        let j = fk(&[
            (joint::LEFT_HIP, [0.0, 0.0, 0.5]),
            (joint::RIGHT_HIP, mirror_axis_angle([0.0, 0.0, 0.5])),
        ]);
        assert!(j[joint::LEFT_KNEE].x > rest[joint::LEFT_KNEE].x + 0.1);
        assert!(j[joint::RIGHT_KNEE].x < rest[joint::RIGHT_KNEE].x - 0.1);
    }

    #[test]
    fn arm_signs() {
        let rest = fk(&[]);
        // Elbow flexion: left -y, right +y, moves the wrist forward (+Z).
        let j = fk(&[
            (joint::LEFT_ELBOW, [0.0, -1.5, 0.0]),
            (joint::RIGHT_ELBOW, [0.0, 1.5, 0.0]),
        ]);
        for (e, w) in [
            (joint::LEFT_ELBOW, joint::LEFT_WRIST),
            (joint::RIGHT_ELBOW, joint::RIGHT_WRIST),
        ] {
            assert!(j[w].z > j[e].z + 0.2, "wrist {w} forward");
        }
        // Shoulder -z (left) lowers the arm.
        let j = fk(&[(joint::LEFT_SHOULDER, [0.0, 0.0, -1.4])]);
        assert!(j[joint::LEFT_WRIST].y < rest[joint::LEFT_WRIST].y - 0.4);
        // Wrist -z (left) bends the hand toward the palm (-Y).
        let j = fk(&[(joint::LEFT_WRIST, [0.0, 0.0, -1.0])]);
        assert!(j[25 + 2].y < rest[25 + 2].y - 0.05);
    }

    #[test]
    fn finger_curl_goes_toward_the_palm() {
        let model = synth::model(3);
        let rest_j = model.rest_joints(&[0.0; NUM_BETAS]);
        let motion_for = |entries: &[(usize, [f64; 3])]| {
            let mut m = crate::model::Motion::zeros(1);
            let mut p = [0.0; FULL_POSE];
            for (j, w) in entries {
                p[3 * j..3 * j + 3].copy_from_slice(w);
            }
            m.set_full_pose(0, &p);
            crate::model::lbs::skin(&model, &m, false).joints
        };
        let rest = motion_for(&[]);
        // Curl all three joints of each index finger: left -z, right +z. The tip (model joints 64,
        // 69) ends below the palm (-Y, the T-pose palm faces down) and nearer the wrist.
        let curl = |first: usize, s: f64| {
            (0..3)
                .map(|k| (first + k, [0.0, 0.0, s * 1.2]))
                .collect::<Vec<_>>()
        };
        let mut entries = curl(22, -1.0);
        entries.extend(curl(37, 1.0));
        let j = motion_for(&entries);
        for (tip, wrist) in [(64, joint::LEFT_WRIST), (69, joint::RIGHT_WRIST)] {
            assert!(
                j[[0, tip, 1]] < rest_j[wrist][1] - 0.03,
                "tip {tip} below the palm"
            );
            let reach = |a: &ndarray::Array3<f64>| (a[[0, tip, 0]] - rest_j[wrist][0]).abs();
            assert!(
                reach(&j) < reach(&rest) - 0.05,
                "tip {tip} toward the wrist"
            );
        }
        // A curled thumb (base opposition, outer joints flexed about THUMB_AXIS) moves its tip
        // (63 left, 68 right) below the palm and across it toward the fingers, inside the limits.
        let mut f = crate::synth::pose::Frame::rest();
        let thumb = crate::synth::pose::HandShape {
            curl: [0.0, 0.0, 0.0, 0.0, 1.0],
            spread: 0.0,
        };
        for side in crate::synth::pose::Side::BOTH {
            f.set_hand(side, &thumb);
        }
        assert_eq!(max_excess(&f.pose), 0.0);
        let entries: Vec<_> = (34..37).chain(49..52).map(|j| (j, f.get(j))).collect();
        let j = motion_for(&entries);
        for (tip, wrist) in [(63, joint::LEFT_WRIST), (68, joint::RIGHT_WRIST)] {
            assert!(
                j[[0, tip, 1]] < rest[[0, tip, 1]] - 0.02,
                "thumb tip {tip} down"
            );
            let across = |a: &ndarray::Array3<f64>| (a[[0, tip, 2]] - rest_j[wrist][2]).abs();
            assert!(
                across(&j) < across(&rest) - 0.04,
                "thumb tip {tip} across the palm"
            );
        }
    }

    #[test]
    fn hinge_residuals_and_clamp() {
        let mut p = vec![0.0; POSE_LEN];
        assert!(hinge(&p).is_empty());
        let knee_x = 3 * (joint::LEFT_KNEE - 1);
        p[knee_x] = 2.6; // 0.2 past full flexion
        let elbow_y = 3 * (joint::RIGHT_ELBOW - 1) + 1;
        p[elbow_y] = -0.25; // right elbow hyperextended by 0.2
        let v = hinge(&p);
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].index, knee_x);
        assert!((v[0].excess - 0.2).abs() < 1e-12 && v[0].derivative == 1.0);
        assert_eq!(v[1].index, elbow_y);
        assert!((v[1].excess - 0.2).abs() < 1e-12 && v[1].derivative == -1.0);
        // The derivative matches a finite difference.
        for viol in &v {
            let mut q = p.clone();
            q[viol.index] += 1e-6;
            let e = hinge(&q)
                .into_iter()
                .find(|w| w.index == viol.index)
                .map_or(0.0, |w| w.excess);
            assert!(((e - viol.excess) / 1e-6 - viol.derivative).abs() < 1e-6);
        }
        // Body-only vectors work; longer ones are checked only up to 153.
        assert_eq!(hinge(&p[..63]).len(), 2);
        let mut long = p.clone();
        long.push(100.0);
        assert_eq!(hinge(&long).len(), 2);
        clamp(&mut p);
        assert!(hinge(&p).is_empty());
        assert_eq!(max_excess(&p), 0.0);
    }
}
