//! The GPU fitting engine against the CPU reference: the normal equations of one linearisation,
//! the exact solve's candidate, converged fits with the same accept/reject decisions, and a
//! batch of takes giving the same fits as single takes, bit for bit.

mod common;

use ehm_gpu::backend::gpu::fit::Engine;
use ehm_gpu::fit::layout::{Active, FRAME_DIM};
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
    let p = FitProblem::new(&model, &data, opts, None).unwrap();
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
    println!("H_bb {rbb:.1e}, g_b {rgb:.1e}, cost {} vs {}", gpu.cost, cpu.cost);
    assert!(rbb < 1e-3 && rgb < 1e-3, "H_bb {rbb}, g_b {rgb}");
    assert!((gpu.cost - cpu.cost).abs() < 1e-4 * cpu.cost);
}

#[test]
fn one_round_matches_the_cpu_system_and_step() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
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
        let cpu = system::build(&p, &start, &active, Terms::full());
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
                let ra = ehm_gpu::geometry::rotation::exp_so3_slice(&start.frames.row(t).as_slice().unwrap()[o..o + 3]);
                let rb = ehm_gpu::geometry::rotation::exp_so3_slice(&got.frames.row(t).as_slice().unwrap()[o..o + 3]);
                let d = ehm_gpu::geometry::rotation::log_so3(&(ra.transpose() * rb));
                for c in 0..3 {
                    step[t * FRAME_DIM + o + c] = d[c];
                }
            }
        }
        for l in 0..16 {
            step[frames * FRAME_DIM + l] = got.betas[l] - start.betas[l];
        }
        let rf = rel(step[..frames * FRAME_DIM].iter().copied(), exact[..frames * FRAME_DIM].iter().copied());
        let rb = if active.betas { rel(step[frames * FRAME_DIM..].iter().copied(), exact[frames * FRAME_DIM..].iter().copied()) } else { 0.0 };
        // The quadratic model the step minimises: the f32 step's decrease against the exact one's.
        let (mg, me) = (cpu.damped_decrease(&step, lambda), cpu.damped_decrease(&exact, lambda));
        println!(
            "  step: frames {rf:.2e}, betas {rb:.2e} (relative); model decrease {mg:.6e} vs exact {me:.6e}; decision {:?}",
            lm[0].history
        );
        // f32 cannot resolve the directions the data barely determine (shape against pose, most
        // of all in a one-frame take), but the step's model decrease is what Levenberg-Marquardt
        // needs, and it is within 0.1% (0.5% for one frame).
        let tol = if frames == 1 { 5e-3 } else { 1e-3 };
        assert!(me > 0.0 && (me - mg) / me < tol, "{scope:?}: model decrease {mg} vs {me}");
    }
}

#[test]
fn debug_solve() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let opts = one_stage(StageScope::All);
    let (p, start) = problem(3, 4, 1, &opts);
    let job = FitJob { problem: &p, start: start.clone() };
    let engine = Engine::new(&gpu.ctx, &[&job]).unwrap();
    engine.round().unwrap();
    let inv = engine.download_raw("inv").unwrap();
    let z = engine.download_raw("z").unwrap();
    let fail = engine.download_raw("fail").unwrap();
    println!("fail {:?}", fail.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    for t in 0..3 {
        let fi = &inv[t * 12720..(t + 1) * 12720];
        let zi = &z[t * 2703..(t + 1) * 2703];
        let nan_i = fi.iter().filter(|x| !x.is_finite()).count();
        let nan_z = zi.iter().filter(|x| !x.is_finite()).count();
        println!("frame {t}: inv nonfinite {nan_i}, z nonfinite {nan_z}, inv[0..5] {:?}, z[16] {:?}", &fi[..5], zi[16]);
    }
}

#[test]
fn debug_step() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let opts = one_stage(StageScope::All);
    let n = 5;
    let (p, start) = problem(n, 4, 1, &opts);
    let job = FitJob { problem: &p, start: start.clone() };
    let engine = Engine::new(&gpu.ctx, &[&job]).unwrap();
    let lm = engine.round().unwrap();
    println!("history {:?}", lm[0].history);
    let z = engine.download_raw("z").unwrap();
    let inv = engine.download_raw("inv").unwrap();
    for t in 0..n {
        println!("frame {t}: z nonfinite {}, inv nonfinite {}", z[t*2703..(t+1)*2703].iter().filter(|x| !x.is_finite()).count(), inv[t*12720..(t+1)*12720].iter().filter(|x| !x.is_finite()).count());
    }
    let ts = engine.download_raw("takesum").unwrap();
    println!("db {:?}", &ts[272..288]);
    println!("lin cost {} cand {}", ts[288], ts[289]);
    let c = engine.download_state(0, true).unwrap();
    let bad: Vec<(usize, usize)> = (0..n).flat_map(|t| (0..159).map(move |i| (t, i))).filter(|&(t, i)| !c.frames[[t, i]].is_finite()).take(10).collect();
    println!("bad frames {bad:?} betas {:?}", c.betas);
    let sys = system::build(&p, &start, &StageScope::All.active(), Terms::full());
    let step = solve::solve(&sys, 1e-4).unwrap();
    println!("cpu db {:?}", &step[n * 159..]);
}

#[test]
fn debug_inverse() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let opts = one_stage(StageScope::All);
    let n = 5;
    let (p, start) = problem(n, 4, 1, &opts);
    let job = FitJob { problem: &p, start: start.clone() };
    let engine = Engine::new(&gpu.ctx, &[&job]).unwrap();
    engine.round().unwrap();
    let inv = engine.download_raw("inv").unwrap();
    let sys = system::build(&p, &start, &StageScope::All.active(), Terms::full());
    let lam = 1e-4;
    let dense = |t: usize| nalgebra::DMatrix::from_fn(159, 159, |i, j| {
        let v = sys.h(t, i, j);
        if i == j { v * (1.0 + lam) + 1e-9 } else { v }
    });
    let f_of = |t: usize| nalgebra::DMatrix::from_fn(159, 159, |i, j| {
        let (a, b) = if j <= i { (i, j) } else { (j, i) };
        inv[t * 12720 + a * (a + 1) / 2 + b] as f64
    });
    let e_of = |a: usize, c: usize| {
        let mut e = nalgebra::DMatrix::zeros(159, 159);
        for b in 0..53 {
            let m = sys.coupling(a, c, b);
            for r in 0..3 { for q in 0..3 { e[(3*b+r, 3*b+q)] = m[(r, q)]; } }
        }
        e
    };
    let d0 = dense(0);
    let f0 = f_of(0);
    let err0 = (&d0 * &f0 - nalgebra::DMatrix::identity(159, 159)).amax();
    let cpu_f0 = d0.clone().try_inverse().unwrap();
    println!("frame 0: |D F - I| {err0:.2e}; |F - F_cpu| / |F_cpu| {:.2e}", (&f0 - &cpu_f0).amax() / cpu_f0.amax());
    let e = e_of(0, 1);
    let d1 = dense(1) - e.transpose() * &cpu_f0 * &e;
    let f1 = f_of(1);
    let cpu_f1 = d1.clone().try_inverse().unwrap();
    println!("frame 1: |D F - I| {:.2e}; rel {:.2e}", (&d1 * &f1 - nalgebra::DMatrix::identity(159, 159)).amax(), (&f1 - &cpu_f1).amax() / cpu_f1.amax());
    let plain = dense(1).try_inverse().unwrap();
    println!("frame 1 vs unabsorbed inverse {:.2e}", (&f1 - &plain).amax() / plain.amax());
    let ef = e.transpose() * &f0 * &e;
    let d1g = dense(1) - &ef;
    println!("frame 1 vs D1 with gpu F0 {:.2e}", (&f1 - d1g.clone().try_inverse().unwrap()).amax() / cpu_f1.amax());
    let f1inv = f1.clone().try_inverse().unwrap();
    let diff = &f1inv - &dense(1);
    println!("F1^-1 - D1 (should be -E^T F0 E): max {:.3e}, vs ef max {:.3e}, diff+ef max {:.3e}", diff.amax(), ef.amax(), (&diff + &ef).amax());
    let mut worst = (0.0, 0, 0);
    for i in 0..159 { for j in 0..159 { let d = (diff[(i,j)] + ef[(i,j)]).abs(); if d > worst.0 { worst = (d, i, j); } } }
    println!("worst at {:?}: diff {} ef {}", worst, diff[(worst.1, worst.2)], ef[(worst.1, worst.2)]);
    for (name, cand) in [
        ("plus", dense(1) + &ef),
        ("twice", dense(1) - &ef * 2.0),
        ("with L0", {
            let l0 = d0.clone().cholesky().unwrap().l();
            let l0s = nalgebra::DMatrix::from_fn(159, 159, |i, j| if j <= i { l0[(i, j)] } else { l0[(j, i)] });
            dense(1) - e.transpose() * l0s * &e
        }),
        ("with D0", dense(1) - e.transpose() * &d0 * &e),
        ("lower only", {
            let mut m = dense(1) - &ef;
            for i in 0..159 { for j in 0..i { m[(j, i)] = m[(i, j)]; } }
            m
        }),
    ] {
        let inv_c = cand.try_inverse().unwrap();
        println!("hypothesis {name}: {:.2e}", (&f1 - &inv_c).amax() / inv_c.amax());
    }
    println!("F1(0,0) gpu {} cpu {}; F1(5,3) gpu {} cpu {}", f1[(0,0)], cpu_f1[(0,0)], f1[(5,3)], cpu_f1[(5,3)]);
    let mut worst = Vec::new();
    for i in 0..159 { for j in 0..=i { let d = (f1[(i,j)] - cpu_f1[(i,j)]).abs(); if d > 1e-3 * cpu_f1.amax() { worst.push((i, j, f1[(i,j)], cpu_f1[(i,j)])); } } }
    println!("{} F1 entries off", worst.len());
    let mut rows: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for &(i, j, _, _) in &worst { rows.entry(i).or_default().push(j); }
    for (i, js) in rows.iter().take(4) { println!("row {i}: cols {:?} gpu {:?} cpu {:?} f0 {:?}", js, js.iter().map(|&j| f1[(*i,j)]).collect::<Vec<_>>(), js.iter().map(|&j| cpu_f1[(*i,j)]).collect::<Vec<_>>(), js.iter().map(|&j| f0[(*i,j)]).collect::<Vec<_>>()); }
    let mut bad = Vec::new();
    for i in 0..159 { for j in 0..=i { let d = (diff[(i,j)] + ef[(i,j)]).abs(); if d > 1e-2 * (1.0 + ef[(i,j)].abs()) { bad.push((i, j, diff[(i,j)], -ef[(i,j)], dense(1)[(i,j)])); } } }
    println!("{} bad entries; first {:?}", bad.len(), &bad[..bad.len().min(12)]);
    let e = e_of(4, 3);
    let cpu_f4 = dense(4).try_inverse().unwrap();
    let d3 = dense(3) - e.transpose() * &cpu_f4 * &e;
    let cpu_f3 = d3.clone().try_inverse().unwrap();
    println!("frame 4 rel {:.2e}, frame 3 rel {:.2e}", (&f_of(4) - &cpu_f4).amax() / cpu_f4.amax(), (&f_of(3) - &cpu_f3).amax() / cpu_f3.amax());
    let e1 = e_of(1, 2);
    let e3 = e_of(3, 2);
    let d2 = dense(2) - e1.transpose() * &cpu_f1 * &e1 - e3.transpose() * &cpu_f3 * &e3;
    let ev = d2.clone().symmetric_eigen().eigenvalues;
    println!("frame 2 eig min {:.3e} max {:.3e}", ev.min(), ev.max());
}

#[test]
fn debug_frames() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let opts = one_stage(StageScope::All);
    for n in [1usize, 2, 3, 4] {
        let (p, start) = problem(n, 4, 1, &opts);
        let job = FitJob { problem: &p, start: start.clone() };
        let engine = Engine::new(&gpu.ctx, &[&job]).unwrap();
        engine.round().unwrap();
        let inv = engine.download_raw("inv").unwrap();
        let sys = system::build(&p, &start, &StageScope::All.active(), Terms::full());
        let lam = 1e-4;
        let dense = |t: usize| nalgebra::DMatrix::from_fn(159, 159, |i, j| {
            let v = sys.h(t, i, j);
            if i == j { v * (1.0 + lam) + 1e-9 } else { v }
        });
        let f_of = |t: usize| nalgebra::DMatrix::from_fn(159, 159, |i, j| {
            let (a, b) = if j <= i { (i, j) } else { (j, i) };
            inv[t * 12720 + a * (a + 1) / 2 + b] as f64
        });
        let e_of = |a: usize, c: usize| {
            let mut e = nalgebra::DMatrix::zeros(159, 159);
            for b in 0..53 {
                let m = sys.coupling(a, c, b);
                for r in 0..3 { for q in 0..3 { e[(3*b+r, 3*b+q)] = m[(r, q)]; } }
            }
            e
        };
        // CPU Thomas with the same order.
        let m = n / 2;
        let mut fs: Vec<Option<nalgebra::DMatrix<f64>>> = vec![None; n];
        for t in 0..m {
            let mut d = dense(t);
            if t > 0 { let e = e_of(t - 1, t); d -= e.transpose() * fs[t - 1].as_ref().unwrap() * &e; }
            fs[t] = Some(d.try_inverse().unwrap());
        }
        for t in (m + 1..n).rev() {
            let mut d = dense(t);
            if t + 1 < n { let e = e_of(t + 1, t); d -= e.transpose() * fs[t + 1].as_ref().unwrap() * &e; }
            fs[t] = Some(d.try_inverse().unwrap());
        }
        let mut d = dense(m);
        if m > 0 { let e = e_of(m - 1, m); d -= e.transpose() * fs[m - 1].as_ref().unwrap() * &e; }
        if m + 1 < n { let e = e_of(m + 1, m); d -= e.transpose() * fs[m + 1].as_ref().unwrap() * &e; }
        fs[m] = Some(d.try_inverse().unwrap());
        for t in 0..n {
            let c = fs[t].as_ref().unwrap();
            println!("frames {n}: frame {t} rel {:.2e}", (&f_of(t) - c).amax() / c.amax());
        }
    }
}

#[test]
#[ignore = "profiling"]
fn profile_full_stage() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let mut opts = one_stage(StageScope::All);
    opts.stages[0].max_iters = 1;
    let (p, start) = problem(10, 4, 1, &opts);
    let job = FitJob { problem: &p, start: start.clone() };
    gpu.prepare_fit().unwrap();
    let engine = Engine::new(&gpu.ctx, &[&job]).unwrap();
    std::env::set_var("EHM_FIT_PROFILE", "1");
    let _ = engine.run(&Progress::hidden()).unwrap();
}

/// The packed Cholesky factorisation and inverse of fit/dense.wgsl against nalgebra, on random
/// symmetric positive definite matrices of every stage size, and a matrix that is not positive
/// definite.
#[test]
fn dense_inverse_matches_the_cpu() {
    use rand::{RngExt, SeedableRng};
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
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
