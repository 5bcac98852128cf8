//! Walking and turning in place.
//!
//! Both only move the joints and set the turning rate: the forward travel comes from the legs,
//! because the motion generator keeps the supporting foot planted (see `motion.rs`).

use super::activity::{sign, Activity, ActivityKind, Ctx, Style, LEGS};
use super::pose::{bump, ease, envelope, rx, Frame, Side};
use crate::geometry::rotation::exp_so3_slice;
use crate::model::joint as J;
use rand::RngExt;
use std::f64::consts::PI;

/// Adds one gait cycle's joint motion at `phase` (0 = left heel strike) with amplitude `a`
/// (0 = standing, 1 = full stride): hip, knee, ankle and toe cycles, pelvis rotation, drop and
/// bob-inducing lean, counter-rotating trunk and counter-swinging arms.
fn gait(f: &mut Frame, s: &Style, phase: f64, a: f64) {
    for (k, side) in Side::BOTH.into_iter().enumerate() {
        let p = phase + k as f64 * PI;
        let [hip, knee, ankle, toes] = LEGS[k];
        // Thigh (relative to the heading frame): ~20 deg forward at heel strike, as far back at
        // the other foot's heel strike.
        f.add(hip, [a * -s.hip_amp * hip_profile(p), 0.0, 0.0]);
        // Knee: loading response bump, pre-swing flexion, then ~65 deg in swing.
        let kx = 0.35 * bump(p, 0.6, 0.1) + 1.1 * bump(p, 0.72, 0.22);
        f.add(knee, [a * kx, 0.0, 0.0]);
        // Ankle: foot flat after heel strike, dorsiflexion in stance, push-off, clearance.
        let ax = -0.2 * bump(p, 0.4, 0.15) + 0.3 * bump(p, 0.62, 0.08)
            - 0.25 * bump(p, 0.76, 0.15)
            - 0.35 * bump(p, 0.98, 0.1);
        f.add(ankle, [a * ax, 0.0, 0.0]);
        f.add(toes, [a * -0.35 * bump(p, 0.56, 0.1), 0.0, 0.0]);
        f.support[k] = 1.0 - a * (1.0 - load(p));
        // Arms swing against the legs: this side's arm is back at this side's heel strike.
        swing_arm(f, side, -a * s.arm_swing * p.cos());
        f.add_side(side, J::LEFT_ELBOW, [0.0, -a * 0.12 * (1.0 - p.cos()), 0.0]);
    }
    f.tilt = [
        a * (0.04 + 0.015 * (2.0 * phase).cos()),
        -a * 0.07 * phase.cos(),
        a * 0.04 * phase.sin(),
    ];
    for j in [J::SPINE1, J::SPINE2, J::SPINE3] {
        f.add(
            j,
            [a * 0.01, a * 0.045 * phase.cos(), -a * 0.012 * phase.sin()],
        );
    }
    f.add(J::NECK, [0.0, -a * 0.03 * phase.cos(), 0.0]);
}

/// Share of the gait cycle over which the hip extends at a steady rate (heel strike to the other
/// foot's heel strike).
const LOADED: f64 = 0.5;
/// Phase of the hip's peak flexion in the swing, and that peak (of the unit profile).
const SWING_PEAK: (f64, f64) = (0.82, 1.12);

/// How much a leg carries the body over the gait cycle (`phase` 0 = heel strike): fully from
/// heel strike to the other foot's, then handing over smoothly while both feet are down.
fn load(phase: f64) -> f64 {
    let u = (phase / (2.0 * PI)).rem_euclid(1.0);
    match u {
        _ if u < 0.49 => 1.0,
        _ if u < 0.56 => 1.0 - ease((u - 0.49) / 0.07),
        _ if u < 0.95 => 0.0,
        _ => ease((u - 0.95) / 0.05),
    }
}

/// Cubic Hermite from (p0, slope m0) to (p1, slope m1) over an interval of length `d`, at
/// fraction `t`.
fn hermite(p0: f64, m0: f64, p1: f64, m1: f64, d: f64, t: f64) -> f64 {
    let (t2, t3) = (t * t, t * t * t);
    (2.0 * t3 - 3.0 * t2 + 1.0) * p0
        + (t3 - 2.0 * t2 + t) * d * m0
        + (-2.0 * t3 + 3.0 * t2) * p1
        + (t3 - t2) * d * m1
}

/// Hip swing profile over the gait cycle (`phase` in radians, 0 = heel strike; +1 = forward,
/// -1 = back): falls linearly from 1 to -1 while the foot carries the body (so the planted foot
/// moves back at a steady rate and the body at a steady speed), then swings forward to a peak
/// just before heel strike and retracts slightly, smoothly (C1) throughout.
fn hip_profile(phase: f64) -> f64 {
    let u = (phase / (2.0 * PI)).rem_euclid(1.0);
    let m = -2.0 / LOADED;
    let (up, peak) = SWING_PEAK;
    if u < LOADED {
        1.0 + m * u
    } else if u < up {
        hermite(
            -1.0,
            m,
            peak,
            0.0,
            up - LOADED,
            (u - LOADED) / (up - LOADED),
        )
    } else {
        hermite(peak, 0.0, 1.0, m, 1.0 - up, (u - up) / (1.0 - up))
    }
}

/// Swings an arm forward by `swing` about the body's x axis (applied on top of its pose).
pub fn swing_arm(f: &mut Frame, side: Side, swing: f64) {
    let j = match side {
        Side::Left => J::LEFT_SHOULDER,
        Side::Right => J::RIGHT_SHOULDER,
    };
    // A rotation about x is its own mirror image, so both sides compose the same way.
    let r = rx(-swing) * exp_so3_slice(&f.get(j));
    f.set(j, super::pose::aa(&r));
}

/// Walking to a goal, steering toward it, starting and stopping smoothly.
pub struct Walk {
    base: Frame,
    style: Style,
    goal: [f64; 2],
    ramp: f64,
    end: f64,
    stopping: bool,
    phase0: f64,
}

impl Walk {
    /// Distance to the goal at which the walker starts to stop.
    pub const STOP_DIST: f64 = 0.5;
    /// Longest walk, seconds.
    pub const MAX_SECONDS: f64 = 9.0;
    /// Highest turning rate while walking, rad/s.
    pub const MAX_YAW_RATE: f64 = 1.2;

    /// A walk to `goal` that speeds up and slows down over `ramp` seconds.
    pub fn new(rng: &mut impl RngExt, style: &Style, goal: [f64; 2], ramp: f64) -> Self {
        Walk {
            base: style.base.clone(),
            style: style.clone(),
            goal,
            ramp,
            end: Self::MAX_SECONDS,
            stopping: false,
            phase0: if rng.random_bool(0.5) { 0.0 } else { PI },
        }
    }
}

impl Activity for Walk {
    fn kind(&self) -> ActivityKind {
        ActivityKind::Walk
    }

    fn duration(&self) -> f64 {
        self.end
    }

    fn sample(&mut self, t: f64, ctx: &Ctx) -> Frame {
        let d = [self.goal[0] - ctx.pos[0], self.goal[1] - ctx.pos[1]];
        let dist = d[0].hypot(d[1]);
        let err = super::pose::wrap(d[1].atan2(d[0]) - ctx.heading);
        let lost = t > 2.0 && err.abs() > 2.0;
        if !self.stopping && (dist < Self::STOP_DIST || t >= self.end - self.ramp || lost) {
            self.stopping = true;
            self.end = t + self.ramp;
        }
        // Shorter steps while the goal is off to the side.
        let a = ease(t / self.ramp) * ease((self.end - t) / self.ramp) * err.cos().clamp(0.4, 1.0);
        let mut f = self.base.clone();
        gait(
            &mut f,
            &self.style,
            self.phase0 + 2.0 * PI * self.style.cadence * t,
            a,
        );
        f.yaw_rate = a * (2.0 * err).clamp(-Self::MAX_YAW_RATE, Self::MAX_YAW_RATE);
        f
    }
}

/// Turning in place by a given angle with small alternating steps.
pub struct Turn {
    base: Frame,
    angle: f64,
    d: f64,
    phase0: f64,
}

impl Turn {
    /// A turn by `angle` radians (+ = left).
    pub fn new(rng: &mut impl RngExt, style: &Style, angle: f64) -> Self {
        Turn {
            base: style.base.clone(),
            angle,
            d: 1.0 + angle.abs() / rng.random_range(1.2..1.6),
            phase0: rng.random_range(0.0..2.0 * PI),
        }
    }
}

impl Activity for Turn {
    fn kind(&self) -> ActivityKind {
        ActivityKind::Turn
    }

    fn duration(&self) -> f64 {
        self.d
    }

    fn sample(&mut self, t: f64, _ctx: &Ctx) -> Frame {
        let a = envelope(t, self.d, 0.4, 0.4);
        let dir = if self.angle >= 0.0 {
            Side::Left
        } else {
            Side::Right
        };
        let s = sign(dir) * a;
        let mut f = self.base.clone();
        let phase = self.phase0 + 2.0 * PI * t;
        for (k, side) in Side::BOTH.into_iter().enumerate() {
            let p = phase + k as f64 * PI;
            let lift = a * p.sin().max(0.0).powi(2);
            f.support[k] = (1.0 - lift).powi(4);
            let [hip, knee, ankle, _] = LEGS[k];
            f.add(hip, [-0.35 * lift, 0.0, 0.0]);
            f.add(knee, [0.75 * lift, 0.0, 0.0]);
            f.add(ankle, [-0.1 * lift, 0.0, 0.0]);
            swing_arm(&mut f, side, 0.08 * a * p.sin());
        }
        // The pelvis, trunk and head lead into the turn.
        f.tilt = [0.0, 0.12 * s, 0.0];
        for j in [J::SPINE1, J::SPINE2, J::SPINE3] {
            f.add(j, [0.0, 0.04 * s, 0.0]);
        }
        f.add(J::NECK, [0.0, 0.25 * s, 0.0]);
        f.add(J::HEAD, [0.0, 0.1 * s, 0.0]);
        let u = t / self.d;
        f.yaw_rate = self.angle / self.d * (1.0 - (2.0 * PI * u).cos());
        f
    }
}
