//! The command line end to end: exit codes, outputs and error messages.

mod common;

use common::cli::{arg as s, fails, ok};
use common::Need;
use std::path::Path;

/// The arguments of `ehm-gpu fit --take TAKE --out OUT --backend cpu EXTRA...`.
fn fit_cpu_args<'a>(take: &'a Path, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "fit",
        "--take",
        s(take),
        "--out",
        s(out),
        "--backend",
        "cpu",
    ];
    args.extend_from_slice(extra);
    args
}

/// `ehm-gpu fit --take TAKE --out OUT --backend cpu EXTRA...`, which must succeed; its output.
fn fit_cpu(take: &Path, out: &Path, extra: &[&str]) -> String {
    ok(&fit_cpu_args(take, out, extra))
}

/// `ehm-gpu synth --out TAKE --frames FRAMES --views VIEWS --seed SEED`, which must succeed.
fn synth_take(take: &Path, frames: &str, views: &str, seed: &str) {
    ok(&[
        "synth",
        "--out",
        s(take),
        "--frames",
        frames,
        "--views",
        views,
        "--seed",
        seed,
    ]);
}

fn main() {
    let mut trials = vec![
        common::trial(
            "synth_model_and_mesh_outputs",
            &[],
            synth_model_and_mesh_outputs,
        ),
        common::trial("info_lists_adapters", &[], info_lists_adapters),
    ];
    trials.push(common::trial(
        "sixty_and_thirty_fps_agree",
        &[],
        sixty_and_thirty_fps_agree,
    ));
    trials.push(common::trial(
        "keypoint_calibration_recovers_detector_offsets",
        &[],
        keypoint_calibration_recovers_detector_offsets,
    ));
    trials.push(common::trial(
        "eval_leave_one_out_reports_views_groups_and_keypoints",
        &[],
        eval_leave_one_out_reports_views_groups_and_keypoints,
    ));
    trials.push(common::trial(
        "the_declared_detector_sets_the_fits_defaults",
        &[],
        the_declared_detector_sets_the_fits_defaults,
    ));
    trials.push(common::trial(
        "refine_cameras_recovers_a_perturbed_rig",
        &[],
        refine_cameras_recovers_a_perturbed_rig,
    ));
    trials.push(common::trial(
        "a_view_whose_clock_is_off_is_found_and_aligned",
        &[],
        a_view_whose_clock_is_off_is_found_and_aligned,
    ));
    // The main commands with each backend, as a user runs them.
    for backend in ["cpu", "gpu"] {
        let needs: &[Need] = if backend == "gpu" { &[Need::Gpu] } else { &[] };
        trials.push(common::trial(
            format!("synth_triangulate_fit_eval [{backend}]"),
            needs,
            move || synth_triangulate_fit_eval(backend),
        ));
        trials.push(common::trial(
            format!("demo_runs_end_to_end [{backend}]"),
            needs,
            move || demo_runs_end_to_end(backend),
        ));
    }
    common::run(trials)
}

fn synth_model_and_mesh_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.npz");
    ok(&["synth-model", "--out", s(&model), "--seed", "2"]);
    let info = ok(&["info", "--model", s(&model)]);
    assert!(info.contains("6890") && info.contains("13776"), "{info}");
    let motion = dir.path().join("motion.npz");
    ehm_gpu::model::Motion::random(5, 3, 1.0)
        .save(&motion)
        .unwrap();
    let out = dir.path().join("out.npz");
    ok(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&motion),
        "--out",
        s(&out),
        "--backend",
        "cpu",
    ]);
    let mut npz = ehm_gpu::io::npz::NpzIn::open(&out).unwrap();
    npz.float("vertices", &[Some(5), Some(6890), Some(3)])
        .unwrap();
    npz.float("joints", &[Some(5), Some(73), Some(3)]).unwrap();
    npz.float("keypoints", &[Some(5), Some(67), Some(3)])
        .unwrap();
    for ext in ["obj", "ply"] {
        let m = dir.path().join(format!("frame.{ext}"));
        ok(&[
            "mesh",
            "--model",
            s(&model),
            "--motion",
            s(&motion),
            "--out",
            s(&m),
            "--frame",
            "4",
            "--backend",
            "cpu",
        ]);
        assert!(std::fs::metadata(&m).unwrap().len() > 100_000);
    }
    let obj = std::fs::read_to_string(dir.path().join("frame.obj")).unwrap();
    assert_eq!(obj.lines().filter(|l| l.starts_with("v ")).count(), 6890);
    assert_eq!(obj.lines().filter(|l| l.starts_with("f ")).count(), 13776);
    // A frame past the end, a bad extension, a missing model, a broken motion: clear errors.
    let e = fails(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&motion),
        "--out",
        s(&dir.path().join("x.obj")),
        "--frame",
        "9",
    ]);
    assert!(e.contains("--frame 9") && e.contains("5 frames"), "{e}");
    let e = fails(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&motion),
        "--out",
        s(&dir.path().join("x.txt")),
    ]);
    assert!(e.contains("x.txt"), "{e}");
    let e = fails(&[
        "mesh",
        "--model",
        s(&dir.path().join("nope.npz")),
        "--motion",
        s(&motion),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("nope.npz"), "{e}");
    let bad = dir.path().join("bad_motion.npz");
    let mut w = ehm_gpu::io::npz::NpzOut::create(&bad).unwrap();
    w.add("root_orient", &ndarray::Array2::<f64>::zeros((4, 3)))
        .unwrap();
    w.add("pose_body", &ndarray::Array2::<f64>::zeros((4, 60)))
        .unwrap();
    w.finish().unwrap();
    let e = fails(&[
        "mesh",
        "--model",
        s(&model),
        "--motion",
        s(&bad),
        "--out",
        s(&out),
    ]);
    assert!(
        e.contains("bad_motion.npz") && e.contains("pose_body") && e.contains("(4, 63)"),
        "{e}"
    );
}

fn info_lists_adapters() {
    let text = ok(&["info"]);
    assert!(
        text.contains("GPU adapters") && text.contains("--backend auto") && text.contains("cpu:"),
        "{text}"
    );
    if common::under_ci() {
        assert!(text.contains("max_storage_buffer_binding_size"), "{text}");
    }
}

/// `eval --leave-one-out` on a small synthetic take: a row per view, per keypoint group and (with
/// --per-keypoint) per keypoint, in the text and in the JSON, each held-out sample in one of each.
fn eval_leave_one_out_reports_views_groups_and_keypoints() {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take");
    synth_take(&take, "12", "3", "2");
    let json = dir.path().join("loo.json");
    let text = ok(&[
        "eval",
        "--leave-one-out",
        "--take",
        s(&take),
        "--backend",
        "cpu",
        "--per-keypoint",
        "--json",
        s(&json),
    ]);
    for want in [
        "cam01",
        "overall",
        "group",
        "body",
        "face",
        "feet",
        "hands",
        "LHip",
        "rhand_Index4",
    ] {
        assert!(text.contains(want), "{want:?} missing:\n{text}");
    }
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = |key: &str| r[key].as_array().unwrap().clone();
    let total = |rows: &[serde_json::Value]| -> u64 {
        rows.iter().map(|v| v["samples"].as_u64().unwrap()).sum()
    };
    let overall = r["overall"]["samples"].as_u64().unwrap();
    assert!(overall > 0);
    let (views, groups, keypoints) = (rows("views"), rows("groups"), rows("keypoints"));
    assert_eq!(views.len(), 3);
    assert!(views.iter().all(|v| v["view"].is_string()));
    let names: Vec<&str> = groups
        .iter()
        .map(|g| g["group"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["body", "face", "feet", "hands"]);
    assert!(
        keypoints.len() > 50 && keypoints.len() <= 67,
        "{}",
        keypoints.len()
    );
    assert!(keypoints
        .iter()
        .all(|k| k["keypoint"].is_string() && k["group"].is_string()));
    assert_eq!(
        (total(&views), total(&groups), total(&keypoints)),
        (overall, overall, overall)
    );
    // The synthetic detections are near the model's points: every group's fit is held out close.
    for g in &groups {
        let px = g["fit_px"].as_f64().unwrap();
        assert!(px.is_finite() && px < 30.0, "{g}");
    }
    // Every row has the in-sample DLT, the held-out view's own detections included, and a view
    // is reprojected closer by the DLT that uses it than by the one that does not.
    for v in views
        .iter()
        .chain(&groups)
        .chain(&keypoints)
        .chain([&r["overall"]])
    {
        assert!(
            v["dlt_in_sample_px"].as_f64().is_some_and(f64::is_finite),
            "{v}"
        );
    }
    for v in &views {
        let (inside, held) = (
            v["dlt_in_sample_px"].as_f64().unwrap(),
            v["dlt_px"].as_f64().unwrap(),
        );
        assert!(inside < held, "{v}");
        // The synthetic detections' noise is drawn anew every frame: its frame-to-frame part is
        // about all of it (more, with the outliers: a second difference spreads each over three
        // frames), where a real capture's is a quarter (README, Real captures).
        let jitter = v["dlt_in_sample_jitter_px"].as_f64().unwrap();
        assert!(jitter > 0.8 * inside && jitter < 2.0 * inside, "{v}");
    }
    assert!(
        text.contains("in sample") && text.contains("frame to frame"),
        "{text}"
    );
    assert!(!text.contains("one frame's detections repeated"), "{text}");
}

fn synth_triangulate_fit_eval(backend: &str) {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take");
    synth_take(&take, "40", "3", "5");
    let tri = dir.path().join("tri.npz");
    let text = ok(&[
        "triangulate",
        "--take",
        s(&take),
        "--out",
        s(&tri),
        "--backend",
        backend,
        "--compare",
    ]);
    assert!(
        text.contains("plain DLT") && text.contains("released") && text.contains("ehm-gpu"),
        "{text}"
    );
    let fit = dir.path().join("fit.npz");
    let text = ok(&[
        "fit",
        "--take",
        s(&take),
        "--tri",
        s(&tri),
        "--out",
        s(&fit),
        "--backend",
        backend,
    ]);
    assert!(
        text.contains("synthetic SMPL-H model") && text.contains("quality"),
        "{text}"
    );
    let mut npz = ehm_gpu::io::npz::NpzIn::open(&fit).unwrap();
    for (k, shape) in [
        ("trans", vec![Some(1), Some(40), Some(3)]),
        ("pose_body", vec![Some(1), Some(40), Some(63)]),
        ("pose_hand", vec![Some(1), Some(40), Some(90)]),
        ("betas_per_frame", vec![Some(1), Some(40), Some(16)]),
        ("cam_R", vec![Some(3), Some(40), Some(3), Some(3)]),
        ("intrins", vec![Some(3), Some(40), Some(3), Some(3)]),
        ("joints3d", vec![Some(1), Some(40), Some(67), Some(3)]),
        ("joints2d", vec![Some(3), Some(40), Some(67), Some(2)]),
    ] {
        npz.float_any(k)
            .and_then(|a| npz.check_shape(k, a.shape(), &shape))
            .unwrap();
    }
    assert!(npz.has("valid") && npz.has("quality_passed") && npz.has("tri_points3d"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("fit.json")).unwrap())
            .unwrap();
    assert_eq!(summary["frames"], 40);
    // The views' noise scales of the last stage, per view and keypoint group.
    for cam in ["cam01", "cam02", "cam03"] {
        for g in ["body", "hands"] {
            let v = summary["noise_scales"][cam][g].as_f64().unwrap();
            assert!((0.25..=4.0).contains(&v), "{cam} {g}: {v}");
        }
    }
    // The groups' noise levels (1..4; this short take's body residuals come out about 1.5 times
    // what sigma_2d_px says).
    for g in ["body", "hands"] {
        let l = summary["noise_levels"][g].as_f64().unwrap();
        assert!((1.0..=4.0).contains(&l), "{g}: {l}");
    }
    let ev = dir.path().join("eval.json");
    let text = ok(&[
        "eval",
        "--fit",
        s(&fit),
        "--take",
        s(&take),
        "--json",
        s(&ev),
    ]);
    assert!(text.contains("body") && text.contains("hands"), "{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ev).unwrap()).unwrap();
    let body = report["body"]["mpjpe"]["mean_mm"].as_f64().unwrap();
    assert!(body < 25.0, "body MPJPE {body} mm");
    // The fit also runs without --tri (it triangulates), and eval takes the annotation files.
    ok(&[
        "fit",
        "--take",
        s(&take),
        "--out",
        s(&dir.path().join("fit2.npz")),
        "--backend",
        backend,
        "--w-smooth",
        "2",
    ]);
    ok(&[
        "eval",
        "--fit",
        s(&tri),
        "--gt",
        s(&take.join("annotations/body.json")),
        "--gt",
        s(&take.join("annotations/hand.json")),
    ]);
    // A broken keypoint file is an error naming the file.
    let kp = take.join("keypoints2d/cam02/000007_keypoints.json");
    std::fs::write(&kp, "{\"people\": [{\"pose_keypoints_2d\": [1, 2]}]}").unwrap();
    let e = fails(&[
        "triangulate",
        "--take",
        s(&take),
        "--out",
        s(&tri),
        "--backend",
        backend,
    ]);
    assert!(
        e.contains("000007_keypoints.json") && e.contains("pose_keypoints_2d"),
        "{e}"
    );
}

fn demo_runs_end_to_end(backend: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let args = [
        "demo",
        "--out",
        s(&out),
        "--frames",
        "30",
        "--views",
        "3",
        "--backend",
        backend,
    ];
    let text = ok(&args);
    assert!(
        text.contains("triangulation alone") && text.contains("SMPL-H fit"),
        "{text}"
    );
    for f in [
        "model.npz",
        "take/take.json",
        "tri.npz",
        "fit.npz",
        "fit_frame0000.obj",
        "eval.json",
        "summary.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let e = fails(&args);
    assert!(e.contains("exists"), "{e}");
}

/// Fitted keypoints (T, 67, 3) of a fit.npz.
fn fitted_keypoints(fit: &Path) -> ndarray::Array3<f64> {
    let mut npz = ehm_gpu::io::npz::NpzIn::open(fit).unwrap();
    let a = npz.float_any("joints3d").unwrap();
    let s = a.shape().to_vec();
    a.into_shape_with_order((s[1], s[2], s[3])).unwrap()
}

/// Mean distance (mm) of keypoints `ks` between frames 2t of `a` and t of `b`.
fn mean_gap_mm(
    a: &ndarray::Array3<f64>,
    b: &ndarray::Array3<f64>,
    ks: std::ops::Range<usize>,
) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for t in 0..b.shape()[0] {
        for k in ks.clone() {
            let d: f64 = (0..3)
                .map(|c| (a[[2 * t, k, c]] - b[[t, k, c]]).powi(2))
                .sum::<f64>()
                .sqrt();
            if d.is_finite() {
                sum += d;
                n += 1;
            }
        }
    }
    1000.0 * sum / n.max(1) as f64
}

/// One motion captured at 60 fps (120 frames) and at 30 fps (60 frames, every other frame of the
/// same motion, its own detector noise): the two fits agree within the noise, since every temporal
/// term scales with the take's frame rate.
fn sixty_and_thirty_fps_agree() {
    let dir = tempfile::tempdir().unwrap();
    let mut fits = Vec::new();
    let mut errors = Vec::new();
    for (name, frames, fps) in [("t60", "120", "60"), ("t30", "60", "30")] {
        let take = dir.path().join(name);
        ok(&[
            "synth",
            "--out",
            s(&take),
            "--frames",
            frames,
            "--fps",
            fps,
            "--motion-fps",
            "60",
            "--views",
            "4",
            "--seed",
            "7",
        ]);
        let fit = dir.path().join(format!("{name}.npz"));
        fit_cpu(&take, &fit, &[]);
        let ev = dir.path().join(format!("{name}.eval.json"));
        ok(&[
            "eval",
            "--fit",
            s(&fit),
            "--take",
            s(&take),
            "--json",
            s(&ev),
        ]);
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&ev).unwrap()).unwrap();
        errors.push((
            r["body"]["mpjpe"]["mean_mm"].as_f64().unwrap(),
            r["hands"]["mpjpe"]["mean_mm"].as_f64().unwrap(),
        ));
        fits.push(fitted_keypoints(&fit));
    }
    let body_gap = mean_gap_mm(&fits[0], &fits[1], 0..25);
    let hand_gap = mean_gap_mm(&fits[0], &fits[1], 25..67);
    eprintln!(
        "60 fps {:?} mm, 30 fps {:?} mm; gap body {body_gap:.2} hands {hand_gap:.2} mm",
        errors[0], errors[1]
    );
    for (e, gap, what) in [
        ((errors[0].0, errors[1].0), body_gap, "body"),
        ((errors[0].1, errors[1].1), hand_gap, "hands"),
    ] {
        assert!(e.0 < 10.0 && e.1 < 10.0, "{what}: MPJPE {e:?} mm");
        // Independent errors of that size put two fits about sqrt(e60^2 + e30^2) apart.
        let noise = (e.0 * e.0 + e.1 * e.1).sqrt();
        assert!(
            gap < 1.2 * noise,
            "{what}: the fits are {gap:.2} mm apart, their errors {e:?} mm"
        );
    }
}

/// Body MPJPE (mm) of `fit` against `take`'s ground truth.
fn body_mpjpe(fit: &Path, take: &Path, dir: &Path) -> f64 {
    let ev = dir.join("eval.json");
    ok(&["eval", "--fit", s(fit), "--take", s(take), "--json", s(&ev)]);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&ev).unwrap()).unwrap();
    r["body"]["mpjpe"]["mean_mm"].as_f64().unwrap()
}

/// One view whose clock runs 2.5 frames behind (`synth --time-offset`, motion at 120 fps for a
/// sub-frame offset): `fit` finds the offset from the keypoints within a quarter frame, leaves the
/// other views at exactly 0, records it in fit.json, and fits as well as on the synchronised take
/// (within 0.5 mm), where `--sync off` costs more than 1 mm; the synchronised take gets no
/// offsets; given offsets (take.json `sync`) are checked against the take's views.
/// `refine-cameras` on a synthetic take whose calibration was turned and shifted (0.6 degrees
/// and 40 mm per camera but the first): the refined rig explains the detections as well as the
/// true one (the median reprojection within 3% of the true rig's) and triangulates the take's
/// shape as the true one does (PA-MPJPE within 0.3 mm); intrinsics are kept; `--also` pools a
/// second take of the rig and refuses takes of another calibration or other views; bad
/// arguments are refused. (The rig's relative geometry comes back only in part: on this ring of
/// cameras around one person a camera's turn and a shift across its view trade places, README
/// Stage 2.)
fn refine_cameras_recovers_a_perturbed_rig() {
    use ehm_gpu::geometry::camera::{Camera, Pose};
    use nalgebra::{Rotation3, Unit, Vector3};
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take");
    synth_take(&take, "60", "4", "1");
    let truth: Vec<(String, Camera)> = ehm_gpu::pipeline::open_take_inputs(&take)
        .unwrap()
        .views
        .iter()
        .map(|v| (v.name.clone(), v.calib))
        .collect();
    let perturbed: Vec<(String, Camera)> = truth
        .iter()
        .enumerate()
        .map(|(i, (n, c))| {
            if i == 0 {
                return (n.clone(), *c);
            }
            let f = i as f64;
            let axis = Unit::new_normalize(Vector3::new(f, 1.0, -0.5 * f));
            let rot = Rotation3::from_axis_angle(&axis, 0.6f64.to_radians());
            let shift = Vector3::new(-f, 2.0, 0.5 * f).normalize() * 0.04;
            let r = rot.into_inner() * c.pose.r;
            let centre = c.center() + shift;
            let pose = Pose {
                r,
                t: -(r * centre),
            };
            (
                n.clone(),
                Camera {
                    intrinsics: c.intrinsics,
                    pose,
                },
            )
        })
        .collect();
    ehm_gpu::io::pose2sim_calib::write(take.join("Calib_perturbed.toml"), &perturbed, "perturbed")
        .unwrap();
    let manifest = take.join("take.json");
    let original = std::fs::read_to_string(&manifest).unwrap();
    // take.json with `calibration` set to `file`, or as synth wrote it (its gopro_calibs.csv).
    let use_calibration = |file: Option<&str>| {
        let mut j: serde_json::Value = serde_json::from_str(&original).unwrap();
        if let Some(f) = file {
            j["calibration"] = f.into();
        }
        std::fs::write(&manifest, j.to_string()).unwrap();
    };
    // refine-cameras on the take as its take.json says; its report.
    let refine = |out: &Path| {
        let report = dir.path().join("refine.json");
        let said = ok(&[
            "refine-cameras",
            "--take",
            s(&take),
            "--out",
            s(out),
            "--json",
            s(&report),
        ]);
        assert!(said.contains("wrote") && said.contains("overall"), "{said}");
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&report).unwrap())
            .unwrap()
    };
    use_calibration(None);
    let true_px = refine(&dir.path().join("Calib_same.toml"))["overall"]["before_px"]
        .as_f64()
        .unwrap();
    use_calibration(Some("Calib_perturbed.toml"));
    let refined = take.join("Calib_refined.toml");
    let r = refine(&refined);
    let (bad_px, got_px) = (
        r["overall"]["before_px"].as_f64().unwrap(),
        r["overall"]["after_px"].as_f64().unwrap(),
    );
    eprintln!(
        "median reprojection: perturbed {bad_px:.2} px, refined {got_px:.2}, true {true_px:.2}"
    );
    assert!(
        bad_px > 1.3 * true_px && got_px < 1.03 * true_px,
        "{bad_px} {got_px} {true_px}"
    );
    let got = ehm_gpu::io::pose2sim_calib::read_pose2sim_calib(&refined).unwrap();
    assert_eq!(got.len(), truth.len());
    for ((na, a), (nb, b)) in got.iter().zip(&truth) {
        assert_eq!((na, a.intrinsics), (nb, b.intrinsics));
    }
    // The take triangulated through each calibration: body PA-MPJPE (mean, mm) against its
    // ground truth.
    let pa_mm = |file: Option<&str>| {
        use_calibration(file);
        let tri = dir.path().join("tri.npz");
        ok(&[
            "triangulate",
            "--take",
            s(&take),
            "--out",
            s(&tri),
            "--backend",
            "cpu",
        ]);
        let out = ok(&["eval", "--fit", s(&tri), "--take", s(&take)]);
        let line = out
            .lines()
            .find(|l| l.starts_with("body"))
            .unwrap()
            .to_string();
        line.split_whitespace()
            .nth(7)
            .unwrap()
            .parse::<f64>()
            .unwrap()
    };
    let (pa_bad, pa_got, pa_true) = (
        pa_mm(Some("Calib_perturbed.toml")),
        pa_mm(Some("Calib_refined.toml")),
        pa_mm(None),
    );
    eprintln!("body PA-MPJPE: perturbed {pa_bad} mm, refined {pa_got}, true {pa_true}");
    assert!(
        pa_bad > pa_true + 1.0 && (pa_got - pa_true).abs() < 0.3,
        "{pa_bad} {pa_got} {pa_true}"
    );
    // Pooled with a second take of the rig (the same seed: the same cameras, 20 frames) that
    // uses the same perturbed calibration: both takes in the report, the true rig's fit again.
    let second = dir.path().join("second");
    synth_take(&second, "20", "4", "1");
    let second_json = second.join("take.json");
    let second_manifest = std::fs::read_to_string(&second_json).unwrap();
    let mut j: serde_json::Value = serde_json::from_str(&second_manifest).unwrap();
    j["calibration"] = take
        .join("Calib_perturbed.toml")
        .display()
        .to_string()
        .into();
    std::fs::write(&second_json, j.to_string()).unwrap();
    use_calibration(Some("Calib_perturbed.toml"));
    let report = dir.path().join("pooled.json");
    let pooled = take.join("Calib_pooled.toml");
    ok(&[
        "refine-cameras",
        "--take",
        s(&take),
        "--also",
        s(&second),
        "--out",
        s(&pooled),
        "--json",
        s(&report),
    ]);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["takes"], serde_json::json!(["synth-s1", "synth-s1"]));
    assert_eq!(r["frames"], 80);
    let pooled_px = r["overall"]["after_px"].as_f64().unwrap();
    assert!(pooled_px < 1.03 * true_px, "{pooled_px} {true_px}");
    // With its own (true) calibration the second take is another rig to refine-cameras, and a
    // take with other views too.
    std::fs::write(&second_json, &second_manifest).unwrap();
    let third = dir.path().join("third");
    synth_take(&third, "20", "3", "1");
    for (other, said) in [(&second, "calibrated elsewhere"), (&third, "same views")] {
        let e = fails(&[
            "refine-cameras",
            "--take",
            s(&take),
            "--also",
            s(other),
            "--out",
            s(&pooled),
        ]);
        assert!(e.contains(said), "{e}");
    }
    // Bad arguments, each refused with a message naming what is wrong.
    let rig_json = take.join("rig.json");
    for (extra, said) in [
        (&["--out", s(&rig_json)][..], ".toml"),
        (&["--out", s(&refined), "--rounds", "0"][..], "rounds"),
        (
            &["--out", s(&refined), "--pose-huber-px", "nan"][..],
            "huber",
        ),
    ] {
        let mut args = vec!["refine-cameras", "--take", s(&take)];
        args.extend_from_slice(extra);
        let e = fails(&args);
        assert!(e.contains(said), "{extra:?}: {e}");
    }
}

fn a_view_whose_clock_is_off_is_found_and_aligned() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let synth = |name: &str, extra: &[&str]| {
        let take = d.join(name);
        let mut args = vec![
            "synth",
            "--out",
            s(&take),
            "--frames",
            "120",
            "--views",
            "4",
            "--seed",
            "1",
            "--motion-fps",
            "120",
        ];
        args.extend_from_slice(extra);
        ok(&args);
        take
    };
    let clean = synth("clean", &[]);
    let late = synth("late", &["--time-offset", "cam02=2.5"]);
    let fit = |take: &Path, name: &str, extra: &[&str]| {
        let out = d.join(format!("{name}.npz"));
        let said = fit_cpu(take, &out, extra);
        let j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap())
                .unwrap();
        let offsets: Vec<f64> = (1..=4)
            .map(|c| j["time_offsets"][format!("cam0{c}")].as_f64().unwrap())
            .collect();
        (body_mpjpe(&out, take, d), offsets, said)
    };
    let (e_clean, o_clean, _) = fit(&clean, "clean", &[]);
    assert_eq!(o_clean, vec![0.0; 4], "a synchronised take got offsets");
    let (e_late, o_late, said) = fit(&late, "late", &[]);
    assert!((o_late[1] - 2.5).abs() < 0.25, "{o_late:?}");
    assert_eq!([o_late[0], o_late[2], o_late[3]], [0.0; 3], "{o_late:?}");
    assert!(said.contains("cam02 +2."), "{said}");
    let (e_off, o_off, _) = fit(&late, "late-off", &["--sync", "off"]);
    assert_eq!(o_off, vec![0.0; 4]);
    eprintln!(
        "body MPJPE: synchronised {e_clean:.2} mm; cam02 2.5 frames late, aligned {e_late:.2}, --sync off {e_off:.2}"
    );
    assert!(e_late < e_clean + 0.5, "{e_late} against {e_clean}");
    assert!(e_off > e_clean + 1.0, "{e_off} against {e_clean}");
    // Given offsets: a view the take does not have, and an offset longer than the take.
    let manifest = late.join("take.json");
    let original = std::fs::read_to_string(&manifest).unwrap();
    for (sync, expect) in [
        (r#"{"cam09": 1.0}"#, "sync.cam09"),
        (r#"{"cam02": 500.0}"#, "fewer than the take's 120 frames"),
        (r#""sometimes""#, "sync"),
    ] {
        let mut m: serde_json::Value = serde_json::from_str(&original).unwrap();
        m["sync"] = serde_json::from_str(sync).unwrap();
        std::fs::write(&manifest, m.to_string()).unwrap();
        let e = fails(&[
            "triangulate",
            "--take",
            s(&late),
            "--out",
            s(&d.join("x.npz")),
        ]);
        assert!(e.contains(expect), "{sync}: {e}");
    }
    // A triangulation made with other offsets than the fit aligns the take with: refused.
    std::fs::write(&manifest, &original).unwrap();
    let unsynced = d.join("unsynced-tri.npz");
    ok(&[
        "triangulate",
        "--take",
        s(&late),
        "--out",
        s(&unsynced),
        "--sync",
        "off",
    ]);
    let e = fails(&[
        "fit",
        "--take",
        s(&late),
        "--tri",
        s(&unsynced),
        "--out",
        s(&d.join("y.npz")),
    ]);
    assert!(e.contains("time_offsets") && e.contains("--sync"), "{e}");
    let mut m: serde_json::Value = serde_json::from_str(&original).unwrap();
    m["sync"] = serde_json::json!({"cam02": 2.5});
    std::fs::write(&manifest, m.to_string()).unwrap();
    let (e_given, o_given, _) = fit(&late, "late-given", &[]);
    assert_eq!(o_given, vec![0.0, 2.5, 0.0, 0.0]);
    assert!(e_given < e_clean + 0.5, "{e_given} against {e_clean}");
}

/// Detections with COCO-like keypoint offsets (hips 6 cm wider): the keypoint calibration brings
/// the body MPJPE to within 1 mm of the same take without offsets, writes `joints3d_model` and
/// `keypoint_offsets`, and its offsets preset a later fit through
/// `--keypoint-offsets`; a file without them is an error naming the file and the key.
fn keypoint_calibration_recovers_detector_offsets() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut takes = Vec::new();
    for profile in ["none", "coco"] {
        let take = d.join(profile);
        ok(&[
            "synth",
            "--out",
            s(&take),
            "--frames",
            "120",
            "--views",
            "4",
            "--seed",
            "2",
            "--keypoint-offsets",
            profile,
        ]);
        takes.push(take);
    }
    let fit = |take: &Path, name: &str, extra: &[&str]| {
        let out = d.join(format!("{name}.npz"));
        fit_cpu(take, &out, extra);
        let e = body_mpjpe(&out, take, d);
        (out, e)
    };
    let off = ["--keypoint-calibration", "off"];
    let (plain_fit, plain) = fit(&takes[0], "plain", &off);
    // Detections on the model's points: the data support no offset, so the calibrating default
    // keeps the uncalibrated fit exactly (no re-run).
    let (default_fit, default) = fit(&takes[0], "plain-default", &[]);
    let joints = |f: &Path| {
        let mut npz = ehm_gpu::io::npz::NpzIn::open(f).unwrap();
        let o = npz.float("keypoint_offsets", &[Some(67), Some(3)]).unwrap();
        (npz.float_any("joints3d").unwrap(), o)
    };
    let ((a, _), (b, o)) = (joints(&plain_fit), joints(&default_fit));
    assert!(o.iter().all(|&x| x == 0.0), "offsets {o:?}");
    assert_eq!(a, b, "the default fit differs from the uncalibrated one");
    assert_eq!(default, plain);
    let (_, uncalibrated) = fit(&takes[1], "coco-off", &off);
    let (calibrated_fit, calibrated) = fit(&takes[1], "coco-on", &[]);
    eprintln!(
        "body MPJPE: no offsets {plain:.2} mm; COCO offsets uncalibrated {uncalibrated:.2}, calibrated {calibrated:.2}"
    );
    assert!(
        uncalibrated > plain + 1.0,
        "the offsets should cost accuracy uncalibrated"
    );
    assert!(
        calibrated < plain + 1.0,
        "calibrated {calibrated:.2} mm against {plain:.2} mm without offsets"
    );
    let mut npz = ehm_gpu::io::npz::NpzIn::open(&calibrated_fit).unwrap();
    let o = npz.float("keypoint_offsets", &[Some(67), Some(3)]).unwrap();
    // The offsets hold what the shape, fitted first, did not take (synth's COCO hips are 6 cm
    // wider, which the shape takes in part).
    let longest = (0..67)
        .map(|k| (0..3).map(|c| o[[k, c]].powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    assert!(longest > 0.005, "the longest offset is {longest} m");
    use ehm_gpu::model::kp;
    let with = npz.float_any("joints3d").unwrap();
    let model = npz.float_any("joints3d_model").unwrap();
    let gap = (0..3)
        .map(|c| (with[[0, 10, kp::L_HIP, c]] - model[[0, 10, kp::L_HIP, c]]).powi(2))
        .sum::<f64>()
        .sqrt();
    let len = (0..3)
        .map(|c| o[[kp::L_HIP, c]].powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        (gap - len).abs() < 1e-4,
        "joints3d - joints3d_model {gap} vs offset {len}"
    );
    // Preset from the calibrated fit, without calibrating again.
    let (_, preset) = fit(
        &takes[1],
        "coco-preset",
        &[
            "--keypoint-offsets",
            s(&calibrated_fit),
            "--keypoint-calibration",
            "off",
        ],
    );
    eprintln!("preset offsets, no calibration: {preset:.2} mm");
    assert!(preset < uncalibrated - 0.5, "preset {preset:.2} mm");
    let bad = d.join("bad.npz");
    let mut out = ehm_gpu::io::npz::NpzOut::create(&bad).unwrap();
    out.add("other", &ndarray::Array2::<f32>::zeros((67, 3)))
        .unwrap();
    out.finish().unwrap();
    let err = fails(&[
        "fit",
        "--take",
        s(&takes[1]),
        "--out",
        s(&d.join("x.npz")),
        "--keypoint-offsets",
        s(&bad),
    ]);
    assert!(
        err.contains("bad.npz") && err.contains("keypoint_offsets"),
        "{err}"
    );
}

/// The `sigma_smooth_rot` and hand threshold a fit.json records.
fn smoothing_and_hand_threshold(fit: &Path) -> (f64, f64) {
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fit.with_extension("json")).unwrap())
            .unwrap();
    let o = &j["options"];
    (
        o["sigma_smooth_rot"].as_f64().unwrap(),
        o["min_conf_hand"].as_f64().unwrap(),
    )
}

/// take.json `detector` picks the detector's defaults for `fit` (MediaPipe's: half the rotation
/// smoothness sigma, hands above 0.5), the stderr line says why; a fit-options file's
/// `sigma_smooth_rot` and a named `--detector` win over it; an unknown name is refused.
fn the_declared_detector_sets_the_fits_defaults() {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take");
    synth_take(&take, "12", "3", "1");
    let manifest = take.join("take.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    let default = ehm_gpu::fit::FitOptions::default().sigma_smooth_rot;
    let fit = dir.path().join("fit.npz");
    fit_cpu(&take, &fit, &[]);
    assert_eq!(smoothing_and_hand_threshold(&fit), (default, 0.6));
    m["detector"] = "mediapipe".into();
    std::fs::write(&manifest, m.to_string()).unwrap();
    let text = fit_cpu(&take, &fit, &[]);
    assert!(
        text.contains("detector Mediapipe (take.json detector)") && text.contains("x 0.5"),
        "{text}"
    );
    assert_eq!(smoothing_and_hand_threshold(&fit), (0.5 * default, 0.5));
    let opts = dir.path().join("opts.json");
    std::fs::write(&opts, r#"{"sigma_smooth_rot": 0.03}"#).unwrap();
    fit_cpu(&take, &fit, &["--fit-options", s(&opts)]);
    assert_eq!(smoothing_and_hand_threshold(&fit), (0.03, 0.5));
    fit_cpu(&take, &fit, &["--detector", "paper"]);
    assert_eq!(smoothing_and_hand_threshold(&fit), (default, 0.6));
    m["detector"] = "yolo".into();
    std::fs::write(&manifest, m.to_string()).unwrap();
    let err = fails(&fit_cpu_args(&take, &fit, &[]));
    assert!(
        err.contains("take.json") && err.contains("detector") && err.contains("mediapipe"),
        "{err}"
    );
}
