//! Fitting many takes: the jobs a backend takes, what it returns, and the CPU engine, which runs
//! the rule of [`super::lm`] round by round on the f64 normal equations and the exact solve.

use super::layout::FRAME_DIM;
use super::lm::{Lm, StageRule, ACCEPTED, NEED_LIN, STAGE_START};
use super::problem::{FitProblem, FitState};
use super::{noise, solve, system};
use crate::error::Result;
use crate::progress::Progress;

/// One take to fit: its problem and its starting state.
pub struct FitJob<'a> {
    /// The problem.
    pub problem: &'a FitProblem,
    /// The initial state.
    pub start: FitState,
}

/// One stage's record.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StageLog {
    /// The stage's scope.
    pub scope: String,
    /// Accepted iterations.
    pub iterations: usize,
    /// Cost at the start of the stage.
    pub cost_start: f64,
    /// Cost after the stage.
    pub cost_end: f64,
    /// Cost at the start and after every step the stage kept (`iterations + 1` values).
    pub costs: Vec<f64>,
}

/// A finished fit of one take.
#[derive(Clone, Debug)]
pub struct FitOutcome {
    /// The fitted state.
    pub state: FitState,
    /// Per stage: iterations and costs.
    pub stages: Vec<StageLog>,
    /// The rule's final state (decision history, counts).
    pub lm: Lm,
    /// The views' noise scales of the last stage (views x 2: body, hands; then the 2 groups'
    /// levels; see [`super::noise`]).
    pub noise_scales: Vec<f64>,
    /// The fit points' offsets in their joints' frames ([`super::calibrate`]; zero unless
    /// calibrated or preset).
    pub offsets: Vec<nalgebra::Vector3<f64>>,
    /// Whether the points were hip-adjusted.
    pub hip_adjusted: bool,
}

impl FitOutcome {
    /// The 67 keypoints' offsets as rows (fit.npz `keypoint_offsets`).
    pub fn keypoint_offsets(&self) -> Vec<[f64; 3]> {
        self.offsets[..crate::model::NUM_KEYPOINTS]
            .iter()
            .map(|o| [o.x, o.y, o.z])
            .collect()
    }
}

/// What a batch of fits cost, counted by the engine. Counts that do not apply to a backend are 0.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    /// Linearisations, over all takes.
    pub lm_iterations: u64,
    /// Damped solves (rejected ones included), over all takes.
    pub lm_proposals: u64,
    /// Iterations of an iterative linear solver (the solve is exact: always 0).
    pub pcg_iterations: u64,
    /// Compute dispatches recorded.
    pub dispatches: u64,
    /// Queue submissions.
    pub submits: u64,
    /// Blocking waits on the device (buffer maps and polls).
    pub host_waits: u64,
    /// Bytes written to device buffers.
    pub bytes_uploaded: u64,
    /// Bytes read back from the device.
    pub bytes_read_back: u64,
    /// Of `bytes_uploaded`, what went up before the first iteration (the takes' data).
    pub setup_bytes_uploaded: u64,
    /// Of `bytes_read_back`, the fitted states read at the end.
    pub result_bytes_read_back: u64,
    /// Buffers created before the first iteration.
    pub setup_buffers: u64,
    /// Buffers created after the first iteration began.
    pub buffers_created: u64,
    /// Bind groups created after the first iteration began.
    pub bind_groups_created: u64,
    /// Device buffer bytes the batch holds (GPU).
    pub device_bytes: u64,
}

impl std::ops::AddAssign for Counters {
    fn add_assign(&mut self, o: Counters) {
        self.lm_iterations += o.lm_iterations;
        self.lm_proposals += o.lm_proposals;
        self.pcg_iterations += o.pcg_iterations;
        self.dispatches += o.dispatches;
        self.submits += o.submits;
        self.host_waits += o.host_waits;
        self.bytes_uploaded += o.bytes_uploaded;
        self.bytes_read_back += o.bytes_read_back;
        self.setup_bytes_uploaded += o.setup_bytes_uploaded;
        self.result_bytes_read_back += o.result_bytes_read_back;
        self.setup_buffers += o.setup_buffers;
        self.buffers_created += o.buffers_created;
        self.bind_groups_created += o.bind_groups_created;
        self.device_bytes = self.device_bytes.max(o.device_bytes);
    }
}

/// The fits of a batch, in job order (each take's own error where it failed), and the counters.
pub struct FitBatch {
    /// One result per job.
    pub fits: Vec<Result<FitOutcome>>,
    /// What the batch cost.
    pub counters: Counters,
}

/// The stage logs of a finished rule.
pub fn stage_logs(problem: &FitProblem, lm: &Lm) -> Vec<StageLog> {
    let mut costs = lm.stage_costs(&stage_rules(problem)).into_iter();
    problem
        .opts
        .stages
        .iter()
        .zip(&lm.stages)
        .map(|(s, &(it, c0, c1))| StageLog {
            scope: format!("{:?}", s.scope).to_lowercase(),
            iterations: it as usize,
            cost_start: c0,
            cost_end: c1,
            costs: costs.next().unwrap_or_default(),
        })
        .collect()
}

/// The stage rules of a problem.
pub fn stage_rules(problem: &FitProblem) -> Vec<StageRule> {
    problem.opts.stages.iter().map(StageRule::from).collect()
}

/// Fits one take on the CPU: rounds of the rule until it is done.
pub fn fit_cpu(problem: &FitProblem, start: FitState, progress: &Progress) -> FitOutcome {
    let trace = std::env::var_os("EHM_FIT_TRACE").is_some();
    let rules = stage_rules(problem);
    let mut lm = Lm::new();
    let mut state = start;
    let mut sys: Option<system::System> = None;
    let mut buffers = solve::SolveBuffers::new(problem.frames);
    let mut scales = problem.start_noise();
    while !lm.done() {
        let stage = &problem.opts.stages[lm.stage as usize];
        if lm.flags & NEED_LIN != 0 && lm.flags & STAGE_START != 0 && stage.estimate_noise {
            scales = noise::scales(problem, &state);
        }
        let (active, terms) = (stage.scope.active(), stage.terms().with_noise(&scales));
        if lm.flags & NEED_LIN != 0 {
            let s = system::rebuild(problem, &state, &active, terms, sys.take());
            lm.linearized(s.cost);
            progress.inc(1);
            sys = Some(s);
        }
        let s = sys.as_ref().expect("linearised before the first solve");
        let step = solve::solve_in(s, lm.lambda, &mut buffers);
        let predicted = step
            .as_ref()
            .map_or(f64::NAN, |x| s.model_decrease(x, lm.lambda));
        let cand = step.map(|x| state.apply(&x));
        let c = cand
            .as_ref()
            .map_or(f64::INFINITY, |c| system::cost(problem, c, terms));
        let before = lm.cost;
        lm.decide(c, predicted, &rules);
        if trace {
            eprintln!(
                "{:?} cost {before:.6e} candidate {c:.6e} predicted {predicted:.3e} -> lambda {:.1e}",
                stage.scope, lm.lambda
            );
        }
        if lm.flags & ACCEPTED != 0 {
            state = cand.expect("an accepted candidate exists");
            progress.message(format!("{:?} cost {:.6e}", stage.scope, lm.cost));
        }
    }
    debug_assert_eq!(state.frames.ncols(), FRAME_DIM);
    FitOutcome {
        stages: stage_logs(problem, &lm),
        state,
        lm,
        noise_scales: scales,
        offsets: problem.offsets.clone(),
        hip_adjusted: problem.hip_adjusted(),
    }
}

/// Fits every job on the CPU, one take after the other (each parallel over its frames).
pub fn fit_batch_cpu(jobs: &[FitJob], progress: &Progress) -> FitBatch {
    let mut counters = Counters::default();
    let fits = jobs
        .iter()
        .map(|j| {
            let out = fit_cpu(j.problem, j.start.clone(), progress);
            counters.lm_iterations += out.lm.linearizations as u64;
            counters.lm_proposals += out.lm.solves as u64;
            Ok(out)
        })
        .collect();
    FitBatch { fits, counters }
}
