//! Seeded, human-looking SMPL-H motion in the Ego-Exo4D world frame (metres, Z up).
//!
//! A planner strings activities together (idle, walk, turn, squat, reach, gestures; see
//! [`ActivityKind`]); consecutive activities overlap in blend windows of 0.5-1 s where their
//! frames mix with a minimum-jerk weight. Every frame is then assembled into SMPL-H parameters:
//! the root orientation maps the rest frame (Y up, facing +Z) into the world (Z up), turned to the
//! heading and tilted by the pelvis; the pose is projected into the joint limits. Translation
//! comes from forward kinematics of the six heel and toe keypoints (model joints 57..62):
//! horizontally the supporting foot stays planted (its lowest points keep their place from one
//! frame to the next, weighted by how much each foot carries the body, which walking hands from
//! foot to foot during double support), so walking travels as far as the legs carry it;
//! vertically the lowest keypoint is put at z = 0, which also yields the pelvis bob. Walks pick
//! goals inside the working area and the planner walks the subject back when it strays.

use super::actions::{Gesture, Idle, Reach, Squat};
use super::activity::{Activity, Ctx, Style};
use super::locomotion::{Turn, Walk};
use super::pose::{aa, ease, wrap, Frame, Side, Wobble};
use crate::error::{Error, Result};
use crate::geometry::rotation::{exp_so3_slice, log_so3};
use crate::model::lbs::skin;
use crate::model::limits::{clamp, POSE_LEN};
use crate::model::motion::FULL_POSE;
use crate::model::{joint as J, Motion, SmplhModel, NUM_BETAS};
use nalgebra::{Matrix3, Vector3};
use ndarray::Array2;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::collections::VecDeque;
use std::f64::consts::PI;

pub use super::activity::ActivityKind;

/// Relative frequencies of the activities the planner picks (gestures split evenly into wave,
/// point, grasp and talk).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActivityWeights {
    /// Standing idle (default 1).
    pub idle: f64,
    /// Walking to a goal (default 3).
    pub walk: f64,
    /// Turning in place (default 1).
    pub turn: f64,
    /// Squatting (default 1).
    pub squat: f64,
    /// Reaching and grasping (default 2).
    pub reach: f64,
    /// Hand gestures (default 2).
    pub gesture: f64,
}

impl Default for ActivityWeights {
    fn default() -> Self {
        ActivityWeights {
            idle: 1.0,
            walk: 3.0,
            turn: 1.0,
            squat: 1.0,
            reach: 2.0,
            gesture: 2.0,
        }
    }
}

impl ActivityWeights {
    fn as_array(&self) -> [f64; 6] {
        [
            self.idle,
            self.walk,
            self.turn,
            self.squat,
            self.reach,
            self.gesture,
        ]
    }
}

/// Options of [`generate`].
#[derive(Clone, Debug, PartialEq)]
pub struct MotionOptions {
    /// Centre of the working area on the floor, world (x, y) metres (default origin).
    pub center: [f64; 2],
    /// Radius of the working area, metres (default 1.5); walks aim inside 0.75 of it.
    pub area_radius: f64,
    /// Range of the blend-window lengths between activities, seconds (default 0.5..1.0).
    pub blend_seconds: (f64, f64),
    /// Standard deviation of the shape coefficients; beta l is drawn with std / (1 + l/5) and
    /// clamped to |beta| <= 0.95 (default 0.5).
    pub beta_std: f64,
    /// Activity frequencies.
    pub weights: ActivityWeights,
    /// Initial heading, radians about world Z from +X; `None` draws one (default).
    pub start_heading: Option<f64>,
    /// Amplitude, radians, of slow smooth offsets (0.05-0.3 Hz) added to every body and hand
    /// pose component after the joint limits, so the motion leaves the limit boxes by up to
    /// about this much, as real motion capture does (default 0: within the limits; at most 1).
    pub beyond_limits: f64,
}

impl Default for MotionOptions {
    fn default() -> Self {
        MotionOptions {
            center: [0.0, 0.0],
            area_radius: 1.5,
            blend_seconds: (0.5, 1.0),
            beta_std: 0.5,
            weights: ActivityWeights::default(),
            start_heading: None,
            beyond_limits: 0.0,
        }
    }
}

impl MotionOptions {
    /// Checks that every option is usable.
    pub fn validate(&self) -> Result<()> {
        let w = self.weights.as_array();
        let (lo, hi) = self.blend_seconds;
        let ok = self.center.iter().all(|c| c.is_finite())
            && self.area_radius.is_finite()
            && self.area_radius > 0.0
            && lo.is_finite()
            && hi.is_finite()
            && lo > 0.0
            && lo <= hi
            && hi <= 2.0
            && self.beta_std.is_finite()
            && self.beta_std >= 0.0
            && w.iter().all(|x| x.is_finite() && *x >= 0.0)
            && w.iter().sum::<f64>() > 0.0
            && self.start_heading.is_none_or(f64::is_finite)
            && (0.0..=1.0).contains(&self.beyond_limits);
        if ok {
            Ok(())
        } else {
            Err(Error::usage(format!(
                "motion options: need a finite centre, area_radius > 0, 0 < blend_seconds.0 <= \
                 blend_seconds.1 <= 2, beta_std >= 0, non-negative weights with a positive sum \
                 a finite start heading and 0 <= beyond_limits <= 1; got {self:?}"
            )))
        }
    }
}

/// When an activity ran: frames `start..end` (consecutive spans overlap in the blend windows).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActivitySpan {
    /// What it was.
    pub kind: ActivityKind,
    /// First frame.
    pub start: usize,
    /// One past the last frame.
    pub end: usize,
}

impl Generated {
    /// Every `step`-th frame (the activity spans in the new frame numbers).
    pub fn every(self, step: usize) -> Generated {
        if step <= 1 {
            return self;
        }
        Generated {
            motion: self.motion.every(step),
            activities: self
                .activities
                .into_iter()
                .map(|a| ActivitySpan {
                    start: a.start.div_ceil(step),
                    end: a.end.div_ceil(step),
                    ..a
                })
                .collect(),
        }
    }
}

/// A generated motion with its activity log.
#[derive(Clone, Debug, PartialEq)]
pub struct Generated {
    /// The motion (world frame, Z up).
    pub motion: Motion,
    /// The activities, in order.
    pub activities: Vec<ActivitySpan>,
}

/// Stream tag of the beyond-limits offsets, mixed into the motion seed.
const BEYOND_LIMITS_STREAM: u64 = 0x6265_796f_6e64;

/// The rotation from the model's rest frame (Y up, facing +Z, left +X) to the world at heading 0
/// (Z up, facing +X, left +Y).
pub fn rest_to_world() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
}

/// `frames` frames at `fps` of seeded motion on `model` (see the module docs).
pub fn generate(
    model: &SmplhModel,
    frames: usize,
    fps: f64,
    seed: u64,
    opts: &MotionOptions,
) -> Result<Motion> {
    generate_logged(model, frames, fps, seed, opts).map(|g| g.motion)
}

/// [`generate`], also returning which activity ran when.
pub fn generate_logged(
    model: &SmplhModel,
    frames: usize,
    fps: f64,
    seed: u64,
    opts: &MotionOptions,
) -> Result<Generated> {
    opts.validate()?;
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::usage(format!("fps must be positive, got {fps}")));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut motion = Motion::zeros(frames);
    motion.betas = random_betas(&mut rng, opts.beta_std);
    let style = Style::new(&mut rng);
    let micro = Micro::new(&mut rng);
    let mut planner = Planner {
        opts,
        style,
        queue: VecDeque::new(),
        last: None,
    };
    let start_r = 0.3 * opts.area_radius * rng.random::<f64>().sqrt();
    let start_a = rng.random_range(0.0..2.0 * PI);
    let mut ctx = Ctx {
        pos: [
            opts.center[0] + start_r * start_a.cos(),
            opts.center[1] + start_r * start_a.sin(),
        ],
        heading: opts
            .start_heading
            .unwrap_or_else(|| rng.random_range(-PI..PI)),
    };

    let dt = 1.0 / fps;
    let mut log = Vec::new();
    let mut cur = planner.next(&mut rng, &ctx, 0.0, 0);
    let mut next: Option<Running> = None;
    let mut one = Motion::zeros(1);
    one.betas = motion.betas.clone();
    let mut prev: Option<Placed> = None;
    // Drawn from a stream of its own, so the option leaves every other draw alone.
    let beyond: Vec<Wobble> = if opts.beyond_limits > 0.0 {
        let mut r = ChaCha8Rng::seed_from_u64(seed ^ BEYOND_LIMITS_STREAM);
        (0..POSE_LEN)
            .map(|_| Wobble::new(&mut r, opts.beyond_limits, 0.05, 0.3))
            .collect()
    } else {
        vec![]
    };
    let mut offset = [0.0; POSE_LEN];
    for i in 0..frames {
        let t = i as f64 * dt;
        for (o, w) in offset.iter_mut().zip(&beyond) {
            *o = w.at(t);
        }
        if let Some(n) = next.take() {
            if t >= cur.end() {
                log.push(cur.span(i));
                cur = n;
            } else {
                next = Some(n);
            }
        }
        if next.is_none() && cur.end() - t <= cur.blend_out {
            let start = (cur.end() - cur.blend_out).max(t);
            next = Some(planner.next(&mut rng, &ctx, start, i));
        }
        let mut f = cur.act.sample(t - cur.start, &ctx);
        if let Some(n) = next.as_mut() {
            if t >= n.start {
                let w = ease((t - n.start) / (cur.end() - n.start).max(1e-9));
                f = f.lerp(&n.act.sample(t - n.start, &ctx), w);
            }
        }
        micro.apply(&mut f, t);

        ctx.heading += f.yaw_rate * dt;
        let (full, placed) = place(model, &mut one, &f, &offset, ctx.heading, prev, ctx.pos);
        ctx.pos = placed.pelvis;
        motion.set_full_pose(i, &full);
        motion
            .trans
            .row_mut(i)
            .assign(&ndarray::ArrayView1::from(&placed.trans));
        prev = Some(placed);
    }
    log.push(cur.span(frames));
    if let Some(n) = next {
        log.push(n.span(frames));
    }
    Ok(Generated {
        motion,
        activities: log,
    })
}

/// A placed frame: body-relative foot keypoints, translation, root axis-angle and the pelvis
/// position on the floor.
#[derive(Clone, Copy)]
struct Placed {
    feet: [[f64; 3]; 6],
    trans: [f64; 3],
    root: Vector3<f64>,
    pelvis: [f64; 2],
}

/// Assembles frame `f` (plus `offset`, see [`assemble`]) at `heading` into a full pose and places
/// it in the world: after `prev`, keeping the supporting foot planted; first, with the pelvis at
/// `start`. `one` is a one-frame motion with the subject's shape, reused for the forward
/// kinematics.
fn place(
    model: &SmplhModel,
    one: &mut Motion,
    f: &Frame,
    offset: &[f64; POSE_LEN],
    heading: f64,
    prev: Option<Placed>,
    start: [f64; 2],
) -> ([f64; FULL_POSE], Placed) {
    let (root, pose) = assemble(f, offset, heading);
    let root_aa = continuous_aa(prev.map(|p| p.root), &root);
    let mut full = [0.0; FULL_POSE];
    full[..3].copy_from_slice(root_aa.as_slice());
    full[3..].copy_from_slice(&pose);
    one.set_full_pose(0, &full);
    let joints = skin(model, one, false).joints;
    let feet: [[f64; 3]; 6] =
        std::array::from_fn(|k| std::array::from_fn(|c| joints[[0, 57 + k, c]]));
    let pelvis = [joints[[0, J::PELVIS, 0]], joints[[0, J::PELVIS, 1]]];
    let xy = match prev {
        None => [start[0] - pelvis[0], start[1] - pelvis[1]],
        Some(p) => {
            let d = support_shift(&p.feet, &feet, f.support);
            [p.trans[0] + d[0], p.trans[1] + d[1]]
        }
    };
    let z = -feet.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    let placed = Placed {
        feet,
        trans: [xy[0], xy[1], z],
        root: root_aa,
        pelvis: [pelvis[0] + xy[0], pelvis[1] + xy[1]],
    };
    (full, placed)
}

/// Height scale of the soft contact weights within a foot, metres.
const CONTACT_SOFTNESS: f64 = 0.003;

/// The horizontal shift that keeps the supporting foot points in place from `before` to `now`
/// (body-relative positions of the six heel and toe keypoints, left foot first): their
/// displacements averaged with weights `support[foot] * exp(-(z - z_foot) / CONTACT_SOFTNESS)`
/// (z_foot: that foot's lowest point), so the support rolls smoothly from heel to toe and moves
/// from foot to foot as the activity hands the body's weight over.
fn support_shift(before: &[[f64; 3]; 6], now: &[[f64; 3]; 6], support: [f64; 2]) -> [f64; 2] {
    let (mut d, mut sum) = ([0.0; 2], 0.0);
    for (foot, carry) in support.iter().enumerate() {
        let pts = 3 * foot..3 * foot + 3;
        let low = now[pts.clone()]
            .iter()
            .map(|p| p[2])
            .fold(f64::INFINITY, f64::min);
        for i in pts {
            let w = carry.max(1e-6) * (-(now[i][2] - low) / CONTACT_SOFTNESS).exp();
            d[0] += w * (before[i][0] - now[i][0]);
            d[1] += w * (before[i][1] - now[i][1]);
            sum += w;
        }
    }
    [d[0] / sum, d[1] / sum]
}

/// Shape coefficients: beta l ~ N(0, (std / (1 + l/5))^2), clamped to |beta| <= 0.95.
fn random_betas(rng: &mut ChaCha8Rng, std: f64) -> Array2<f64> {
    Array2::from_shape_fn((1, NUM_BETAS), |(_, l)| {
        let z: f64 = rng.sample(StandardNormal);
        (z * std / (1.0 + l as f64 / 5.0)).clamp(-0.95, 0.95)
    })
}

/// Pelvis-local pose and world root rotation of a frame: hips move from the heading frame into
/// the tilted pelvis, the pose is clamped to the joint limits, then `offset` is added.
fn assemble(f: &Frame, offset: &[f64; POSE_LEN], heading: f64) -> (Matrix3<f64>, [f64; POSE_LEN]) {
    let tilt = exp_so3_slice(&f.tilt);
    let mut local = f.clone();
    for hip in [J::LEFT_HIP, J::RIGHT_HIP] {
        local.set(hip, aa(&(tilt.transpose() * exp_so3_slice(&f.get(hip)))));
    }
    clamp(&mut local.pose);
    for (p, o) in local.pose.iter_mut().zip(offset) {
        *p += o;
    }
    let yaw = exp_so3_slice(&[0.0, 0.0, heading]);
    (yaw * rest_to_world() * tilt, local.pose)
}

/// The axis-angle of `r` nearest `prev` among its equivalents (angle + 2 pi k), so the root
/// orientation has no jumps when the angle passes pi.
fn continuous_aa(prev: Option<Vector3<f64>>, r: &Matrix3<f64>) -> Vector3<f64> {
    let w = log_so3(r);
    let (Some(p), th) = (prev, w.norm()) else {
        return w;
    };
    if th < 1e-9 {
        return w;
    }
    let axis = w / th;
    (-3..=3)
        .map(|k| axis * (th + 2.0 * PI * k as f64))
        .min_by(|a, b| (a - p).norm_squared().total_cmp(&(b - p).norm_squared()))
        .unwrap_or(w)
}

/// An activity in the timeline.
struct Running {
    act: Box<dyn Activity>,
    start: f64,
    blend_out: f64,
    first_frame: usize,
}

impl Running {
    fn end(&self) -> f64 {
        self.start + self.act.duration()
    }

    fn span(&self, end: usize) -> ActivitySpan {
        ActivitySpan {
            kind: self.act.kind(),
            start: self.first_frame,
            end,
        }
    }
}

/// Chooses what comes next.
struct Planner<'a> {
    opts: &'a MotionOptions,
    style: Style,
    queue: VecDeque<Box<dyn Activity>>,
    last: Option<ActivityKind>,
}

impl Planner<'_> {
    /// The next activity, starting at `start` seconds (frame `frame`), seen from `ctx`.
    fn next(&mut self, rng: &mut ChaCha8Rng, ctx: &Ctx, start: f64, frame: usize) -> Running {
        let (lo, hi) = self.opts.blend_seconds;
        let blend = if hi > lo {
            rng.random_range(lo..hi)
        } else {
            lo
        };
        let act = self
            .queue
            .pop_front()
            .unwrap_or_else(|| self.choose(rng, ctx));
        self.last = Some(act.kind());
        let blend_out = blend.min(0.45 * act.duration());
        Running {
            act,
            start,
            blend_out,
            first_frame: frame,
        }
    }

    fn choose(&mut self, rng: &mut ChaCha8Rng, ctx: &Ctx) -> Box<dyn Activity> {
        let o = self.opts;
        let off = [ctx.pos[0] - o.center[0], ctx.pos[1] - o.center[1]];
        if off[0].hypot(off[1]) > 0.6 * o.area_radius {
            let goal = self.goal(rng, ctx, 0.4);
            return self.walk_to(rng, ctx, goal);
        }
        let mut w = o.weights.as_array();
        // No standing activity twice in a row (when there is a choice).
        let idx = |k: ActivityKind| match k {
            ActivityKind::Idle => Some(0),
            ActivityKind::Turn => Some(2),
            ActivityKind::Squat => Some(3),
            ActivityKind::Reach => Some(4),
            ActivityKind::Walk => None,
            _ => Some(5),
        };
        if let Some(i) = self.last.and_then(idx) {
            if w.iter().enumerate().any(|(j, x)| j != i && *x > 0.0) {
                w[i] = 0.0;
            }
        }
        let total: f64 = w.iter().sum();
        let mut u = rng.random::<f64>() * total;
        let mut pick = 0;
        for (i, x) in w.iter().enumerate() {
            if u < *x {
                pick = i;
                break;
            }
            u -= x;
            pick = i;
        }
        let s = &self.style;
        match pick {
            0 => Box::new(Idle::new(rng, s)),
            1 => {
                let goal = self.goal(rng, ctx, 0.75);
                self.walk_to(rng, ctx, goal)
            }
            2 => {
                let a = rng.random_range(0.8..2.8);
                let a = if rng.random_bool(0.5) { a } else { -a };
                Box::new(Turn::new(rng, s, a))
            }
            3 => Box::new(Squat::new(rng, s)),
            4 => Box::new(Reach::new(rng, s)),
            _ => {
                let kinds = [
                    ActivityKind::Wave,
                    ActivityKind::Point,
                    ActivityKind::Grasp,
                    ActivityKind::Talk,
                ];
                let k = kinds[rng.random_range(0..kinds.len())];
                Box::new(Gesture::new(rng, s, k))
            }
        }
    }

    /// A walk to `goal`, preceded by a turn when the goal is not roughly ahead.
    fn walk_to(&mut self, rng: &mut ChaCha8Rng, ctx: &Ctx, goal: [f64; 2]) -> Box<dyn Activity> {
        let ramp = 0.8f64.max(self.opts.blend_seconds.1);
        let walk = Box::new(Walk::new(rng, &self.style, goal, ramp));
        let bearing = (goal[1] - ctx.pos[1]).atan2(goal[0] - ctx.pos[0]);
        let err = wrap(bearing - ctx.heading);
        if err.abs() > 0.6 {
            self.queue.push_back(walk);
            Box::new(Turn::new(rng, &self.style, err))
        } else {
            walk
        }
    }

    /// A goal inside `frac` of the working area, preferably at least 1 m away.
    fn goal(&self, rng: &mut ChaCha8Rng, ctx: &Ctx, frac: f64) -> [f64; 2] {
        let o = self.opts;
        let mut best = (o.center, -1.0);
        for _ in 0..24 {
            let r = frac * o.area_radius * rng.random::<f64>().sqrt();
            let a = rng.random_range(0.0..2.0 * PI);
            let g = [o.center[0] + r * a.cos(), o.center[1] + r * a.sin()];
            let d = (g[0] - ctx.pos[0]).hypot(g[1] - ctx.pos[1]);
            if d >= 1.0 {
                return g;
            }
            if d > best.1 {
                best = (g, d);
            }
        }
        best.0
    }
}

/// Small ever-present motion on top of every activity: head, trunk, wrists, fingers.
struct Micro {
    w: [Wobble; 10],
}

impl Micro {
    fn new(rng: &mut ChaCha8Rng) -> Self {
        let amps = [0.03, 0.04, 0.03, 0.015, 0.015, 0.06, 0.06, 0.06, 0.08, 0.08];
        Micro {
            w: std::array::from_fn(|i| Wobble::new(rng, amps[i], 0.1, 0.6)),
        }
    }

    fn apply(&self, f: &mut Frame, t: f64) {
        let w: [f64; 10] = std::array::from_fn(|i| self.w[i].at(t));
        f.add(J::NECK, [w[0], w[1], 0.0]);
        f.add(J::HEAD, [w[2], 0.0, 0.0]);
        f.add(J::SPINE3, [w[3], 0.0, w[4]]);
        for (k, side) in Side::BOTH.into_iter().enumerate() {
            f.add_side(side, J::LEFT_WRIST, [w[5 + k], 0.0, w[7]]);
            for first in [22, 25, 28, 31] {
                f.add_side(side, first, [0.0, 0.0, w[8 + k]]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::limits::max_excess;
    use crate::synth::test_model;

    fn run(seed: u64, frames: usize, opts: &MotionOptions) -> (Generated, ndarray::Array3<f64>) {
        let model = test_model();
        let g = generate_logged(model, frames, 30.0, seed, opts).expect("motion");
        let j = skin(model, &g.motion, false).joints;
        (g, j)
    }

    #[test]
    fn deterministic_per_seed() {
        let o = MotionOptions::default();
        let (a, _) = run(11, 120, &o);
        let (b, _) = run(11, 120, &o);
        let (c, _) = run(12, 120, &o);
        assert_eq!(a, b);
        assert_ne!(a.motion, c.motion);
        // A longer take starts with the same frames.
        let (d, _) = run(11, 200, &o);
        assert_eq!(d.motion.slice(0..120), a.motion);
    }

    #[test]
    fn beyond_limits_leaves_the_boxes_by_its_amplitude() {
        let within = run(5, 200, &MotionOptions::default()).0.motion;
        let o = MotionOptions {
            beyond_limits: 0.3,
            ..MotionOptions::default()
        };
        let (g, j) = run(5, 200, &o);
        let m = &g.motion;
        let mut worst: f64 = 0.0;
        for t in 0..200 {
            let mut pose: Vec<f64> = m.pose_body.row(t).to_vec();
            pose.extend(m.pose_hand.row(t).iter());
            worst = worst.max(max_excess(&pose));
            // Slow: the offsets change by far less per frame than the motion may.
            if t > 0 {
                let step = |p: &Motion| {
                    let mut d: Vec<f64> = (&p.pose_body.row(t) - &p.pose_body.row(t - 1)).to_vec();
                    d.extend((&p.pose_hand.row(t) - &p.pose_hand.row(t - 1)).iter());
                    d
                };
                let d = step(m)
                    .iter()
                    .zip(step(&within))
                    .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
                assert!(d < 0.03, "frame {t}: offset step {d}");
            }
            let low = (57..63).map(|k| j[[t, k, 2]]).fold(f64::INFINITY, f64::min);
            assert!(low.abs() < 1e-9, "frame {t}: lowest foot {low}");
        }
        assert!(
            worst > 0.05 && worst <= 0.3 + 1e-9,
            "largest excess {worst}"
        );
        // The same activities and shape: only the offsets differ.
        assert_eq!(m.betas, within.betas);
        assert_ne!(m.pose_body, within.pose_body);
        let bad = MotionOptions {
            beyond_limits: f64::NAN,
            ..MotionOptions::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn plausible_motion() {
        let o = MotionOptions::default();
        let mut kinds = std::collections::HashSet::new();
        for seed in 0..6 {
            let (g, j) = run(seed, 300, &o);
            let m = &g.motion;
            kinds.extend(g.activities.iter().map(|a| a.kind));
            assert!(m.betas.iter().all(|b| b.abs() < 1.0));
            assert!(m.betas.iter().any(|b| b.abs() > 0.05));
            for t in 0..300 {
                let mut pose: Vec<f64> = m.pose_body.row(t).to_vec();
                pose.extend(m.pose_hand.row(t).iter());
                assert_eq!(max_excess(&pose), 0.0, "limits, seed {seed} frame {t}");
                // Feet on the floor: the lowest heel/toe keypoint is at z = 0.
                let low = (57..63).map(|k| j[[t, k, 2]]).fold(f64::INFINITY, f64::min);
                assert!(low.abs() < 1e-9, "seed {seed} frame {t}: lowest foot {low}");
                assert!((0..73).all(|k| j[[t, k, 2]] > -0.02), "below the floor");
                // Inside the working area.
                let p = [j[[t, 0, 0]], j[[t, 0, 1]]];
                assert!(
                    p[0].hypot(p[1]) < o.area_radius,
                    "seed {seed} frame {t}: {p:?}"
                );
                // Upright: the rest frame's up stays near world up.
                let r = exp_so3_slice(&m.root_orient.row(t).to_vec());
                assert!((r * Vector3::y()).z > 0.8);
                if t == 0 {
                    continue;
                }
                // Velocities: no joint faster than 10 m/s, no angle jumps.
                for k in 0..73 {
                    let d: f64 = (0..3)
                        .map(|c| (j[[t, k, c]] - j[[t - 1, k, c]]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    assert!(
                        d * 30.0 < 10.0,
                        "seed {seed} frame {t} joint {k}: {} m/s",
                        d * 30.0
                    );
                }
                for (a, b) in pose.iter().zip(
                    m.pose_body
                        .row(t - 1)
                        .iter()
                        .chain(m.pose_hand.row(t - 1).iter()),
                ) {
                    assert!((a - b).abs() < 0.35, "seed {seed} frame {t}: pose jump");
                }
                let r0 = exp_so3_slice(&m.root_orient.row(t - 1).to_vec());
                assert!(log_so3(&(r0.transpose() * r)).norm() < 0.12, "root jump");
                let dr: f64 = (0..3)
                    .map(|c| (m.root_orient[[t, c]] - m.root_orient[[t - 1, c]]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(dr < 0.3, "seed {seed} frame {t}: root axis-angle jump {dr}");
            }
            // The hands move: wrists relative to the pelvis and fingertips relative to the wrist.
            let spread = |k: usize, rel: usize| {
                let d: Vec<f64> = (0..300)
                    .map(|t| {
                        (0..3)
                            .map(|c| (j[[t, k, c]] - j[[t, rel, c]]).powi(2))
                            .sum::<f64>()
                            .sqrt()
                    })
                    .collect();
                d.iter().cloned().fold(0.0, f64::max) - d.iter().cloned().fold(9.0, f64::min)
            };
            let wrists = spread(20, 0).max(spread(21, 0));
            assert!(wrists > 0.1, "seed {seed}: wrists move {wrists} m");
            let tips = spread(65, 20).max(spread(70, 21));
            assert!(tips > 0.02, "seed {seed}: fingertips move {tips} m");
        }
        assert!(kinds.len() >= 6, "activity variety: {kinds:?}");
    }

    #[test]
    fn walking_travels_forward() {
        let o = MotionOptions {
            weights: ActivityWeights {
                idle: 0.0,
                walk: 1.0,
                turn: 0.0,
                squat: 0.0,
                reach: 0.0,
                gesture: 0.0,
            },
            ..MotionOptions::default()
        };
        let (g, j) = run(5, 450, &o);
        let walks: Vec<_> = g
            .activities
            .iter()
            .filter(|a| a.kind == ActivityKind::Walk)
            .collect();
        assert!(!walks.is_empty());
        let (mut path, mut forward) = (0.0, 0.0);
        for t in 1..450 {
            if !walks.iter().any(|a| (a.start..a.end).contains(&t)) {
                continue;
            }
            let d = [
                j[[t, 0, 0]] - j[[t - 1, 0, 0]],
                j[[t, 0, 1]] - j[[t - 1, 0, 1]],
            ];
            // Facing = left x up, with left from the hips.
            let left = [j[[t, 1, 0]] - j[[t, 2, 0]], j[[t, 1, 1]] - j[[t, 2, 1]]];
            let n = left[0].hypot(left[1]);
            let facing = [left[1] / n, -left[0] / n];
            path += d[0].hypot(d[1]);
            forward += d[0] * facing[0] + d[1] * facing[1];
        }
        assert!(path > 3.0, "walked {path} m in 15 s");
        assert!(forward > 0.8 * path, "forward {forward} of {path}");
        // Speed while walking: about 0.5-1.6 m/s on average.
        let frames: usize = walks.iter().map(|a| a.end - a.start).sum();
        let speed = path / (frames as f64 / 30.0);
        assert!((0.4..1.6).contains(&speed), "speed {speed}");
        // Gait: the pelvis bobs while walking.
        let z: Vec<f64> = (100..160).map(|t| j[[t, 0, 2]]).collect();
        let bob = z.iter().cloned().fold(0.0, f64::max) - z.iter().cloned().fold(9.0, f64::min);
        assert!((0.01..0.1).contains(&bob), "bob {bob}");
    }

    #[test]
    fn rejects_bad_options() {
        let model = test_model();
        let bad = MotionOptions {
            area_radius: -1.0,
            ..MotionOptions::default()
        };
        assert!(generate(model, 10, 30.0, 0, &bad).is_err());
        assert!(generate(model, 10, 0.0, 0, &MotionOptions::default()).is_err());
        assert_eq!(
            generate(model, 0, 30.0, 0, &MotionOptions::default())
                .expect("empty")
                .frames(),
            0
        );
    }
}
