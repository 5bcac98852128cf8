//! What a synthetic subject does: the activity kinds, the subject's habitual style (its standing
//! pose and gait parameters), and the interface every activity implements.

use super::pose::{arm, Frame, HandShape, Side};
use crate::model::joint as J;
use rand::RngExt;
use std::f64::consts::FRAC_PI_2;

/// The kinds of activity in a synthetic take.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ActivityKind {
    /// Standing with small sway, weight shifts and glances.
    Idle,
    /// Walking to a goal in the working area.
    Walk,
    /// Turning in place with small steps.
    Turn,
    /// Squatting down and back up.
    Squat,
    /// Reaching one hand to a target and grasping.
    Reach,
    /// Waving one hand.
    Wave,
    /// Pointing with one index finger.
    Point,
    /// Both hands in front, closing and opening.
    Grasp,
    /// Talking with both hands.
    Talk,
}

/// What an activity sees of the subject's state: the pelvis position on the floor (world x, y)
/// and the heading (radians about world Z, 0 = facing +X).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ctx {
    /// Pelvis position on the floor, world metres.
    pub pos: [f64; 2],
    /// Heading, radians.
    pub heading: f64,
}

/// One running activity: a pose generator over its own time `t` in `[0, duration]`.
pub trait Activity {
    /// Its kind.
    fn kind(&self) -> ActivityKind;
    /// Its planned length in seconds; walking fixes its end only when it nears its goal.
    fn duration(&self) -> f64;
    /// The frame at time `t` (seconds since it started).
    fn sample(&mut self, t: f64, ctx: &Ctx) -> Frame;
}

/// A subject's habits, drawn once per take.
#[derive(Clone, Debug)]
pub struct Style {
    /// The relaxed standing pose.
    pub base: Frame,
    /// Relaxed finger curl.
    pub curl: f64,
    /// Gait strides per second.
    pub cadence: f64,
    /// Gait hip swing amplitude (radians).
    pub hip_amp: f64,
    /// Arm swing amplitude while walking (radians).
    pub arm_swing: f64,
}

impl Style {
    /// Draws a style.
    pub fn new(rng: &mut impl RngExt) -> Self {
        let hang = rng.random_range(0.12..0.22);
        let elbow = rng.random_range(0.15..0.35);
        let curl = rng.random_range(0.25..0.4);
        let toe_out = rng.random_range(0.04..0.14);
        let width = rng.random_range(0.02..0.06);
        let mut base = Frame::rest();
        for side in Side::BOTH {
            base.set_side(
                side,
                J::LEFT_SHOULDER,
                arm(hang - FRAC_PI_2, 0.12, 0.0, 0.0),
            );
            base.set_side(side, J::LEFT_ELBOW, [0.0, -elbow, 0.0]);
            base.set_side(side, J::LEFT_WRIST, [0.0, 0.05, -0.1]);
            base.set_side(side, J::LEFT_HIP, [0.0, toe_out, width]);
            // Keep the sole flat on the floor despite the hip abduction.
            base.set_side(side, J::LEFT_ANKLE, [0.0, 0.0, -width]);
            base.set_hand(side, &HandShape::relaxed(curl));
        }
        base.set(J::SPINE2, [0.03, 0.0, 0.0]);
        base.set(J::NECK, [0.06, 0.0, 0.0]);
        base.set(J::HEAD, [-0.04, 0.0, 0.0]);
        Style {
            base,
            curl,
            cadence: rng.random_range(0.85..1.0),
            hip_amp: rng.random_range(0.3..0.38),
            arm_swing: rng.random_range(0.2..0.35),
        }
    }

    /// Sets one arm of `f`: shoulder direction, twist and forward swing (see [`arm`]), elbow
    /// flexion, and the wrist's (x twist, y deviation, z flexion) in left-side terms.
    #[allow(clippy::too_many_arguments)]
    pub fn set_arm(
        f: &mut Frame,
        side: Side,
        elev: f64,
        fwd: f64,
        twist: f64,
        swing: f64,
        elbow: f64,
        wrist: [f64; 3],
    ) {
        f.set_side(side, J::LEFT_SHOULDER, arm(elev, fwd, twist, swing));
        f.set_side(side, J::LEFT_ELBOW, [0.0, -elbow, 0.0]);
        f.set_side(side, J::LEFT_WRIST, wrist);
    }

    /// The relaxed hand of this subject.
    pub fn relaxed(&self) -> HandShape {
        HandShape::relaxed(self.curl)
    }
}

/// (hip, knee, ankle, toes) of the left and the right leg.
pub const LEGS: [[usize; 4]; 2] = [
    [J::LEFT_HIP, J::LEFT_KNEE, J::LEFT_ANKLE, J::LEFT_FOOT],
    [J::RIGHT_HIP, J::RIGHT_KNEE, J::RIGHT_ANKLE, J::RIGHT_FOOT],
];

/// Bends both legs flat-footed: thighs at `thigh` (x; negative = forward, relative to the body's
/// heading frame), knees at `knee`, the ankles keeping the soles level. Flexion is an x rotation,
/// which mirroring leaves alone, so both sides take the same values.
pub fn bend_legs(f: &mut Frame, thigh: f64, knee: f64) {
    for [hip, kn, ankle, _] in LEGS {
        let h = f.get(hip);
        f.set(hip, [thigh, h[1], h[2]]);
        f.set(kn, [knee, 0.0, 0.0]);
        let a = f.get(ankle);
        f.set(ankle, [-(thigh + knee), a[1], a[2]]);
    }
}

/// The side sign of central-joint turns toward `side` (+1 left, -1 right).
pub fn sign(side: Side) -> f64 {
    match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    }
}

/// Draws one of two sides.
pub fn any_side(rng: &mut impl RngExt) -> Side {
    if rng.random_bool(0.5) {
        Side::Left
    } else {
        Side::Right
    }
}
