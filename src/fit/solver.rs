//! Levenberg-Marquardt over the whole take, written once against [`FitEngine`].

use super::layout::Active;
use super::options::{FitOptions, Terms};
use super::problem::{FitProblem, FitState};
use super::system::{self, System};
use crate::error::Result;
use crate::progress::Progress;

/// What a backend provides to the solver: the state lives with the engine (on the GPU for the
/// GPU backend), and per iteration only scalars come back.
pub trait FitEngine {
    /// The cost at the current state.
    fn cost(&mut self, terms: Terms) -> Result<f64>;
    /// Builds the normal equations at the current state for `active` unknowns.
    fn linearize(&mut self, active: &Active, terms: Terms) -> Result<()>;
    /// Solves the damped system and forms the candidate state; returns the candidate's cost.
    fn propose(&mut self, lambda: f64, terms: Terms) -> Result<f64>;
    /// Makes the candidate the current state.
    fn accept(&mut self) -> Result<()>;
    /// The current state.
    fn state(&mut self) -> Result<FitState>;
}

/// One stage's record.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StageLog {
    /// The stage's scope.
    pub scope: String,
    /// Accepted iterations.
    pub iterations: usize,
    /// Cost before and after.
    pub cost_start: f64,
    /// Cost after the stage.
    pub cost_end: f64,
}

/// Runs every stage of `opts` on `engine`.
pub fn run(
    engine: &mut dyn FitEngine,
    opts: &FitOptions,
    progress: &Progress,
) -> Result<Vec<StageLog>> {
    let mut logs = Vec::new();
    for stage in &opts.stages {
        let active = stage.scope.active();
        let mult = stage.terms();
        let mut cost = engine.cost(mult)?;
        let start = cost;
        let mut lambda = 1e-4;
        let mut accepted = 0;
        let stage_t0 = std::time::Instant::now();
        for _ in 0..stage.max_iters {
            let it0 = std::time::Instant::now();
            engine.linearize(&active, mult)?;
            if std::env::var_os("EHM_FIT_TRACE").is_some() {
                eprintln!("  linearize call {:.3}s", it0.elapsed().as_secs_f64());
            }
            let mut improved = None;
            for _ in 0..8 {
                let c = engine.propose(lambda, mult)?;
                if c.is_finite() && c < cost {
                    improved = Some(c);
                    lambda = (lambda / 3.0).max(1e-9);
                    break;
                }
                lambda *= 10.0;
            }
            progress.inc(1);
            if std::env::var_os("EHM_FIT_TRACE").is_some() {
                eprintln!(
                    "{:?} it cost {cost:.6e} -> {:?} lambda {lambda:.1e}",
                    stage.scope, improved
                );
            }
            let Some(c) = improved else { break };
            engine.accept()?;
            accepted += 1;
            let rel = (cost - c) / cost.max(1e-300);
            cost = c;
            progress.message(format!("{:?} cost {cost:.6e}", stage.scope));
            if rel < stage.tol {
                break;
            }
        }
        if std::env::var_os("EHM_FIT_TRACE").is_some() {
            eprintln!(
                "stage {:?} {:.3}s",
                stage.scope,
                stage_t0.elapsed().as_secs_f64()
            );
        }
        logs.push(StageLog {
            scope: format!("{:?}", stage.scope).to_lowercase(),
            iterations: accepted,
            cost_start: start,
            cost_end: cost,
        });
    }
    Ok(logs)
}

/// The CPU engine: f64 normal equations, exact block solve.
pub struct CpuEngine<'a> {
    problem: &'a FitProblem,
    state: FitState,
    system: Option<System>,
    candidate: Option<FitState>,
}

impl<'a> CpuEngine<'a> {
    /// An engine starting at `state`.
    pub fn new(problem: &'a FitProblem, state: FitState) -> Self {
        CpuEngine {
            problem,
            state,
            system: None,
            candidate: None,
        }
    }

    /// The last assembled system.
    pub fn system(&self) -> Option<&System> {
        self.system.as_ref()
    }
}

impl FitEngine for CpuEngine<'_> {
    fn cost(&mut self, terms: Terms) -> Result<f64> {
        Ok(system::cost(self.problem, &self.state, terms))
    }

    fn linearize(&mut self, active: &Active, terms: Terms) -> Result<()> {
        let t0 = std::time::Instant::now();
        self.system = Some(system::build(self.problem, &self.state, active, terms));
        if std::env::var_os("EHM_FIT_TRACE").is_some() {
            eprintln!("  build {:.3}s", t0.elapsed().as_secs_f64());
        }
        Ok(())
    }

    fn propose(&mut self, lambda: f64, terms: Terms) -> Result<f64> {
        let sys = self.system.as_ref().expect("linearize before propose");
        let t0 = std::time::Instant::now();
        let (step, _) = sys.solve(lambda)?;
        let t1 = std::time::Instant::now();
        let cand = self.state.apply(&step);
        let c = system::cost(self.problem, &cand, terms);
        if std::env::var_os("EHM_FIT_TRACE").is_some() {
            eprintln!(
                "  solve {:.3}s, apply+cost {:.3}s",
                (t1 - t0).as_secs_f64(),
                t1.elapsed().as_secs_f64()
            );
        }
        self.candidate = Some(cand);
        Ok(c)
    }

    fn accept(&mut self) -> Result<()> {
        if let Some(c) = self.candidate.take() {
            self.state = c;
        }
        Ok(())
    }

    fn state(&mut self) -> Result<FitState> {
        Ok(self.state.clone())
    }
}
