//! The GPU fitting engine against the CPU reference (keypoint offsets included): the normal
//! equations of one linearisation,
//! the exact solve's candidate, the dense kernels, the rule's twin on the device, batches that give
//! the same fits as single takes bit for bit, and the engine's counters.

mod common;

use common::Need;

use ehm_gpu::backend::gpu::fit::Engine;
use ehm_gpu::fit::layout::FRAME_DIM;
use ehm_gpu::fit::system::{self, System};
use ehm_gpu::fit::{
    solve, FitData, FitJob, FitOptions, FitProblem, FitState, PointSet, Stage, StageScope, Terms,
};
use ehm_gpu::model::synth;
use ehm_gpu::progress::Progress;
use ehm_gpu::triangulate::{TriInput, TriOptions};

/// A small synthetic problem and a state near (not at) its truth.
fn problem(frames: usize, views: usize, seed: u64, opts: &FitOptions) -> (FitProblem, FitState) {
    let model = synth::model(0);
    let st = ehm_gpu::synth::generate(
        &model,
        &ehm_gpu::synth::SynthOptions {
            frames,
            views,
            seed,
            ..Default::default()
        },
    )
    .unwrap();
    let (cams, kp, head) = common::synth_inputs(&st);
    let cpu = ehm_gpu::backend::CpuBackend::new();
    let tri = ehm_gpu::pipeline::triangulate(
        &cpu,
        &TriInput {
            cameras: &cams,
            keypoints: kp.view(),
        },
        &TriOptions::default(),
        &Progress::hidden(),
    )
    .unwrap();
    let data = FitData {
        cameras: &cams,
        keypoints: kp.view(),
        tri: Some(&tri),
        head: Some(&head),
        fps: 30.0,
    };
    let mut p = FitProblem::new(&model, &data, opts, None).unwrap();
    // Keypoint calibration offsets of a few centimetres (millimetres on the hands), so every
    // comparison covers them.
    for k in 0..67 {
        let a = if k < 25 { 0.03 } else { 0.008 };
        let f = k as f64;
        p.offsets[k] =
            nalgebra::Vector3::new((1.3 * f).sin(), (0.7 * f + 1.0).cos(), (2.1 * f).sin()) * a;
    }
    let mut s = FitState::from_motion(&st.motion);
    for t in 0..frames {
        for i in 0..159 {
            s.frames[[t, i]] += 0.03 * ((t * 131 + i * 17) as f64).sin();
        }
    }
    s.betas[1] = 0.3;
    (p, s)
}

/// Options with one stage of `scope` over all points.
fn one_stage(scope: StageScope) -> FitOptions {
    FitOptions {
        stages: vec![Stage {
            scope,
            points: PointSet::All,
            max_iters: 3,
            robust_mult: 1.0,
            tol: 0.0,
            // The views' noise scales at its start, as the default last stage does.
            estimate_noise: true,
        }],
        ..FitOptions::default()
    }
}

/// max |a - b| / max |b| over a set of values.
fn rel(a: impl Iterator<Item = f64>, b: impl Iterator<Item = f64>) -> f64 {
    let (mut d, mut m) = (0.0f64, 0.0f64);
    for (x, y) in a.zip(b) {
        let e = (x - y).abs();
        if !e.is_finite() {
            return f64::INFINITY;
        }
        d = d.max(e);
        m = m.max(y.abs());
    }
    d / m.max(1e-12)
}

fn compare_systems(cpu: &System, gpu: &System) {
    let t_n = cpu.frames.len();
    for t in 0..t_n {
        let (c, g) = (&cpu.frames[t], &gpu.frames[t]);
        let rh = rel(g.h.iter().copied(), c.h.iter().copied());
        let rb = rel(g.hb.iter().copied(), c.hb.iter().copied());
        let rg = rel(g.g.iter().copied(), c.g.iter().copied());
        println!("frame {t}: H {rh:.1e}, border {rb:.1e}, g {rg:.1e}");
        assert!(
            rh < 1e-3 && rb < 1e-3 && rg < 1e-3,
            "frame {t}: H {rh}, border {rb}, g {rg}"
        );
    }
    for t in 0..t_n.saturating_sub(1) {
        let r = rel(
            gpu.off[t].iter().flat_map(|m| m.iter().copied()),
            cpu.off[t].iter().flat_map(|m| m.iter().copied()),
        );
        assert!(r < 1e-3, "coupling {t}: {r}");
    }
    let rbb = rel(gpu.hbb.iter().copied(), cpu.hbb.iter().copied());
    let rgb = rel(gpu.gb.iter().copied(), cpu.gb.iter().copied());
    println!(
        "H_bb {rbb:.1e}, g_b {rgb:.1e}, cost {} vs {}",
        gpu.cost, cpu.cost
    );
    assert!(rbb < 1e-3 && rgb < 1e-3, "H_bb {rbb}, g_b {rgb}");
    assert!((gpu.cost - cpu.cost).abs() < 1e-4 * cpu.cost);
}

fn main() {
    let gpu = |name: &str, f: fn()| common::trial(name, &[Need::Gpu], f);
    common::run(vec![
        gpu(
            "one_round_matches_the_cpu_system_and_step",
            one_round_matches_the_cpu_system_and_step,
        ),
        gpu(
            "dense_inverse_matches_the_cpu",
            dense_inverse_matches_the_cpu,
        ),
        gpu("device_rule_is_the_cpu_rule", device_rule_is_the_cpu_rule),
        gpu(
            "batch_fits_equal_single_fits_bit_for_bit",
            batch_fits_equal_single_fits_bit_for_bit,
        ),
        gpu("counters_meet_the_targets", counters_meet_the_targets),
        gpu(
            "a_take_past_the_binding_limit_fails_alone",
            a_take_past_the_binding_limit_fails_alone,
        ),
    ])
}

/// The rule on the device (fit/rule.wgsl through fit/lm_check.wgsl) against fit::lm::Lm::decide
/// on states and candidates around every boundary: accept, stall, reject, failed solves, the
/// last proposal, the last iteration, the last stage.
fn device_rule_is_the_cpu_rule() {
    use ehm_gpu::backend::gpu::fit::pack::{LmState, StageInfo};
    use ehm_gpu::fit::lm::{Lm, StageRule, LAMBDA_START, MAX_PROPOSALS};
    let gpu = common::gpu().unwrap();
    let ctx = &gpu.ctx;
    let rules = [
        StageRule {
            max_iters: 3,
            tol: 1e-3,
        },
        StageRule {
            max_iters: 20,
            tol: 1e-5,
        },
    ];
    let stages: Vec<StageInfo> = rules
        .iter()
        .map(|r| StageInfo {
            max_iters: r.max_iters,
            tol: r.tol as f32,
            ..Default::default()
        })
        .collect();
    // Exactly representable costs, so both sides see the same numbers.
    let cost = 1024.0f64;
    let cands = [
        cost * 0.5,
        cost * (1.0 - 0.002),
        cost * (1.0 - 0.0005),
        cost,
        cost * (1.0 + 1.0 / 1024.0 / 1024.0 / 4.0),
        cost * 1.01,
        f64::INFINITY,
        f64::NAN,
    ];
    // Promised decreases: none, and more than any stage's tolerance (gain ratios from below
    // 0.25 to above 0.75 with the candidates).
    let promises = [0.0, cost / 256.0, cost / 64.0];
    let mut cases = Vec::new();
    for stage in 0..2u32 {
        for iteration in [0u32, rules[stage as usize].max_iters - 1] {
            for proposals in [0u32, MAX_PROPOSALS - 1] {
                for &c in &cands {
                    for &p in &promises {
                        cases.push((stage, iteration, proposals, c, p));
                    }
                }
            }
        }
    }
    let states: Vec<LmState> = cases
        .iter()
        .map(|&(stage, iteration, proposals, c, p)| {
            let mut s = LmState::start();
            s.stage = stage;
            s.iteration = iteration;
            s.proposals = proposals;
            s.flags = 0;
            s.lambda = (LAMBDA_START * 3.0) as f32;
            s.cost = cost as f32;
            s.candidate = c as f32;
            s.predicted = p as f32;
            s.history_len = 0;
            s
        })
        .collect();
    let b_states = ctx.upload("rule states", &states);
    let b_stages = ctx.upload("rule stages", &stages);
    let b_n = ctx.upload("rule counts", &[states.len() as u32, stages.len() as u32]);
    let k = ctx.kernel("fit/lm_check.wgsl", "main").unwrap();
    let mut enc = ctx.encoder();
    ctx.dispatch(&mut enc, &k, &[&b_states, &b_stages, &b_n], 1);
    ctx.submit_wait(enc).unwrap();
    let out: Vec<LmState> = ctx.read(&b_states, 0, states.len() as u64).unwrap();
    for (i, &(stage, iteration, proposals, c, p)) in cases.iter().enumerate() {
        let mut s = Lm::new();
        s.stage = stage;
        s.iteration = iteration;
        s.proposals = proposals;
        s.flags = 0;
        s.lambda = (LAMBDA_START * 3.0) as f32 as f64;
        s.cost = cost;
        s.stages = vec![(0, cost, cost); stage as usize + 1];
        // The device sees the candidate in f32.
        s.decide(c as f32 as f64, p, &rules);
        let g = out[i].to_lm(rules.len());
        let what = format!(
            "stage {stage} iteration {iteration} proposals {proposals} candidate {c} promised {p}"
        );
        assert_eq!(g.history, s.history, "{what}");
        assert_eq!(
            (g.stage, g.iteration, g.proposals, g.flags),
            (s.stage, s.iteration, s.proposals, s.flags),
            "{what}"
        );
        assert!(
            (g.lambda - s.lambda).abs() <= 1e-6 * s.lambda,
            "{what}: lambda {} vs {}",
            g.lambda,
            s.lambda
        );
        if s.cost.is_finite() {
            assert_eq!(g.cost, s.cost, "{what}");
        }
    }
}

/// A batch of takes of different lengths, views and frame rates is fitted exactly like each take on
/// its own: the same states bit for bit, the same decisions and costs (every reduction is per take,
/// in a fixed order).
fn batch_fits_equal_single_fits_bit_for_bit() {
    let gpu = common::gpu().unwrap();
    let opts = FitOptions::default();
    let probs: Vec<(FitProblem, FitState)> = [(7usize, 4usize, 1u64), (4, 3, 2), (9, 4, 3)]
        .iter()
        .map(|&(f, v, s)| problem(f, v, s, &opts))
        .collect();
    let jobs: Vec<FitJob> = probs
        .iter()
        .map(|(p, s)| FitJob {
            problem: p,
            start: s.clone(),
        })
        .collect();
    let batch =
        ehm_gpu::backend::Backend::fit_batch(gpu.as_ref(), &jobs, &Progress::hidden()).unwrap();
    assert!(batch.counters.setup_buffers > 0);
    for (i, job) in jobs.iter().enumerate() {
        let single = ehm_gpu::backend::Backend::fit_batch(
            gpu.as_ref(),
            std::slice::from_ref(job),
            &Progress::hidden(),
        )
        .unwrap()
        .fits
        .pop()
        .unwrap()
        .unwrap();
        let b = batch.fits[i].as_ref().unwrap();
        println!(
            "take {i}: {} / {}",
            b.lm.history_text(),
            single.lm.history_text()
        );
        assert_eq!(b.lm.history, single.lm.history, "take {i}: decisions");
        assert_eq!(b.stages, single.stages, "take {i}: stage costs");
        assert!(b.state == single.state, "take {i}: states differ");
    }
    // A budget too small for two takes splits the batch: the same fits again.
    gpu.set_memory_budget(1);
    let split =
        ehm_gpu::backend::Backend::fit_batch(gpu.as_ref(), &jobs, &Progress::hidden()).unwrap();
    gpu.set_memory_budget(ehm_gpu::backend::gpu::fit::DEFAULT_BUDGET);
    for (i, f) in split.fits.iter().enumerate() {
        assert!(
            f.as_ref().unwrap().state == batch.fits[i].as_ref().unwrap().state,
            "take {i} (split)"
        );
    }
}

/// The counters on takes of two lengths: at most one blocking wait per LM iteration, nothing created
/// after the first iteration, and the bytes read back per wait independent of the take's length.
fn counters_meet_the_targets() {
    use ehm_gpu::backend::gpu::fit::pack::LmState;
    // Its own device, so that no other trial's work is counted.
    let req = ehm_gpu::backend::gpu::AdapterRequest::from_env(true).unwrap();
    let gpu = ehm_gpu::backend::GpuBackend::new(&req).unwrap();
    // One engine run per take: without the keypoint calibration (12 frames are calibrated by
    // default), whose rounds re-run the last stage in the same call, each run with its own
    // setup and result read-back.
    let opts = FitOptions {
        keypoint_calibration: ehm_gpu::fit::Calibration::Off,
        ..Default::default()
    };
    let mut per_wait = Vec::new();
    for frames in [6usize, 12] {
        let (p, s) = problem(frames, 4, 4, &opts);
        let job = FitJob {
            problem: &p,
            start: s,
        };
        let c = ehm_gpu::backend::Backend::fit_batch(&gpu, &[job], &Progress::hidden())
            .unwrap()
            .counters;
        println!("{frames} frames: {c:?}");
        assert!(
            c.host_waits <= c.lm_iterations,
            "{} waits for {} iterations",
            c.host_waits,
            c.lm_iterations
        );
        assert_eq!((c.buffers_created, c.bind_groups_created), (0, 0));
        // Every wait reads the rule states back, plus the final state, the take's cost trace
        // and its 4 views' noise scales and 2 noise levels once.
        let state_bytes = ((frames * FRAME_DIM
            + 16
            + ehm_gpu::fit::lm::HISTORY_LEN
            + ehm_gpu::fit::noise::len(4))
            * 4) as u64;
        assert_eq!(c.result_bytes_read_back, state_bytes);
        assert_eq!((c.bytes_read_back - state_bytes) % (c.host_waits - 1), 0);
        per_wait.push((c.bytes_read_back - state_bytes) / (c.host_waits - 1));
        assert!(
            c.device_bytes / frames as u64 <= 200 * 1024,
            "{} bytes per frame",
            c.device_bytes / frames as u64
        );
    }
    assert_eq!(per_wait[0], per_wait[1]);
    assert_eq!(per_wait[0], std::mem::size_of::<LmState>() as u64);
}

/// A take longer than the device's binding limit fails with a clear error and the other takes
/// of the batch are fitted.
fn a_take_past_the_binding_limit_fails_alone() {
    let gpu = common::gpu().unwrap();
    let limit = gpu.ctx.max_binding();
    let per_frame = (ehm_gpu::fit::layout::PACKED_DIM * 4) as u64;
    let frames = (limit / per_frame) as usize + 1;
    if frames > 40_000 {
        println!(
            "the binding limit ({limit} bytes) allows {frames} frames: not worth building the take"
        );
        return;
    }
    let opts = FitOptions::default();
    let (small, s0) = problem(3, 3, 5, &opts);
    let (big, s1) = problem(frames, 2, 5, &opts);
    let jobs = [
        FitJob {
            problem: &small,
            start: s0,
        },
        FitJob {
            problem: &big,
            start: s1,
        },
    ];
    let out =
        ehm_gpu::backend::Backend::fit_batch(gpu.as_ref(), &jobs, &Progress::hidden()).unwrap();
    assert!(out.fits[0].is_ok());
    let e = out.fits[1].as_ref().unwrap_err().to_string();
    assert!(e.contains("binding") && e.contains("--backend cpu"), "{e}");
}

fn one_round_matches_the_cpu_system_and_step() {
    let gpu = common::gpu().unwrap();
    for (scope, frames) in [
        (StageScope::All, 5),
        (StageScope::All, 1),
        (StageScope::Pose, 4),
        (StageScope::Body, 3),
        (StageScope::Root, 2),
    ] {
        let opts = one_stage(scope);
        let (p, start) = problem(frames, 4, 1, &opts);
        let job = FitJob {
            problem: &p,
            start: start.clone(),
        };
        let engine = Engine::new(&gpu.ctx, &[&job]).unwrap();
        let lm = engine.round().unwrap();
        let active = scope.active();
        // The views' noise scales at the start: the GPU's f32 medians against the CPU's, then
        // the system under the GPU's scales (a residual near a bin edge may fall into the next
        // bin in f32, which moves a median by a fraction of a bin).
        let scales = engine.download_noise_scales(0).unwrap();
        let cpu_scales = ehm_gpu::fit::noise::scales(&p, &start);
        for (a, b) in scales.iter().zip(&cpu_scales) {
            assert!(
                (a / b - 1.0).abs() < 0.02,
                "noise scales {scales:?} vs {cpu_scales:?}"
            );
        }
        let cpu = system::build(&p, &start, &active, Terms::full().with_noise(&scales));
        let g = engine.download_system(0, active).unwrap();
        println!("{scope:?}, {frames} frames:");
        compare_systems(&cpu, &g);
        // The first proposal (lambda 1e-4): the GPU's f32 step against the CPU's exact one.
        let lambda = ehm_gpu::fit::lm::LAMBDA_START;
        let exact = solve::solve(&cpu, lambda).unwrap();
        let got = engine.download_state(0, true).unwrap();
        let mut step = vec![0.0; frames * FRAME_DIM + 16];
        for t in 0..frames {
            for i in 0..FRAME_DIM {
                let (a, b) = (got.frames[[t, i]], start.frames[[t, i]]);
                step[t * FRAME_DIM + i] = if i < 3 {
                    a - b
                } else {
                    // The rotation step: log(R_start^T R_got), block by block.
                    0.0
                };
            }
            for j in 0..52 {
                let o = 3 + 3 * j;
                let ra = ehm_gpu::geometry::rotation::exp_so3_slice(
                    &start.frames.row(t).as_slice().unwrap()[o..o + 3],
                );
                let rb = ehm_gpu::geometry::rotation::exp_so3_slice(
                    &got.frames.row(t).as_slice().unwrap()[o..o + 3],
                );
                let d = ehm_gpu::geometry::rotation::log_so3(&(ra.transpose() * rb));
                for c in 0..3 {
                    step[t * FRAME_DIM + o + c] = d[c];
                }
            }
        }
        for l in 0..16 {
            step[frames * FRAME_DIM + l] = got.betas[l] - start.betas[l];
        }
        let rf = rel(
            step[..frames * FRAME_DIM].iter().copied(),
            exact[..frames * FRAME_DIM].iter().copied(),
        );
        let rb = if active.betas {
            rel(
                step[frames * FRAME_DIM..].iter().copied(),
                exact[frames * FRAME_DIM..].iter().copied(),
            )
        } else {
            0.0
        };
        // The quadratic model the step minimises: the f32 step's decrease against the exact one's.
        let (mg, me) = (
            cpu.damped_decrease(&step, lambda),
            cpu.damped_decrease(&exact, lambda),
        );
        println!(
            "  step: frames {rf:.2e}, betas {rb:.2e} (relative); model decrease {mg:.6e} vs exact {me:.6e}; decision {:?}",
            lm[0].history
        );
        // f32 cannot resolve the directions the data barely determine (shape against pose, most
        // of all in a one-frame take), but the step's model decrease is what Levenberg-Marquardt
        // needs, and it is within 0.1% (0.5% for one frame).
        let tol = if frames == 1 { 5e-3 } else { 1e-3 };
        assert!(
            me > 0.0 && (me - mg) / me < tol,
            "{scope:?}: model decrease {mg} vs {me}"
        );
    }
}

/// The packed Cholesky factorisation and inverse of fit/dense.wgsl against nalgebra, on random
/// symmetric positive definite matrices of every stage size, and a matrix that is not positive
/// definite.
fn dense_inverse_matches_the_cpu() {
    use rand::{RngExt, SeedableRng};
    let gpu = common::gpu().unwrap();
    let ctx = &gpu.ctx;
    let sizes = [6usize, 69, 159, 158, 3];
    let pd = ehm_gpu::fit::layout::PACKED_DIM;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut mats = Vec::new();
    let mut data = vec![0f32; pd * sizes.len()];
    for (m, &n) in sizes.iter().enumerate() {
        let a = nalgebra::DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0f64));
        let mut s = &a * a.transpose() + nalgebra::DMatrix::identity(n, n) * (0.1 * n as f64);
        if m == sizes.len() - 1 {
            s[(1, 1)] = -1.0;
        }
        for i in 0..n {
            for j in 0..=i {
                data[m * pd + i * (i + 1) / 2 + j] = s[(i, j)] as f32;
            }
        }
        mats.push(s);
    }
    let inv = ctx.upload("dense check", &data);
    let work = ctx.storage("dense check scratch", (data.len() * 4) as u64);
    let k = ctx.kernel("fit/dense_check.wgsl", "main").unwrap();
    let sz: Vec<u32> = sizes.iter().flat_map(|&n| [n as u32, 3]).collect();
    let szb = ctx.upload("dense sizes", &sz);
    let mut enc = ctx.encoder();
    ctx.dispatch(&mut enc, &k, &[&inv, &szb, &work], sizes.len() as u32);
    ctx.submit_wait(enc).unwrap();
    let out: Vec<f32> = ctx.read(&inv, 0, (pd * sizes.len()) as u64).unwrap();
    let ok: Vec<u32> = ctx.read(&szb, 0, sz.len() as u64).unwrap();
    for (m, &n) in sizes.iter().enumerate() {
        let pdef = ok[2 * m + 1] == 1;
        if m == sizes.len() - 1 {
            assert!(!pdef, "a matrix that is not positive definite is reported");
            continue;
        }
        assert!(pdef, "matrix {m} is positive definite");
        let want = mats[m].clone().try_inverse().unwrap();
        let got = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            let (a, b) = if j <= i { (i, j) } else { (j, i) };
            out[m * pd + a * (a + 1) / 2 + b] as f64
        });
        let err = (&got - &want).amax() / want.amax();
        println!("n = {n}: relative error {err:.2e}");
        assert!(err < 1e-4, "n = {n}: {err}");
    }
}
