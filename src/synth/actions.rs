//! Standing activities: idling, squatting, reaching, and hand gestures (wave, point, grasp, talk).
//!
//! Each eases from the subject's standing pose into its own pose and back (minimum-jerk
//! envelopes), so consecutive activities meet near the standing pose and the generator's blend
//! windows only smooth what is left.

use super::activity::{any_side, bend_legs, sign, Activity, ActivityKind, Ctx, Style, LEGS};
use super::locomotion::swing_arm;
use super::pose::{ease, envelope, wobbles, Frame, HandShape, Side, Wobble};
use crate::model::joint as J;
use rand::RngExt;
use std::f64::consts::{FRAC_PI_2, PI};

const SPINE: [usize; 3] = [J::SPINE1, J::SPINE2, J::SPINE3];

/// Standing: slow weight shifts, sway, breathing, glances, small arm and finger motion.
pub struct Idle {
    base: Frame,
    d: f64,
    curl: f64,
    w: [Wobble; 9],
}

impl Idle {
    /// An idle spell of 2-4 s.
    pub fn new(rng: &mut impl RngExt, style: &Style) -> Self {
        // Weight shift, pelvis yaw, glance yaw and pitch, side bend, arm swings, finger curls.
        let mut wob = |amp: f64, lo: f64, hi: f64| Wobble::new(rng, amp, lo, hi);
        let w = [
            wob(0.05, 0.08, 0.2),
            wob(0.04, 0.05, 0.15),
            wob(0.4, 0.05, 0.2),
            wob(0.12, 0.05, 0.2),
            wob(0.02, 0.1, 0.3),
            wob(0.06, 0.1, 0.3),
            wob(0.06, 0.1, 0.3),
            wob(0.12, 0.1, 0.4),
            wob(0.12, 0.1, 0.4),
        ];
        Idle {
            base: style.base.clone(),
            d: rng.random_range(2.0..4.0),
            curl: style.curl,
            w,
        }
    }
}

impl Activity for Idle {
    fn kind(&self) -> ActivityKind {
        ActivityKind::Idle
    }

    fn duration(&self) -> f64 {
        self.d
    }

    fn sample(&mut self, t: f64, _ctx: &Ctx) -> Frame {
        let w: [f64; 9] = std::array::from_fn(|i| self.w[i].at(t));
        let mut f = self.base.clone();
        // Weight shift: both legs lean the same way (rest-frame z), soles stay flat.
        for [hip, _, ankle, _] in LEGS {
            f.add(hip, [0.0, 0.0, w[0]]);
            f.add(ankle, [0.0, 0.0, -w[0]]);
        }
        f.tilt = [0.0, w[1], -0.4 * w[0]];
        f.add(
            J::SPINE2,
            [0.012 * (2.0 * PI * 0.25 * t).sin(), 0.0, 0.4 * w[0] + w[4]],
        );
        f.add(J::NECK, [w[3], 0.6 * w[2], 0.0]);
        f.add(J::HEAD, [0.0, 0.4 * w[2], 0.0]);
        for (k, side) in Side::BOTH.into_iter().enumerate() {
            swing_arm(&mut f, side, w[5 + k]);
            f.set_hand(side, &HandShape::relaxed(self.curl + w[7 + k]));
        }
        f
    }
}

/// Squatting down (thighs down to horizontal), holding, and standing up, feet flat.
pub struct Squat {
    base: Frame,
    active: Frame,
    d: f64,
    down: f64,
    up: f64,
}

impl Squat {
    /// A squat of random depth with the arms forward for balance or the hands together.
    pub fn new(rng: &mut impl RngExt, style: &Style) -> Self {
        let depth = rng.random_range(0.55..1.0);
        let (down, hold, up) = (
            rng.random_range(1.0..1.6),
            rng.random_range(0.4..1.4),
            rng.random_range(1.0..1.5),
        );
        let mut a = style.base.clone();
        a.tilt = [0.35 * depth, 0.0, 0.0];
        bend_legs(&mut a, -1.45 * depth, 2.0 * depth);
        for side in Side::BOTH {
            a.add_side(side, J::LEFT_HIP, [0.0, 0.0, 0.08 * depth]);
            a.add_side(side, J::LEFT_ANKLE, [0.0, 0.0, -0.08 * depth]);
        }
        for j in SPINE {
            a.add(j, [0.1 * depth, 0.0, 0.0]);
        }
        a.add(J::NECK, [-0.2 * depth, 0.0, 0.0]);
        a.add(J::HEAD, [-0.15 * depth, 0.0, 0.0]);
        let forward = rng.random_bool(0.5);
        for side in Side::BOTH {
            if forward {
                Style::set_arm(&mut a, side, -0.2, 1.35, 0.0, 0.0, 0.3, [0.0, 0.0, 0.0]);
                a.set_hand(side, &style.relaxed());
            } else {
                Style::set_arm(&mut a, side, -0.85, 1.3, -0.6, 0.0, 1.55, [0.0, 0.0, -0.2]);
                a.set_hand(side, &HandShape::relaxed(0.6));
            }
        }
        Squat {
            base: style.base.clone(),
            active: a,
            d: down + hold + up,
            down,
            up,
        }
    }
}

impl Activity for Squat {
    fn kind(&self) -> ActivityKind {
        ActivityKind::Squat
    }

    fn duration(&self) -> f64 {
        self.d
    }

    fn sample(&mut self, t: f64, _ctx: &Ctx) -> Frame {
        self.base
            .lerp(&self.active, envelope(t, self.d, self.down, self.up))
    }
}

/// Reaching one hand to a target (low targets bend the knees and trunk), grasping, bringing it
/// back.
pub struct Reach {
    base: Frame,
    active: Frame,
    side: Side,
    relaxed: HandShape,
    grip: HandShape,
    t_out: f64,
    t_back: f64,
    d: f64,
}

impl Reach {
    /// A reach to a random target.
    pub fn new(rng: &mut impl RngExt, style: &Style) -> Self {
        let side = any_side(rng);
        let sg = sign(side);
        let elev = rng.random_range(-0.7..0.8);
        let fwd = rng.random_range(0.5..2.0);
        let (t_out, hold, t_back) = (
            rng.random_range(0.7..1.1),
            rng.random_range(0.3..0.8),
            rng.random_range(0.8..1.2),
        );
        let mut a = style.base.clone();
        let elbow = rng.random_range(0.05..0.45);
        let twist = rng.random_range(-1.2..-0.3);
        Style::set_arm(
            &mut a,
            side,
            elev,
            fwd,
            twist,
            0.0,
            elbow,
            [0.0, -0.1, 0.15],
        );
        a.set_side(
            side,
            J::LEFT_COLLAR,
            [0.0, -0.2, 0.1 + 0.25 * elev.max(0.0)],
        );
        // Azimuth of the target from straight ahead, + toward the reaching side.
        let az = FRAC_PI_2 - fwd;
        let low = (-elev - 0.2).max(0.0);
        for j in SPINE {
            a.add(j, [0.03 + 0.12 * low, sg * 0.1 * az, 0.0]);
        }
        a.tilt = [0.25 * low, sg * 0.1 * az, 0.0];
        if low > 0.0 {
            bend_legs(&mut a, -0.45 * low, 0.9 * low);
        }
        a.add(J::NECK, [-0.3 * elev, sg * 0.35 * az, 0.0]);
        a.add(J::HEAD, [-0.15 * elev, sg * 0.15 * az, 0.0]);
        let grip = if rng.random_bool(0.5) {
            HandShape {
                curl: [0.6, 0.65, 0.7, 0.68, 0.5],
                spread: 0.0,
            }
        } else {
            HandShape {
                curl: [0.5, 0.7, 0.85, 0.8, 0.55],
                spread: 0.0,
            }
        };
        Reach {
            base: style.base.clone(),
            active: a,
            side,
            relaxed: style.relaxed(),
            grip,
            t_out,
            t_back,
            d: t_out + hold + t_back,
        }
    }
}

impl Activity for Reach {
    fn kind(&self) -> ActivityKind {
        ActivityKind::Reach
    }

    fn duration(&self) -> f64 {
        self.d
    }

    fn sample(&mut self, t: f64, _ctx: &Ctx) -> Frame {
        let mut f = self
            .base
            .lerp(&self.active, envelope(t, self.d, self.t_out, self.t_back));
        // Open on the way, close on arrival, keep holding on the way back, then relax.
        let open = ease(t / (0.8 * self.t_out));
        let close = ease((t - self.t_out + 0.1) / 0.35);
        let release = ease((t - (self.d - 0.6 * self.t_back)) / (0.5 * self.t_back));
        let hand = self
            .relaxed
            .lerp(&HandShape::open(), open)
            .lerp(&self.grip, close)
            .lerp(&self.relaxed, release);
        f.set_hand(self.side, &hand);
        f
    }
}

/// How a gesture moves.
enum Move {
    /// Forearm up, palm forward, the upper arm rocking about itself.
    Wave {
        elev: f64,
        fwd: f64,
        elbow: f64,
        freq: f64,
    },
    /// Arm out, index extended, moving from one target to another halfway.
    Point {
        from: (f64, f64),
        to: (f64, f64),
        elbow: f64,
    },
    /// Forearms forward, fingers closing and opening; one hand or both.
    Grasp {
        elev: f64,
        fwd: f64,
        elbow: f64,
        freq: f64,
        both: bool,
    },
    /// Forearms forward, arms, wrists and fingers moving freely, the head nodding.
    Talk {
        elev: f64,
        fwd: f64,
        elbow: f64,
        w: Box<[Wobble; 16]>,
    },
}

/// A hand gesture while standing.
pub struct Gesture {
    base: Frame,
    relaxed: HandShape,
    side: Side,
    mv: Move,
    d: f64,
    t_in: f64,
}

impl Gesture {
    /// A gesture of `kind` (Wave, Point, Grasp or Talk; anything else talks).
    pub fn new(rng: &mut impl RngExt, style: &Style, kind: ActivityKind) -> Self {
        let mv = match kind {
            ActivityKind::Wave => Move::Wave {
                elev: rng.random_range(0.0..0.3),
                fwd: rng.random_range(0.2..0.6),
                elbow: rng.random_range(1.6..2.0),
                freq: rng.random_range(1.6..2.4),
            },
            ActivityKind::Point => {
                let mut target = || (rng.random_range(-0.15..0.35), rng.random_range(0.7..1.6));
                Move::Point {
                    from: target(),
                    to: target(),
                    elbow: rng.random_range(0.05..0.2),
                }
            }
            ActivityKind::Grasp => Move::Grasp {
                elev: rng.random_range(-1.1..-0.8),
                fwd: rng.random_range(1.2..1.5),
                elbow: rng.random_range(1.3..1.7),
                freq: rng.random_range(0.5..1.0),
                both: rng.random_bool(0.6),
            },
            _ => Move::Talk {
                elev: rng.random_range(-1.0..-0.75),
                fwd: rng.random_range(1.1..1.4),
                elbow: rng.random_range(1.2..1.6),
                w: Box::new(wobbles(rng, 1.0, 0.2, 0.8)),
            },
        };
        Gesture {
            base: style.base.clone(),
            relaxed: style.relaxed(),
            side: any_side(rng),
            mv,
            d: rng.random_range(3.0..5.0),
            t_in: rng.random_range(0.7..0.9),
        }
    }

    /// The gesture's own pose at time `t`.
    fn active(&self, t: f64) -> Frame {
        let mut f = self.base.clone();
        let (side, sg) = (self.side, sign(self.side));
        match &self.mv {
            Move::Wave {
                elev,
                fwd,
                elbow,
                freq,
            } => {
                let osc = (2.0 * PI * freq * t).sin();
                let wrist = [0.0, 0.0, 0.2 + 0.25 * osc];
                Style::set_arm(
                    &mut f,
                    side,
                    *elev,
                    *fwd,
                    -1.3 + 0.3 * osc,
                    0.0,
                    *elbow,
                    wrist,
                );
                f.set_side(side, J::LEFT_COLLAR, [0.0, 0.0, 0.15]);
                f.set_hand(side, &HandShape::open());
                f.add(J::NECK, [0.0, sg * 0.1, 0.0]);
            }
            Move::Point { from, to, elbow } => {
                let u = ease((t - 0.45 * self.d) / 0.6);
                let elev = from.0 + (to.0 - from.0) * u;
                let fwd = from.1 + (to.1 - from.1) * u;
                Style::set_arm(&mut f, side, elev, fwd, -0.3, 0.0, *elbow, [0.0, 0.0, 0.1]);
                f.set_side(side, J::LEFT_COLLAR, [0.0, -0.15, 0.1]);
                f.set_hand(side, &HandShape::point());
                let az = FRAC_PI_2 - fwd;
                f.add(J::NECK, [-0.4 * elev, sg * 0.45 * az, 0.0]);
                f.add(J::HEAD, [-0.2 * elev, sg * 0.2 * az, 0.0]);
            }
            Move::Grasp {
                elev,
                fwd,
                elbow,
                freq,
                both,
            } => {
                for (k, s) in [side, side.other()].into_iter().enumerate() {
                    if k == 1 && !both {
                        break;
                    }
                    Style::set_arm(&mut f, s, *elev, *fwd, -0.7, 0.0, *elbow, [0.0, 0.0, 0.1]);
                    let c = 0.5 - 0.47 * (2.0 * PI * freq * t + k as f64 * 0.6).cos();
                    f.set_hand(s, &HandShape::open().lerp(&HandShape::fist(), c));
                }
                f.add(J::NECK, [0.25, 0.0, 0.0]);
            }
            Move::Talk {
                elev,
                fwd,
                elbow,
                w,
            } => {
                for (k, s) in Side::BOTH.into_iter().enumerate() {
                    let v = |i: usize| w[7 * k + i].at(t);
                    let wrist = [0.4 * v(4), 0.0, 0.3 * v(5)];
                    let (e, fw) = (elev + 0.15 * v(0), fwd + 0.2 * v(1));
                    Style::set_arm(
                        &mut f,
                        s,
                        e,
                        fw,
                        -0.6 + 0.35 * v(2),
                        0.0,
                        elbow + 0.3 * v(3),
                        wrist,
                    );
                    let mut hand = HandShape::relaxed(0.3 + 0.2 * v(6));
                    hand.spread = 0.1;
                    f.set_hand(s, &hand);
                }
                f.add(J::NECK, [0.08 * w[14].at(t), 0.25 * w[15].at(t), 0.0]);
            }
        }
        f
    }
}

impl Activity for Gesture {
    fn kind(&self) -> ActivityKind {
        match self.mv {
            Move::Wave { .. } => ActivityKind::Wave,
            Move::Point { .. } => ActivityKind::Point,
            Move::Grasp { .. } => ActivityKind::Grasp,
            Move::Talk { .. } => ActivityKind::Talk,
        }
    }

    fn duration(&self) -> f64 {
        self.d
    }

    fn sample(&mut self, t: f64, _ctx: &Ctx) -> Frame {
        let e = envelope(t, self.d, self.t_in, self.t_in);
        let mut f = self.base.lerp(&self.active(t), e);
        // Hands the gesture leaves alone stay relaxed.
        if matches!(self.mv, Move::Wave { .. } | Move::Point { .. }) {
            f.set_hand(self.side.other(), &self.relaxed);
        }
        f
    }
}
