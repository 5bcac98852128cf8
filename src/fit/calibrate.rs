//! Keypoint calibration per take: every keypoint's offset from the model's point, fixed in the
//! frame of the joint it hangs from ([`super::points::attach_joints`]) and shared by all frames,
//! estimated with the pose and shape (MoSh's marker offsets, for a detector's keypoints).
//!
//! The unknowns are the fit's and 3 per keypoint; the cost is the fit's plus a Gaussian prior
//! |o - o_0|^2 / sigma^2 on each offset (o_0 zero or preset; sigma `sigma_offset_body`,
//! `sigma_offset_hand`). It is minimised by alternating exact block minimisations: the engine
//! (either backend) runs the stages with the offsets fixed; then, with the pose and shape fixed,
//! each offset couples only to its own point's residuals, so the offsets are 67 independent
//! 3-unknown problems, solved here by damped Gauss-Newton on the point's data terms
//! ([`super::system::point_info`]: the same residuals, robust weights and noise scales as the
//! stage that ran); then the last stage runs again from where it stopped. The first estimate
//! follows the second-to-last stage, so the full last stage already fits with it; each later
//! round re-runs the last stage for at most `calibration_iters` iterations. Every block step
//! lowers the joint cost, so the rounds descend it.

use super::engine::{stage_logs, FitBatch, FitJob, FitOutcome};
use super::kinematics::FrameKin;
use super::noise;
use super::options::Terms;
use super::points::{HEAD, NUM_POINTS};
use super::problem::{FitProblem, FitState};
use super::system::point_info;
use crate::error::Result;
use crate::model::{is_hand_keypoint, NUM_KEYPOINTS};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// The largest offset a preset may hold, metres.
pub const MAX_OFFSET: f64 = 0.3;

/// Checks preset offsets: 67 finite rows of at most [`MAX_OFFSET`] metres.
pub fn check_offsets(o: &[[f64; 3]], what: &str) -> Result<()> {
    if o.len() != NUM_KEYPOINTS {
        return Err(crate::Error::usage(format!(
            "{what}: expected {NUM_KEYPOINTS} rows of 3, got {} rows",
            o.len()
        )));
    }
    for (k, r) in o.iter().enumerate() {
        if !r.iter().all(|v| v.is_finite()) || Vector3::from(*r).norm() > MAX_OFFSET {
            return Err(crate::Error::usage(format!(
                "{what}: keypoint {k}'s offset {r:?} is not finite or longer than {MAX_OFFSET} m"
            )));
        }
    }
    Ok(())
}

/// Reads preset offsets from an npz with `keypoint_offsets` (67, 3) (a fit.npz has it).
pub fn read_offsets(path: impl AsRef<std::path::Path>) -> Result<Vec<[f64; 3]>> {
    let path = path.as_ref();
    let mut npz = crate::io::npz::NpzIn::open(path)?;
    let a = npz.float("keypoint_offsets", &[Some(NUM_KEYPOINTS), Some(3)])?;
    let rows: Vec<[f64; 3]> = (0..NUM_KEYPOINTS)
        .map(|k| [a[[k, 0]], a[[k, 1]], a[[k, 2]]])
        .collect();
    check_offsets(&rows, &format!("{}: keypoint_offsets", path.display()))?;
    Ok(rows)
}

/// Damped Gauss-Newton iterations per offset and estimate.
const MAX_STEPS: usize = 30;
/// An offset step shorter than this ends its iterations, metres.
const STEP_TOL: f64 = 1e-7;

/// The prior sigma of fit point `k`'s offset.
fn sigma(p: &FitProblem, k: usize) -> f64 {
    if is_hand_keypoint(k) {
        p.opts.sigma_offset_hand
    } else {
        p.opts.sigma_offset_body
    }
}

/// One offset's share of the cost: its point's data terms over the take's frames at offset `o`,
/// and its prior. Also H = sum G^T M G + I / sigma^2 and g = sum G^T b + (o - o_0) / sigma^2
/// (half the cost's Hessian and gradient in `o`) when `lin`.
fn offset_cost(
    p: &FitProblem,
    kins: &[FrameKin],
    base: &[Vec<Vector3<f64>>],
    k: usize,
    o: &Vector3<f64>,
    terms: Terms,
    lin: bool,
) -> (f64, Matrix3<f64>, Vector3<f64>) {
    let s2 = sigma(p, k).powi(2);
    let d = o - p.offset_prior[k];
    let mut cost = d.norm_squared() / s2;
    let mut h = Matrix3::identity() / s2;
    let mut g = d / s2;
    let a = p.attach[k];
    for (t, kin) in kins.iter().enumerate() {
        let ga = kin.g[a];
        let x = base[t][k] + ga * o;
        let info = point_info(p, t, k, &x, terms);
        cost += info.cost;
        if lin {
            h += ga.transpose() * info.m * ga;
            g += ga.transpose() * info.b;
        }
    }
    (cost, h, g)
}

/// The offsets that minimise the cost with the pose and shape of `state` fixed, under `terms`
/// (the stage's robust scales, points and noise scales), from the problem's current offsets.
/// Points outside the terms' point set, and the head, keep theirs.
pub fn estimate(p: &FitProblem, state: &FitState, terms: Terms) -> Vec<Vector3<f64>> {
    let kins: Vec<FrameKin> = (0..p.frames)
        .into_par_iter()
        .map(|t| FrameKin::new(&p.model, state.frame(t), &state.betas))
        .collect();
    // The model's points without their offsets.
    let base: Vec<Vec<Vector3<f64>>> = kins
        .iter()
        .map(|kin| {
            (0..NUM_POINTS)
                .map(|k| p.combos[k].iter().map(|&(m, c)| kin.x[m] * c).sum())
                .collect()
        })
        .collect();
    (0..NUM_POINTS)
        .into_par_iter()
        .map(|k| {
            let mut o = p.offsets[k];
            if k == HEAD || !terms.points.includes(k) {
                return o;
            }
            let (mut cost, mut h, mut g) = offset_cost(p, &kins, &base, k, &o, terms, true);
            let mut lambda = 1e-4;
            for _ in 0..MAX_STEPS {
                let mut hd = h;
                for i in 0..3 {
                    hd[(i, i)] *= 1.0 + lambda;
                }
                let Some(step) = hd.cholesky().map(|c| c.solve(&-g)) else {
                    break;
                };
                let cand = o + step;
                let (c, hc, gc) = offset_cost(p, &kins, &base, k, &cand, terms, true);
                if c < cost {
                    (o, cost, h, g) = (cand, c, hc, gc);
                    lambda = (lambda * 0.1).max(1e-9);
                    if step.norm() < STEP_TOL {
                        break;
                    }
                } else {
                    lambda *= 10.0;
                    if lambda > 1e6 {
                        break;
                    }
                }
            }
            o
        })
        .collect()
}

/// A copy of `p` that runs only `stages` of its stages, the last with at most `iters` iterations.
fn with_stages(p: &FitProblem, stages: std::ops::Range<usize>, iters: Option<usize>) -> FitProblem {
    let mut q = p.clone();
    q.opts.stages = p.opts.stages[stages].to_vec();
    if let (Some(n), Some(last)) = (iters, q.opts.stages.last_mut()) {
        last.max_iters = last.max_iters.min(n);
    }
    q
}

/// Outcome `b` after outcome `a`: b's state, both stage records, the rule's counts summed.
fn chain(a: FitOutcome, b: FitOutcome) -> FitOutcome {
    let mut lm = a.lm;
    lm.append(b.lm);
    let mut stages = a.stages;
    stages.extend(b.stages);
    FitOutcome {
        state: b.state,
        stages,
        lm,
        noise_scales: b.noise_scales,
        offsets: b.offsets,
        hip_adjusted: b.hip_adjusted,
    }
}

/// Fits every job with `engine` (a backend's batch engine), with the calibration rounds for the
/// problems that calibrate ([`FitProblem::calibrate`]); the others are fitted as they are, in the
/// same first batch. The counters of every engine run are summed.
pub fn fit_batch(
    jobs: &[FitJob],
    engine: &mut dyn FnMut(&[FitJob]) -> Result<FitBatch>,
) -> Result<FitBatch> {
    let calibrating: Vec<usize> = (0..jobs.len())
        .filter(|&i| jobs[i].problem.calibrate)
        .collect();
    if calibrating.is_empty() {
        return engine(jobs);
    }
    // The first run: every stage but the last for the calibrating problems.
    let mut current: Vec<FitProblem> = calibrating
        .iter()
        .map(|&i| {
            let p = jobs[i].problem;
            with_stages(p, 0..p.opts.stages.len() - 1, None)
        })
        .collect();
    let mut fits: Vec<Option<Result<FitOutcome>>> = (0..jobs.len()).map(|_| None).collect();
    let mut done: Vec<Option<FitOutcome>> = (0..calibrating.len()).map(|_| None).collect();
    let mut counters = super::Counters::default();
    {
        let mut first: Vec<FitJob> = Vec::with_capacity(jobs.len());
        let mut slot = Vec::with_capacity(jobs.len());
        let mut c = 0;
        for (i, j) in jobs.iter().enumerate() {
            if c < calibrating.len() && calibrating[c] == i {
                if !current[c].opts.stages.is_empty() {
                    first.push(FitJob {
                        problem: &current[c],
                        start: j.start.clone(),
                    });
                    slot.push((i, Some(c)));
                } else {
                    done[c] = Some(unfitted(&current[c], j.start.clone()));
                }
                c += 1;
            } else {
                first.push(FitJob {
                    problem: j.problem,
                    start: j.start.clone(),
                });
                slot.push((i, None));
            }
        }
        let fitted = if first.is_empty() {
            Vec::new()
        } else {
            let b = engine(&first)?;
            counters += b.counters;
            b.fits
        };
        for ((i, c), f) in slot.into_iter().zip(fitted) {
            match (c, f) {
                (Some(c), Ok(o)) => done[c] = Some(o),
                (_, f) => fits[i] = Some(f),
            }
        }
    }
    let rounds = calibrating
        .iter()
        .map(|&i| jobs[i].problem.opts.calibration_rounds)
        .max()
        .unwrap_or(0);
    for round in 0..rounds {
        let mut next = Vec::new();
        let mut idx = Vec::new();
        for (c, &i) in calibrating.iter().enumerate() {
            let p = jobs[i].problem;
            let Some(prev) = done[c]
                .as_ref()
                .filter(|_| round < p.opts.calibration_rounds)
            else {
                continue;
            };
            let n = p.opts.stages.len();
            // The terms of the stage that ran last.
            let stage = current[c]
                .opts
                .stages
                .last()
                .or(p.opts.stages.last())
                .expect("options have a stage");
            let scales = if prev.noise_scales.is_empty() {
                vec![1.0; p.views * noise::GROUPS]
            } else {
                prev.noise_scales.clone()
            };
            let terms = stage.terms().with_noise(&scales);
            let offsets = estimate(&current[c], &prev.state, terms);
            let mut q = with_stages(p, n - 1..n, (round > 0).then_some(p.opts.calibration_iters));
            q.offsets = offsets;
            next.push(q);
            idx.push(c);
        }
        if next.is_empty() {
            break;
        }
        let run: Vec<FitJob> = next
            .iter()
            .zip(&idx)
            .map(|(q, &c)| FitJob {
                problem: q,
                start: done[c].as_ref().expect("fitted").state.clone(),
            })
            .collect();
        let b = engine(&run)?;
        counters += b.counters;
        drop(run);
        for ((q, c), f) in next.into_iter().zip(idx).zip(b.fits) {
            let prev = done[c].take().expect("fitted");
            match f {
                Ok(o) => done[c] = Some(chain(prev, o)),
                Err(e) => fits[calibrating[c]] = Some(Err(e)),
            }
            current[c] = q;
        }
    }
    for (c, &i) in calibrating.iter().enumerate() {
        if let Some(o) = done[c].take() {
            fits[i] = Some(Ok(o));
        }
    }
    Ok(FitBatch {
        fits: fits
            .into_iter()
            .map(|f| {
                f.unwrap_or_else(|| Err(crate::Error::Numerical("fit: take not fitted".into())))
            })
            .collect(),
        counters,
    })
}

/// The outcome of running no stage: the start state.
fn unfitted(p: &FitProblem, start: FitState) -> FitOutcome {
    let lm = super::lm::Lm::new();
    FitOutcome {
        stages: stage_logs(p, &lm),
        state: start,
        lm,
        noise_scales: Vec::new(),
        offsets: p.offsets.clone(),
        hip_adjusted: p.hip_adjusted(),
    }
}
