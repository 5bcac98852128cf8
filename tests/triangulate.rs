//! Triangulation on both backends: one test body, parity between them, accuracy, degenerate input.

mod common;

use common::Need;
use ehm_gpu::backend::Backend;
use ehm_gpu::progress::Progress;
use ehm_gpu::triangulate::{self, baselines, Status, TriInput, TriOptions, TriOutput};

fn run(
    b: &dyn Backend,
    cams: &ehm_gpu::geometry::camera::CameraTable,
    kp: &ndarray::Array4<f32>,
    opts: &TriOptions,
) -> TriOutput {
    let input = TriInput {
        cameras: cams,
        keypoints: kp.view(),
    };
    ehm_gpu::pipeline::triangulate(b, &input, opts, &Progress::hidden()).unwrap()
}

/// The one test body: accurate points and outliers rejected on noisy data with 5% outliers.
fn check_accuracy(b: &dyn Backend) -> TriOutput {
    let (cams, kp, gt) = common::tri_scene(60, 4, 4.0, 0.05, 3);
    let out = run(b, &cams, &kp, &TriOptions::default());
    let (med, p95, n) = baselines::error_stats(&out.points.view(), &gt.view());
    println!(
        "{}: {n} points, median {med:.1} mm, p95 {p95:.1} mm; {}",
        b.name(),
        out.summary()
    );
    assert!(n as f64 > 0.99 * (60.0 * 67.0), "too few points: {n}");
    assert!(med < 12.0 && p95 < 25.0, "median {med} p95 {p95}");
    out
}

fn main() {
    let mut trials = vec![
        common::trial(
            "accuracy_and_parity_across_backends",
            &[Need::Gpu],
            accuracy_and_parity_across_backends,
        ),
        common::trial(
            "ransac_beats_plain_dlt_and_the_released_method",
            &[],
            ransac_beats_plain_dlt_and_the_released_method,
        ),
    ];
    for views in [31usize, 64] {
        trials.push(common::trial(
            format!("many_views_{views}_capped_pairs_match_exhaustive_on_both_backends"),
            &[Need::Gpu],
            move || many_views(views),
        ));
    }
    trials.extend(common::on_backends(
        "degenerate_input",
        &[],
        check_degenerate,
    ));
    trials.extend(common::on_backends(
        "portrait_views_have_the_threshold_of_their_long_side",
        &[],
        portrait_views_have_the_threshold_of_their_long_side,
    ));
    trials.extend(common::on_backends(
        "cameras_at_one_place_are_degenerate",
        &[],
        cameras_at_one_place_are_degenerate,
    ));
    common::run(trials)
}

fn accuracy_and_parity_across_backends() {
    let outs: Vec<(String, TriOutput)> = common::backends()
        .iter()
        .map(|b| (b.name(), check_accuracy(b.as_ref())))
        .collect();
    let (_, cpu) = &outs[0];
    for (name, gpu) in &outs[1..] {
        let total = cpu.status.len();
        let mut same = 0;
        let mut worst: f64 = 0.0;
        for t in 0..cpu.status.shape()[0] {
            for k in 0..67 {
                let a = cpu.inliers.slice(ndarray::s![t, k, ..]);
                let b = gpu.inliers.slice(ndarray::s![t, k, ..]);
                if a == b && cpu.status[[t, k]] == gpu.status[[t, k]] {
                    same += 1;
                    if cpu.status[[t, k]] == 0 {
                        for c in 0..3 {
                            worst = worst
                                .max((cpu.points[[t, k, c]] - gpu.points[[t, k, c]]).abs() as f64);
                        }
                    }
                }
            }
        }
        let share = same as f64 / total as f64;
        println!(
            "{name}: same inliers and status on {:.2}% of points, worst point difference {:.3} mm",
            100.0 * share,
            1000.0 * worst
        );
        assert!(share >= 0.99, "{name}: inlier sets agree on only {share}");
        assert!(worst < 1e-3, "{name}: points differ by {worst} m");
        assert_eq!(cpu.counts.bad_observations, gpu.counts.bad_observations);
    }
}

/// A ring of `views` cameras (31, as CMU Panoptic's HD dome; 64, the limit: masks of two words), 10%
/// outliers: RANSAC over the capped pair list ([`triangulate::ransac_pairs`], 256 pairs) is as
/// accurate as over every pair on the CPU, and the GPU agrees with the CPU, inliers above view 32
/// included.
fn many_views(views: usize) {
    let (cams, kp, gt) = common::tri_scene(8, views, 4.0, 0.1, 21);
    let capped = TriOptions::default();
    let every = TriOptions {
        max_pairs: usize::MAX,
        ..TriOptions::default()
    };
    let pairs = triangulate::ransac_pairs(&cams, capped.max_pairs);
    assert!(
        pairs.len() < views * (views - 1) / 2
            && pairs.len() >= capped.max_pairs.min(views * (views - 1) / 2) / 2
    );
    for v in 0..views {
        assert!(
            pairs.iter().any(|&(i, j)| i == v || j == v),
            "view {v} in no pair"
        );
    }
    let cpu = ehm_gpu::backend::CpuBackend::new();
    let a = run(&cpu, &cams, &kp, &capped);
    let b = run(&cpu, &cams, &kp, &every);
    let (ma, pa, na) = baselines::error_stats(&a.points.view(), &gt.view());
    let (mb, pb, nb) = baselines::error_stats(&b.points.view(), &gt.view());
    println!(
        "{views} views, {} of {} pairs: median {ma:.2} / p95 {pa:.2} mm on {na} points; every pair: {mb:.2} / {pb:.2} mm on {nb}",
        pairs.len(),
        views * (views - 1) / 2
    );
    assert!(na >= nb && ma <= 1.05 * mb + 0.05 && pa <= 1.05 * pb + 0.1);
    let gpu = run(common::gpu().unwrap().as_ref(), &cams, &kp, &capped);
    let (mut same, mut worst, mut high) = (0usize, 0.0f64, 0usize);
    for t in 0..8 {
        for k in 0..67 {
            let x = a.inliers.slice(ndarray::s![t, k, ..]);
            let y = gpu.inliers.slice(ndarray::s![t, k, ..]);
            if x == y && a.status[[t, k]] == gpu.status[[t, k]] {
                same += 1;
                if a.status[[t, k]] == 0 {
                    high += usize::from(views > 32 && y[views - 1] == 1);
                    for c in 0..3 {
                        worst =
                            worst.max((a.points[[t, k, c]] - gpu.points[[t, k, c]]).abs() as f64);
                    }
                }
            }
        }
    }
    let share = same as f64 / (8.0 * 67.0);
    println!(
        "gpu: same inliers and status on {:.1}%, worst {:.3} mm",
        100.0 * share,
        1e3 * worst
    );
    assert!(share >= 0.99 && worst < 1e-3, "share {share} worst {worst}");
    assert!(
        views <= 32 || high > 100,
        "view {} an inlier of only {high} points",
        views - 1
    );
    assert_eq!(
        a.num_views.iter().map(|&n| n as usize).max().unwrap() > 32,
        views > 32
    );
}

fn ransac_beats_plain_dlt_and_the_released_method() {
    let (cams, kp, gt) = common::tri_scene(40, 4, 4.0, 0.1, 9);
    let input = TriInput {
        cameras: &cams,
        keypoints: kp.view(),
    };
    let opts = TriOptions::default();
    let ours = triangulate::cpu::run(&input, &opts, &Progress::hidden());
    let (_, p95_ours, _) = baselines::error_stats(&ours.points.view(), &gt.view());
    let (_, p95_dlt, _) =
        baselines::error_stats(&baselines::dlt_all(&input, &opts).view(), &gt.view());
    let (_, p95_rel, _) =
        baselines::error_stats(&baselines::released(&input, &opts).view(), &gt.view());
    println!("p95: ours {p95_ours:.1} mm, plain DLT {p95_dlt:.1} mm, released {p95_rel:.1} mm");
    assert!(p95_ours < p95_dlt && p95_ours < p95_rel);
}

/// Degenerate and malformed observations give missing points with reasons, never NaN neighbours.
fn check_degenerate(b: &dyn Backend) {
    let (cams, mut kp, _) = common::tri_scene(4, 4, 0.0, 0.0, 5);
    // Frame 0, keypoint 0: only one confident view.
    for v in 1..4 {
        kp[[v, 0, 0, 2]] = 0.3;
    }
    // Frame 0, keypoint 1: NaN coordinates and out-of-range confidences everywhere.
    kp[[0, 0, 1, 0]] = f32::NAN;
    kp[[1, 0, 1, 2]] = 1.5;
    kp[[2, 0, 1, 2]] = -0.2;
    kp[[3, 0, 1, 2]] = f32::NAN;
    // Frame 1, keypoint 2: a point on the baseline of cameras 0 and 1, seen only by them.
    let c0 = cams.get(0, 1).center();
    let c1 = cams.get(1, 1).center();
    let p = c0 + (c1 - c0) * 0.5;
    for v in 0..4 {
        kp[[v, 1, 2, 2]] = 0.0;
    }
    for v in 0..2 {
        if let Some(uv) = cams.get(v, 1).project(&p) {
            kp[[v, 1, 2, 0]] = uv.x as f32;
            kp[[v, 1, 2, 1]] = uv.y as f32;
            kp[[v, 1, 2, 2]] = 0.9;
        }
    }
    // Frame 2, keypoint 3: two confident views that disagree by 400 px (across the roughly
    // horizontal epipolar lines).
    for v in 2..4 {
        kp[[v, 2, 3, 2]] = 0.0;
    }
    kp[[1, 2, 3, 1]] += 400.0;
    let out = run(b, &cams, &kp, &TriOptions::default());
    assert_eq!(out.status[[0, 0]], Status::TooFewViews as u8);
    assert_eq!(out.status[[0, 1]], Status::TooFewViews as u8);
    assert_eq!(out.status[[1, 2]], Status::Degenerate as u8, "{}", b.name());
    assert_eq!(
        out.status[[2, 3]],
        Status::NoConsensus as u8,
        "{}",
        b.name()
    );
    assert_eq!(out.counts.bad_observations, 4);
    // Every other point is valid and finite.
    let mut valid = 0;
    for t in 0..4 {
        for k in 0..67 {
            if [(0, 0), (0, 1), (1, 2), (2, 3)].contains(&(t, k)) {
                assert!(out.points[[t, k, 0]].is_nan());
                continue;
            }
            assert_eq!(out.status[[t, k]], 0, "{} ({t},{k})", b.name());
            assert!(out
                .points
                .slice(ndarray::s![t, k, ..])
                .iter()
                .all(|x| x.is_finite()));
            valid += 1;
        }
    }
    assert_eq!(valid, 4 * 67 - 4);
    let summary = out.summary();
    for reason in ["too_few_views 2", "degenerate 1", "no_consensus 1"] {
        assert!(summary.contains(reason), "{}: {summary}", b.name());
    }
}

fn cameras_at_one_place_are_degenerate(b: &dyn Backend) {
    let (mut cams, kp, _) = common::tri_scene(2, 3, 1.0, 0.0, 6);
    let first = cams.cams[0].pose;
    for c in cams.cams.iter_mut() {
        c.pose = first;
    }
    let out = run(b, &cams, &kp, &TriOptions::default());
    assert!(out.status.iter().all(|&s| s != 0), "{}", b.name());
    assert!(out.points.iter().all(|x| x.is_nan()));
}

/// Four 1080 x 1920 (portrait) views with exact detections but one view's shifted by `dx`
/// pixels: the share of the points that keep that view as an inlier.
fn shifted_view_inlier_share(b: &dyn Backend, dx: f32) -> f64 {
    use ehm_gpu::geometry::camera::{Camera, CameraTable};
    let (cams, _, gt) = common::tri_scene(4, 4, 0.0, 0.0, 5);
    let portrait: Vec<Camera> = (0..4)
        .map(|v| {
            let c = cams.get(v, 0);
            Camera {
                intrinsics: c.intrinsics.scaled(1080, 1920),
                pose: c.pose,
            }
        })
        .collect();
    let (frames, views) = (gt.shape()[0], portrait.len());
    let mut kp = ndarray::Array4::<f32>::zeros((views, frames, 67, 3));
    for t in 0..frames {
        for k in 0..67 {
            let p = nalgebra::Vector3::new(gt[[t, k, 0]], gt[[t, k, 1]], gt[[t, k, 2]]);
            for (v, cam) in portrait.iter().enumerate() {
                let Some(uv) = cam.project(&p) else { continue };
                let shift = if v == 3 { dx } else { 0.0 };
                kp[[v, t, k, 0]] = uv.x as f32 + shift;
                kp[[v, t, k, 1]] = uv.y as f32;
                kp[[v, t, k, 2]] = 0.9;
            }
        }
    }
    let out = run(
        b,
        &CameraTable::fixed(portrait, frames),
        &kp,
        &TriOptions::default(),
    );
    let valid: Vec<(usize, usize)> = (0..frames)
        .flat_map(|t| (0..67).map(move |k| (t, k)))
        .filter(|&(t, k)| out.status[[t, k]] == 0 && kp[[3, t, k, 2]] > 0.0)
        .collect();
    assert!(valid.len() > 200, "{} points", valid.len());
    let kept = valid
        .iter()
        .filter(|&&(t, k)| out.inliers[[t, k, 3]] == 1)
        .count();
    kept as f64 / valid.len() as f64
}

/// The inlier threshold (35 px at a 3840 px long side) is 17.5 px for a 1080 x 1920 view, as for
/// the same camera in landscape, not 9.8 px (its width): a view 14 px off stays an inlier, one
/// 30 px off does not, on both backends (the GPU's `cam_long_side` twin of
/// `Intrinsics::long_side`).
fn portrait_views_have_the_threshold_of_their_long_side(b: &dyn Backend) {
    let near = shifted_view_inlier_share(b, 14.0);
    let far = shifted_view_inlier_share(b, 30.0);
    println!("a view 14 px off is an inlier of {near:.3} of the points, 30 px off of {far:.3}");
    assert!(near > 0.95, "{near}");
    assert!(far < 0.05, "{far}");
}
