//! Keypoint calibration per take: every keypoint's offset from the model's point, fixed in the
//! frame of the joint it hangs from ([`super::points::attach_joints`]) and shared by all frames,
//! estimated with the pose and shape (MoSh's marker offsets, for a detector's keypoints).
//!
//! The unknowns are the fit's and 3 per keypoint; the cost is the fit's plus a Gaussian prior
//! |o - o_0|^2 / sigma^2 on each offset (o_0 zero or preset; sigma `sigma_offset_body`,
//! `sigma_offset_hand`). It is minimised by alternating exact block minimisations: the engine
//! (either backend) runs every stage with the offsets at o_0, which fits the shape; then, with the
//! pose and shape fixed, each offset couples only to its own point's residuals, so the offsets are
//! 67 independent 3-unknown problems, solved here by damped Gauss-Newton on the point's data terms
//! ([`super::system::point_info`]: the same residuals, robust weights and noise scales as the
//! stage that ran); then the last stage runs again from where it stopped, for at most
//! `calibration_iters` iterations and with the shape and the noise scales and levels held (those
//! the first run estimated, which the offset estimates use too), and so on for `calibration_rounds`
//! estimates. The shape is held because an offset along a bone is indistinguishable from a change
//! of the bone's length: with the betas free the priors trade shape into offsets (on a noise-free
//! synthetic take, offsets of up to 17 mm where the truth has none, and a worse fit). Every block
//! step lowers the cost, so the rounds descend it. Each estimate keeps only the offsets the data
//! support (an information criterion, [`supported`]; `offset_selection`); where none moves the
//! stage does not run again, so a take whose detections sit on the model's points keeps its
//! uncalibrated fit. With `calibration_solve` `joint` (CPU only) the offsets the first estimate
//! keeps are instead freed beside the pose in one run of the last stage ([`super::joint`]); it
//! reaches a lower joint cost, but along the trade between offsets and pose that the detections
//! barely see, so the model's own joints come out worse (README, Stage 3).

use super::engine::{FitBatch, FitJob, FitOutcome};
use super::kinematics::FrameKin;
use super::options::{StageScope, Terms};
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
pub(super) fn sigma(p: &FitProblem, k: usize) -> f64 {
    if is_hand_keypoint(k) {
        p.opts.sigma_offset_hand
    } else {
        p.opts.sigma_offset_body
    }
}

/// One offset's share of the cost at offset `o`.
struct OffsetCost {
    /// Its point's data terms over the take's frames, plus its prior.
    cost: f64,
    /// H = sum G^T M G + I / sigma^2 (half the cost's Hessian in `o`).
    h: Matrix3<f64>,
    /// g = sum G^T b + (o - o_0) / sigma^2 (half its gradient).
    g: Vector3<f64>,
    /// The data terms alone.
    data: f64,
    /// The residual components they sum.
    residuals: f64,
}

/// The fixed pose and shape the offsets are estimated at: each frame's kinematics and the
/// model's points without their offsets.
struct Posed {
    kins: Vec<FrameKin>,
    base: Vec<Vec<Vector3<f64>>>,
}

fn offset_cost(
    p: &FitProblem,
    posed: &Posed,
    k: usize,
    o: &Vector3<f64>,
    terms: Terms,
) -> OffsetCost {
    let (kins, base) = (&posed.kins, &posed.base);
    let s2 = sigma(p, k).powi(2);
    let d = o - p.offset_prior[k];
    let mut c = OffsetCost {
        cost: d.norm_squared() / s2,
        h: Matrix3::identity() / s2,
        g: d / s2,
        data: 0.0,
        residuals: 0.0,
    };
    let a = p.attach[k];
    for (t, kin) in kins.iter().enumerate() {
        let ga = kin.g[a];
        let x = base[t][k] + ga * o;
        let info = point_info(p, t, k, &x, terms);
        c.data += info.cost;
        c.residuals += info.residuals;
        c.h += ga.transpose() * info.m * ga;
        c.g += ga.transpose() * info.b;
    }
    c.cost += c.data;
    c
}

/// Point `k`'s offset minimising its cost (its data terms and its prior), by damped Gauss-Newton
/// from `start`; with its cost there.
fn minimise(
    p: &FitProblem,
    posed: &Posed,
    k: usize,
    start: Vector3<f64>,
    terms: Terms,
) -> (Vector3<f64>, OffsetCost) {
    let mut o = start;
    let mut at = offset_cost(p, posed, k, &o, terms);
    let mut lambda = 1e-4;
    for _ in 0..MAX_STEPS {
        let mut hd = at.h;
        for i in 0..3 {
            hd[(i, i)] *= 1.0 + lambda;
        }
        let Some(step) = hd.cholesky().map(|c| c.solve(&-at.g)) else {
            break;
        };
        let cand = o + step;
        let c = offset_cost(p, posed, k, &cand, terms);
        if c.cost < at.cost {
            (o, at) = (cand, c);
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
    (o, at)
}

/// Whether the data support moving point `k`'s offset from its prior mean `o_0` to `o` (its
/// estimate, costing `at`), by the Bayesian information criterion: the data cost (a chi-square
/// in the fit's sigmas) must fall by more than 3 ln n (3 unknowns, n residual components), in
/// units of the residuals' own variance at `o` (data cost over n - 3), so that the test holds
/// whatever the detector's true noise is against the fit's `sigma_2d_px`.
fn supported(p: &FitProblem, posed: &Posed, k: usize, at: &OffsetCost, terms: Terms) -> bool {
    let n = at.residuals;
    if n <= 3.0 {
        return false;
    }
    let at_prior = offset_cost(p, posed, k, &p.offset_prior[k], terms);
    let variance = (at.data / (n - 3.0)).max(f64::MIN_POSITIVE);
    (at_prior.data - at.data) / variance > 3.0 * n.ln()
}

/// The offsets of one [`estimate`], with how many the data supported.
pub struct OffsetEstimate {
    /// Per fit point, in its joint's frame.
    pub offsets: Vec<Vector3<f64>>,
    /// Points whose offset was estimated (the terms' points, not the head).
    pub estimated: usize,
    /// Of those, the offsets moved from their prior means: the ones the data support
    /// ([`FitOptions::offset_selection`]), or all that moved without the selection.
    ///
    /// [`FitOptions::offset_selection`]: super::options::FitOptions::offset_selection
    pub supported: usize,
}

/// The offsets that minimise the cost with the pose and shape of `state` fixed, under `terms`
/// (the stage's robust scales, points and noise scales), from the problem's current offsets.
/// Points outside the terms' point set, and the head, keep theirs. With
/// `offset_selection` (the default), an offset the data do not support ([`supported`]) is set
/// to its prior mean.
pub fn estimate(p: &FitProblem, state: &FitState, terms: Terms) -> OffsetEstimate {
    let kins: Vec<FrameKin> = (0..p.frames)
        .into_par_iter()
        .map(|t| FrameKin::new(&p.model, state.frame(t), &state.betas))
        .collect();
    let base: Vec<Vec<Vector3<f64>>> = kins
        .iter()
        .map(|kin| {
            (0..NUM_POINTS)
                .map(|k| p.combos[k].iter().map(|&(m, c)| kin.x[m] * c).sum())
                .collect()
        })
        .collect();
    let posed = Posed { kins, base };
    let found: Vec<(Vector3<f64>, Option<bool>)> = (0..NUM_POINTS)
        .into_par_iter()
        .map(|k| {
            if k == HEAD || !terms.points.includes(k) {
                return (p.offsets[k], None);
            }
            let (o, at) = minimise(p, &posed, k, p.offsets[k], terms);
            let o0 = p.offset_prior[k];
            if o == o0 {
                (o, Some(false))
            } else if !p.opts.offset_selection || supported(p, &posed, k, &at, terms) {
                (o, Some(true))
            } else {
                (o0, Some(false))
            }
        })
        .collect();
    OffsetEstimate {
        offsets: found.iter().map(|f| f.0).collect(),
        estimated: found.iter().filter(|f| f.1.is_some()).count(),
        supported: found.iter().filter(|f| f.1 == Some(true)).count(),
    }
}

/// A copy of `p` that runs its last stage again for at most `calibration_iters` iterations, with
/// the shape held and the noise scales and levels `scales` (the first run's) held too: the rounds
/// then descend one cost. (Estimated again from the fit's own residuals, which shrink as the fit
/// follows the noise, the levels came out lower each round and the smoothing weaker.)
fn rerun_of_last_stage(p: &FitProblem, scales: &[f64]) -> FitProblem {
    let mut q = p.clone();
    let mut last = p.opts.stages[p.opts.stages.len() - 1].clone();
    last.max_iters = last.max_iters.min(p.opts.calibration_iters);
    if last.scope == StageScope::All {
        last.scope = StageScope::Pose;
    }
    last.estimate_noise = false;
    q.opts.stages = vec![last];
    q.noise_start = scales.to_vec();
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

/// Makes the fitted `slot` the chain of its outcome and `next` (`next`'s error, if it failed).
fn append(slot: &mut Result<FitOutcome>, next: Result<FitOutcome>) {
    let prev = std::mem::replace(
        slot,
        Err(crate::Error::Numerical("fit: take not fitted".into())),
    )
    .expect("only fitted takes are run again");
    *slot = next.map(|o| chain(prev, o));
}

/// Fits every job with `engine` (a backend's batch engine): every stage as given, then the
/// calibration rounds for the problems that calibrate ([`FitProblem::calibrates`]), those of all
/// takes in one engine batch per round, or, for those with `calibration_solve` `joint`, the joint
/// run on the host ([`super::joint::calibrate`]; the GPU backend refuses such jobs). The counters
/// of every engine run (and the joint runs' iterations) are summed.
pub fn fit_batch(
    jobs: &[FitJob],
    engine: &mut dyn FnMut(&[FitJob]) -> Result<FitBatch>,
) -> Result<FitBatch> {
    let first = engine(jobs)?;
    let mut counters = first.counters;
    let mut fits: Vec<Result<FitOutcome>> = first.fits;
    let rounds = jobs
        .iter()
        .filter(|j| j.problem.calibrates() && !j.problem.calibrates_jointly())
        .map(|j| j.problem.opts.calibration_rounds)
        .max()
        .unwrap_or(0);
    let trace = std::env::var_os("EHM_FIT_TRACE").is_some();
    for (i, j) in jobs.iter().enumerate() {
        let p = j.problem;
        if !p.calibrates_jointly() {
            continue;
        }
        let Ok(prev) = &fits[i] else { continue };
        // The last stage again in full, the shape and the first run's noise scales held.
        let mut q = rerun_of_last_stage(p, &prev.noise_scales);
        q.opts.stages[0].max_iters = p.opts.stages.last().expect("a stage").max_iters;
        q.offsets.clone_from(&prev.offsets);
        let Some(out) = super::joint::calibrate(&q, prev.state.clone()) else {
            if trace {
                eprintln!("fit trace: joint calibration: the data support no offset");
            }
            continue;
        };
        if trace {
            eprintln!("fit trace: joint calibration: {} offsets free", out.free);
        }
        // The joint run is host work of its own, outside the engine's counters.
        counters.lm_iterations += out.lm.linearizations as u64;
        counters.lm_proposals += out.lm.solves as u64;
        let joint = FitOutcome {
            state: out.state,
            stages: vec![out.stage],
            lm: out.lm,
            noise_scales: prev.noise_scales.clone(),
            offsets: out.offsets,
            hip_adjusted: prev.hip_adjusted,
        };
        append(&mut fits[i], Ok(joint));
    }
    for round in 0..rounds {
        let mut next = Vec::new();
        let mut idx = Vec::new();
        for (i, j) in jobs.iter().enumerate() {
            let p = j.problem;
            let Ok(prev) = &fits[i] else { continue };
            if !p.calibrates() || p.calibrates_jointly() || round >= p.opts.calibration_rounds {
                continue;
            }
            // The terms of the last stage (its re-runs differ only in what they free).
            let stage = p.opts.stages.last().expect("options have a stage");
            // The re-run's problem holds the first run's noise scales and the current offsets,
            // from which they are estimated.
            let mut q = rerun_of_last_stage(p, &prev.noise_scales);
            q.offsets.clone_from(&prev.offsets);
            let scales = q.start_noise();
            let terms = stage.terms().with_noise(&scales);
            let e = estimate(&q, &prev.state, terms);
            if trace {
                eprintln!(
                    "fit trace: calibration round {}: the data support {} of {} offsets",
                    round + 1,
                    e.supported,
                    e.estimated
                );
            }
            // Offsets that stay where they are leave the fit as it is: no re-run (a take whose
            // detections sit on the model's points keeps its uncalibrated fit exactly).
            if e.offsets == prev.offsets {
                continue;
            }
            q.offsets = e.offsets;
            next.push(q);
            idx.push(i);
        }
        if next.is_empty() {
            break;
        }
        let run: Vec<FitJob> = next
            .iter()
            .zip(&idx)
            .map(|(q, &i)| FitJob {
                problem: q,
                start: fits[i].as_ref().expect("fitted").state.clone(),
            })
            .collect();
        let b = engine(&run)?;
        counters += b.counters;
        drop(run);
        for (i, f) in idx.into_iter().zip(b.fits) {
            append(&mut fits[i], f);
        }
    }
    Ok(FitBatch { fits, counters })
}
