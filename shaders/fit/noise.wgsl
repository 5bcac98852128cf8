// The views' noise scales per keypoint group (twin of fit::noise), for the takes whose stage
// starts this round (their first linearisation of the stage) and estimates them, before
// `fit/linearize`; the scales hold for the rest of the stage, and later stages that do not
// estimate keep them:
// - `clear` (one workgroup per take) zeroes the take's histograms;
// - `histogram` (one workgroup per frame) bins every 2D observation's normalised residual
//   |r| / (sigma_2d x width / 1920) at the state into its (view, group) histogram: integer atomics,
//   so the counts, and everything after them, do not depend on the order of the frames;
// - `scales` (one workgroup per take) takes each histogram's median and writes the scales: the
//   median over the geometric mean of the group's medians, shrunk towards 1 by NOISE_DEADBAND
//   and clamped (1 without enough samples, or with the option off); then the groups' levels
//   (with `noise_level`: that geometric mean over NOISE_RAYLEIGH_MEDIAN, 1 within
//   NOISE_LEVEL_DEADBAND and fading in beyond it, at least NOISE_LEVEL_MIN), which divide the
//   smoothness sigmas.
// #include rotation.wgsl
// #include camera.wgsl
// #include fit/frame.wgsl
// #include fit/kinematics.wgsl
// #include fit/terms.wgsl
// #include fit/prior.wgsl

@group(0) @binding(0) var<uniform> params: FitParams;
@group(0) @binding(1) var<storage, read> takes: array<TakeInfo>;
@group(0) @binding(2) var<storage, read> stages: array<StageInfo>;
@group(0) @binding(3) var<storage, read> lm: array<LmState>;
@group(0) @binding(4) var<storage, read> lists: array<u32>;
@group(0) @binding(5) var<storage, read> model: array<f32>;
@group(0) @binding(6) var<storage, read> tables: array<u32>;
@group(0) @binding(7) var<storage, read> xs: array<f32>;
@group(0) @binding(8) var<storage, read> obs: array<f32>;
@group(0) @binding(9) var<storage, read> cams: array<Cam>;
@group(0) @binding(10) var<storage, read_write> jac: array<f32>;
@group(0) @binding(11) var<storage, read_write> noise: array<f32>;
@group(0) @binding(12) var<storage, read_write> hist: array<atomic<u32>>;

// Adds an observation of normalised residual e to histogram h, split between the two nearest
// bin centres in units of 1 / NOISE_QUANT (fit::noise::split).
fn noise_add(h: u32, e: f32) {
    let base = h * NOISE_BINS;
    let l = log2(max(e, NOISE_E_MIN));
    let x = (l - NOISE_LOG2_MIN) / (NOISE_LOG2_MAX - NOISE_LOG2_MIN) * f32(NOISE_BINS) - 0.5;
    if (x <= 0.0) {
        atomicAdd(&hist[base], NOISE_QUANT);
        return;
    }
    if (x >= f32(NOISE_BINS - 1u)) {
        atomicAdd(&hist[base + NOISE_BINS - 1u], NOISE_QUANT);
        return;
    }
    let b = floor(x);
    let hi = u32(floor((x - b) * f32(NOISE_QUANT) + 0.5));
    atomicAdd(&hist[base + u32(b)], NOISE_QUANT - hi);
    if (hi > 0u) {
        atomicAdd(&hist[base + u32(b) + 1u], hi);
    }
}

// The median of histogram h (fit::noise::median), or -1 under NOISE_MIN_SAMPLES.
fn hist_median(h: u32) -> f32 {
    let base = h * NOISE_BINS;
    var n = 0u;
    for (var b = 0u; b < NOISE_BINS; b++) {
        n += atomicLoad(&hist[base + b]);
    }
    if (n < NOISE_MIN_SAMPLES * NOISE_QUANT) {
        return -1.0;
    }
    let half = 0.5 * f32(n);
    var below = 0.0;
    for (var b = 0u; b < NOISE_BINS; b++) {
        let c = f32(atomicLoad(&hist[base + b]));
        if (c > 0.0 && below + c >= half) {
            let frac = (half - below) / c;
            return exp2(NOISE_LOG2_MIN
                + (f32(b) + frac) * (NOISE_LOG2_MAX - NOISE_LOG2_MIN) / f32(NOISE_BINS));
        }
        below += c;
    }
    return -1.0;
}

var<workgroup> wg_estimates: u32;

// Whether take k estimates its scales this round (its stage starts and is one that estimates),
// uniform across the workgroup.
fn estimates_now(k: u32, lid: u32) -> bool {
    if (lid == 0u) {
        wg_estimates = 0u;
        if ((lm[k].flags & STAGE_START) != 0u && stage_of(k).estimate_noise != 0u) {
            wg_estimates = 1u;
        }
    }
    return workgroupUniformLoad(&wg_estimates) != 0u;
}

// Workgroup g of a dispatch over the takes being linearised: (take, 1) if that take estimates
// its scales this round, else (0, 0); uniform across the workgroup.
fn estimating_take(g: u32, lid: u32) -> vec2<u32> {
    let ts = uniform_take_slot(LIST_LIN, g, lid);
    if (ts.y == 0u) {
        return ts;
    }
    if (!estimates_now(ts.x, lid)) {
        return vec2<u32>(0u, 0u);
    }
    return ts;
}

@compute @workgroup_size(WG)
fn clear(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) lid: u32) {
    let ts = estimating_take(group_index(wg, nwg), lid);
    if (ts.y == 0u) {
        return;
    }
    let tk = takes[ts.x];
    let n = tk.views * NOISE_GROUPS * NOISE_BINS;
    for (var i = lid; i < n; i += WG) {
        atomicStore(&hist[tk.noise0 * NOISE_BINS + i], 0u);
    }
}

@compute @workgroup_size(WG)
fn histogram(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let slot = uniform_frame_slot(LIST_LIN, wg, nwg, lid);
    if (slot.w == 0u || params.noise_scales == 0u) {
        return;
    }
    if (!estimates_now(slot.x, lid)) {
        return;
    }
    let k = slot.x;
    let t = slot.y;
    kinematics(k, t, slot.z, lid, false);
    let tk = takes[k];
    let base = tk.data0 + t * obs_stride(k);
    for (var i = lid; i < tk.views * NUM_KEYPOINTS; i += WG) {
        let v = i / NUM_KEYPOINTS;
        let kp = i % NUM_KEYPOINTS;
        let o = base + i * 3u;
        if (obs[o + 2u] <= 0.0) {
            continue;
        }
        let c = cam_of(k, v, t);
        let p = cam_project(c, point_pos(k, kp));
        if (!p.ok) {
            continue;
        }
        let r = p.uv - vec2<f32>(obs[o], obs[o + 1u]);
        let e = length(r) / (params.sigma_2d_px * cam_long_side(c) / 1920.0);
        var g = 0u;
        if (kp >= HAND_FIRST) {
            g = 1u;
        }
        noise_add(tk.noise0 + v * NOISE_GROUPS + g, e);
    }
}

var<workgroup> wg_med: array<f32, NOISE_MAX_PAIRS>;
var<workgroup> wg_mean: array<f32, NOISE_GROUPS>;

// A log scale l shrunk towards 0 by ln(NOISE_DEADBAND) (fit::noise::shrink).
fn noise_shrink(l: f32) -> f32 {
    return sign(l) * max(abs(l) - log(NOISE_DEADBAND), 0.0);
}

// A log level: 0 within ln(NOISE_LEVEL_DEADBAND) of 0, beyond it l - b^2 / l
// (fit::noise::shrink_level).
fn noise_shrink_level(l: f32) -> f32 {
    let b = log(NOISE_LEVEL_DEADBAND);
    if (abs(l) <= b) {
        return 0.0;
    }
    return l - b * b / l;
}

@compute @workgroup_size(WG)
fn scales(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let ts = estimating_take(group_index(wg, nwg), lid);
    if (ts.y == 0u) {
        return;
    }
    let tk = takes[ts.x];
    let n = tk.views * NOISE_GROUPS;
    for (var i = lid; i < n; i += WG) {
        var m = -1.0;
        if (params.noise_scales != 0u) {
            m = hist_median(tk.noise0 + i);
        }
        wg_med[i] = m;
    }
    workgroupBarrier();
    if (lid < NOISE_GROUPS) {
        var s = 0.0;
        var c = 0u;
        for (var v = 0u; v < tk.views; v++) {
            let m = wg_med[v * NOISE_GROUPS + lid];
            if (m > 0.0) {
                s += log(m);
                c += 1u;
            }
        }
        // A single view has no relative scale, but has a level.
        var need = 2u;
        if (params.noise_level != 0u) {
            need = 1u;
        }
        var mean = 1e30;
        var level = 0.0;
        if (c >= need) {
            mean = s / f32(c);
            if (params.noise_level != 0u) {
                level = noise_shrink_level(mean - log(NOISE_RAYLEIGH_MEDIAN));
            }
        }
        wg_mean[lid] = mean;
        noise[tk.noise0 + n + lid] = clamp(exp(level), NOISE_LEVEL_MIN, NOISE_SCALE_MAX);
    }
    workgroupBarrier();
    for (var i = lid; i < n; i += WG) {
        let m = wg_med[i];
        let g = i % NOISE_GROUPS;
        let mean = wg_mean[g];
        var scale = 1.0;
        if (m > 0.0 && mean < 1e29) {
            let l = noise_shrink(log(m) - mean);
            scale = clamp(exp(l), NOISE_SCALE_MIN, NOISE_SCALE_MAX);
        }
        noise[tk.noise0 + i] = scale;
    }
}
