mod common;
use ehm_gpu::backend::CpuBackend;
use ehm_gpu::fit::{self, FitData, FitOptions};
use ehm_gpu::progress::Progress;
use ehm_gpu::triangulate::{self, baselines, TriInput, TriOptions};

#[test]
#[ignore = "probe"]
fn fit_probe() {
    let frames: usize = std::env::var("PROBE_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let model = ehm_gpu::model::synth::model(0);
    let motion = common::limited_motion(frames, 5);
    let (cams, kp, gt) = common::fit_scene(&model, &motion, 4, 4.0, 0.05, 1);
    let b = CpuBackend::new();
    let t0 = std::time::Instant::now();
    let tri = triangulate::triangulate(
        &b,
        &TriInput {
            cameras: &cams,
            keypoints: kp.view(),
        },
        &TriOptions::default(),
        &Progress::hidden(),
    )
    .unwrap();
    println!("tri {:.2}s: {}", t0.elapsed().as_secs_f64(), tri.summary());
    let (m, p, _) = baselines::error_stats(&tri.points.view(), &gt.view());
    println!("tri error median {m:.1} p95 {p:.1} mm");
    let t0 = std::time::Instant::now();
    let data = FitData {
        cameras: &cams,
        keypoints: kp.view(),
        tri: Some(&tri),
        head: None,
        fps: 30.0,
    };
    let mut opts = FitOptions::default();
    if let Ok(s) = std::env::var("PROBE_SB") {
        opts.sigma_betas = s.parse().unwrap();
    }
    if let Ok(s) = std::env::var("PROBE_PH") {
        opts.sigma_pose_hand = s.parse().unwrap();
    }
    let res = fit::fit(&b, &model, &data, &opts, None, &Progress::hidden()).unwrap();
    println!("fit {:.2}s: {:?}", t0.elapsed().as_secs_f64(), res.stages);
    let problem = ehm_gpu::fit::FitProblem::new(&model, &data, &opts, None).unwrap();
    let ct = ehm_gpu::fit::system::cost(
        &problem,
        &ehm_gpu::fit::FitState::from_motion(&motion),
        ehm_gpu::fit::Terms::full(),
    );
    let cf = ehm_gpu::fit::system::cost(
        &problem,
        &ehm_gpu::fit::FitState::from_motion(&res.motion),
        ehm_gpu::fit::Terms::full(),
    );
    println!("cost at truth {ct:.1}, at fit {cf:.1}");
    let out = ehm_gpu::model::lbs::skin(&model, &res.motion, false);
    let fk = ehm_gpu::model::lbs::openpose_keypoints(&out.joints).mapv(|x| x as f32);
    let (m, p, _) = baselines::error_stats(&fk.view(), &gt.view());
    println!("fit error median {m:.1} p95 {p:.1} mm");
    // body vs hands
    let mut eb = vec![];
    let mut eh = vec![];
    for t in 0..frames {
        for k in 0..67 {
            let d: f64 = (0..3)
                .map(|c| (fk[[t, k, c]] as f64 - gt[[t, k, c]]).powi(2))
                .sum::<f64>()
                .sqrt()
                * 1000.0;
            if k < 25 {
                if k != 1 && k != 8 {
                    eb.push(d)
                }
            } else {
                eh.push(d)
            }
        }
    }
    println!(
        "fit body mean {:.1} mm, hand mean {:.1} mm",
        eb.iter().sum::<f64>() / eb.len() as f64,
        eh.iter().sum::<f64>() / eh.len() as f64
    );
    let mut worst: Vec<(f64, usize, usize)> = vec![];
    for t in 0..frames {
        for k in 0..67 {
            if k == 1 || k == 8 {
                continue;
            }
            let d: f64 = (0..3)
                .map(|c| (fk[[t, k, c]] as f64 - gt[[t, k, c]]).powi(2))
                .sum::<f64>()
                .sqrt()
                * 1000.0;
            worst.push((d, t, k));
        }
    }
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    println!("worst: {:?}", &worst[..12]);
    let betas_err: f64 = (0..16)
        .map(|l| (res.motion.betas[[0, l]] - motion.betas[[0, l]]).powi(2))
        .sum::<f64>()
        .sqrt();
    println!(
        "betas error {betas_err:.3}\n fit {:?}\n true {:?}",
        res.motion
            .betas
            .row(0)
            .iter()
            .map(|x| (x * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        motion
            .betas
            .row(0)
            .iter()
            .map(|x| (x * 100.0).round() / 100.0)
            .collect::<Vec<_>>()
    );
}

#[test]
#[ignore = "probe"]
fn phase_timing() {
    let frames: usize = std::env::var("PROBE_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100);
    let model = ehm_gpu::model::synth::model(0);
    let motion = common::limited_motion(frames, 5);
    let (cams, kp, _) = common::fit_scene(&model, &motion, 4, 4.0, 0.05, 1);
    let b = CpuBackend::new();
    let tri = triangulate::triangulate(
        &b,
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
        head: None,
        fps: 30.0,
    };
    let opts = FitOptions::default();
    let problem = ehm_gpu::fit::FitProblem::new(&model, &data, &opts, None).unwrap();
    let state = ehm_gpu::fit::FitState::from_motion(&motion);
    let terms = ehm_gpu::fit::Terms::full();
    for (name, active) in [
        ("all", ehm_gpu::fit::layout::Active::all(true)),
        ("body", ehm_gpu::fit::layout::Active::body()),
    ] {
        let t0 = std::time::Instant::now();
        let sys = ehm_gpu::fit::system::build(&problem, &state, &active, terms);
        let tb = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let _ = sys.solve(1e-3).unwrap();
        let ts = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let _ = ehm_gpu::fit::system::cost(&problem, &state, terms);
        let tc = t0.elapsed().as_secs_f64();
        println!(
            "{name}: build {:.2} ms/frame, solve {:.2} ms/frame, cost {:.3} ms/frame",
            tb * 1e3 / frames as f64,
            ts * 1e3 / frames as f64,
            tc * 1e3 / frames as f64
        );
    }
}

#[test]
#[ignore = "probe"]
fn synth_take_probe() {
    let frames: usize = std::env::var("PROBE_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let model = ehm_gpu::model::synth::model(0);
    let opts = ehm_gpu::synth::SynthOptions {
        frames,
        ..Default::default()
    };
    let st = ehm_gpu::synth::generate(&model, &opts).unwrap();
    let (cams, kp, head) = common::synth_inputs(&st);
    let b = CpuBackend::new();
    let t0 = std::time::Instant::now();
    let tri = triangulate::triangulate(
        &b,
        &TriInput {
            cameras: &cams,
            keypoints: kp.view(),
        },
        &TriOptions::default(),
        &Progress::hidden(),
    )
    .unwrap();
    println!("tri {:.2}s: {}", t0.elapsed().as_secs_f64(), tri.summary());
    let rep = ehm_gpu::eval::evaluate_keypoints(
        tri.points.mapv(|x| x as f64).view(),
        st.keypoints3d.view(),
    )
    .unwrap();
    println!("TRI {}", rep.text());
    let mut fo = FitOptions::default();
    if std::env::var_os("PROBE_NOHEAD").is_some() {
        fo.w_head = 0.0;
    }
    let data = FitData {
        cameras: &cams,
        keypoints: kp.view(),
        tri: Some(&tri),
        head: Some(&head),
        fps: 30.0,
    };
    let t0 = std::time::Instant::now();
    let res = fit::fit(&b, &model, &data, &fo, None, &Progress::hidden()).unwrap();
    println!("fit {:.2}s", t0.elapsed().as_secs_f64());
    for s in &res.stages {
        println!(
            "  {} {} it {:.4e} -> {:.4e}",
            s.scope, s.iterations, s.cost_start, s.cost_end
        );
    }
    let out = ehm_gpu::model::lbs::skin(&model, &res.motion, false);
    let fk = ehm_gpu::model::lbs::openpose_keypoints(&out.joints);
    let rep = ehm_gpu::eval::evaluate_keypoints(fk.view(), st.keypoints3d.view()).unwrap();
    println!("FIT {}", rep.text());
}
