//! The keypoint calibration as one system (CPU, f64): the offsets of the points the data support
//! become border unknowns of the exact solve beside every frame's pose, the shape held, and one
//! Levenberg-Marquardt run minimises the joint cost (the fit's terms plus the offsets' Gaussian
//! priors) in pose and offsets together, instead of [`super::calibrate`]'s alternation.
//!
//! An offset o_k moves its point by G_a o_k (G_a the world rotation of the joint it hangs from),
//! so its only terms are its own point's data terms and its prior. Per frame its coupling to the
//! pose is one 3 x 3 block J_kb^T M G_a for each frame block b of the point's chain (the point's
//! pattern entries): a sparse part of the border, never a dense block per frame. Its own block
//! sum_t G_a^T M G_a + I / sigma^2 is 3 x 3 per offset. [`super::solve::solve_bordered`] solves
//! the bordered system exactly.

use super::calibrate::{estimate, sigma};
use super::engine::StageLog;
use super::kinematics::FrameKin;
use super::layout::Active;
use super::lm::{Lm, StageRule, ACCEPTED, NEED_LIN};
use super::options::Terms;
use super::points::{HEAD, NUM_POINTS};
use super::problem::{FitProblem, FitState};
use super::solve::{damp, solve_bordered, Border, Coupling, SolveBuffers};
use super::system::{self, point_block, point_info, point_position};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rayon::prelude::*;

/// One frame's part of the border: its coupling blocks and its shares of the offsets' 3 x 3
/// blocks of H_ww and of g_w.
struct FrameShare {
    coupling: Coupling,
    h: Vec<Matrix3<f64>>,
    g: Vec<Vector3<f64>>,
}

/// The offsets' share of the normal equations at `state`, for the offsets of `points` (column
/// group j for `points[j]`), and the offsets' prior cost.
pub fn border(
    p: &FitProblem,
    state: &FitState,
    active: &Active,
    terms: Terms,
    points: &[usize],
) -> (Border, f64) {
    let pat = &*p.pattern;
    let width = 3 * points.len();
    let per_frame: Vec<FrameShare> = (0..p.frames)
        .into_par_iter()
        .map(|t| {
            let kin = FrameKin::new(&p.model, state.frame(t), &state.betas);
            let mut coupling = Vec::new();
            let mut h = vec![Matrix3::zeros(); points.len()];
            let mut g = vec![Vector3::zeros(); points.len()];
            for (j, &k) in points.iter().enumerate() {
                let x = point_position(p, &kin, k);
                let info = point_info(p, t, k, &x, terms);
                if info.m == Matrix3::zeros() {
                    continue;
                }
                let ga = kin.g[p.attach[k]];
                let mg = info.m * ga;
                for e in pat.point(k) {
                    let b = pat.entries[e].block as usize;
                    if active.block(b) {
                        coupling.push((b, j, point_block(p, &kin, k, b).transpose() * mg));
                    }
                }
                h[j] += ga.transpose() * mg;
                g[j] += ga.transpose() * info.b;
            }
            FrameShare { coupling, h, g }
        })
        .collect();
    let mut hw = DMatrix::zeros(width, width);
    let mut gw = DVector::zeros(width);
    for (j, &k) in points.iter().enumerate() {
        let s2 = sigma(p, k).powi(2);
        let d = p.offsets[k] - p.offset_prior[k];
        for r in 0..3 {
            hw[(3 * j + r, 3 * j + r)] += 1.0 / s2;
            gw[3 * j + r] += d[r] / s2;
        }
    }
    let mut coupling = Vec::with_capacity(p.frames);
    for FrameShare { coupling: c, h, g } in per_frame {
        for j in 0..points.len() {
            for r in 0..3 {
                gw[3 * j + r] += g[j][r];
                for q in 0..3 {
                    hw[(3 * j + r, 3 * j + q)] += h[j][(r, q)];
                }
            }
        }
        coupling.push(c);
    }
    (
        Border {
            width,
            coupling,
            h: hw,
            g: gw,
        },
        prior_cost(p, points),
    )
}

/// The offsets' prior cost of `points`.
fn prior_cost(p: &FitProblem, points: &[usize]) -> f64 {
    points
        .iter()
        .map(|&k| (p.offsets[k] - p.offset_prior[k]).norm_squared() / sigma(p, k).powi(2))
        .sum()
}

/// The damped model's decrease of the border's part of a step `dw` (the frames' part is
/// [`system::System::model_decrease`]).
fn border_decrease(w: &Border, dw: &[f64], lambda: f64) -> f64 {
    let mut s = 0.0;
    for (a, &x) in dw.iter().enumerate() {
        let d = w.h[(a, a)];
        s += -w.g[a] * x + (damp(d, lambda) - d) * x * x;
    }
    0.5 * s
}

/// What a joint calibration produced.
pub struct JointOutcome {
    /// The fitted state.
    pub state: FitState,
    /// The offsets (every fit point's; those not estimated keep theirs).
    pub offsets: Vec<Vector3<f64>>,
    /// The run's record.
    pub stage: StageLog,
    /// The rule's final state.
    pub lm: Lm,
    /// How many offsets were free (those the data supported at the start).
    pub free: usize,
}

/// The calibration of `q` (a problem with one stage, the betas held, and the noise scales to
/// hold in `q.noise_start`) from the fitted `start`: the offsets the data support there
/// ([`estimate`]) are freed, and one Levenberg-Marquardt run of that stage minimises the joint
/// cost in pose and offsets. `None` where the data support no offset (the fit stays as it is,
/// as with the alternation).
pub fn calibrate(q: &FitProblem, start: FitState) -> Option<JointOutcome> {
    let stage = q.opts.stages.last().expect("options have a stage").clone();
    let mut active = stage.scope.active();
    active.betas = false;
    let scales = q.start_noise();
    let terms = stage.terms().with_noise(&scales);
    let mut q = q.clone();
    let first = estimate(&q, &start, terms);
    let points: Vec<usize> = (0..NUM_POINTS)
        .filter(|&k| k != HEAD && first.offsets[k] != q.offset_prior[k])
        .collect();
    if points.is_empty() {
        return None;
    }
    q.offsets = first.offsets;
    let rules = [StageRule::from(&stage)];
    let mut lm = Lm::new();
    let mut state = start;
    let mut sys = None;
    let mut w = None;
    let mut buffers = SolveBuffers::new(q.frames);
    while !lm.done() {
        if lm.flags & NEED_LIN != 0 {
            let s = system::rebuild(&q, &state, &active, terms, sys.take());
            let (b, prior) = border(&q, &state, &active, terms, &points);
            lm.linearized(s.cost + prior);
            sys = Some(s);
            w = Some(b);
        }
        let (s, b) = (
            sys.as_ref().expect("linearised"),
            w.as_ref().expect("linearised"),
        );
        let step = solve_bordered(s, b, lm.lambda, &mut buffers);
        let predicted = step.as_ref().map_or(f64::NAN, |(x, dw)| {
            s.model_decrease(x, lm.lambda) + border_decrease(b, dw, lm.lambda)
        });
        let mut cost = f64::INFINITY;
        let mut cand = None;
        let old: Vec<Vector3<f64>> = points.iter().map(|&k| q.offsets[k]).collect();
        if let Some((x, dw)) = &step {
            let c = state.apply(x);
            for (j, &k) in points.iter().enumerate() {
                q.offsets[k] += Vector3::new(dw[3 * j], dw[3 * j + 1], dw[3 * j + 2]);
            }
            cost = system::cost(&q, &c, terms) + prior_cost(&q, &points);
            cand = Some(c);
        }
        lm.decide(cost, predicted, &rules);
        if lm.flags & ACCEPTED != 0 {
            state = cand.expect("an accepted candidate exists");
        } else {
            for (j, &k) in points.iter().enumerate() {
                q.offsets[k] = old[j];
            }
        }
    }
    let (iterations, c0, c1) = lm.stages.first().copied().unwrap_or((0, 0.0, 0.0));
    let costs = lm
        .stage_costs(&rules)
        .into_iter()
        .next()
        .unwrap_or_default();
    Some(JointOutcome {
        state,
        offsets: q.offsets,
        stage: StageLog {
            scope: "pose+offsets".into(),
            iterations: iterations as usize,
            cost_start: c0,
            cost_end: c1,
            costs,
        },
        lm,
        free: points.len(),
    })
}
