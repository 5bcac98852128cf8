//! Building blocks for synthetic poses: a pose frame that blends linearly, side-aware joint
//! setters (left-side values are mirrored for the right), arm and hand shapes, smooth profiles and
//! smooth random wobbles.

use crate::geometry::rotation::{exp_so3_slice, log_so3};
use crate::model::limits::{mirror_axis_angle, mirrored_joint, POSE_LEN};
use nalgebra::{Matrix3, Unit, UnitQuaternion, Vector3};
use rand::RngExt;
use std::f64::consts::PI;

/// A body side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// The subject's left (+X in the rest frame).
    Left,
    /// The subject's right.
    Right,
}

impl Side {
    /// The other side.
    pub fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// Both sides.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];
}

/// One synthesized frame before assembly: local axis-angle of joints 1..51 (hips relative to the
/// un-tilted body frame, see [`Frame::tilt`]), the pelvis tilt and the turning rate.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Body (63) then hands (90), axis-angle per joint.
    pub pose: [f64; POSE_LEN],
    /// Pelvis rotation (axis-angle, rest-frame axes) on top of the heading: +x leans forward.
    pub tilt: [f64; 3],
    /// Heading rate about the vertical, rad/s (+ turns left).
    pub yaw_rate: f64,
    /// How much the left and the right foot carry the body (for keeping the supporting foot
    /// planted): 1 = standing on it, 0 = lifted.
    pub support: [f64; 2],
}

impl Frame {
    /// The rest pose, upright, not turning.
    pub fn rest() -> Self {
        Frame {
            pose: [0.0; POSE_LEN],
            tilt: [0.0; 3],
            yaw_rate: 0.0,
            support: [1.0; 2],
        }
    }

    /// Linear blend: `self` at w = 0, `other` at w = 1.
    pub fn lerp(&self, other: &Frame, w: f64) -> Frame {
        let mix = |a: f64, b: f64| a + (b - a) * w;
        Frame {
            pose: std::array::from_fn(|i| mix(self.pose[i], other.pose[i])),
            tilt: std::array::from_fn(|i| mix(self.tilt[i], other.tilt[i])),
            yaw_rate: mix(self.yaw_rate, other.yaw_rate),
            support: std::array::from_fn(|i| mix(self.support[i], other.support[i])),
        }
    }

    /// The axis-angle of joint `j` (1..51).
    pub fn get(&self, j: usize) -> [f64; 3] {
        let i = 3 * (j - 1);
        [self.pose[i], self.pose[i + 1], self.pose[i + 2]]
    }

    /// Sets joint `j` (1..51).
    pub fn set(&mut self, j: usize, w: [f64; 3]) {
        let i = 3 * (j - 1);
        self.pose[i..i + 3].copy_from_slice(&w);
    }

    /// Adds to joint `j` (1..51).
    pub fn add(&mut self, j: usize, w: [f64; 3]) {
        let i = 3 * (j - 1);
        for (p, wk) in self.pose[i..i + 3].iter_mut().zip(w) {
            *p += wk;
        }
    }

    /// Sets `left_joint` (or its mirror on the right) from a value given in left-side terms.
    pub fn set_side(&mut self, side: Side, left_joint: usize, w: [f64; 3]) {
        match side {
            Side::Left => self.set(left_joint, w),
            Side::Right => self.set(mirrored_joint(left_joint), mirror_axis_angle(w)),
        }
    }

    /// Adds to `left_joint` (or its mirror) a value given in left-side terms.
    pub fn add_side(&mut self, side: Side, left_joint: usize, w: [f64; 3]) {
        match side {
            Side::Left => self.add(left_joint, w),
            Side::Right => self.add(mirrored_joint(left_joint), mirror_axis_angle(w)),
        }
    }

    /// Sets the five fingers of one hand from a [`HandShape`].
    pub fn set_hand(&mut self, side: Side, hand: &HandShape) {
        // Finger blocks in model order: index, middle, pinky, ring (first joints 22, 25, 28, 31).
        const CURL: [f64; 3] = [1.35, 1.6, 1.05];
        for (f, first) in [22, 25, 28, 31].into_iter().enumerate() {
            let c = hand.curl[f];
            // Spread fans the fingers about the middle finger (y, in left-side terms).
            let spread = hand.spread * [-0.8, 0.0, 1.2, 0.5][f];
            for (k, cmax) in CURL.iter().enumerate() {
                let y = if k == 0 { spread } else { 0.0 };
                self.set_side(side, first + k, [0.0, y, -c * cmax]);
            }
        }
        // Thumb: opposition at the base, flexion of the two outer joints about THUMB_AXIS; at
        // curl 1 the thumb wraps over the curled index and middle fingers.
        let c = hand.curl[4];
        self.set_side(side, 34, THUMB_OPPOSITION.map(|a| a * c));
        for (k, amount) in [(35, 0.85), (36, 0.75)] {
            self.set_side(side, k, THUMB_AXIS.map(|a| a * amount * c));
        }
    }
}

/// Opposition of the left thumb's base (CMC) in a fist.
pub const THUMB_OPPOSITION: [f64; 3] = [0.45, 0.45, -0.34];

/// Flexion axis of the left thumb's outer joints (MCP, IP): flexing moves the tip toward the
/// palm (-Y) and across it (-Z).
pub const THUMB_AXIS: [f64; 3] = [0.857, 0.504, 0.101];

/// A hand shape: curl (0 flat, 1 fist) of index, middle, pinky, ring and thumb, and the spread.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandShape {
    /// Curl of index, middle, pinky, ring, thumb.
    pub curl: [f64; 5],
    /// Finger spread, radians at the pinky.
    pub spread: f64,
}

impl HandShape {
    /// A relaxed hand: `c` curl, a little more toward the pinky.
    pub fn relaxed(c: f64) -> Self {
        HandShape {
            curl: [c * 0.85, c, c * 1.25, c * 1.1, c * 0.6],
            spread: 0.05,
        }
    }

    /// A flat, open hand.
    pub fn open() -> Self {
        HandShape {
            curl: [0.02; 5],
            spread: 0.2,
        }
    }

    /// A fist.
    pub fn fist() -> Self {
        HandShape {
            curl: [0.95, 0.97, 0.97, 0.97, 1.0],
            spread: 0.0,
        }
    }

    /// The index finger pointing, the others curled.
    pub fn point() -> Self {
        HandShape {
            curl: [0.02, 0.92, 0.95, 0.95, 0.9],
            spread: 0.0,
        }
    }

    /// A linear blend.
    pub fn lerp(&self, other: &HandShape, w: f64) -> Self {
        HandShape {
            curl: std::array::from_fn(|i| self.curl[i] + (other.curl[i] - self.curl[i]) * w),
            spread: self.spread + (other.spread - self.spread) * w,
        }
    }
}

/// Rotation about the rest-frame x axis.
pub fn rx(a: f64) -> Matrix3<f64> {
    exp_so3_slice(&[a, 0.0, 0.0])
}

/// The axis-angle vector of a rotation.
pub fn aa(r: &Matrix3<f64>) -> [f64; 3] {
    let w = log_so3(r);
    [w.x, w.y, w.z]
}

/// Local axis-angle of the left shoulder that points the upper arm along `(elev, fwd)` (see
/// [`arm_direction`]) by the shortest rotation from the T-pose, twists it by `twist` about its own
/// direction (right-hand rule), then swings it forward by `swing` about the body's x axis.
pub fn arm(elev: f64, fwd: f64, twist: f64, swing: f64) -> [f64; 3] {
    let d = arm_direction(elev, fwd);
    let x = Vector3::x();
    let to = UnitQuaternion::rotation_between(&x, &d).unwrap_or_else(UnitQuaternion::identity);
    let tw = UnitQuaternion::from_axis_angle(&Unit::new_normalize(d), twist);
    let r = rx(-swing) * (tw * to).to_rotation_matrix().into_inner();
    aa(&r)
}

/// Unit direction of the left upper arm, in the rest frame: `elev` above the horizontal, `fwd`
/// rotated from straight out (+X) toward the front (+Z); fwd > pi/2 reaches across the body.
pub fn arm_direction(elev: f64, fwd: f64) -> Vector3<f64> {
    Vector3::new(elev.cos() * fwd.cos(), elev.sin(), elev.cos() * fwd.sin())
}

/// Minimum-jerk ease from 0 (x <= 0) to 1 (x >= 1).
pub fn ease(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 + x * (6.0 * x - 15.0))
}

/// 0 -> 1 over `[0, t_in]`, 1, then 1 -> 0 over `[d - t_out, d]`.
pub fn envelope(t: f64, d: f64, t_in: f64, t_out: f64) -> f64 {
    ease(t / t_in.max(1e-9)) * ease((d - t) / t_out.max(1e-9))
}

/// A periodic bump of unit height centred at phase fraction `at` (0..1) with half-width `w`.
pub fn bump(phase: f64, at: f64, w: f64) -> f64 {
    let d = (phase / (2.0 * PI) - at).rem_euclid(1.0);
    let d = d.min(1.0 - d);
    if d >= w {
        0.0
    } else {
        0.5 * (1.0 + (PI * d / w).cos())
    }
}

/// A smooth random signal: a sum of three sines with random frequencies and phases, bounded by
/// its amplitude.
#[derive(Clone, Debug)]
pub struct Wobble {
    terms: [(f64, f64, f64); 3],
}

impl Wobble {
    /// Amplitude `amp`, frequencies in `[f_lo, f_hi]` Hz.
    pub fn new(rng: &mut impl RngExt, amp: f64, f_lo: f64, f_hi: f64) -> Self {
        let w: [f64; 3] = std::array::from_fn(|_| rng.random_range(0.3..1.0));
        let s: f64 = w.iter().sum();
        Wobble {
            terms: std::array::from_fn(|i| {
                (
                    amp * w[i] / s,
                    rng.random_range(f_lo..f_hi.max(f_lo + 1e-9)),
                    rng.random_range(0.0..2.0 * PI),
                )
            }),
        }
    }

    /// The value at time `t` seconds.
    pub fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|(a, f, p)| a * (2.0 * PI * f * t + p).sin())
            .sum()
    }
}

/// `n` wobbles of the same kind.
pub fn wobbles<const N: usize>(
    rng: &mut impl RngExt,
    amp: f64,
    f_lo: f64,
    f_hi: f64,
) -> [Wobble; N] {
    std::array::from_fn(|_| Wobble::new(rng, amp, f_lo, f_hi))
}

/// The angle wrapped into (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let a = (a + PI).rem_euclid(2.0 * PI) - PI;
    if a <= -PI {
        a + 2.0 * PI
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles() {
        assert_eq!(ease(-1.0), 0.0);
        assert_eq!(ease(2.0), 1.0);
        assert!((ease(0.5) - 0.5).abs() < 1e-12);
        assert_eq!(envelope(0.0, 3.0, 1.0, 1.0), 0.0);
        assert_eq!(envelope(1.5, 3.0, 1.0, 1.0), 1.0);
        assert_eq!(bump(0.0, 0.0, 0.1), 1.0);
        assert_eq!(bump(PI, 0.0, 0.1), 0.0);
        assert!((wrap(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap(-0.5) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn arm_points_where_asked() {
        for (e, f) in [(0.3, 0.2), (-1.2, 0.1), (0.0, 1.57), (-0.5, 2.0)] {
            let r = exp_so3_slice(&arm(e, f, 0.7, 0.0));
            let d = r * Vector3::x();
            assert!((d - arm_direction(e, f)).norm() < 1e-9);
        }
        // A forward swing of a hanging arm moves it toward +Z.
        let r = exp_so3_slice(&arm(-1.3, 0.0, 0.0, 0.4));
        assert!((r * Vector3::x()).z > 0.3);
    }
}
