//! The fit's PCG solvers (CPU f64 twin and GPU f32 kernels) against the exact block solve, one
//! test body for both; chunked GPU systems; iteration counts on a realistic take.

mod common;

use ehm_gpu::backend::gpu::fit_solve::{self, GpuSystem};
use ehm_gpu::backend::gpu::GpuContext;
use ehm_gpu::fit::layout::{Active, FRAME_DIM};
use ehm_gpu::fit::pcg::{self, PcgOptions, PcgStats, Preconditioner};
use ehm_gpu::fit::system::{self, System};
use ehm_gpu::fit::{FitState, Terms};
use ehm_gpu::model::synth;
use std::time::Instant;

/// The normal equations of a `frames`-frame scene (3 ring views, 3 px noise, triangulated points
/// at the truth), linearised away from the truth so every term acts.
fn scene_system(frames: usize, active: &Active) -> System {
    let model = synth::model(4);
    let truth = common::limited_motion(frames, 8);
    let (cams, kp, gt) = common::fit_scene(&model, &truth, 3, 3.0, 0.0, 2);
    let tri = common::exact_triangulation(&gt, 3);
    let problem = common::fit_problem(&model, &cams, &kp, &tri, None);
    let mut state = FitState::from_motion(&truth);
    for t in 0..frames {
        for i in 0..FRAME_DIM {
            state.frames[[t, i]] += 0.02 * ((t * 31 + i * 7) as f64).sin();
        }
    }
    system::build(&problem, &state, active, Terms::full())
}

/// Every preconditioner, the default last.
const PRECONDITIONERS: [Preconditioner; 3] = [
    Preconditioner::BlockJacobi,
    Preconditioner::Arrowhead,
    Preconditioner::RedBlack,
];

fn norm(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// |a - b| / |b|.
fn rel(a: &[f64], b: &[f64]) -> f64 {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    norm(&d) / norm(b).max(1e-300)
}

/// A PCG solver under test: the step, its predicted decrease and the iteration's stats.
trait StepSolver {
    fn name(&self) -> String;
    fn solve(&self, sys: &System, lambda: f64, opts: &PcgOptions) -> (Vec<f64>, f64, PcgStats);
}

struct CpuPcg;

impl StepSolver for CpuPcg {
    fn name(&self) -> String {
        "cpu pcg (f64)".into()
    }

    fn solve(&self, sys: &System, lambda: f64, opts: &PcgOptions) -> (Vec<f64>, f64, PcgStats) {
        let (step, stats) = pcg::solve(sys, lambda, opts).unwrap();
        let pred = sys.predicted_decrease(&step);
        (step, pred, stats)
    }
}

struct GpuPcg(ehm_gpu::backend::GpuBackend);

impl GpuPcg {
    fn ctx(&self) -> &GpuContext {
        &self.0.ctx
    }
}

/// The step of a GPU solve, back on the host in f64.
fn gpu_step(ctx: &GpuContext, gs: &GpuSystem, step: &wgpu::Buffer) -> Vec<f64> {
    let n = (gs.num_frames * FRAME_DIM + 16) as u64;
    let v: Vec<f32> = ctx.read(step, 0, n).unwrap();
    v.iter().map(|&x| x as f64).collect()
}

impl StepSolver for GpuPcg {
    fn name(&self) -> String {
        format!("gpu pcg (f32) on {}", self.ctx().describe())
    }

    fn solve(&self, sys: &System, lambda: f64, opts: &PcgOptions) -> (Vec<f64>, f64, PcgStats) {
        let ctx = self.ctx();
        let gs = GpuSystem::upload(ctx, sys).unwrap();
        let t0 = Instant::now();
        let (buf, stats) = fit_solve::solve(ctx, &gs, lambda, opts).unwrap();
        let pred = fit_solve::predicted_decrease(ctx, &gs, &buf).unwrap();
        let step = gpu_step(ctx, &gs, &buf);
        println!(
            "  gpu solve + predicted decrease: {:.1} ms",
            1e3 * t0.elapsed().as_secs_f64()
        );
        (step, pred, stats)
    }
}

/// The one test body: `solver`'s step and predicted decrease match the exact solve's within
/// `tol_step` and `tol_pred` (relative) for every frame count and active set, and inactive
/// unknowns stay zero.
fn check_solver(
    solver: &dyn StepSolver,
    frames: &[usize],
    actives: &[Active],
    opts: &PcgOptions,
    (tol_step, tol_pred): (f64, f64),
) {
    let lambda = 0.01;
    for &t_n in frames {
        for active in actives {
            let sys = scene_system(t_n, active);
            let (exact, exact_pred) = sys.solve(lambda).unwrap();
            let (step, pred, stats) = solver.solve(&sys, lambda, opts);
            let e = rel(&step, &exact);
            let ep = (pred - exact_pred).abs() / exact_pred.abs();
            println!(
                "{}, {:?}: {t_n} frames, betas {}, {} active blocks, tol {:.0e}: {} iterations, \
                 residual {:.1e}, step error {e:.1e}, predicted decrease error {ep:.1e}",
                solver.name(),
                opts.precond,
                active.betas,
                active.blocks.iter().filter(|&&b| b).count(),
                opts.tol,
                stats.iterations,
                stats.residual,
            );
            assert!(
                stats.converged,
                "{}: did not converge: {stats:?}",
                solver.name()
            );
            assert!(
                e < tol_step,
                "{}: step differs by {e:e} (relative)",
                solver.name()
            );
            assert!(
                ep < tol_pred,
                "{}: predicted decrease differs by {ep:e}",
                solver.name()
            );
            let stray = (0..step.len())
                .filter(|&i| exact[i] == 0.0 && step[i] != 0.0)
                .count();
            assert_eq!(stray, 0, "{}: inactive unknowns moved", solver.name());
        }
    }
}

/// Both solvers, one body, every preconditioner: the f32 GPU step within 1e-3 of the exact f64
/// solve (tolerance 1e-7 for margin: at the default 1e-6 the steps are within about 1e-3).
#[test]
fn pcg_matches_the_exact_solve_on_every_backend() {
    let mut solvers: Vec<Box<dyn StepSolver>> = vec![Box::new(CpuPcg)];
    if let Some(gpu) = common::gpu_backend() {
        solvers.push(Box::new(GpuPcg(gpu)));
    }
    for s in &solvers {
        for precond in PRECONDITIONERS {
            let opts = PcgOptions {
                tol: 1e-7,
                precond,
                ..Default::default()
            };
            check_solver(
                s.as_ref(),
                &[1, 2, 6],
                &[Active::all(true), Active::body()],
                &opts,
                (1e-3, 1e-5),
            );
        }
    }
}

/// The CPU twin converges to the exact solve with every preconditioner: 1e-6 with a tight
/// tolerance, and the predicted decrease to 1e-6 already at the default one (where the step is
/// within the residual times the conditioning, a few 1e-3).
#[test]
fn cpu_pcg_converges_to_the_exact_solve() {
    let actives = [Active::all(true), Active::body(), Active::root()];
    for precond in PRECONDITIONERS {
        let tight = PcgOptions {
            tol: 1e-10,
            precond,
            ..Default::default()
        };
        check_solver(&CpuPcg, &[1, 2, 8], &actives, &tight, (1e-6, 1e-6));
        let default_tol = PcgOptions {
            precond,
            ..Default::default()
        };
        check_solver(&CpuPcg, &[1, 2, 8], &actives, &default_tol, (5e-3, 1e-6));
    }
}

/// A take split over buffer chunks is solved exactly as a whole: chunks of 2 (every chunk starts
/// on an even frame) and of 3 (the second starts on an odd one), with the red-black sweep reading
/// across chunk edges.
#[test]
fn gpu_chunked_solve_equals_unchunked() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let ctx = &gpu.ctx;
    let sys = scene_system(5, &Active::all(true));
    let opts = PcgOptions::default();
    let whole = GpuSystem::upload(ctx, &sys).unwrap();
    assert_eq!(whole.frames.len(), 1);
    let (a, sa) = fit_solve::solve(ctx, &whole, 0.01, &opts).unwrap();
    let a = gpu_step(ctx, &whole, &a);
    for (chunk, chunks) in [(2, 3), (3, 2)] {
        let chunked = GpuSystem::upload_chunked(ctx, &sys, chunk).unwrap();
        assert_eq!(chunked.frames.len(), chunks);
        let (b, sb) = fit_solve::solve(ctx, &chunked, 0.01, &opts).unwrap();
        let d = rel(&gpu_step(ctx, &chunked, &b), &a);
        println!("chunks of {chunk} vs whole: {sa:?} / {sb:?}, step difference {d:e}");
        assert_eq!(sa.iterations, sb.iterations);
        assert!(d < 1e-6, "chunks of {chunk}: the step differs by {d:e}");
    }
}

#[test]
fn gpu_system_rejects_mismatched_input() {
    let Some(gpu) = common::gpu_backend() else {
        return;
    };
    let sys = scene_system(2, &Active::root());
    let gs = GpuSystem::new_empty(&gpu.ctx, 3).unwrap();
    assert!(gs.write(&gpu.ctx, &sys).is_err());
    assert!(GpuSystem::new_empty(&gpu.ctx, 0).is_err());
}

/// The stages' normal equations of a realistic take (4 GoPro-like views, 4 px noise, 5 %
/// outliers, CPU-triangulated points), linearised at the fit's initial state.
fn realistic_systems(frames: usize) -> Vec<(&'static str, System)> {
    use ehm_gpu::backend::CpuBackend;
    use ehm_gpu::progress::Progress;
    use ehm_gpu::triangulate::{self, TriInput, TriOptions};
    let model = synth::model(0);
    let motion = common::limited_motion(frames, 5);
    let (cams, kp, _) = common::fit_scene(&model, &motion, 4, 4.0, 0.05, 1);
    let input = TriInput {
        cameras: &cams,
        keypoints: kp.view(),
    };
    let tri = triangulate::triangulate(
        &CpuBackend::new(),
        &input,
        &TriOptions::default(),
        &Progress::hidden(),
    )
    .unwrap();
    let problem = common::fit_problem(&model, &cams, &kp, &tri, None);
    let state = ehm_gpu::fit::init::initial_state(&problem).unwrap();
    [
        ("root", Active::root()),
        ("body", Active::body()),
        ("all+betas", Active::all(true)),
    ]
    .into_iter()
    .map(|(name, a)| (name, system::build(&problem, &state, &a, Terms::full())))
    .collect()
}

/// PCG iterations to 1e-6 on a realistic 100-frame take, per stage, damping and preconditioner
/// (CPU twin); with the betas active every newer preconditioner needs fewer iterations than the
/// one before it in [`PRECONDITIONERS`].
#[test]
fn pcg_iterations_on_a_realistic_take() {
    let frames = 100;
    for (name, sys) in realistic_systems(frames) {
        for lambda in [1e-4, 1e-2, 1.0] {
            let t0 = Instant::now();
            let (exact, pred) = sys.solve(lambda).unwrap();
            let t_exact = t0.elapsed().as_secs_f64();
            let mut iterations = Vec::new();
            for precond in PRECONDITIONERS {
                let opts = PcgOptions {
                    max_iters: 5000,
                    precond,
                    ..Default::default()
                };
                let t0 = Instant::now();
                let (step, stats) = pcg::solve(&sys, lambda, &opts).unwrap();
                let t_pcg = t0.elapsed().as_secs_f64();
                let p = sys.predicted_decrease(&step);
                println!(
                    "{frames} frames, {name}, lambda {lambda:.0e}, {precond:?}: {} iterations to \
                     {:.1e} (step error {:.1e}, predicted decrease error {:.1e}); exact {:.0} ms, \
                     pcg {:.0} ms",
                    stats.iterations,
                    stats.residual,
                    rel(&step, &exact),
                    (p - pred).abs() / pred.abs(),
                    1e3 * t_exact,
                    1e3 * t_pcg
                );
                assert!(stats.converged);
                iterations.push(stats.iterations);
            }
            if sys.active.betas {
                assert!(
                    iterations.windows(2).all(|w| w[1] < w[0]),
                    "{name}, lambda {lambda:e}: iterations {iterations:?} do not decrease"
                );
            }
        }
    }
}
