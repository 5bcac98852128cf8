//! The Levenberg-Marquardt rule of the fit, as a state machine per take: defined once here and
//! applied by the CPU engine; the GPU engine runs the same rule on the device (`decide` in
//! `shaders/fit/lm.wgsl`, whose constants are generated from the ones below), and a test checks
//! that both take the same decisions.
//!
//! A take's fit is a sequence of rounds. Each round: if [`NEED_LIN`], linearise at the current
//! state under the stage's terms (at a stage start, that linearisation's cost becomes the stage's
//! cost); solve the damped system with the current lambda; evaluate the candidate's cost; then
//! [`Lm::decide`]:
//! - a finite candidate cost below the current one is accepted ([`ACCEPTED`]: the candidate becomes
//!   the state), lambda = max(lambda / 3, 1e-9); the stage ends when the relative decrease is
//!   below its tolerance or after its `max_iters` linearisations, else the next round linearises;
//! - otherwise the step is rejected, lambda *= 10, and the next round solves again at the same
//!   linearisation; after 8 rejections in a row the stage ends.
//!
//! A stage end moves to the next stage (lambda back to 1e-4, linearise, new cost) or, after the
//! last, to [`DONE`].

use super::options::Stage;

/// Largest number of stages a fit may have.
pub const MAX_STAGES: usize = 8;
/// Decisions kept in the history (bits).
pub const HISTORY_BITS: usize = 256;
/// Damping at the start of every stage.
pub const LAMBDA_START: f64 = 1e-4;
/// Smallest damping.
pub const LAMBDA_MIN: f64 = 1e-9;
/// Damping divisor after an accepted step.
pub const LAMBDA_DOWN: f64 = 3.0;
/// Damping multiplier after a rejected step.
pub const LAMBDA_UP: f64 = 10.0;
/// Rejected steps in a row that end a stage.
pub const MAX_PROPOSALS: u32 = 8;

/// Flag: the next round linearises.
pub const NEED_LIN: u32 = 1;
/// Flag: the next linearisation starts a stage (its cost becomes the stage's cost).
pub const STAGE_START: u32 = 2;
/// Flag: the last decision accepted the candidate.
pub const ACCEPTED: u32 = 4;
/// Flag: every stage is done.
pub const DONE: u32 = 8;

/// What the rule needs of a stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageRule {
    /// Linearisations allowed.
    pub max_iters: u32,
    /// Relative decrease below which the stage ends.
    pub tol: f64,
}

impl From<&Stage> for StageRule {
    fn from(s: &Stage) -> Self {
        StageRule {
            max_iters: s.max_iters as u32,
            tol: s.tol,
        }
    }
}

/// One take's state in the rule.
#[derive(Clone, Debug, PartialEq)]
pub struct Lm {
    /// Current stage (the number of stages once done).
    pub stage: u32,
    /// Linearisations finished in this stage.
    pub iteration: u32,
    /// Rejections in a row at the current linearisation.
    pub proposals: u32,
    /// [`NEED_LIN`], [`STAGE_START`], [`ACCEPTED`], [`DONE`].
    pub flags: u32,
    /// Damping.
    pub lambda: f64,
    /// Cost of the current state under the stage's terms.
    pub cost: f64,
    /// Linearisations in all.
    pub linearizations: u32,
    /// Damped solves (proposals, rejected ones included) in all.
    pub solves: u32,
    /// Per stage: accepted steps, cost at the start and at the end.
    pub stages: Vec<(u32, f64, f64)>,
    /// The decisions in order, 1 accepted and 0 rejected (the first [`HISTORY_BITS`]).
    pub history: Vec<bool>,
}

impl Lm {
    /// The state before the first round.
    pub fn new() -> Self {
        Lm {
            stage: 0,
            iteration: 0,
            proposals: 0,
            flags: NEED_LIN | STAGE_START,
            lambda: LAMBDA_START,
            cost: 0.0,
            linearizations: 0,
            solves: 0,
            stages: Vec::new(),
            history: Vec::new(),
        }
    }

    /// Whether the fit is over.
    pub fn done(&self) -> bool {
        self.flags & DONE != 0
    }

    /// Records a linearisation whose cost is `cost`.
    pub fn linearized(&mut self, cost: f64) {
        self.linearizations += 1;
        if self.flags & STAGE_START != 0 {
            self.cost = cost;
            self.stages.push((0, cost, cost));
        }
        self.flags &= !(NEED_LIN | STAGE_START);
    }

    /// Applies the rule to a candidate of cost `candidate` (+inf when the solve failed) in a fit
    /// with `stages`.
    pub fn decide(&mut self, candidate: f64, stages: &[StageRule]) {
        let rule = stages[self.stage as usize];
        self.solves += 1;
        self.flags &= !ACCEPTED;
        let accept = candidate.is_finite() && candidate < self.cost;
        if self.history.len() < HISTORY_BITS {
            self.history.push(accept);
        }
        let mut end = false;
        if accept {
            let rel = (self.cost - candidate) / self.cost.max(1e-30);
            self.flags |= ACCEPTED;
            self.lambda = (self.lambda / LAMBDA_DOWN).max(LAMBDA_MIN);
            self.cost = candidate;
            self.iteration += 1;
            self.proposals = 0;
            if let Some(s) = self.stages.last_mut() {
                s.0 += 1;
                s.2 = candidate;
            }
            if rel < rule.tol || self.iteration >= rule.max_iters {
                end = true;
            } else {
                self.flags |= NEED_LIN;
            }
        } else {
            self.lambda *= LAMBDA_UP;
            self.proposals += 1;
            if self.proposals >= MAX_PROPOSALS {
                self.iteration += 1;
                end = true;
            }
        }
        if end {
            self.stage += 1;
            self.iteration = 0;
            self.proposals = 0;
            self.lambda = LAMBDA_START;
            if self.stage as usize >= stages.len() {
                self.flags |= DONE;
            } else {
                self.flags |= NEED_LIN | STAGE_START;
            }
        }
    }
}

impl Default for Lm {
    fn default() -> Self {
        Lm::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rule_accepts_rejects_and_ends_stages() {
        let stages = [
            StageRule {
                max_iters: 2,
                tol: 1e-3,
            },
            StageRule {
                max_iters: 5,
                tol: 0.0,
            },
        ];
        let mut s = Lm::new();
        s.linearized(100.0);
        assert_eq!(s.cost, 100.0);
        s.decide(90.0, &stages);
        assert!(s.flags & ACCEPTED != 0 && s.flags & NEED_LIN != 0);
        assert!((s.lambda - LAMBDA_START / 3.0).abs() < 1e-18);
        s.linearized(90.0);
        s.decide(f64::NAN, &stages);
        assert_eq!(s.flags & (ACCEPTED | NEED_LIN), 0);
        s.decide(80.0, &stages);
        // Second linearisation of stage 0: max_iters reached.
        assert_eq!(s.stage, 1);
        assert!(s.flags & STAGE_START != 0 && s.flags & ACCEPTED != 0);
        assert_eq!(s.lambda, LAMBDA_START);
        s.linearized(85.0);
        for _ in 0..MAX_PROPOSALS {
            s.decide(86.0, &stages);
        }
        assert!(s.done());
        assert_eq!(s.stages, vec![(2, 100.0, 80.0), (0, 85.0, 85.0)]);
        assert_eq!(s.history[..3], [true, false, true]);
        assert_eq!(s.linearizations, 3);
        assert_eq!(s.solves, 3 + MAX_PROPOSALS);
    }
}
