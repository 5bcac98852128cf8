// The Levenberg-Marquardt rule (twin of fit::lm::Lm::decide; the constants come from fit/lm.rs
// through gen/fit.wgsl). Used by fit/lm.wgsl and its test kernel fit/lm_check.wgsl.

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// The rule's decision on the state's candidate (`s.candidate`, whose step promised
// `s.predicted`) in stage `rule` of a fit with `n_stages` stages.
fn decide(state: LmState, rule: StageInfo, n_stages: u32) -> LmState {
    var s = state;
    let c = s.candidate;
    s.solves += 1u;
    s.flags &= ~ACCEPTED;
    var decision = DECIDE_REJECT;
    var rel = -1.0;
    var promised = 0.0;
    if (is_finite(c)) {
        rel = (s.cost - c) / max(s.cost, 1e-30);
        promised = s.predicted / max(s.cost, 1e-30);
        if (rel > rule.tol) {
            decision = DECIDE_ACCEPT;
        } else if (rel > -STALL && promised <= rule.tol) {
            decision = DECIDE_STALL;
        }
    }
    if (s.history_len < HISTORY_LEN) {
        s.history[s.history_len / 16u] |= decision << (2u * (s.history_len % 16u));
        s.history_len += 1u;
    }
    if (decision == DECIDE_ACCEPT || (decision == DECIDE_STALL && rel > 0.0)) {
        s.flags |= ACCEPTED;
        s.cost = c;
        s.stage_iters[s.stage] += 1u;
        s.stage_cost_end[s.stage] = c;
    }
    var end = false;
    if (decision == DECIDE_ACCEPT) {
        // The gain ratio: how much of its promise the step kept.
        let rho = rel / promised;
        if (rho > RHO_GOOD) {
            s.lambda = max(s.lambda / LAMBDA_DOWN, LAMBDA_MIN);
        } else if (rho < RHO_POOR) {
            s.lambda *= LAMBDA_POOR;
        }
        s.iteration += 1u;
        s.proposals = 0u;
        end = s.iteration >= rule.max_iters;
        if (!end) {
            s.flags |= NEED_LIN;
        }
    } else if (decision == DECIDE_STALL) {
        end = true;
    } else {
        s.lambda *= LAMBDA_UP;
        s.proposals += 1u;
        end = s.proposals >= MAX_PROPOSALS;
    }
    if (end) {
        s.stage += 1u;
        s.iteration = 0u;
        s.proposals = 0u;
        s.lambda = LAMBDA_START;
        if (s.stage >= n_stages) {
            s.flags |= DONE;
        } else {
            s.flags |= NEED_LIN | STAGE_START;
        }
    }
    return s;
}

