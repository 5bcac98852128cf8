// The Levenberg-Marquardt rule on the device (twin of fit::lm::Lm::decide; its constants come from
// fit/lm.rs through gen/fit.wgsl), then the next round's work lists. One workgroup for the batch:
// every take still fitting decides on its candidate's cost; then thread 0 lists, in take order,
// the takes whose candidate was accepted (this round's copy), the takes still fitting (the next
// round's solve) and those of them that linearise next, with their frame prefix sums and the
// indirect dispatch arguments, so that takes that are done cost no work.
// #include fit/frame.wgsl
// #include fit/rule.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read_write> lm: array<LmState>;
@group(0) @binding(4) var<storage, read_write> lists: array<u32>;
@group(0) @binding(5) var<storage, read_write> args: array<u32>;
// Per take, the cost after each recorded decision (HISTORY_LEN floats per take).
@group(0) @binding(6) var<storage, read_write> costs: array<f32>;

const WG_L: u32 = 256u;

// Take k decides on its candidate (lm[k].candidate).
fn decide_take(k: u32) {
    let s = lm[k];
    let d = decide(s, stages[s.stage], params.stages);
    if (s.history_len < d.history_len) {
        costs[k * HISTORY_LEN + s.history_len] = d.cost;
    }
    lm[k] = d;
}

// Indirect arguments for `groups` workgroups, split over x and y within the device's limit.
fn set_args(slot: u32, groups: u32) {
    var x = groups;
    var y = 1u;
    if (groups > params.max_groups) {
        y = (groups + params.max_groups - 1u) / params.max_groups;
        x = (groups + y - 1u) / y;
    }
    if (groups == 0u) {
        x = 0u;
    }
    args[slot] = x;
    args[slot + 1u] = y;
    args[slot + 2u] = 1u;
}

fn push(l: u32, k: u32) {
    let b = list_base(l);
    let n = lists[b];
    lists[b + 1u + n] = k;
    let p = lists[b + 1u + params.takes + n];
    lists[b + 1u + params.takes + n + 1u] = p + takes[k].frames;
    lists[b] = n + 1u;
}

@compute @workgroup_size(WG_L)
fn main(@builtin(local_invocation_index) lid: u32) {
    for (var k = lid; k < params.takes; k += WG_L) {
        if ((lm[k].flags & DONE) == 0u) {
            decide_take(k);
        }
    }
    storageBarrier();
    if (lid != 0u) {
        return;
    }
    for (var l = 0u; l < NUM_LISTS; l++) {
        lists[list_base(l)] = 0u;
        lists[list_base(l) + 1u + params.takes] = 0u;
    }
    for (var k = 0u; k < params.takes; k++) {
        let flags = lm[k].flags;
        if ((flags & ACCEPTED) != 0u) {
            push(LIST_COPY, k);
        }
        if ((flags & DONE) != 0u) {
            // Done: copied at most once more, then no work.
            lm[k].flags = flags & ~ACCEPTED;
            continue;
        }
        push(LIST_SOLVE, k);
        if ((flags & NEED_LIN) != 0u) {
            push(LIST_LIN, k);
        }
    }
    let nl = list_count(LIST_LIN);
    let ns = list_count(LIST_SOLVE);
    let nc = list_count(LIST_COPY);
    set_args(ARG_LIN_FRAMES, list_prefix(LIST_LIN, nl));
    set_args(ARG_LIN_TAKES, nl);
    set_args(ARG_SOLVE_FRAMES, list_prefix(LIST_SOLVE, ns));
    set_args(ARG_SOLVE_TAKES, ns);
    set_args(ARG_SOLVE_UNITS, 2u * ns);
    set_args(ARG_COPY_FRAMES, list_prefix(LIST_COPY, nc));
}
