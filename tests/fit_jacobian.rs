//! The fit's analytic derivatives against finite differences (CPU, f64): every model joint's
//! Jacobian for every parameter group, the gradient of the whole cost (2D, 3D, head, smoothness,
//! priors, joint limits, shape prior; with keypoint offsets) for every unknown, and the keypoint
//! calibration's offsets recovered from exact observations.

mod common;

use ehm_gpu::fit::kinematics::{FitModel, FrameKin};
use ehm_gpu::fit::layout::{Active, BLOCKS, FRAME_DIM};
use ehm_gpu::fit::{system, FitData, FitOptions, FitProblem, FitState};
use ehm_gpu::geometry::camera::CameraTable;
use ehm_gpu::model::{synth, NUM_MODEL_JOINTS};
use ehm_gpu::triangulate::TriOutput;

#[test]
fn model_joint_jacobians_match_finite_differences() {
    let model = synth::model(4);
    let fm = FitModel::new(&model);
    let state = FitState::from_motion(&common::limited_motion(1, 3));
    let kin = FrameKin::new(&fm, state.frame(0), &state.betas);
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for b in 0..BLOCKS {
        for c in 0..3 {
            let mut step = vec![0.0; FRAME_DIM + 16];
            step[3 * b + c] = eps;
            let plus = state.apply(&step);
            step[3 * b + c] = -eps;
            let minus = state.apply(&step);
            let kp = FrameKin::new(&fm, plus.frame(0), &plus.betas);
            let km = FrameKin::new(&fm, minus.frame(0), &minus.betas);
            for m in 0..NUM_MODEL_JOINTS {
                let fd = (kp.x[m] - km.x[m]) / (2.0 * eps);
                let an = kin.jac_block(&fm, m, b).column(c).into_owned();
                let err = (fd - an).norm();
                worst = worst.max(err);
                assert!(
                    err < 1e-6,
                    "joint {m} block {b} axis {c}: fd {fd:?} analytic {an:?}"
                );
            }
        }
    }
    for l in 0..16 {
        let mut s2 = state.clone();
        s2.betas[l] += eps;
        let kp = FrameKin::new(&fm, s2.frame(0), &s2.betas);
        s2.betas[l] -= 2.0 * eps;
        let km = FrameKin::new(&fm, s2.frame(0), &s2.betas);
        for m in 0..NUM_MODEL_JOINTS {
            let fd = (kp.x[m] - km.x[m]) / (2.0 * eps);
            let an = kin.jac_betas(&fm, m).column(l).into_owned();
            assert!((fd - an).norm() < 1e-6, "joint {m} beta {l}");
        }
    }
    println!("worst joint Jacobian error {worst:.2e}");
}

#[test]
fn cost_gradient_matches_finite_differences() {
    let model = synth::model(4);
    let truth = common::limited_motion(3, 8);
    let cams = CameraTable::fixed(common::ring_cameras(3), 3);
    // Observations from a perturbed truth, so every residual is non-zero.
    let out = ehm_gpu::model::lbs::skin(&model, &truth, false);
    let kps = ehm_gpu::model::lbs::openpose_keypoints(&out.joints);
    let mut kp = ndarray::Array4::<f32>::zeros((3, 3, 67, 3));
    let mut tri = TriOutput::empty(3, 3);
    for t in 0..3 {
        for k in 0..67 {
            let x = nalgebra::Vector3::new(kps[[t, k, 0]], kps[[t, k, 1]], kps[[t, k, 2]]);
            for v in 0..3 {
                if let Some(uv) = cams.get(v, t).project(&x) {
                    kp[[v, t, k, 0]] = (uv.x + 7.0 * ((k + v) as f64).sin()) as f32;
                    kp[[v, t, k, 1]] = (uv.y + 5.0 * ((k * 3 + t) as f64).cos()) as f32;
                    kp[[v, t, k, 2]] = 0.9;
                }
                tri.inliers[[t, k, v]] = 1;
            }
            tri.status[[t, k]] = 0;
            for c in 0..3 {
                tri.points[[t, k, c]] = (x[c] + 0.01 * ((k + c) as f64).sin()) as f32;
            }
        }
    }
    let head: Vec<Option<[f64; 3]>> = (0..3).map(|t| Some([0.05 * t as f64, 0.2, 1.6])).collect();
    let data = FitData {
        cameras: &cams,
        keypoints: kp.view(),
        tri: Some(&tri),
        head: Some(&head),
        fps: 30.0,
    };
    let opts = FitOptions::default();
    let mut problem = FitProblem::new(&model, &data, &opts, None).unwrap();
    // Keypoint offsets, so the derivatives of the offsets' turn with every joint above them are
    // covered.
    for k in 0..67 {
        let f = k as f64;
        problem.offsets[k] =
            nalgebra::Vector3::new((1.3 * f).sin(), (0.7 * f).cos(), (2.1 * f + 1.0).sin()) * 0.03;
    }
    // Evaluate away from the truth so priors, limits and smoothness all act.
    let mut state = FitState::from_motion(&truth);
    for t in 0..3 {
        for i in 0..FRAME_DIM {
            state.frames[[t, i]] += 0.02 * ((t * 31 + i * 7) as f64).sin();
        }
    }
    state.betas[2] = 0.7;
    // Noise scales and levels other than 1, so the views' 2D sigmas and the groups' smoothness
    // sigmas they scale are covered.
    let noise: Vec<f64> = (0..ehm_gpu::fit::noise::len(problem.views))
        .map(|i| 1.0 + 0.37 * (i % 3) as f64)
        .collect();
    let terms = ehm_gpu::fit::Terms::full().with_noise(&noise);
    let sys = system::build(&problem, &state, &Active::all(true), terms);
    let n = 3 * FRAME_DIM + 16;
    let grad = |i: usize| -> f64 {
        if i < 3 * FRAME_DIM {
            sys.frames[i / FRAME_DIM].g[i % FRAME_DIM]
        } else {
            sys.gb[i - 3 * FRAME_DIM]
        }
    };
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for i in 0..n {
        let mut step = vec![0.0; n];
        step[i] = eps;
        let cp = system::cost(&problem, &state.apply(&step), terms);
        step[i] = -eps;
        let cm = system::cost(&problem, &state.apply(&step), terms);
        let fd = (cp - cm) / (2.0 * eps);
        let an = 2.0 * grad(i);
        let rel = (fd - an).abs() / (1.0 + fd.abs());
        worst = worst.max(rel);
        assert!(
            rel < 1e-4,
            "unknown {i} (frame {}, index {}): fd {fd} analytic {an}",
            i / FRAME_DIM,
            i % FRAME_DIM
        );
    }
    println!("worst relative gradient error {worst:.2e}");
    // The cost at the linearisation point is the same as the cost function's.
    let c = system::cost(&problem, &state, terms);
    assert!(
        (c - sys.cost).abs() < 1e-9 * c.max(1.0),
        "{c} vs {}",
        sys.cost
    );
}

#[test]
fn frame_kinematics_match_skinning() {
    let model = synth::model(4);
    let fm = FitModel::new(&model);
    let motion = common::limited_motion(3, 2);
    let state = FitState::from_motion(&motion);
    let out = ehm_gpu::model::lbs::skin(&model, &motion, false);
    for t in 0..3 {
        let kin = FrameKin::new(&fm, state.frame(t), &state.betas);
        for m in 0..NUM_MODEL_JOINTS {
            for c in 0..3 {
                let d = (kin.x[m][c] - out.joints[[t, m, c]]).abs();
                assert!(d < 1e-10, "frame {t} joint {m}: {d}");
            }
        }
    }
}

/// The normal equations of `sys` over its active unknowns, assembled densely, with `extra` more
/// (zero) rows and columns after them: H, g, and each of the active unknowns' index in a full
/// step (per frame, then the betas).
fn dense_system(
    sys: &system::System,
    frames: usize,
    active: &Active,
    extra: usize,
) -> (nalgebra::DMatrix<f64>, nalgebra::DVector<f64>, Vec<usize>) {
    let fidx = active.frame_indices();
    let mut gi: Vec<usize> = Vec::new();
    for t in 0..frames {
        gi.extend(fidx.iter().map(|i| t * FRAME_DIM + i));
    }
    if active.betas {
        gi.extend((0..16).map(|l| frames * FRAME_DIM + l));
    }
    let nf = frames * FRAME_DIM;
    let get = |a: usize, b: usize| -> f64 {
        let (ta, ia, tb, ib) = (a / FRAME_DIM, a % FRAME_DIM, b / FRAME_DIM, b % FRAME_DIM);
        match (a >= nf, b >= nf) {
            (true, true) => sys.hbb[(a - nf, b - nf)],
            (false, true) => sys.frames[ta].hb[ia * 16 + (b - nf)],
            (true, false) => sys.frames[tb].hb[ib * 16 + (a - nf)],
            (false, false) if ta == tb => sys.h(ta, ia, ib),
            (false, false) if ta + 1 == tb && ia / 3 == ib / 3 => {
                sys.off[ta][ia / 3][(ia % 3, ib % 3)]
            }
            (false, false) if tb + 1 == ta && ia / 3 == ib / 3 => {
                sys.off[tb][ia / 3][(ib % 3, ia % 3)]
            }
            _ => 0.0,
        }
    };
    let n = gi.len();
    let h = nalgebra::DMatrix::from_fn(n + extra, n + extra, |r, c| {
        if r < n && c < n {
            get(gi[r], gi[c])
        } else {
            0.0
        }
    });
    let g = nalgebra::DVector::from_fn(n + extra, |r, _| match gi.get(r) {
        Some(&a) if a >= nf => sys.gb[a - nf],
        Some(&a) => sys.frames[a / FRAME_DIM].g[a % FRAME_DIM],
        None => 0.0,
    });
    (h, g, gi)
}

/// The solution of H x = -g damped as the block solve damps it (the diagonal times 1 + lambda).
fn dense_damped_solve(
    mut h: nalgebra::DMatrix<f64>,
    g: &nalgebra::DVector<f64>,
    lambda: f64,
) -> nalgebra::DVector<f64> {
    for i in 0..h.nrows() {
        h[(i, i)] = h[(i, i)] * (1.0 + lambda) + 1e-9;
    }
    h.lu().solve(&(-g)).unwrap()
}

#[test]
fn block_solve_matches_a_dense_solve() {
    let model = synth::model(4);
    for frames in [1usize, 2, 5] {
        let truth = common::limited_motion(frames, 8);
        let (cams, kp, gt) = common::fit_scene(&model, &truth, 3, 3.0, 0.0, 2);
        let tri = common::exact_triangulation(&gt, 3);
        let problem = common::fit_problem(&model, &cams, &kp, &tri, None);
        let state = FitState::from_motion(&truth);
        for active in [Active::all(true), Active::body()] {
            let sys = system::build(&problem, &state, &active, ehm_gpu::fit::Terms::full());
            let lambda = 0.01;
            let step = ehm_gpu::fit::solve::solve(&sys, lambda).unwrap();
            // Dense assembly of the same damped system over the active unknowns.
            assert!(sys
                .frames
                .iter()
                .all(|f| f.h.len() == 9 * sys.pattern.num_pairs()));
            let (h, g, gi) = dense_system(&sys, frames, &active, 0);
            let n = gi.len();
            let x = dense_damped_solve(h, &g, lambda);
            let worst = (0..n)
                .map(|r| (x[r] - step[gi[r]]).abs() / (1e-9 + x.amax()))
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-8,
                "frames {frames}: block solve differs by {worst:e} (relative)"
            );
        }
    }
}

/// Keypoint offsets of 4 cm (body) and 6 mm (hands) in varied directions, times `scale`.
fn test_offsets(scale: f64) -> Vec<[f64; 3]> {
    (0..67)
        .map(|k| {
            let (f, a) = (k as f64, scale * if k < 25 { 0.04 } else { 0.006 });
            [
                (1.7 * f).sin() * a,
                (0.9 * f).cos() * a,
                (2.3 * f + 0.5).sin() * a,
            ]
        })
        .collect()
}

/// A 12-frame, 4-view take whose detections are the model's points plus `offsets` (each in the
/// frame of its joint) plus Gaussian pixel noise of `noise_px`, and the true state.
fn offset_take(offsets: &[[f64; 3]], noise_px: f64) -> (FitProblem, FitState) {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let model = synth::model(4);
    let (t_n, v_n) = (12, 4);
    let truth = common::limited_motion(t_n, 5);
    let cams = CameraTable::fixed(common::ring_cameras(v_n), t_n);
    let out = ehm_gpu::model::lbs::skin(&model, &truth, false);
    let plain = ehm_gpu::model::lbs::openpose_keypoints(&out.joints);
    let pts = ehm_gpu::pipeline::with_offsets(&model, &truth, &plain, offsets);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let noise = rand_distr::Normal::new(0.0, noise_px.max(1e-12)).unwrap();
    let mut kp = ndarray::Array4::<f32>::zeros((v_n, t_n, 67, 3));
    for v in 0..v_n {
        for t in 0..t_n {
            for k in 0..67 {
                let x = nalgebra::Vector3::new(pts[[t, k, 0]], pts[[t, k, 1]], pts[[t, k, 2]]);
                if let Some(uv) = cams.get(v, t).project(&x) {
                    let (dx, dy) = if noise_px > 0.0 {
                        (noise.sample(&mut rng), noise.sample(&mut rng))
                    } else {
                        (0.0, 0.0)
                    };
                    kp[[v, t, k, 0]] = (uv.x + dx) as f32;
                    kp[[v, t, k, 1]] = (uv.y + dy) as f32;
                    kp[[v, t, k, 2]] = 0.9;
                }
            }
        }
    }
    let tri = common::exact_triangulation(&pts, v_n);
    let problem = common::fit_problem(&model, &cams, &kp, &tri, None);
    (problem, FitState::from_motion(&truth))
}

/// Observations made from the model's points plus known offsets (each in the frame of its joint)
/// give those offsets back from zero, with the pose and shape at the truth, and the estimate
/// lowers the cost.
#[test]
fn keypoint_offsets_are_recovered_from_exact_observations() {
    let offsets = test_offsets(1.0);
    let (problem, state) = offset_take(&offsets, 0.0);
    let terms = ehm_gpu::fit::Terms::full();
    let e = ehm_gpu::fit::calibrate::estimate(&problem, &state, terms);
    assert_eq!((e.estimated, e.supported), (67, 67));
    let est = e.offsets;
    let mut worst: f64 = 0.0;
    for k in 0..67 {
        let err = (est[k] - nalgebra::Vector3::from(offsets[k])).norm();
        worst = worst.max(err);
        assert!(
            err < 5e-4,
            "keypoint {k}: estimate {:?}, truth {:?}",
            est[k],
            offsets[k]
        );
    }
    println!("worst offset error {:.3} mm", worst * 1e3);
    let mut calibrated = problem.clone();
    calibrated.offsets = est;
    let mut exact = problem.clone();
    for (e, o) in exact.offsets.iter_mut().zip(&offsets) {
        *e = nalgebra::Vector3::from(*o);
    }
    // The priors (smoothness of the true motion, the pose priors) keep a floor the offsets do
    // not touch: the estimate removes all but 1% of the cost above it.
    let before = system::cost(&problem, &state, terms);
    let after = system::cost(&calibrated, &state, terms);
    let floor = system::cost(&exact, &state, terms);
    assert!(
        after - floor < 0.01 * (before - floor),
        "cost {before} -> {after}, with the true offsets {floor}"
    );
}

/// With pixel noise and no offsets, the offsets that fit the noise are not supported by the data
/// (the information criterion) and nearly all stay at zero, where without the selection all 67
/// move; the same noise over real offsets keeps them.
#[test]
fn offsets_the_data_do_not_support_stay_at_their_prior() {
    let terms = ehm_gpu::fit::Terms::full();
    let (problem, state) = offset_take(&test_offsets(0.0), 4.0);
    let e = ehm_gpu::fit::calibrate::estimate(&problem, &state, terms);
    println!(
        "no offsets, 4 px noise: {} of {} supported",
        e.supported, e.estimated
    );
    assert_eq!(e.estimated, 67);
    // 2 of 67 pass by chance here (the criterion's false positives on pure noise).
    assert!(e.supported <= 3, "{} supported", e.supported);
    let mut unselected = problem.clone();
    unselected.opts.offset_selection = false;
    let all = ehm_gpu::fit::calibrate::estimate(&unselected, &state, terms);
    assert_eq!(
        all.supported, 67,
        "without the selection every offset moves"
    );
    let (problem, state) = offset_take(&test_offsets(1.0), 4.0);
    let e = ehm_gpu::fit::calibrate::estimate(&problem, &state, terms);
    println!(
        "4 cm / 6 mm offsets, 4 px noise: {} of {} supported",
        e.supported, e.estimated
    );
    assert!(e.supported >= 61, "{} supported", e.supported);
}

/// The keypoint offsets as border unknowns of the exact solve (`fit::joint`): their gradient
/// against finite differences of the cost (with the offsets' prior), and the bordered solve
/// against a dense solve of the same damped system (frames, their smoothness coupling and the
/// offsets' sparse coupling assembled densely).
#[test]
fn offsets_in_the_border_match_finite_differences_and_a_dense_solve() {
    use ehm_gpu::fit::{joint, solve};
    let model = synth::model(4);
    let frames = 3;
    let truth = common::limited_motion(frames, 8);
    let (cams, kp, gt) = common::fit_scene(&model, &truth, 3, 3.0, 0.0, 2);
    let tri = common::exact_triangulation(&gt, 3);
    let mut problem = common::fit_problem(&model, &cams, &kp, &tri, None);
    // Offsets on body and hand points; some of them free.
    for k in 0..67 {
        let f = k as f64;
        problem.offsets[k] =
            nalgebra::Vector3::new((1.3 * f).sin(), (0.7 * f).cos(), (2.1 * f + 1.0).sin()) * 0.02;
    }
    let points = [2usize, 4, 9, 14, 22, 30, 45, 60];
    let mut state = FitState::from_motion(&truth);
    for t in 0..frames {
        for i in 0..FRAME_DIM {
            state.frames[[t, i]] += 0.02 * ((t * 31 + i * 7) as f64).sin();
        }
    }
    let terms = ehm_gpu::fit::Terms::full();
    let active = Active::all(false);
    let sys = system::build(&problem, &state, &active, terms);
    let (w, prior) = joint::border(&problem, &state, &active, terms, &points);
    assert_eq!(w.width, 3 * points.len());
    let sigma = |k: usize| if k < 25 { 0.03 } else { 0.01 };
    let total = |p: &FitProblem| {
        system::cost(p, &state, terms)
            + points
                .iter()
                .map(|&k| {
                    (p.offsets[k] - p.offset_prior[k]).norm_squared() / sigma(k) * 1.0 / sigma(k)
                })
                .sum::<f64>()
    };
    assert!((total(&problem) - sys.cost - prior).abs() < 1e-9 * total(&problem));
    let eps = 1e-7;
    let mut worst: f64 = 0.0;
    for (j, &k) in points.iter().enumerate() {
        for c in 0..3 {
            let mut p = problem.clone();
            p.offsets[k][c] += eps;
            let cp = total(&p);
            p.offsets[k][c] -= 2.0 * eps;
            let cm = total(&p);
            let fd = (cp - cm) / (2.0 * eps);
            let an = 2.0 * w.g[3 * j + c];
            let rel = (fd - an).abs() / (1.0 + fd.abs());
            worst = worst.max(rel);
            assert!(rel < 1e-4, "offset {k} axis {c}: fd {fd} analytic {an}");
        }
    }
    println!("worst relative offset gradient error {worst:.2e}");
    // The bordered solve against a dense one.
    let lambda = 0.01;
    let (step, dw) =
        solve::solve_bordered(&sys, &w, lambda, &mut solve::SolveBuffers::new(frames)).unwrap();
    let (mut h, mut g, gi) = dense_system(&sys, frames, &active, w.width);
    let nf = active.frame_indices().len();
    let n = gi.len() + w.width;
    for t in 0..frames {
        for &(b, gj, ref m) in &w.coupling[t] {
            for r in 0..3 {
                for q in 0..3 {
                    let (row, col) = (t * nf + 3 * b + r, frames * nf + 3 * gj + q);
                    h[(row, col)] += m[(r, q)];
                    h[(col, row)] += m[(r, q)];
                }
            }
        }
    }
    for a in 0..w.width {
        g[frames * nf + a] = w.g[a];
        for c in 0..w.width {
            h[(frames * nf + a, frames * nf + c)] = w.h[(a, c)];
        }
    }
    let x = dense_damped_solve(h, &g, lambda);
    let got = |r: usize| {
        if r < frames * nf {
            step[gi[r]]
        } else {
            dw[r - frames * nf]
        }
    };
    let worst = (0..n)
        .map(|r| (x[r] - got(r)).abs() / (1e-9 + x.amax()))
        .fold(0.0, f64::max);
    println!("bordered solve against dense: {worst:.2e} (relative)");
    assert!(
        worst < 1e-8,
        "bordered solve differs by {worst:e} (relative)"
    );
}
