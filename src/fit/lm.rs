//! The Levenberg-Marquardt rule of the fit, as a state machine per take: defined once here and
//! applied by the CPU engine; the GPU engine runs the same rule on the device (`decide` in
//! `shaders/fit/lm.wgsl`, whose constants are generated from the ones below), and a test checks
//! that both take the same decisions.
//!
//! A take's fit is a sequence of rounds. Each round: if [`NEED_LIN`], linearise at the current
//! state under the stage's terms (at a stage start, that linearisation's cost becomes the stage's
//! cost); solve the damped system with the current lambda; evaluate the candidate's cost; then
//! [`Lm::decide`]:
//! with rel = (cost - candidate) / cost the candidate's relative decrease and pred = predicted /
//! cost the decrease the damped model promised for the step (System::model_decrease):
//! - rel > the stage's tolerance: the step is accepted ([`ACCEPTED`]: the candidate becomes the
//!   state) and the next round linearises, unless the stage has had its `max_iters`
//!   linearisations, which ends it; the damping follows the gain ratio rel / pred: above 0.75
//!   lambda = max(lambda / 3, 1e-9), below 0.25 lambda *= 2, else it stays;
//! - -1e-6 < rel <= tolerance and pred <= tolerance (a stall: the cost no longer moves and the
//!   model promises no more): the stage ends, keeping the candidate when it is lower;
//! - otherwise (an increase, a step that fell short of a larger promise, or a failed solve) the
//!   step is rejected, lambda *= 10, and the next round solves again at the same linearisation;
//!   after 8 rejections in a row the stage ends.
//!
//! The stall band makes the decisions the same in f32 (GPU) and f64 (CPU): a decision only
//! depends on which side of the tolerance or of -1e-6 a relative decrease falls, never on the sign
//! of a difference within rounding noise. The promise keeps a step that merely missed (the cost
//! unmoved while the model promised a real decrease: too little damping) from ending a stage that
//! still has progress to make.
//!
//! A stage end moves to the next stage (lambda back to 1e-4, linearise, new cost) or, after the
//! last, to [`DONE`].

use super::options::Stage;

/// Largest number of stages a fit may have.
pub const MAX_STAGES: usize = 8;
/// Decisions kept in the history (2 bits each on the GPU).
pub const HISTORY_LEN: usize = 128;
/// Damping at the start of every stage.
pub const LAMBDA_START: f64 = 1e-4;
/// Smallest damping.
pub const LAMBDA_MIN: f64 = 1e-9;
/// Damping divisor after an accepted step that kept most of its promise (gain ratio above
/// [`RHO_GOOD`]).
pub const LAMBDA_DOWN: f64 = 3.0;
/// Gain ratio (actual over promised decrease) above which an accepted step lowers the damping.
pub const RHO_GOOD: f64 = 0.75;
/// Gain ratio below which an accepted step raises the damping (by [`LAMBDA_POOR`]).
pub const RHO_POOR: f64 = 0.25;
/// Damping multiplier after an accepted step that kept little of its promise.
pub const LAMBDA_POOR: f64 = 2.0;
/// Damping multiplier after a rejected step.
pub const LAMBDA_UP: f64 = 10.0;
/// Rejected steps in a row that end a stage.
pub const MAX_PROPOSALS: u32 = 8;
/// Relative cost increases below this count as a stall, not a rejection.
pub const STALL: f64 = 1e-6;

/// A decision of the rule, as the history records it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decision {
    /// Accepted; the stage goes on.
    Accept,
    /// The cost no longer moves: the stage ends (the candidate kept when lower).
    Stall,
    /// Rejected; lambda rises.
    Reject,
}

impl Decision {
    /// Its code in the GPU's history (2 bits).
    pub fn code(self) -> u32 {
        match self {
            Decision::Reject => 0,
            Decision::Accept => 1,
            Decision::Stall => 2,
        }
    }

    /// From a history code.
    pub fn from_code(c: u32) -> Self {
        match c {
            1 => Decision::Accept,
            2 => Decision::Stall,
            _ => Decision::Reject,
        }
    }

    /// One character: `+` accept, `=` stall, `-` reject.
    pub fn symbol(self) -> char {
        match self {
            Decision::Accept => '+',
            Decision::Stall => '=',
            Decision::Reject => '-',
        }
    }
}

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
    /// The decisions in order (the first [`HISTORY_LEN`]).
    pub history: Vec<Decision>,
    /// Per recorded decision, what it was made on: (relative decrease, relative promise, the
    /// stage's tolerance). Kept by the CPU engine; empty for a fit read back from the GPU.
    pub margins: Vec<(f64, f64, f64)>,
    /// Per recorded decision, the state's cost after it (both engines).
    pub costs: Vec<f64>,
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
            margins: Vec::new(),
            costs: Vec::new(),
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

    /// Applies the rule to a candidate of cost `candidate` (+inf when the solve failed) whose step
    /// the damped model promised to lower the cost by `predicted`, in a fit with `stages`.
    pub fn decide(&mut self, candidate: f64, predicted: f64, stages: &[StageRule]) {
        let rule = stages[self.stage as usize];
        self.solves += 1;
        self.flags &= !ACCEPTED;
        let rel = if candidate.is_finite() {
            (self.cost - candidate) / self.cost.max(1e-30)
        } else {
            f64::NEG_INFINITY
        };
        let promised = predicted / self.cost.max(1e-30);
        let decision = if rel > rule.tol {
            Decision::Accept
        } else if rel > -STALL && promised <= rule.tol {
            Decision::Stall
        } else {
            Decision::Reject
        };
        if self.history.len() < HISTORY_LEN {
            self.history.push(decision);
            self.margins.push((rel, promised, rule.tol));
        }
        let keep = decision == Decision::Accept || (decision == Decision::Stall && rel > 0.0);
        if keep {
            self.flags |= ACCEPTED;
            self.cost = candidate;
            if let Some(s) = self.stages.last_mut() {
                s.0 += 1;
                s.2 = candidate;
            }
        }
        if self.costs.len() < self.history.len() {
            self.costs.push(self.cost);
        }
        let end = match decision {
            Decision::Accept => {
                // The gain ratio: how much of its promise the step kept.
                let rho = rel / promised;
                if rho > RHO_GOOD {
                    self.lambda = (self.lambda / LAMBDA_DOWN).max(LAMBDA_MIN);
                } else if rho < RHO_POOR {
                    self.lambda *= LAMBDA_POOR;
                }
                self.iteration += 1;
                self.proposals = 0;
                let end = self.iteration >= rule.max_iters;
                if !end {
                    self.flags |= NEED_LIN;
                }
                end
            }
            Decision::Stall => true,
            Decision::Reject => {
                self.lambda *= LAMBDA_UP;
                self.proposals += 1;
                self.proposals >= MAX_PROPOSALS
            }
        };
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

    /// Per stage, the cost at its start and after each step it kept, replayed from the recorded
    /// decisions and costs with the stages' rules (complete while the fit made at most
    /// [`HISTORY_LEN`] decisions; later steps are not recorded).
    pub fn stage_costs(&self, rules: &[StageRule]) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = self.stages.iter().map(|s| vec![s.1]).collect();
        let (mut stage, mut iteration, mut proposals) = (0usize, 0u32, 0u32);
        for (d, &c) in self.history.iter().zip(&self.costs) {
            let (Some(costs), Some(rule)) = (out.get_mut(stage), rules.get(stage)) else {
                break;
            };
            let before = *costs.last().expect("a stage starts with its cost");
            let end = match d {
                Decision::Accept => {
                    costs.push(c);
                    iteration += 1;
                    proposals = 0;
                    iteration >= rule.max_iters
                }
                Decision::Stall => {
                    if c != before {
                        costs.push(c);
                    }
                    true
                }
                Decision::Reject => {
                    proposals += 1;
                    proposals >= MAX_PROPOSALS
                }
            };
            if end {
                stage += 1;
                iteration = 0;
                proposals = 0;
            }
        }
        out
    }

    /// Whether recorded decision `i` was made on a value within `slack` (relative) of one of the
    /// rule's thresholds (the tolerance for the decrease and the promise, -1e-6 for the
    /// decrease): a decision that rounding (f32 against f64) can flip.
    pub fn near_threshold(&self, i: usize, slack: f64) -> bool {
        let Some(&(rel, promised, tol)) = self.margins.get(i) else {
            return false;
        };
        let near = |v: f64, t: f64| (v - t).abs() <= slack * t.abs().max(STALL);
        near(rel, tol) || near(rel, -STALL) || near(promised, tol)
    }

    /// The history as a string of [`Decision::symbol`]s.
    pub fn history_text(&self) -> String {
        self.history.iter().map(|d| d.symbol()).collect()
    }

    /// Appends the record of a later run of the rule (further stages from this one's result):
    /// its stages, decisions and counts after these.
    pub fn append(&mut self, later: Lm) {
        self.stage += later.stage;
        self.iteration = later.iteration;
        self.proposals = later.proposals;
        self.flags = later.flags;
        self.lambda = later.lambda;
        self.cost = later.cost;
        self.linearizations += later.linearizations;
        self.solves += later.solves;
        self.stages.extend(later.stages);
        let room = HISTORY_LEN.saturating_sub(self.history.len());
        self.history.extend(later.history.into_iter().take(room));
        self.margins.extend(later.margins.into_iter().take(room));
        self.costs.extend(later.costs.into_iter().take(room));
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
        s.decide(90.0, 10.0, &stages);
        assert!(s.flags & ACCEPTED != 0 && s.flags & NEED_LIN != 0);
        assert!((s.lambda - LAMBDA_START / 3.0).abs() < 1e-18);
        s.linearized(90.0);
        s.decide(f64::NAN, f64::NAN, &stages);
        assert_eq!(s.flags & (ACCEPTED | NEED_LIN), 0);
        s.decide(80.0, 10.0, &stages);
        // Second linearisation of stage 0: max_iters reached.
        assert_eq!(s.stage, 1);
        assert!(s.flags & STAGE_START != 0 && s.flags & ACCEPTED != 0);
        assert_eq!(s.lambda, LAMBDA_START);
        s.linearized(85.0);
        for _ in 0..MAX_PROPOSALS {
            s.decide(86.0, 1.0, &stages);
        }
        assert!(s.done());
        assert_eq!(s.stages, vec![(2, 100.0, 80.0), (0, 85.0, 85.0)]);
        assert_eq!(s.history_text(), "+-+--------");
        assert_eq!(s.linearizations, 3);
        assert_eq!(s.solves, 3 + MAX_PROPOSALS);
        // A stall (a change within the band) ends the stage, keeping a lower candidate.
        let mut s = Lm::new();
        s.linearized(100.0);
        s.decide(100.0 - 1e-5, 1e-5, &stages);
        assert_eq!((s.stage, s.flags & ACCEPTED), (1, ACCEPTED));
        s.linearized(50.0);
        s.decide(50.0 * (1.0 + 1e-7), 0.0, &stages);
        assert!(s.done() && s.flags & ACCEPTED == 0);
        assert_eq!(s.history_text(), "==");
        // An unmoved cost where the model promised more is a miss, not a stall: rejected, the
        // damping rises and the stage goes on.
        let mut s = Lm::new();
        s.linearized(100.0);
        s.decide(100.0 - 1e-5, 1.0, &stages);
        assert_eq!((s.stage, s.flags & ACCEPTED, s.proposals), (0, 0, 1));
        assert!((s.lambda - LAMBDA_START * LAMBDA_UP).abs() < 1e-15);
        s.decide(99.0, 2.0, &stages);
        assert_eq!(s.history_text(), "-+");
        // That step kept half its promise: the damping stays; one that keeps a tenth doubles it.
        assert!((s.lambda - LAMBDA_START * LAMBDA_UP).abs() < 1e-15);
        let mut s = Lm::new();
        s.linearized(100.0);
        s.decide(90.0, 100.0, &stages);
        assert!((s.lambda - LAMBDA_START * LAMBDA_POOR).abs() < 1e-15);
    }
}
