//! Evaluation (MPJPE, PA-MPJPE against annotated ground truth) and the quality filter, on
//! hand-built cases with exactly known answers.

mod common;

use approx::assert_abs_diff_eq;
use ehm_gpu::eval::{evaluate, evaluate_keypoints, evaluate_take, EvalOptions, EvalReport};
use ehm_gpu::geometry::camera::{Camera, CameraTable};
use ehm_gpu::io::ego_pose::{Annotation, FrameAnnotation, GroundTruth, Joint3d, Part};
use ehm_gpu::quality::{check_quality, QualityOptions, QualityReport};
use nalgebra::{Rotation3, Vector3};
use ndarray::{Array3, Array4};
use std::collections::BTreeMap;

const EPS: f64 = 1e-9;

/// A deterministic, non-degenerate 3D point (metres) for joint `j` at frame `t`.
fn joint_pos(t: usize, j: usize) -> Vector3<f64> {
    let (t, j) = (t as f64, j as f64);
    Vector3::new(
        0.3 * (1.7 * j + 0.1 * t).sin(),
        0.2 * (0.9 * j).cos() + 0.01 * t,
        1.0 + 0.05 * j + 0.1 * (2.3 * j).sin(),
    )
}

fn joint(p: Vector3<f64>, views: Option<u32>) -> Option<Joint3d> {
    Some(Joint3d {
        position: p.into(),
        num_views: views,
    })
}

/// Full ground truth of `part` at `frames`, every joint from 3 views.
fn full_frames(part: Part, frames: &[usize]) -> Annotation {
    let mut a = Annotation::new(part);
    for &t in frames {
        let joints = (0..part.joints())
            .map(|j| joint(joint_pos(t, j), Some(3)))
            .collect();
        a.frames.insert(t, frame(joints));
    }
    a
}

fn frame(joints3d: Vec<Option<Joint3d>>) -> FrameAnnotation {
    FrameAnnotation {
        joints3d,
        joints2d: BTreeMap::new(),
    }
}

fn body_gt(a: Annotation) -> GroundTruth {
    GroundTruth {
        body: Some(a),
        hand: None,
    }
}

/// Predictions (T, 67, 3), NaN everywhere except where `f(frame, joint)` gives a point for the
/// annotated joints of `part`.
fn predict(
    frames: usize,
    parts: &[Part],
    f: impl Fn(usize, Part, usize) -> Option<Vector3<f64>>,
) -> Array3<f64> {
    let mut p = Array3::from_elem((frames, 67, 3), f64::NAN);
    for t in 0..frames {
        for &part in parts {
            for (j, k) in part.keypoint_indices().into_iter().enumerate() {
                if let Some(x) = f(t, part, j) {
                    for c in 0..3 {
                        p[[t, k, c]] = x[c];
                    }
                }
            }
        }
    }
    p
}

/// Per-frame mean of |pred - gt| in mm over the annotated joints, averaged over frames.
fn reference_mpjpe(pred: &Array3<f64>, gt: &Annotation) -> f64 {
    let keypoints = gt.part.keypoint_indices();
    let per_frame: Vec<f64> = gt
        .frames
        .iter()
        .map(|(&t, fa)| {
            let e: Vec<f64> = fa
                .joints3d
                .iter()
                .zip(&keypoints)
                .filter_map(|(j, &k)| {
                    let g = Vector3::from(j.as_ref()?.position);
                    let p = Vector3::new(pred[[t, k, 0]], pred[[t, k, 1]], pred[[t, k, 2]]);
                    Some(1000.0 * (p - g).norm())
                })
                .collect();
            e.iter().sum::<f64>() / e.len() as f64
        })
        .collect();
    per_frame.iter().sum::<f64>() / per_frame.len() as f64
}

#[test]
fn a_known_offset_gives_exactly_that_mpjpe_and_zero_pa() {
    let gt = body_gt(full_frames(Part::Body, &[0, 1, 2]));
    let offset = Vector3::new(0.03, 0.04, 0.0); // 50 mm
    let pred = predict(3, &[Part::Body], |t, _, j| Some(joint_pos(t, j) + offset));
    let r = evaluate(pred.view(), &gt, &EvalOptions::default()).unwrap();
    let b = r.body.as_ref().unwrap();
    assert_abs_diff_eq!(b.mpjpe.mean_mm.unwrap(), 50.0, epsilon = EPS);
    assert_abs_diff_eq!(b.mpjpe.median_mm.unwrap(), 50.0, epsilon = EPS);
    assert_abs_diff_eq!(b.pa_mpjpe.mean_mm.unwrap(), 0.0, epsilon = EPS);
    assert_eq!((b.mpjpe.frames, b.mpjpe.joints), (3, 51));
    assert_eq!((b.pa_mpjpe.frames, b.pa_mpjpe.joints), (3, 51));
    assert_eq!((b.annotated_frames, b.gt_joints), (3, 51));
    assert_eq!((b.missing_predictions, b.excluded_min_views), (0, 0));
    assert!(r.hands.is_none());
    assert_eq!(r.min_views, Some(3));
}

#[test]
fn a_similar_copy_has_zero_pa_and_the_direct_mpjpe() {
    let gt = body_gt(full_frames(Part::Body, &[0, 4]));
    let r = Rotation3::from_euler_angles(0.4, -0.2, 1.1);
    let t = Vector3::new(0.2, -0.1, 0.05);
    let pred = predict(5, &[Part::Body], |f, _, j| {
        Some(0.8 * (r * joint_pos(f, j)) + t)
    });
    let rep = evaluate(pred.view(), &gt, &EvalOptions::default()).unwrap();
    let b = rep.body.unwrap();
    let expected = reference_mpjpe(&pred, gt.body.as_ref().unwrap());
    assert!(expected > 100.0, "the copy is far off before alignment");
    assert_abs_diff_eq!(b.mpjpe.mean_mm.unwrap(), expected, epsilon = EPS);
    assert_abs_diff_eq!(b.pa_mpjpe.mean_mm.unwrap(), 0.0, epsilon = 1e-7);
    // Frames without ground truth (1..3) are not evaluated.
    assert_eq!(b.mpjpe.frames, 2);
}

#[test]
fn a_mirror_image_is_not_aligned_away() {
    let gt = body_gt(full_frames(Part::Body, &[0]));
    let pred = predict(1, &[Part::Body], |t, _, j| {
        let p = joint_pos(t, j);
        Some(Vector3::new(-p.x, p.y, p.z))
    });
    let b = evaluate(pred.view(), &gt, &EvalOptions::default())
        .unwrap()
        .body
        .unwrap();
    assert!(b.pa_mpjpe.mean_mm.unwrap() > 1.0);
}

#[test]
fn joints_from_too_few_views_are_excluded() {
    let mut a = full_frames(Part::Body, &[0]);
    let joints = &mut a.frames.get_mut(&0).unwrap().joints3d;
    // Joint 0 from 2 views with a 1 m error; joint 1 without a view count (kept) and exact.
    joints[0] = joint(joint_pos(0, 0) + Vector3::new(1.0, 0.0, 0.0), Some(2));
    joints[1] = joint(joint_pos(0, 1), None);
    let gt = body_gt(a);
    let pred = predict(1, &[Part::Body], |t, _, j| Some(joint_pos(t, j)));

    let b = evaluate(pred.view(), &gt, &EvalOptions::default())
        .unwrap()
        .body
        .unwrap();
    assert_eq!(
        (b.excluded_min_views, b.gt_joints, b.mpjpe.joints),
        (1, 16, 16)
    );
    assert_abs_diff_eq!(b.mpjpe.mean_mm.unwrap(), 0.0, epsilon = EPS);

    let b2 = evaluate(pred.view(), &gt, &EvalOptions { min_views: 2 })
        .unwrap()
        .body
        .unwrap();
    assert_eq!((b2.excluded_min_views, b2.gt_joints), (0, 17));
    assert_abs_diff_eq!(b2.mpjpe.mean_mm.unwrap(), 1000.0 / 17.0, epsilon = EPS);
}

#[test]
fn missing_predictions_are_counted_not_hidden() {
    let gt = body_gt(full_frames(Part::Body, &[0, 1, 7]));
    let offset = Vector3::new(0.0, 0.0, 0.02);
    // Frame 0: joints 2, 5, 9 missing; frame 1: every joint missing; frame 7 is past T = 3.
    let pred = predict(3, &[Part::Body], |t, _, j| {
        let missing = t == 1 || (t == 0 && [2, 5, 9].contains(&j));
        (!missing).then(|| joint_pos(t, j) + offset)
    });
    let r = evaluate(pred.view(), &gt, &EvalOptions::default()).unwrap();
    let b = r.body.as_ref().unwrap();
    assert_eq!(b.annotated_frames, 3);
    assert_eq!(b.gt_joints, 51);
    assert_eq!(b.missing_predictions, 3 + 17 + 17);
    assert_eq!((b.mpjpe.frames, b.mpjpe.joints), (1, 14));
    assert_abs_diff_eq!(b.mpjpe.mean_mm.unwrap(), 20.0, epsilon = EPS);
    assert_abs_diff_eq!(b.matched_share().unwrap(), 14.0 / 51.0, epsilon = EPS);
    println!("{}", r.text());
    assert!(r
        .text()
        .contains("37 of 51 ground-truth joints had no prediction"));
}

#[test]
fn frames_are_averaged_before_the_take() {
    // Frame 0: 17 joints 10 mm off; frame 1: 2 joints 40 mm off; frame 2: 3 joints 100 mm off.
    let mut a = Annotation::new(Part::Body);
    let spec = [(0usize, 17usize, 0.010), (1, 2, 0.040), (2, 3, 0.100)];
    for &(t, n, _) in &spec {
        let joints = (0..17)
            .map(|j| {
                if j < n {
                    joint(joint_pos(t, j), Some(4))
                } else {
                    None
                }
            })
            .collect();
        a.frames.insert(t, frame(joints));
    }
    let gt = body_gt(a);
    let pred = predict(3, &[Part::Body], |t, _, j| {
        Some(joint_pos(t, j) + Vector3::new(0.0, spec[t].2, 0.0))
    });
    let b = evaluate(pred.view(), &gt, &EvalOptions::default())
        .unwrap()
        .body
        .unwrap();
    let per_frame_then_take = (10.0 + 40.0 + 100.0) / 3.0;
    let plain_mean = (17.0 * 10.0 + 2.0 * 40.0 + 3.0 * 100.0) / 22.0;
    assert_abs_diff_eq!(b.mpjpe.mean_mm.unwrap(), per_frame_then_take, epsilon = EPS);
    assert!((b.mpjpe.mean_mm.unwrap() - plain_mean).abs() > 20.0);
    assert_abs_diff_eq!(b.mpjpe.median_mm.unwrap(), 40.0, epsilon = EPS);
    assert_eq!((b.mpjpe.frames, b.mpjpe.joints), (3, 22));
    // Frame 1 has 2 joints, too few to align; the pure offsets align to zero elsewhere.
    assert_eq!(b.pa_skipped_groups, 1);
    assert_eq!((b.pa_mpjpe.frames, b.pa_mpjpe.joints), (2, 20));
    assert_abs_diff_eq!(b.pa_mpjpe.mean_mm.unwrap(), 0.0, epsilon = EPS);
}

#[test]
fn hands_are_aligned_one_by_one() {
    let gt = GroundTruth {
        body: None,
        hand: Some(full_frames(Part::Hand, &[0, 1])),
    };
    // Right hand (joints 0..21) and left hand (21..42) moved by different similarities.
    let ra = Rotation3::from_euler_angles(0.5, 0.1, -0.3);
    let rb = Rotation3::from_euler_angles(-0.7, 0.9, 0.2);
    let pred = predict(2, &[Part::Hand], |t, _, j| {
        let p = joint_pos(t, j);
        Some(if j < 21 {
            1.1 * (ra * p) + Vector3::new(0.1, 0.0, 0.0)
        } else {
            0.9 * (rb * p) - Vector3::new(0.0, 0.2, 0.1)
        })
    });
    let r = evaluate(pred.view(), &gt, &EvalOptions::default()).unwrap();
    assert!(r.body.is_none());
    let h = r.hands.unwrap();
    assert_abs_diff_eq!(h.pa_mpjpe.mean_mm.unwrap(), 0.0, epsilon = 1e-7);
    assert_eq!((h.pa_mpjpe.frames, h.pa_mpjpe.joints), (2, 84));
    let expected = reference_mpjpe(&pred, gt.hand.as_ref().unwrap());
    assert_abs_diff_eq!(h.mpjpe.mean_mm.unwrap(), expected, epsilon = EPS);

    // The same data as one 42-point body-like group cannot align to zero.
    let both: Vec<Vector3<f64>> = (0..42).map(|j| joint_pos(0, j)).collect();
    let moved: Vec<Vector3<f64>> = (0..42)
        .map(|j| {
            Vector3::new(
                pred[[0, hand_kp(j), 0]],
                pred[[0, hand_kp(j), 1]],
                pred[[0, hand_kp(j), 2]],
            )
        })
        .collect();
    let s = ehm_gpu::eval::similarity_procrustes(&moved, &both).unwrap();
    let joint_err: f64 = moved
        .iter()
        .zip(&both)
        .map(|(a, b)| (s.apply(a) - b).norm())
        .sum();
    assert!(joint_err > 1e-2);
}

fn hand_kp(j: usize) -> usize {
    Part::Hand.keypoint_indices()[j]
}

#[test]
fn a_hand_with_two_joints_is_not_aligned() {
    let mut a = full_frames(Part::Hand, &[0]);
    // The left hand keeps only 2 of its 21 joints.
    for j in a.frames.get_mut(&0).unwrap().joints3d[23..].iter_mut() {
        *j = None;
    }
    let gt = GroundTruth {
        body: None,
        hand: Some(a),
    };
    let pred = predict(1, &[Part::Hand], |t, _, j| {
        Some(joint_pos(t, j) + Vector3::new(0.0, 0.0, if j < 21 { 0.01 } else { 0.03 }))
    });
    let h = evaluate(pred.view(), &gt, &EvalOptions::default())
        .unwrap()
        .hands
        .unwrap();
    assert_eq!(h.pa_skipped_groups, 1);
    assert_eq!((h.pa_mpjpe.frames, h.pa_mpjpe.joints), (1, 21));
    assert_eq!((h.mpjpe.frames, h.mpjpe.joints), (1, 23));
    // MPJPE averages all 23 joints of the frame.
    assert_abs_diff_eq!(
        h.mpjpe.mean_mm.unwrap(),
        (21.0 * 10.0 + 2.0 * 30.0) / 23.0,
        epsilon = EPS
    );
}

#[test]
fn annotation_files_evaluate_like_the_structs() {
    let dir = tempfile::tempdir().unwrap();
    let mut body = full_frames(Part::Body, &[3, 10]);
    body.frames.get_mut(&3).unwrap().joints3d[4] = joint(joint_pos(3, 4), Some(1));
    let (bp, hp) = (dir.path().join("body.json"), dir.path().join("hand.json"));
    body.write(&bp).unwrap();
    full_frames(Part::Hand, &[10]).write(&hp).unwrap();
    let gt = GroundTruth {
        body: Some(Annotation::read(&bp, Part::Body).unwrap()),
        hand: Some(Annotation::read(&hp, Part::Hand).unwrap()),
    };
    let offset = Vector3::new(0.006, 0.0, 0.008); // 10 mm
    let pred = predict(12, &[Part::Body, Part::Hand], |t, _, j| {
        Some(joint_pos(t, j) + offset)
    });
    let r = evaluate(pred.view(), &gt, &EvalOptions::default()).unwrap();
    let (b, h) = (r.body.unwrap(), r.hands.unwrap());
    assert_eq!((b.excluded_min_views, b.mpjpe.joints), (1, 33));
    assert_eq!(h.mpjpe.joints, 42);
    for p in [&b, &h] {
        assert_abs_diff_eq!(p.mpjpe.mean_mm.unwrap(), 10.0, epsilon = 1e-6);
    }
}

#[test]
fn keypoint_arrays_compare_all_67() {
    let gt = Array3::from_shape_fn((2, 67, 3), |(t, k, c)| joint_pos(t, k)[c]);
    let mut gt_nan = gt.clone();
    gt_nan[[1, 3, 0]] = f64::NAN; // unknown ground truth: not evaluated
    let r = Rotation3::from_euler_angles(0.0, 0.0, 0.6);
    let mut pred = Array3::zeros((2, 67, 3));
    for t in 0..2 {
        for k in 0..67 {
            let p = Vector3::new(gt[[t, k, 0]], gt[[t, k, 1]], gt[[t, k, 2]]);
            // Body shifted 5 mm; each hand block rotated about the origin.
            let q = if k < 25 {
                p + Vector3::new(0.005, 0.0, 0.0)
            } else {
                r * p
            };
            for c in 0..3 {
                pred[[t, k, c]] = q[c];
            }
        }
    }
    pred[[0, 30, 2]] = f64::NAN; // missing prediction of a left-hand keypoint
    let rep = evaluate_keypoints(pred.view(), gt_nan.view()).unwrap();
    assert_eq!(rep.min_views, None);
    let (b, h) = (rep.body.unwrap(), rep.hands.unwrap());
    assert_eq!((b.gt_joints, b.mpjpe.joints), (49, 49));
    assert_abs_diff_eq!(b.mpjpe.mean_mm.unwrap(), 5.0, epsilon = EPS);
    assert_abs_diff_eq!(b.pa_mpjpe.mean_mm.unwrap(), 0.0, epsilon = EPS);
    assert_eq!(
        (h.gt_joints, h.missing_predictions, h.mpjpe.joints),
        (84, 1, 83)
    );
    assert_eq!((h.pa_mpjpe.frames, h.pa_mpjpe.joints), (2, 83));
    assert_abs_diff_eq!(h.pa_mpjpe.mean_mm.unwrap(), 0.0, epsilon = 1e-7);
    assert!(h.mpjpe.mean_mm.unwrap() > 50.0);
}

#[test]
fn bad_shapes_are_errors() {
    let gt = body_gt(full_frames(Part::Body, &[0]));
    let wrong = Array3::<f64>::zeros((2, 25, 3));
    assert!(evaluate(wrong.view(), &gt, &EvalOptions::default()).is_err());
    let a = Array3::<f64>::zeros((2, 67, 3));
    let b = Array3::<f64>::zeros((3, 67, 3));
    assert!(evaluate_keypoints(a.view(), b.view()).is_err());
    let mut short = full_frames(Part::Body, &[0]);
    short.frames.get_mut(&0).unwrap().joints3d.pop();
    assert!(evaluate(a.view(), &body_gt(short), &EvalOptions::default()).is_err());
}

#[test]
fn take_reports_carry_the_name_and_check_frames() {
    let take = ehm_gpu::take::Take {
        name: "synthetic_take".into(),
        fps: 30.0,
        frames: 2,
        views: vec![],
        keypoints: Array4::zeros((0, 2, 67, 3)),
        people: vec![],
        person: Default::default(),
        wearer_check: true,
        head: None,
        ground_truth: Some(body_gt(full_frames(Part::Body, &[1]))),
        gt_motion: None,
        warnings: vec![],
        body_layout: Default::default(),
        detector: None,
        sync: ehm_gpu::io::manifest::SyncSpec::Mode(ehm_gpu::io::manifest::SyncMode::Off),
        time_offsets: vec![],
    };
    let pred = predict(2, &[Part::Body], |t, _, j| Some(joint_pos(t, j)));
    let r = evaluate_take(&take, pred.view(), &EvalOptions::default()).unwrap();
    assert_eq!(r.take.as_deref(), Some("synthetic_take"));
    assert!(r.text().contains("of take synthetic_take"));
    let short = predict(1, &[Part::Body], |t, _, j| Some(joint_pos(t, j)));
    assert!(evaluate_take(&take, short.view(), &EvalOptions::default()).is_err());
    let no_gt = ehm_gpu::take::Take {
        ground_truth: None,
        ..take
    };
    assert!(evaluate_take(&no_gt, pred.view(), &EvalOptions::default()).is_err());
}

#[test]
fn reports_print_and_write_json() {
    let gt = body_gt(full_frames(Part::Body, &[0, 1]));
    let pred = predict(2, &[Part::Body], |t, _, j| {
        Some(joint_pos(t, j) + Vector3::new(0.012, 0.0, 0.0))
    });
    let r: EvalReport = evaluate(pred.view(), &gt, &EvalOptions::default()).unwrap();
    let text = r.text();
    println!("{text}");
    assert!(text.contains("12.00 / 12.00"), "{text}");
    assert!(text.contains("hands  no ground truth"), "{text}");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out/eval.json");
    r.write_json(&path).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["min_views"], 3);
    assert_eq!(v["hands"], serde_json::Value::Null);
    assert_eq!(v["body"]["mpjpe"]["frames"], 2);
    assert_eq!(v["body"]["missing_predictions"], 0);
    assert_abs_diff_eq!(
        v["body"]["mpjpe"]["mean_mm"].as_f64().unwrap(),
        12.0,
        epsilon = 1e-9
    );
}

// ---------------------------------------------------------------------------------------------
// Quality filter

/// A noise-free scene: 4 fisheye views (3840 px), 10 frames, exact projections (conf >= 0.7).
fn scene() -> (CameraTable, Array4<f32>, Array3<f64>) {
    common::tri_scene(10, 4, 0.0, 0.0, 11)
}

fn quality(
    points: &Array3<f64>,
    det: &Array4<f32>,
    cams: &CameraTable,
    coverage: f64,
) -> QualityReport {
    check_quality(
        points.view(),
        det.view(),
        cams,
        coverage,
        &QualityOptions::default(),
    )
    .unwrap()
}

#[test]
fn perfect_projections_pass() {
    let (cams, det, pts) = scene();
    let r = quality(&pts, &det, &cams, 0.9);
    assert_eq!(r.samples, 4 * 10 * 67);
    assert_eq!((r.failures, r.missing_3d, r.behind_camera), (0, 0, 0));
    assert_eq!(r.failure_share, Some(0.0));
    assert!(r.passed && r.reasons.is_empty());
    assert_eq!(r.views.len(), 4);
    assert!(r.views.iter().all(|v| v.failure_share == Some(0.0)));
    assert!(r.text().starts_with("quality passed"), "{}", r.text());
}

/// Moves every `every`-th detection of every view by `dx` pixels.
fn move_detections(det: &mut Array4<f32>, every: usize, dx: f32) {
    for v in 0..det.shape()[0] {
        for t in 0..det.shape()[1] {
            for k in 0..67 {
                if (t * 67 + k) % every == 0 {
                    det[[v, t, k, 0]] += dx;
                }
            }
        }
    }
}

#[test]
fn twenty_percent_far_detections_fail() {
    let (cams, mut det, pts) = scene();
    move_detections(&mut det, 5, 100.0); // the limit is 100 px at 3840 px width
    move_detections(&mut det, 5, 1.0);
    let r = quality(&pts, &det, &cams, 0.9);
    assert_abs_diff_eq!(r.failure_share.unwrap(), 0.2, epsilon = 1e-12);
    assert!(r.views.iter().all(|v| v.failure_share == Some(0.2)));
    assert!(!r.passed);
    assert_eq!(r.reasons.len(), 1);
    assert!(r.reasons[0].contains("20.0%"), "{:?}", r.reasons);
    println!("{}", r.text());
    assert!(!r.reprojection_ok && r.coverage_ok);
    assert!(r.text().starts_with("quality FAILED (reprojection)"));

    let (cams, mut det, pts) = scene();
    move_detections(&mut det, 20, 300.0); // 5%
    assert!(quality(&pts, &det, &cams, 0.9).passed);
}

#[test]
fn low_coverage_fails() {
    let (cams, det, pts) = scene();
    let r = quality(&pts, &det, &cams, 0.4);
    assert!(!r.passed);
    assert_eq!(r.reasons.len(), 1);
    assert!(r.reasons[0].contains("coverage 40.0%"), "{:?}", r.reasons);
    assert!(r.reprojection_ok && !r.coverage_ok);
    assert!(r.text().starts_with("quality FAILED (coverage)"));
    assert!(quality(&pts, &det, &cams, 0.5).passed);
}

/// One view of `width` x `height` pixels: 67 points at frame 0 and their detections `dx` pixels
/// off.
fn single_view_sized(width: u32, height: u32, dx: f64) -> QualityReport {
    let (cams, _, pts) = scene();
    let c0 = cams.get(0, 0);
    let cam = Camera {
        intrinsics: c0.intrinsics.scaled(width, height),
        pose: c0.pose,
    };
    let pts = pts.slice(ndarray::s![0..1, .., ..]).to_owned();
    let mut det = Array4::<f32>::zeros((1, 1, 67, 3));
    for k in 0..67 {
        let uv = cam
            .project(&Vector3::new(
                pts[[0, k, 0]],
                pts[[0, k, 1]],
                pts[[0, k, 2]],
            ))
            .unwrap();
        det[[0, 0, k, 0]] = (uv.x + dx) as f32;
        det[[0, 0, k, 1]] = uv.y as f32;
        det[[0, 0, k, 2]] = 0.9;
    }
    quality(&pts, &det, &CameraTable::fixed(vec![cam], 1), 0.9)
}

/// [`single_view_sized`] in landscape 16:9.
fn single_view(width: u32, dx: f64) -> QualityReport {
    single_view_sized(width, width * 9 / 16, dx)
}

#[test]
fn the_pixel_threshold_scales_with_image_width() {
    assert!(single_view(1920, 30.0).passed);
    assert!(single_view(3840, 60.0).passed);
    let r = single_view(3840, 120.0);
    assert!(!r.passed);
    assert_eq!(r.failure_share, Some(1.0));
    assert!(!single_view(1920, 60.0).passed);
}

#[test]
fn a_portrait_view_has_the_threshold_of_its_long_side() {
    // 1088 x 1920 (a phone or a GoPro turned on its side) has the pixel scale of 1920 x 1088:
    // 40 px passes as at 1920 px, where scaling by the width (28 px) would fail it.
    assert!(single_view_sized(1088, 1920, 40.0).passed);
    assert!(!single_view_sized(1088, 1920, 60.0).passed);
    assert!(single_view_sized(2160, 3840, 90.0).passed);
}

#[test]
fn missing_and_behind_points_fail_their_samples() {
    let (cams, det, mut pts) = scene();
    // 13 of 67 keypoints missing in every frame: 19.4% of the samples.
    for t in 0..10 {
        for k in 0..13 {
            pts[[t, k, 0]] = f64::NAN;
        }
    }
    let r = quality(&pts, &det, &cams, 0.9);
    assert_eq!((r.missing_3d, r.failures), (4 * 10 * 13, 4 * 10 * 13));
    assert!(!r.passed);

    // Every camera turned around: every sample is behind it.
    let (mut turned, det, pts) = scene();
    let flip = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI).into_inner();
    for c in turned.cams.iter_mut() {
        c.pose.r = flip * c.pose.r;
        c.pose.t = flip * c.pose.t;
    }
    let r = quality(&pts, &det, &turned, 0.9);
    assert_eq!(r.behind_camera, r.samples);
    assert_eq!(r.failure_share, Some(1.0));
}

#[test]
fn unconfident_detections_are_not_checked() {
    let (cams, mut det, pts) = scene();
    for v in 0..4 {
        for t in 0..10 {
            for k in 0..30 {
                det[[v, t, k, 0]] += 500.0;
                det[[v, t, k, 2]] = 0.3;
            }
        }
    }
    det[[0, 0, 40, 1]] = f32::NAN; // confident but not a pixel: invalid, not checked
    let r = quality(&pts, &det, &cams, 0.9);
    assert_eq!(r.samples, 4 * 10 * 37 - 1);
    assert_eq!(r.invalid_detections, 1);
    assert!(r.passed);

    let none = Array4::<f32>::zeros((4, 10, 67, 3));
    let r = quality(&pts, &none, &cams, 0.9);
    assert_eq!(r.failure_share, None);
    assert!(!r.passed && r.reasons[0].contains("no detections"));
}

#[test]
fn inconsistent_quality_input_is_an_error() {
    let (cams, det, pts) = scene();
    let opts = QualityOptions::default();
    let short = pts.slice(ndarray::s![0..5, .., ..]).to_owned();
    assert!(check_quality(short.view(), det.view(), &cams, 0.9, &opts).is_err());
    let few = det.slice(ndarray::s![0..3, .., .., ..]).to_owned();
    assert!(check_quality(pts.view(), few.view(), &cams, 0.9, &opts).is_err());
    assert!(check_quality(pts.view(), det.view(), &cams, 1.5, &opts).is_err());
    let mut per_frame = cams.clone();
    per_frame.per_frame = true; // claims per-frame cameras but holds one per view
    assert!(check_quality(pts.view(), det.view(), &per_frame, 0.9, &opts).is_err());
    let bad = QualityOptions {
        max_error_px: -1.0,
        ..Default::default()
    };
    assert!(check_quality(pts.view(), det.view(), &cams, 0.9, &bad).is_err());
}
