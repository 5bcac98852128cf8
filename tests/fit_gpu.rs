//! The GPU fitting engine against the CPU reference on lavapipe: the normal-equation blocks, one
//! Levenberg-Marquardt step, and converged fits.

mod common;

use ehm_gpu::backend::gpu::fit::GpuEngine;
use ehm_gpu::fit::layout::Active;
use ehm_gpu::fit::solver::CpuEngine;
use ehm_gpu::fit::system::{self, System};
use ehm_gpu::fit::{FitData, FitEngine, FitOptions, FitProblem, FitState, Terms};
use ehm_gpu::model::synth;
use ehm_gpu::progress::Progress;
use ehm_gpu::triangulate::{self, TriInput, TriOptions};

/// A small synthetic problem and a state near (not at) its truth.
fn problem(frames: usize, views: usize) -> (FitProblem, FitState, ehm_gpu::model::SmplhModel) {
    let model = synth::model(0);
    let st = ehm_gpu::synth::generate(
        &model,
        &ehm_gpu::synth::SynthOptions {
            frames,
            views,
            ..Default::default()
        },
    )
    .unwrap();
    let (cams, kp, head) = common::synth_inputs(&st);
    let cpu = ehm_gpu::backend::CpuBackend::new();
    let tri = triangulate::triangulate(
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
    let p = FitProblem::new(&model, &data, &FitOptions::default(), None).unwrap();
    let mut s = FitState::from_motion(&st.motion);
    for t in 0..frames {
        for i in 0..159 {
            s.frames[[t, i]] += 0.03 * ((t * 131 + i * 17) as f64).sin();
        }
    }
    s.betas[1] = 0.3;
    (p, s, model)
}

/// max |a - b| / max |b| over a set of values.
fn rel(a: impl Iterator<Item = f64>, b: impl Iterator<Item = f64>) -> f64 {
    let (mut d, mut m) = (0.0f64, 0.0f64);
    for (x, y) in a.zip(b) {
        d = d.max((x - y).abs());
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
            gpu.off[t]
                .iter()
                .flat_map(|m| m.iter().copied().collect::<Vec<_>>()),
            cpu.off[t]
                .iter()
                .flat_map(|m| m.iter().copied().collect::<Vec<_>>()),
        );
        assert!(r < 1e-3, "coupling {t}: {r}");
    }
    let rbb = rel(gpu.hbb.iter().copied(), cpu.hbb.iter().copied());
    let rgb = rel(gpu.gb.iter().copied(), cpu.gb.iter().copied());
    let rc = (gpu.cost - cpu.cost).abs() / cpu.cost;
    println!("H_bb {rbb:.1e}, g_b {rgb:.1e}, cost {rc:.1e}");
    assert!(
        rbb < 1e-3 && rgb < 1e-3 && rc < 1e-3,
        "H_bb {rbb}, g_b {rgb}, cost {rc}"
    );
}

#[test]
fn normal_equations_and_one_step_match_the_cpu() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let (p, state, _) = problem(3, 3);
    for (active, terms) in [
        (Active::all(true), Terms::full()),
        (
            Active::body(),
            ehm_gpu::fit::Terms {
                robust_mult: 3.0,
                points: ehm_gpu::fit::PointSet::Body,
            },
        ),
    ] {
        let cpu_sys = system::build(&p, &state, &active, terms);
        let mut ge = GpuEngine::new(&gpu.ctx, &p, &state).unwrap();
        let c = ge.cost(terms).unwrap();
        let cc = system::cost(&p, &state, terms);
        assert!((c - cc).abs() / cc < 1e-3, "cost {c} vs {cc}");
        ge.linearize(&active, terms).unwrap();
        compare_systems(&cpu_sys, &ge.download_system().unwrap());
        // One LM step from the same state.
        let lambda = 1e-2;
        ge.pcg.tol = 1e-7;
        let gpu_cost = ge.propose(lambda, terms).unwrap();
        let mut ce = CpuEngine::new(&p, state.clone());
        ce.linearize(&active, terms).unwrap();
        let cpu_cost = ce.propose(lambda, terms).unwrap();
        ge.accept().unwrap();
        ce.accept().unwrap();
        let (gs, cs) = (ge.state().unwrap(), ce.state().unwrap());
        let dstate = rel(
            (&gs.frames - &state.frames).iter().copied(),
            (&cs.frames - &state.frames).iter().copied(),
        );
        println!("step: candidate cost gpu {gpu_cost:.6e} cpu {cpu_cost:.6e}, state step difference {dstate:.1e}");
        assert!((gpu_cost - cpu_cost).abs() / cpu_cost < 1e-3);
        assert!(dstate < 1e-2, "steps differ by {dstate} (relative)");
    }
}

#[test]
fn converged_fits_match_the_cpu() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let (p, _, model) = problem(4, 3);
    let start = ehm_gpu::fit::init::initial_state(&p).unwrap();
    let opts = FitOptions::default();
    let mut ce = CpuEngine::new(&p, start.clone());
    ehm_gpu::fit::solver::run(&mut ce, &opts, &Progress::hidden()).unwrap();
    let mut ge = GpuEngine::new(&gpu.ctx, &p, &start).unwrap();
    ge.pcg.tol = 1e-7;
    ehm_gpu::fit::solver::run(&mut ge, &opts, &Progress::hidden()).unwrap();
    let cpu = ehm_gpu::backend::CpuBackend::new();
    let kc =
        ehm_gpu::pipeline::model_keypoints(&cpu, &model, &ce.state().unwrap().to_motion(), false)
            .unwrap();
    let kg =
        ehm_gpu::pipeline::model_keypoints(&cpu, &model, &ge.state().unwrap().to_motion(), false)
            .unwrap();
    // Keypoints with observations; the Neck is never detected (as by the paper's detector), so only
    // the priors place it and the two engines may stop at slightly different points of that valley.
    let mut worst: f64 = 0.0;
    let mut all: f64 = 0.0;
    for t in 0..kc.shape()[0] {
        for k in 0..67 {
            let d = (0..3)
                .map(|c| (kc[[t, k, c]] - kg[[t, k, c]]).powi(2))
                .sum::<f64>()
                .sqrt();
            all = all.max(d);
            let seen = (0..p.views).any(|v| p.obs[[v, t, k, 2]] > 0.0);
            if seen {
                worst = worst.max(d);
            }
        }
    }
    println!(
        "converged keypoints differ by at most {:.2} mm where observed ({:.2} mm over all)",
        1000.0 * worst,
        1000.0 * all
    );
    assert!(worst < 2e-3, "keypoints differ by {worst} m");
}

#[test]
fn a_take_split_over_buffer_chunks_is_solved_as_a_whole() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let (p, state, _) = problem(5, 2);
    let terms = Terms::full();
    let active = Active::all(true);
    let mut whole = GpuEngine::new(&gpu.ctx, &p, &state).unwrap();
    let mut split = GpuEngine::with_chunk_frames(&gpu.ctx, &p, &state, Some(2)).unwrap();
    for e in [&mut whole, &mut split] {
        e.linearize(&active, terms).unwrap();
        e.pcg.tol = 1e-7;
    }
    compare_systems(
        &whole.download_system().unwrap(),
        &split.download_system().unwrap(),
    );
    let (a, b) = (
        whole.propose(1e-2, terms).unwrap(),
        split.propose(1e-2, terms).unwrap(),
    );
    assert!((a - b).abs() <= 1e-6 * a, "candidate costs {a} and {b}");
    // No seam: the smoothness coupling across the chunk border (frames 1-2, 3-4) is present.
    let sys = split.download_system().unwrap();
    assert!(sys.off[1][1].norm() > 0.0 && sys.off[3][1].norm() > 0.0);
}
