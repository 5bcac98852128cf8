// PCG scalars, on the device so that iterations need no readback: one workgroup finishes the two
// dot products of pcg_reduce.wgsl, then thread 0 applies the recurrence of `params.mode`:
// - MODE_INIT (dots r.z, r.r of the initial residual): rz, |b|^2; done if b = 0;
// - MODE_ALPHA (dots p.q, -): alpha = rz / p.q and one more iteration, unless done or failed;
// - MODE_BETA (dots r.z, r.r after the update): the relative residual; done below tol, else
//   beta = r.z / rz and rz = r.z;
// - MODE_PRED (dots x.g, x.Hx): the predicted decrease -x.g - x.Hx / 2.
// Once done (or failed) alpha = beta = 0, so further recorded iterations leave x unchanged.
// #include fit/pcg.wgsl

@group(0) @binding(0) var<uniform> params: PcgParams;
@group(0) @binding(1) var<storage, read> dots: array<f32>;
@group(0) @binding(2) var<storage, read_write> scalars: array<f32>;

const MODE_INIT: u32 = 0u;
const MODE_ALPHA: u32 = 1u;
const MODE_BETA: u32 = 2u;
const MODE_PRED: u32 = 3u;

fn stopped() -> bool {
    return scalars[S_DONE] != 0.0 || scalars[S_STATUS] != STATUS_OK;
}

fn recurrence(d: vec2<f32>) {
    switch params.mode {
        case MODE_INIT: {
            scalars[S_RZ] = d.x;
            scalars[S_BB] = d.y;
            scalars[S_RES] = select(1.0, 0.0, d.y == 0.0);
            scalars[S_DONE] = select(0.0, 1.0, d.y == 0.0);
            scalars[S_ITERS] = 0.0;
        }
        case MODE_ALPHA: {
            scalars[S_ALPHA] = 0.0;
            if (!stopped()) {
                if (d.x > 0.0 && d.x < 3.0e38) {
                    scalars[S_ALPHA] = scalars[S_RZ] / d.x;
                    scalars[S_ITERS] += 1.0;
                } else {
                    scalars[S_STATUS] = STATUS_BREAKDOWN;
                }
            }
        }
        case MODE_BETA: {
            scalars[S_BETA] = 0.0;
            if (!stopped()) {
                let res = sqrt(d.y / scalars[S_BB]);
                scalars[S_RES] = res;
                if (res < params.tol) {
                    scalars[S_DONE] = 1.0;
                } else {
                    scalars[S_BETA] = d.x / scalars[S_RZ];
                    scalars[S_RZ] = d.x;
                }
            }
        }
        default: {
            scalars[S_PRED] = -d.x - 0.5 * d.y;
        }
    }
}

@compute @workgroup_size(REDUCE)
fn main(@builtin(local_invocation_index) li: u32) {
    var s = vec2<f32>(0.0);
    for (var g = li; g < params.groups; g += REDUCE) {
        s += vec2<f32>(dots[2u * g], dots[2u * g + 1u]);
    }
    red[li] = s;
    tree_sum(li, REDUCE);
    if (li == 0u) {
        recurrence(red[0]);
    }
}
