//! Stage 1 (`detect`) with the real MediaPipe models of ../shared/models on ONNX Runtime: a
//! real photograph, the real 4-camera videos of ../shared/data/pose2sim_static (detect, then
//! triangulate and fit on the result), and the errors a user meets (no runtime library, no
//! model file, a wrong input shape, an unreadable image, a video without frames).

mod common;

use common::cli::run_with as ehm;
use common::Need;
use ehm_gpu::backend::CpuBackend;
use ehm_gpu::detect::{self, config::Config, DetectOptions};
use ehm_gpu::model::skeleton::kp;
use ehm_gpu::progress::Progress;
use std::path::{Path, PathBuf};
use std::process::Command;

const MODELS: &str = "models/mediapipe";
const DATA: &str = "data/pose2sim_static";
const ASTRONAUT: &str = "data/images/astronaut.png";

fn models_dir() -> PathBuf {
    common::shared_path(MODELS).parent().unwrap().to_path_buf()
}

fn options() -> DetectOptions {
    DetectOptions {
        models: models_dir(),
        ..DetectOptions::default()
    }
}

fn read_people(dir: &Path, frame: usize) -> Vec<ehm_gpu::io::openpose::Keypoints67> {
    ehm_gpu::io::openpose::read_people(dir.join(ehm_gpu::io::openpose::frame_file_name(frame)))
        .unwrap()
        .0
}

fn dist(p: &[f64; 3], q: [f64; 2]) -> f64 {
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
}

/// A take folder whose views `cams` each hold the photograph as frame 0.
fn photo_take(cams: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("photo");
    for c in cams {
        std::fs::create_dir_all(take.join("frames").join(c)).unwrap();
        std::fs::copy(
            common::shared_path(ASTRONAUT),
            take.join("frames").join(c).join("000000.png"),
        )
        .unwrap();
    }
    (dir, take)
}

/// The pose model on a real photograph (512 x 512, a person from the waist up): nose and eyes
/// within 25 px (5% of the image) of where a person sees them, shoulders within 75 px (MediaPipe
/// puts them about 60 px higher and further in than the shoulders under the bulky suit) and on
/// the right sides.
fn mediapipe_finds_the_astronauts_face_and_shoulders() {
    let (_dir, take) = photo_take(&["cam01"]);
    let r = detect::detect_take(&take, None, &options(), &Progress::hidden()).unwrap();
    assert_eq!((r.frames, r.views[0].detected), (1, 1), "{r:?}");
    let people = read_people(&take.join("keypoints2d/cam01"), 0);
    assert_eq!(people.len(), 1);
    let k = &people[0];
    // Looked at once: nose tip (222, 128), eyes (200, 110) and (246, 110), shoulder joints
    // under the suit near (95, 240) and (345, 240).
    for (i, at, tol) in [
        (kp::NOSE, [222.0, 128.0], 25.0),
        (kp::R_EYE, [200.0, 110.0], 25.0),
        (kp::L_EYE, [246.0, 110.0], 25.0),
        (kp::R_SHOULDER, [95.0, 240.0], 75.0),
        (kp::L_SHOULDER, [345.0, 240.0], 75.0),
    ] {
        let d = dist(&k[i], at);
        eprintln!("keypoint {i}: {:?}, {d:.1} px from {at:?}", k[i]);
        assert!(
            k[i][2] > 0.5 && d < tol,
            "keypoint {i} at {:?}, {d:.1} px from {at:?}",
            k[i]
        );
    }
    // The person's right is the image's left.
    assert!(
        k[kp::R_SHOULDER][0] < k[kp::NOSE][0] - 50.0
            && k[kp::L_SHOULDER][0] > k[kp::NOSE][0] + 40.0
    );
    assert!(k[kp::R_SHOULDER][1] > k[kp::NOSE][1] + 40.0);
    // take.json records the keypoint space the files are in.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(take.join("take.json")).unwrap()).unwrap();
    assert_eq!(m["keypoint_space"], "raw");
    // ... and that MediaPipe's body model made them, so `fit` takes MediaPipe's defaults.
    assert_eq!(m["detector"], "mediapipe");
}

/// A take triangulated on the CPU with the default options.
fn triangulate(tk: &ehm_gpu::take::Take) -> ehm_gpu::triangulate::TriOutput {
    ehm_gpu::pipeline::triangulate_take(
        &CpuBackend::new(),
        tk,
        &ehm_gpu::pipeline::camera_table(tk),
        &Default::default(),
        &Progress::hidden(),
    )
    .unwrap()
}

/// `detect` with the crop warp on the GPU (`--crop-on gpu`, the same path users take) finds the
/// keypoints the CPU crop warp finds on the photograph, within 0.5 px.
fn the_gpu_crop_warp_detects_what_the_cpu_does() {
    let (_dir, take) = photo_take(&["cam01"]);
    let cpu = detect::detect_take(
        &take,
        Some(&take.join("cpu")),
        &options(),
        &Progress::hidden(),
    )
    .unwrap();
    let opts = DetectOptions {
        crop_backend: common::gpu().expect("a GPU trial"),
        ..options()
    };
    let gpu =
        detect::detect_take(&take, Some(&take.join("gpu")), &opts, &Progress::hidden()).unwrap();
    assert_eq!(cpu.crops, gpu.crops);
    let a = &read_people(&take.join("cpu/cam01"), 0)[0];
    let b = &read_people(&take.join("gpu/cam01"), 0)[0];
    let worst = a
        .iter()
        .zip(b)
        .filter(|(p, _)| p[2] > 0.5)
        .map(|(p, q)| dist(p, [q[0], q[1]]))
        .fold(0.0f64, f64::max);
    eprintln!("GPU against CPU crop warp: worst confident keypoint {worst:.3} px apart");
    assert!(worst < 0.5, "{worst} px");
}

/// The capture's videos and calibration only (no detections).
fn video_take() -> (tempfile::TempDir, PathBuf) {
    let src = common::shared_path(DATA);
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("static");
    std::fs::create_dir_all(take.join("videos")).unwrap();
    for c in 1..=4 {
        std::fs::copy(
            src.join(format!("videos/cam0{c}.mp4")),
            take.join(format!("videos/cam0{c}.mp4")),
        )
        .unwrap();
    }
    std::fs::copy(
        src.join("Calib_qualisys.toml"),
        take.join("Calib_qualisys.toml"),
    )
    .unwrap();
    (dir, take)
}

/// The real 4-camera videos: `detect` (the CLI) finds the person in every frame of every view;
/// the four views' detections agree through the real calibration (triangulated, they reproject
/// within a few pixels and cover nearly every body point), and the 3D person is a standing
/// adult in a T-pose; hands sit at the wrists and point along the forearms; triangulate and
/// fit then run on the result unchanged.
///
/// The OpenPose files shipped beside these videos are of another moment of the session (their
/// person, like Pose2Sim's own .trc, stands near the world origin with the arms lowered; the
/// videos show it 1 m away in a T-pose), so the detections are checked against the geometry,
/// which is independent of any detector, instead.
fn detects_triangulates_and_fits_the_real_videos() {
    let (dir, take) = video_take();
    let t = take.to_str().unwrap();
    let models = models_dir();
    let out = ehm(
        &["detect", "--take", t, "--models", models.to_str().unwrap()],
        &[],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    assert!(
        stdout.contains("frames/s per stage") && stdout.contains("inference"),
        "{stdout}"
    );
    let tk = ehm_gpu::pipeline::open_take_inputs(&take).unwrap();
    assert_eq!((tk.views.len(), tk.frames), (4, 11));
    // Detected frame by frame from the videos, unlike the shipped detections (one frame's,
    // repeated: tests/real_capture.rs).
    assert!(
        !tk.warnings.iter().any(|w| w.contains("the same in all")),
        "{:?}",
        tk.warnings
    );
    for (v, view) in tk.views.iter().enumerate() {
        let dir = take.join("keypoints2d").join(&view.name);
        let (mut hands, mut hand_frames) = (0usize, 0usize);
        for f in 0..tk.frames {
            let p = read_people(&dir, f);
            assert_eq!(p.len(), 1, "view {v} frame {f}: the person");
            let k = &p[0];
            for (wrist, elbow, block) in [
                (kp::L_WRIST, kp::L_ELBOW, kp::LEFT_HAND),
                (kp::R_WRIST, kp::R_ELBOW, kp::RIGHT_HAND),
            ] {
                if k[block][2] == 0.0 || k[wrist][2] < 0.5 || k[elbow][2] < 0.5 {
                    continue;
                }
                hand_frames += 1;
                // The hand's wrist at the body's wrist, the middle fingertip beyond it along
                // the forearm.
                let near = dist(&k[block], [k[wrist][0], k[wrist][1]]);
                let fore = [k[wrist][0] - k[elbow][0], k[wrist][1] - k[elbow][1]];
                let tip = &k[block + 12];
                let along = (tip[0] - k[wrist][0]) * fore[0] + (tip[1] - k[wrist][1]) * fore[1];
                let len = (fore[0].powi(2) + fore[1].powi(2)).sqrt();
                if near < 0.5 * len && along > 0.0 {
                    hands += 1;
                }
            }
        }
        eprintln!("view {v}: {hands} of {hand_frames} hands at the wrist and along the forearm");
        assert!(
            hand_frames >= 8 && hands as f64 >= 0.8 * hand_frames as f64,
            "view {v}: {hands}/{hand_frames}"
        );
    }
    let tri = triangulate(&tk);
    let valid = tri.valid();
    let body = [0usize, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14];
    let (mut n, mut ok, mut err) = (0usize, 0usize, vec![]);
    for f in 0..tk.frames {
        for &k in &body {
            n += 1;
            if valid[[f, k]] == 1 {
                ok += 1;
                err.push(tri.reproj_px[[f, k]] as f64);
            }
        }
    }
    err.sort_by(f64::total_cmp);
    let median = err[err.len() / 2];
    eprintln!("body points triangulated: {ok} of {n}; median reprojection {median:.2} px");
    // README: 7.7 px, the mean over each point's inlier views; 17.5 px is RANSAC's threshold for
    // these 1920 px tall views (1.8 px when it was 9.9 px, scaled by their width, and kept fewer).
    assert!(
        ok as f64 >= 0.95 * n as f64 && median < 9.0,
        "{ok}/{n}, {median} px"
    );
    // A standing adult (1.72 m) in a T-pose, in the calibration's Z-up world.
    let p = |f: usize, k: usize| {
        let x = tri.points.slice(ndarray::s![f, k, ..]);
        [x[0] as f64, x[1] as f64, x[2] as f64]
    };
    let f = 5;
    let ankle_z = (p(f, kp::L_ANKLE)[2] + p(f, kp::R_ANKLE)[2]) / 2.0;
    let nose_up = p(f, kp::NOSE)[2] - ankle_z;
    let shoulder_z = (p(f, kp::L_SHOULDER)[2] + p(f, kp::R_SHOULDER)[2]) / 2.0;
    let (lw, rw) = (p(f, kp::L_WRIST), p(f, kp::R_WRIST));
    let span = ((lw[0] - rw[0]).powi(2) + (lw[1] - rw[1]).powi(2) + (lw[2] - rw[2]).powi(2)).sqrt();
    eprintln!("nose {nose_up:.2} m above the ankles; wrists {span:.2} m apart, {:.2} / {:.2} m from shoulder height", lw[2] - shoulder_z, rw[2] - shoulder_z);
    assert!(
        (1.35..1.7).contains(&nose_up),
        "nose {nose_up} m above the ankles"
    );
    assert!(span > 1.2 && span < 1.9, "wrists {span} m apart");
    assert!((lw[2] - shoulder_z).abs() < 0.2 && (rw[2] - shoulder_z).abs() < 0.2);
    // Fit on the detections (the synthetic model; real SMPL-H files are not shipped).
    let model = dir.path().join("model.npz");
    assert!(ehm(&["synth-model", "--out", model.to_str().unwrap()], &[])
        .status
        .success());
    let fit = dir.path().join("fit.npz");
    let out = ehm(
        &[
            "fit",
            "--take",
            t,
            "--model",
            model.to_str().unwrap(),
            "--out",
            fit.to_str().unwrap(),
            "--backend",
            "cpu",
        ],
        &[],
    );
    eprintln!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success() && fit.is_file());
}

/// The real capture as image folders (frames decoded by ffmpeg), with cam01's frame 5 black:
/// cam01 loses the person there, and at frame 6 its search starts from the other three views'
/// keypoints triangulated and projected into it; it finds the person again, and its detections
/// agree with the other views as before.
fn a_view_that_loses_the_person_is_seeded_by_the_others() {
    let (_dir, take) = video_take();
    for c in 1..=4 {
        let frames = take.join(format!("frames/cam0{c}"));
        std::fs::create_dir_all(&frames).unwrap();
        let ok = Command::new("ffmpeg")
            .args(["-v", "error", "-i"])
            .arg(take.join(format!("videos/cam0{c}.mp4")))
            .args(["-start_number", "0"])
            .arg(frames.join("%06d.png"))
            .status()
            .unwrap()
            .success();
        assert!(ok);
    }
    std::fs::remove_dir_all(take.join("videos")).unwrap();
    let black = image::RgbImage::new(1088, 1920);
    black.save(take.join("frames/cam01/000005.png")).unwrap();
    let r = detect::detect_take(&take, None, &options(), &Progress::hidden()).unwrap();
    eprintln!("{:?}", r.views);
    let v = &r.views[0];
    assert_eq!((v.frames, v.detected), (11, 10), "{v:?}");
    assert!(v.restarts >= 1 && v.view_seeds >= 1, "{v:?}");
    let tri = triangulate(&ehm_gpu::pipeline::open_take_inputs(&take).unwrap());
    // After the seeded search cam01 is an inlier of the body points as often as before.
    let body = [0usize, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14];
    let inliers = |frames: std::ops::Range<usize>| {
        frames
            .flat_map(|f| body.iter().map(move |&k| (f, k)))
            .filter(|&(f, k)| tri.inliers[[f, k, 0]] == 1)
            .count()
    };
    let (before, after) = (inliers(0..5), inliers(6..11));
    eprintln!("cam01 an inlier of {before} body points in frames 0-4, {after} in frames 6-10 (of {} each)", 5 * body.len());
    assert!(after + 3 >= before, "{before} -> {after}");
}

use ehm_gpu::detect::config::PALM_CONFIG;

/// A body model without hand points (COCO-17 heatmaps) gets its hands from the real palm
/// detector: on a real frame of the capture (cam04, frame 0, both hands visible), a tiny model
/// puts the elbows and wrists where MediaPipe's pose model finds them (its heatmap peaks at
/// those places); with the palm detector and the hand model configured, both hands are found
/// from palms, within a few pixels of the hands MediaPipe finds from its own hand points (the
/// built-in config), and without the palm detector that body has no hands.
fn a_body_without_hand_points_gets_hands_from_palms() {
    let src = common::shared_path(DATA);
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("one");
    let frames = take.join("frames/cam04");
    std::fs::create_dir_all(&frames).unwrap();
    let ok = Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(src.join("videos/cam04.mp4"))
        .args(["-frames:v", "1", "-start_number", "0"])
        .arg(frames.join("%06d.png"))
        .status()
        .unwrap()
        .success();
    assert!(ok);
    // The reference: MediaPipe's body and hands (the built-in config).
    detect::detect_take(&take, None, &options(), &Progress::hidden()).unwrap();
    let reference = read_people(&take.join("keypoints2d/cam04"), 0)[0];
    for block in [kp::LEFT_HAND, kp::RIGHT_HAND] {
        assert!(reference[block][2] > 0.5, "the reference has both hands");
    }
    // The tiny COCO-17 model: fixed heatmaps (96 x 160, one cell per input pixel), peaks at the
    // reference's elbows and wrists in the whole-frame crop (1088 x 1920 padded to 1152 x 1920
    // about the centre: 12 frame pixels per cell).
    let (iw, ih) = (96usize, 160usize);
    let mut hm = vec![0.0f32; 17 * ih * iw];
    for (coco, body25) in [
        (7, kp::L_ELBOW),
        (8, kp::R_ELBOW),
        (9, kp::L_WRIST),
        (10, kp::R_WRIST),
    ] {
        let q = reference[body25];
        let x = ((q[0] - 544.0) / 1152.0 * iw as f64 + iw as f64 / 2.0).floor() as usize;
        let y = ((q[1] - 960.0) / 1920.0 * ih as f64 + ih as f64 / 2.0).floor() as usize;
        hm[(coco * ih + y) * iw + x] = 1.0;
    }
    let onnx = common::onnx::fixed_output(
        ("image", &[1, 3, ih as i64, iw as i64]),
        ("heatmaps", &[1, 17, ih as i64, iw as i64]),
        &hm,
    );
    let file = dir.path().join("coco.onnx");
    std::fs::write(&file, onnx).unwrap();
    let body = format!(
        "[pose]\nfile = {:?}\ninput = \"image\"\nlayout = \"nchw\"\nsize = [{iw}, {ih}]\ncrop = {{ rule = \"box\", box_scale = 1.25 }}\noutput = {{ kind = \"heatmap\", output = \"heatmaps\", order = \"coco17\" }}\n",
        file.to_str().unwrap()
    );
    let built_in = ehm_gpu::detect::config::DEFAULT_CONFIG;
    let hand = &built_in[built_in.find("[hand]").unwrap()..];
    let out = dir.path().join("kp");
    // Anchors that are not the model's: an error naming the model and the anchor count.
    let wrong = PALM_CONFIG.replace("min_score = 0.5 }", "min_score = 0.5, strides = [16] }");
    let opts = DetectOptions {
        config: Config::parse(&format!("{body}\n{hand}\n{wrong}"), "models.toml").unwrap(),
        ..options()
    };
    let e = detect::detect_take(&take, Some(&out), &opts, &Progress::hidden())
        .unwrap_err()
        .to_string();
    eprintln!("{e}");
    assert!(
        e.contains("palm_detection_full.onnx") && e.contains("288"),
        "{e}"
    );
    for with_palm in [false, true] {
        let text = format!(
            "{body}\n{hand}\n{}",
            if with_palm { PALM_CONFIG } else { "" }
        );
        let opts = DetectOptions {
            config: Config::parse(&text, "models.toml").unwrap(),
            ..options()
        };
        let r = detect::detect_take(&take, Some(&out), &opts, &Progress::hidden()).unwrap();
        let v = &r.views[0];
        eprintln!("palm detector {with_palm}: {v:?}");
        let k = read_people(&out.join("cam04"), 0)[0];
        if !with_palm {
            assert_eq!(v.hands, 0, "{v:?}");
            continue;
        }
        assert_eq!((v.hands, v.palm_seeds), (2, 2), "{v:?}");
        for (block, wrist, elbow) in [
            (kp::LEFT_HAND, kp::L_WRIST, kp::L_ELBOW),
            (kp::RIGHT_HAND, kp::R_WRIST, kp::R_ELBOW),
        ] {
            // The hand's wrist at the body's wrist, its middle fingertip beyond it along the
            // forearm, and every point near MediaPipe's own (two crops of one hand model: a
            // hand about 70 px long here).
            let fore = [
                reference[wrist][0] - reference[elbow][0],
                reference[wrist][1] - reference[elbow][1],
            ];
            let len = fore[0].hypot(fore[1]);
            let tip = &k[block + 12];
            let along =
                (tip[0] - reference[wrist][0]) * fore[0] + (tip[1] - reference[wrist][1]) * fore[1];
            let near = dist(&k[block], [reference[wrist][0], reference[wrist][1]]);
            let mut d: Vec<f64> = (block..block + 21)
                .map(|j| dist(&k[j], [reference[j][0], reference[j][1]]))
                .collect();
            d.sort_by(f64::total_cmp);
            eprintln!(
                "hand at {block}: wrist {near:.1} px from the body's, points median {:.1} px, worst {:.1} px from MediaPipe's",
                d[10], d[20]
            );
            assert!(near < 0.5 * len && along > 0.0, "{near} px, {along}");
            assert!(d[10] < 12.0 && d[20] < 20.0, "{d:?}");
        }
    }
}

/// A second real capture: Pose2Sim's walking demo (100 frames, the same 4 cameras as the static
/// trial, from the pose2sim wheel), with the calibration the demo ships (its Qualisys export,
/// `calibration/Calib.qca.txt`): `detect` finds the
/// person in every view-frame (cam02 searched again where its person disagreed with the other
/// views'), the detections triangulate through the calibration (nearly every body point, a few
/// pixels of reprojection), the person walks (the hips move), the fit of all four views passes
/// the paper's quality filter with fewer detections off than the triangulation alone, cam03's
/// clock is found 1-3.5 frames behind the others', and leave one camera out the fit covers every
/// held-out detection at an error clearly below the plain DLT's.
fn detects_and_evaluates_the_walking_demo() {
    let src = PathBuf::from(std::env::var_os("EHM_POSE2SIM_WALK").unwrap());
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("walk");
    std::fs::create_dir_all(take.join("videos")).unwrap();
    for c in 1..=4 {
        let f = format!("cam0{c}.mp4");
        std::fs::copy(src.join(&f), take.join("videos").join(&f)).unwrap();
    }
    std::fs::create_dir_all(take.join("calibration")).unwrap();
    std::fs::copy(
        src.join("../calibration/Calib.qca.txt"),
        take.join("calibration/Calib.qca.txt"),
    )
    .unwrap();
    let r = detect::detect_take(&take, None, &options(), &Progress::hidden()).unwrap();
    for v in &r.views {
        assert_eq!((v.frames, v.detected), (100, 100), "{v:?}");
    }
    // README: cam02's person disagrees with the other three views' in 17 frames (another
    // reading of the same walker), and the search again from their person agrees every time.
    assert!(r.views[1].consensus_seeds > 0, "{:?}", r.views);
    let tk = ehm_gpu::pipeline::open_take_inputs(&take).unwrap();
    // README: cam03's frames run 2.4 frames (40 ms) behind the other three views', found from the
    // detections (sync auto); the others keep theirs.
    let o = &tk.time_offsets;
    assert!(
        o[2] > 1.0 && o[2] < 3.5 && [o[0], o[1], o[3]] == [0.0; 3],
        "{o:?}"
    );
    let tri = triangulate(&tk);
    let valid = tri.valid();
    let body = [0usize, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14];
    let mut err = vec![];
    for f in 0..tk.frames {
        for &k in &body {
            if valid[[f, k]] == 1 {
                err.push(tri.reproj_px[[f, k]] as f64);
            }
        }
    }
    err.sort_by(f64::total_cmp);
    let n = tk.frames * body.len();
    let median = err[err.len() / 2];
    let hip = |f: usize| {
        let x = tri.points.slice(ndarray::s![f, kp::MID_HIP, ..]);
        nalgebra::Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64)
    };
    let moved = (hip(tk.frames - 1) - hip(0)).norm();
    eprintln!(
        "walking demo: body points {} of {n}, median reprojection {median:.2} px; the hips move {moved:.2} m",
        err.len()
    );
    // README: every body point, 6.2 px (the mean over each point's inlier views, of which the
    // 17.5 px threshold of these 1920 px tall views keeps more than 9.9 px did).
    assert!(
        err.len() as f64 >= 0.95 * n as f64 && median < 8.0,
        "{} {median}",
        err.len()
    );
    assert!(moved > 0.4, "{moved} m");
    let run = common::fit_real_take(&tk, &tri);
    let (q, tq) = (&run.quality, &run.triangulation_quality);
    // README: 0.8% of the detections off for the fit, 7.5% for the triangulation (missing
    // points fail their detections).
    assert!(q.passed, "{}", q.text());
    assert!(
        q.failure_share.unwrap() < tq.failure_share.unwrap(),
        "fit {}\ntriangulation {}",
        q.text(),
        tq.text()
    );
    let rep = common::hold_out(&tk);
    let o = &rep.overall;
    assert!(o.fit_coverage == 1.0 && o.dlt_coverage < 1.0, "{o:?}");
    // README: 16.4 against 18.6 px (12% lower), like for like 17.4 against 18.6 (6.5% lower), with
    // MediaPipe's defaults (take.json `detector`, which `detect` wrote);
    // before the views kept to one person (`--no-consensus`) 17.5 against 23.2 and 18.5 against
    // 22.0.
    assert!(o.fit_px.unwrap() <= 0.93 * o.dlt_px.unwrap(), "{o:?}");
    assert!(o.fit_px_common.unwrap() < o.dlt_px_common.unwrap(), "{o:?}");
    // The views' disagreement is mostly systematic over frames (README: 2.1 of 8.9 px frame to
    // frame in sample), what bounds the fit's gain from the temporal context.
    let (inside, jitter) = (
        o.dlt_in_sample_px.unwrap(),
        o.dlt_in_sample_jitter_px.unwrap(),
    );
    assert!(jitter > 0.5 && jitter < 0.4 * inside, "{o:?}");
    // By group (README: the fit covers every hand detection, the DLT 67%; where all three have a
    // point the body is held out at 21.0 against 22.5 px, the hands level, 13.5 against 13.6).
    eprintln!("{}", rep.keypoints_text());
    let group = |g: &str| &rep.groups.iter().find(|r| r.group == g).unwrap().stats;
    let (body, hands) = (group("body"), group("hands"));
    assert!(
        hands.fit_coverage == 1.0 && hands.dlt_coverage < 0.8,
        "{hands:?}"
    );
    assert!(
        body.fit_px_common.unwrap() < body.dlt_px_common.unwrap(),
        "{body:?}"
    );
    assert!(
        hands.fit_px_common.unwrap() < 1.05 * hands.dlt_px_common.unwrap(),
        "{hands:?}"
    );
}

/// Errors a user meets, each naming what is wrong.
fn clear_errors() {
    let (dir, take) = photo_take(&["cam01"]);
    let t = take.to_str().unwrap();
    let models = models_dir();
    let m = models.to_str().unwrap();
    let fails = |args: &[&str], env: &[(&str, &str)], want: &[&str]| {
        let out = ehm(args, env);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!out.status.success(), "{args:?} succeeded");
        for w in want {
            assert!(err.contains(w), "{args:?}: {err:?} lacks {w:?}");
        }
        assert!(!err.contains("panicked"), "{err}");
    };
    // No runtime library.
    fails(
        &["detect", "--take", t, "--models", m],
        &[("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")],
        &["ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so"],
    );
    // No model file.
    let empty = dir.path().join("no-models");
    std::fs::create_dir_all(&empty).unwrap();
    fails(
        &["detect", "--take", t, "--models", empty.to_str().unwrap()],
        &[],
        &["pose_landmark_full.onnx", "no such model file"],
    );
    // A config whose input size is not the model's.
    let cfg = dir.path().join("models.toml");
    std::fs::write(
        &cfg,
        ehm_gpu::detect::config::DEFAULT_CONFIG.replacen(
            "size = [256, 256]",
            "size = [128, 128]",
            1,
        ),
    )
    .unwrap();
    let with_config = |want: &[&str]| {
        fails(
            &[
                "detect",
                "--take",
                t,
                "--models",
                m,
                "--config",
                cfg.to_str().unwrap(),
            ],
            &[],
            want,
        )
    };
    with_config(&["pose_landmark_full.onnx", "256", "128"]);
    // A config that is not one.
    std::fs::write(&cfg, "[pose]\nfile = 3\n").unwrap();
    with_config(&["models.toml"]);
    // An unreadable image.
    std::fs::write(take.join("frames/cam01/000001.png"), b"not a png").unwrap();
    fails(
        &["detect", "--take", t, "--models", m],
        &[],
        &["000001.png"],
    );
    // A video without frames.
    let vt = dir.path().join("v");
    std::fs::create_dir_all(vt.join("videos")).unwrap();
    std::fs::write(vt.join("videos/cam01.mp4"), b"").unwrap();
    fails(
        &["detect", "--take", vt.to_str().unwrap(), "--models", m],
        &[],
        &["cam01.mp4"],
    );
    // A take without frames at all.
    let nt = dir.path().join("n");
    std::fs::create_dir_all(&nt).unwrap();
    fails(
        &["detect", "--take", nt.to_str().unwrap(), "--models", m],
        &[],
        &["videos/<cam>.mp4"],
    );
}

/// The built-in config runs as documented: MediaPipe's fixed batch of 1 is respected whatever
/// `--batch` says (every crop its own run); a model with a dynamic batch takes the crops of
/// every view of a frame in one run (a tiny heatmap model written here, three views); `--ep
/// cuda` with a runtime library that lacks CUDA runs on the CPU with a notice.
fn batches_follow_the_model_and_a_missing_provider_falls_back() {
    let (_dir, take) = photo_take(&["cam01", "cam02"]);
    let opts = DetectOptions {
        batch: 8,
        config: Config {
            hand: None,
            ..Config::read(None).unwrap()
        },
        ..options()
    };
    let r = detect::detect_take(&take, None, &opts, &Progress::hidden()).unwrap();
    assert_eq!(r.crops[0], r.runs, "{r:?}");
    // Both views saw the same image: the same keypoints.
    let a = read_people(&take.join("keypoints2d/cam01"), 0);
    let b = read_people(&take.join("keypoints2d/cam02"), 0);
    assert_eq!(a, b);
    // A dynamic batch: one run for the three views' crops.
    use common::onnx::{initializer, model, node};
    let (_d3, take3) = photo_take(&["cam01", "cam02", "cam03"]);
    let file = take3.join("dynamic3.onnx");
    let mut w = vec![0.0f32; 17 * 3];
    for k in 0..17 {
        w[k * 3 + k % 3] = 1.0;
    }
    std::fs::write(
        &file,
        model(
            ("image", &[-1, 3, 64, 48]),
            &[("heatmaps", &[-1, 17, 64, 48])],
            &[node("Conv", &["image", "w"], "heatmaps")],
            &[initializer("w", &[17, 3, 1, 1], &w)],
        ),
    )
    .unwrap();
    let text = format!(
        "[pose]\nfile = {:?}\ninput = \"image\"\nlayout = \"nchw\"\nsize = [48, 64]\ncrop = {{ rule = \"box\" }}\noutput = {{ kind = \"heatmap\", output = \"heatmaps\", order = \"coco17\" }}\n",
        file.to_str().unwrap()
    );
    let opts = DetectOptions {
        batch: 8,
        config: Config::parse(&text, "dynamic.toml").unwrap(),
        ..options()
    };
    let r = detect::detect_take(&take3, None, &opts, &Progress::hidden()).unwrap();
    assert_eq!((r.crops[0], r.runs), (3, 1), "{r:?}");
    // --ep cuda on a CPU-only runtime library.
    let (_d4, take4) = photo_take(&["cam01"]);
    let models = models_dir();
    let out = ehm(
        &[
            "detect",
            "--take",
            take4.to_str().unwrap(),
            "--models",
            models.to_str().unwrap(),
            "--ep",
            "cuda",
        ],
        &[],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("no CUDAExecutionProvider") && err.contains("on the CPU"),
        "{err}"
    );
}

/// Tiny ONNX models written here (`Conv` maps input channel k % 3 to keypoint k of 17, then the
/// heatmaps themselves, or SimCC vectors by `ReduceMax` and a 2x nearest `Resize`), run on a
/// frame with a red, a green and a blue Gaussian blob: through the crop warp (half size), ONNX
/// Runtime, the decoder and the inverse crop, every keypoint lands on its blob to a fraction of
/// a pixel, for NCHW and NHWC inputs and RGB and BGR channel orders, with a mean and std.
fn heatmap_and_simcc_models_decode_to_sub_pixel_accuracy() {
    use common::onnx::{initializer, model, node, Node};
    let (fw, fh, iw, ih) = (320u32, 240u32, 160i64, 120i64);
    let mut w = vec![0.0f32; 17 * 3];
    for k in 0..17 {
        w[k * 3 + k % 3] = 1.0;
    }
    let dir = tempfile::tempdir().unwrap();
    for kind in ["heatmap", "simcc"] {
        for layout in ["nchw", "nhwc"] {
            for colour in ["rgb", "bgr"] {
                // Blob centres (frame pixels): sub-pixel for heatmaps; on input pixel centres
                // (odd frame coordinates at half size) for SimCC, whose bins are half a pixel.
                let blobs: [[f64; 2]; 3] = if kind == "heatmap" {
                    [[100.3, 80.6], [210.7, 150.2], [60.45, 190.9]]
                } else {
                    [[101.0, 81.0], [211.0, 151.0], [61.0, 191.0]]
                };
                let mut img = image::RgbImage::new(fw, fh);
                for (x, y, p) in img.enumerate_pixels_mut() {
                    for (c, b) in blobs.iter().enumerate() {
                        let d2 = (x as f64 + 0.5 - b[0]).powi(2) + (y as f64 + 0.5 - b[1]).powi(2);
                        p.0[c] = (255.0 * (-d2 / (2.0 * 5.0f64.powi(2))).exp()).round() as u8;
                    }
                }
                let take = dir.path().join(format!("{kind}-{layout}-{colour}"));
                std::fs::create_dir_all(take.join("frames/cam01")).unwrap();
                img.save(take.join("frames/cam01/000000.png")).unwrap();
                let input_shape: Vec<i64> = if layout == "nchw" {
                    vec![1, 3, ih, iw]
                } else {
                    vec![1, ih, iw, 3]
                };
                let mut nodes = vec![if layout == "nchw" {
                    node("Identity", &["image"], "x")
                } else {
                    Node {
                        ints: vec![("perm", vec![0, 3, 1, 2])],
                        ..node("Transpose", &["image"], "x")
                    }
                }];
                nodes.push(node("Conv", &["x", "w"], "hm"));
                let mut inits = vec![initializer("w", &[17, 3, 1, 1], &w)];
                let outputs: Vec<(&str, Vec<i64>)> = if kind == "heatmap" {
                    nodes.push(node("Identity", &["hm"], "heatmaps"));
                    vec![("heatmaps", vec![1, 17, ih, iw])]
                } else {
                    for (axis, name, bins) in [(2, "simcc_x", iw), (3, "simcc_y", ih)] {
                        let r = format!("r{axis}");
                        nodes.push(Node {
                            ints: vec![("axes", vec![axis])],
                            int: vec![("keepdims", 0)],
                            ..node("ReduceMax", &["hm"], &r)
                        });
                        nodes.push(node("Resize", &[&r, "", "twice"], name));
                        let _ = bins;
                    }
                    inits.push(initializer("twice", &[3], &[1.0, 1.0, 2.0]));
                    vec![
                        ("simcc_x", vec![1, 17, 2 * iw]),
                        ("simcc_y", vec![1, 17, 2 * ih]),
                    ]
                };
                let outs: Vec<(&str, &[i64])> = outputs.iter().map(|(n, s)| (*n, &s[..])).collect();
                let file = take.join("tiny.onnx");
                std::fs::write(&file, model(("image", &input_shape), &outs, &nodes, &inits))
                    .unwrap();
                let output = if kind == "heatmap" {
                    r#"{ kind = "heatmap", output = "heatmaps", order = "coco17" }"#.to_string()
                } else {
                    r#"{ kind = "simcc", x = "simcc_x", y = "simcc_y", split = 2.0, order = "coco17" }"#.to_string()
                };
                let cfg = format!(
                    "[pose]\nfile = {:?}\ninput = \"image\"\nlayout = \"{layout}\"\nsize = [{iw}, {ih}]\ncolour = \"{colour}\"\nscale = 1.0\nmean = [10.0, 20.0, 30.0]\nstd = [2.0, 2.0, 2.0]\ncrop = {{ rule = \"box\", box_scale = 1.25 }}\noutput = {output}\n",
                    file.to_str().unwrap()
                );
                let opts = DetectOptions {
                    config: Config::parse(&cfg, "tiny.toml").unwrap(),
                    ..options()
                };
                detect::detect_take(&take, None, &opts, &Progress::hidden()).unwrap();
                let k = &read_people(&take.join("keypoints2d/cam01"), 0)[0];
                let mut worst = 0.0f64;
                for (c, &slot) in ehm_gpu::detect::decode::COCO17_TO_BODY25.iter().enumerate() {
                    // The model's channel c % 3 is red, green, blue in its own colour order.
                    let blob = if colour == "rgb" { c % 3 } else { 2 - c % 3 };
                    let d = dist(&k[slot], blobs[blob]);
                    worst = worst.max(d);
                    assert!(
                        k[slot][2] > 0.99,
                        "{kind} {layout} {colour}: keypoint {c} conf {}",
                        k[slot][2]
                    );
                }
                eprintln!("{kind} {layout} {colour}: worst keypoint {worst:.3} px from its blob");
                let tol = if kind == "heatmap" { 0.25 } else { 1e-6 };
                assert!(worst < tol, "{kind} {layout} {colour}: {worst} px");
            }
        }
    }
}

/// The photograph twice side by side (1024 x 512: faces at x 222 and 734), a pinhole camera at
/// the world origin looking along +Y (world Z up; f = 500, centre (512, 256)), and, when `head`
/// is given, an Aria head track of one sample there (world; (1.332, 3, 0.768) projects to (734,
/// 128), the right copy's face).
fn two_people_take(head: Option<[f64; 3]>) -> (tempfile::TempDir, PathBuf) {
    use ehm_gpu::io::trajectory::{Sample, Trajectory};
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("two");
    std::fs::create_dir_all(take.join("frames/cam01")).unwrap();
    let one = image::open(common::shared_path(ASTRONAUT))
        .unwrap()
        .to_rgb8();
    let mut two = image::RgbImage::new(1024, 512);
    image::imageops::replace(&mut two, &one, 0, 0);
    image::imageops::replace(&mut two, &one, 512, 0);
    two.save(take.join("frames/cam01/000000.png")).unwrap();
    std::fs::write(
        take.join("Calib.toml"),
        "[cam_01]\nname = \"cam_01\"\nsize = [1024.0, 512.0]\nmatrix = [[500.0, 0.0, 512.0], [0.0, 500.0, 256.0], [0.0, 0.0, 1.0]]\ndistortions = [0.0, 0.0, 0.0, 0.0]\nrotation = [1.5707963267948966, 0.0, 0.0]\ntranslation = [0.0, 0.0, 0.0]\nfisheye = false\n",
    )
    .unwrap();
    if let Some(head) = head {
        std::fs::create_dir_all(take.join("trajectory")).unwrap();
        Trajectory::new(vec![Sample {
            graph_uid: "g".into(),
            tracking_timestamp_us: 1000,
            utc_timestamp_ns: -1,
            t_world_device: head,
            q_world_device: [0.0, 0.0, 0.0, 1.0],
            linear_velocity_device: None,
            angular_velocity_device: None,
            gravity_world: None,
            quality_score: None,
        }])
        .write(take.join("trajectory/closed_loop_trajectory.csv"))
        .unwrap();
        std::fs::write(
            take.join("take.json"),
            r#"{"frames": 1, "head_timestamps_ns": [1000000]}"#,
        )
        .unwrap();
    }
    (dir, take)
}

/// The nose of the one person detected in frame 0 of `take`'s cam01, and its distance from the
/// face at x = `face_x`.
fn nose_from(take: &Path, face_x: f64) -> f64 {
    let k = &read_people(&take.join("keypoints2d/cam01"), 0)[0];
    let d = dist(&k[kp::NOSE], [face_x, 128.0]);
    eprintln!(
        "nose {:?}, {d:.1} px from the face at x = {face_x}",
        k[kp::NOSE]
    );
    d
}

/// Two people in one frame and an Aria head track that projects onto the right one's head: the
/// search starts from the wearer's cylinder box, so the person detected is the wearer.
fn the_head_track_picks_the_wearer_among_two_people() {
    let (_dir, take) = two_people_take(Some([1.332, 3.0, 0.768]));
    let r = detect::detect_take(&take, None, &options(), &Progress::hidden()).unwrap();
    assert_eq!(r.views[0].head_seeds, 1, "{r:?}");
    assert!(nose_from(&take, 222.0 + 512.0) < 25.0);
}

/// A person detector (a tiny ONNX model written here that returns two fixed boxes, the right
/// person at score 0.9 and the left at 0.8, whatever the frame) seeds the search: without a head
/// track from its best box (the right person); with the head over the left person, from the box
/// that agrees with the wearer's proposal (the left person), though it scores lower. Its other
/// box gives the second person, listed after the one followed.
fn a_person_detector_seeds_the_search() {
    // The whole 1024 x 512 frame padded into 320 x 320: 3.2 frame pixels per input pixel, input
    // y = (frame y + 256) / 3.2. Boxes (frame): right [560, 20, 1000, 512], left [150, 60, 300,
    // 420] (overlapping the wearer's proposal, about [172, 78, 272, 378], by IoU 0.56).
    let to_in = |b: [f32; 4]| {
        [
            b[0] / 3.2,
            (b[1] + 256.0) / 3.2,
            b[2] / 3.2,
            (b[3] + 256.0) / 3.2,
        ]
    };
    let (r, l) = (
        to_in([560.0, 20.0, 1000.0, 512.0]),
        to_in([150.0, 60.0, 300.0, 420.0]),
    );
    let fixed = [
        r[0], r[1], r[2], r[3], 0.9, 0.0, l[0], l[1], l[2], l[3], 0.8, 0.0,
    ];
    let onnx =
        common::onnx::fixed_output(("images", &[1, 3, 320, 320]), ("boxes", &[1, 2, 6]), &fixed);
    for (head, face_x) in [(None, 734.0), (Some([-1.74, 3.0, 0.768]), 222.0)] {
        let (dir, take) = two_people_take(head);
        let file = dir.path().join("detector.onnx");
        std::fs::write(&file, &onnx).unwrap();
        let text = format!(
            "{}\n[detector]\nfile = {:?}\ninput = \"images\"\nlayout = \"nchw\"\nsize = [320, 320]\ncrop = {{ rule = \"whole\" }}\noutput = {{ kind = \"boxes\", output = \"boxes\", min_score = 0.5, class = 0 }}\n",
            ehm_gpu::detect::config::DEFAULT_CONFIG,
            file.to_str().unwrap()
        );
        let opts = DetectOptions {
            config: Config::parse(&text, "models.toml").unwrap(),
            ..options()
        };
        let rep = detect::detect_take(&take, None, &opts, &Progress::hidden()).unwrap();
        let v = &rep.views[0];
        eprintln!("{v:?}");
        assert_eq!(
            (v.detector_seeds, v.head_seeds),
            (1, usize::from(head.is_some()))
        );
        assert!(nose_from(&take, face_x) < 25.0);
    }
}

/// The crop warp through `Backend::crop` (the path `detect` takes), on both backends: a frame
/// whose red channel is the pixel's column and green its row, so that bilinear sampling is exact
/// and every input pixel's value says where it was sampled: rotated crops in frame pixels and in
/// an undistorted (KB4 fisheye) working space, a crop partly off the frame, NCHW / RGB and NHWC /
/// BGR with a mean and std. Inside the frame every value is the ramp at the place the crop maps
/// the pixel to (within 2e-3); the GPU's and the CPU's crops agree everywhere (within 2e-3).
fn crop_warp_samples_where_the_crop_maps(b: &dyn ehm_gpu::backend::Backend) {
    use ehm_gpu::detect::config::{Colour, TensorLayout};
    use ehm_gpu::detect::crop::{CropJob, PixelSpace, Roi};
    use ehm_gpu::geometry::camera::{Distortion, Intrinsics};
    use nalgebra::Vector2;
    let frame = image::RgbImage::from_fn(256, 256, |x, y| image::Rgb([x as u8, y as u8, 128]));
    let fisheye = Intrinsics {
        width: 256,
        height: 256,
        fx: 150.0,
        fy: 150.0,
        cx: 128.0,
        cy: 128.0,
        distortion: Distortion::Fisheye([0.1, -0.05, 0.01, 0.0]),
    };
    let roi = |cx: f64, cy: f64, w: f64, h: f64, rot: f64| Roi {
        center: Vector2::new(cx, cy),
        size: Vector2::new(w, h),
        rotation: rot,
    };
    let jobs = [
        CropJob {
            space: PixelSpace::Frame,
            roi: roi(128.0, 120.0, 100.0, 80.0, 0.3),
        },
        CropJob {
            space: PixelSpace::for_frame(Some(&fisheye), 256, 256),
            roi: roi(110.0, 140.0, 90.0, 70.0, -0.5),
        },
        CropJob {
            space: PixelSpace::Frame,
            roi: roi(20.0, 20.0, 120.0, 90.0, 0.0),
        },
    ];
    assert!(matches!(jobs[1].space, PixelSpace::Pinhole { .. }));
    let base = Config::read(None).unwrap().pose;
    for (layout, colour, mean, std) in [
        (TensorLayout::Nchw, Colour::Rgb, [0.0f32; 3], [1.0f32; 3]),
        (
            TensorLayout::Nhwc,
            Colour::Bgr,
            [10.0, 20.0, 30.0],
            [2.0, 3.0, 4.0],
        ),
    ] {
        let cfg = ehm_gpu::detect::config::ModelConfig {
            layout,
            colour,
            size: [64, 48],
            scale: 1.0,
            mean,
            std,
            ..base.clone()
        };
        let got = b.crop(&frame, &jobs, &cfg).unwrap();
        let cpu = ehm_gpu::detect::crop::warp_jobs(&frame, &jobs, &cfg);
        let (iw, ih) = (64usize, 48usize);
        let plane = iw * ih;
        assert_eq!(got.len(), jobs.len() * plane * 3);
        let at = |j: usize, i: usize, c: usize| match layout {
            TensorLayout::Nchw => j * plane * 3 + c * plane + i,
            TensorLayout::Nhwc => j * plane * 3 + i * 3 + c,
        };
        let (mut worst, mut worst_cpu, mut checked) = (0.0f64, 0.0f64, 0usize);
        for (j, job) in jobs.iter().enumerate() {
            for i in 0..plane {
                let (x, y) = ((i % iw) as f64 + 0.5, (i / iw) as f64 + 0.5);
                let q = job.space.to_frame(job.roi.to_work(x, y, 64, 48)).unwrap();
                for c in 0..3 {
                    worst_cpu = worst_cpu.max((got[at(j, i, c)] - cpu[at(j, i, c)]).abs() as f64);
                }
                if !(q.x >= 0.5 && q.x < 255.5 && q.y >= 0.5 && q.y < 255.5) {
                    continue;
                }
                let rgb = [q.x - 0.5, q.y - 0.5, 128.0];
                for c in 0..3 {
                    let src = if colour == Colour::Rgb { c } else { 2 - c };
                    let want = (rgb[src] - mean[c] as f64) / std[c] as f64;
                    worst = worst.max((got[at(j, i, c)] as f64 - want).abs());
                }
                checked += 1;
            }
        }
        eprintln!("{} {layout:?} {colour:?}: {checked} pixels inside the frame, worst {worst:.2e} from the ramp, {worst_cpu:.2e} from the CPU", b.name());
        assert!(
            checked > plane && worst < 2e-3 && worst_cpu < 2e-3,
            "{worst} {worst_cpu}"
        );
    }
    // Calls of other sizes one after another (the GPU keeps its buffers between calls, growing
    // them when a call needs more): a larger frame with more and larger crops, then the first
    // call again; each as the CPU warps it.
    let big = image::RgbImage::from_fn(512, 384, |x, y| {
        image::Rgb([(x / 2) as u8, (y / 2) as u8, (x + y) as u8])
    });
    let more: Vec<CropJob> = jobs.iter().chain(&jobs).copied().collect();
    let larger = ehm_gpu::detect::config::ModelConfig {
        size: [96, 80],
        ..base.clone()
    };
    let small = ehm_gpu::detect::config::ModelConfig {
        size: [64, 48],
        ..base
    };
    for (img, js, cfg) in [
        (&frame, &jobs[..], &small),
        (&big, &more[..], &larger),
        (&frame, &jobs[..], &small),
    ] {
        let got = b.crop(img, js, cfg).unwrap();
        let cpu = ehm_gpu::detect::crop::warp_jobs(img, js, cfg);
        assert_eq!(got.len(), cpu.len());
        let worst = got
            .iter()
            .zip(&cpu)
            .map(|(a, c)| (a - c).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-3, "{} {:?}: {worst}", b.name(), cfg.size);
    }
}

/// The share of frames, of those where three or more views have a person, in which every view's
/// person is the one the views agree on (`consensus::find` without a previous frame: its members
/// are all the views with a person), from the keypoint files `detect` wrote.
fn agreeing_share(take: &Path, frames: usize) -> f64 {
    let tk = ehm_gpu::pipeline::open_take_inputs(take).unwrap();
    let (mut with3, mut agree) = (0usize, 0usize);
    for t in 0..frames {
        let people: Vec<Option<ehm_gpu::io::openpose::Keypoints67>> = tk
            .views
            .iter()
            .map(|v| {
                read_people(&take.join("keypoints2d").join(&v.name), t)
                    .first()
                    .copied()
            })
            .collect();
        let views: Vec<Option<ehm_gpu::detect::consensus::View>> = tk
            .views
            .iter()
            .zip(&people)
            .map(|(v, p)| {
                p.as_ref().map(|p| ehm_gpu::detect::consensus::View {
                    cam: &v.calib,
                    long_side: v.calib.intrinsics.long_side() as f64,
                    points: &p[..],
                })
            })
            .collect();
        let n = views.iter().flatten().count();
        if n < 3 {
            continue;
        }
        with3 += 1;
        let c = ehm_gpu::detect::consensus::find(&views, None);
        agree += usize::from(c.is_some_and(|c| c.members.len() == n));
    }
    agree as f64 / with3.max(1) as f64
}

/// Pose2Sim's two-person demo (100 frames at 60 fps, the rig of the static trial, its Qualisys
/// calibration; a man and a woman on the force plates, a third person in the background, the
/// two crossing in front of each other in some views): left to itself each view follows whom
/// MediaPipe finds first, and the views split between the two people; with the consensus (the
/// default) the views stay on one person. Leave one camera out, the fit then covers every
/// held-out detection below the plain DLT's error.
fn keeps_the_views_on_one_person_among_two() {
    let src = PathBuf::from(std::env::var_os("EHM_POSE2SIM_MULTI").unwrap());
    let dir = tempfile::tempdir().unwrap();
    let mut shares = vec![];
    for (name, consensus) in [("off", false), ("on", true)] {
        let take = dir.path().join(name);
        std::fs::create_dir_all(take.join("videos")).unwrap();
        std::fs::create_dir_all(take.join("calibration")).unwrap();
        for c in 1..=4 {
            let f = format!("videos/cam0{c}.mp4");
            std::fs::copy(src.join(&f), take.join(&f)).unwrap();
        }
        let f = "calibration/Calib.qca.txt";
        std::fs::copy(src.join(f), take.join(f)).unwrap();
        let opts = DetectOptions {
            consensus,
            ..options()
        };
        let r = detect::detect_take(&take, None, &opts, &Progress::hidden()).unwrap();
        let seeds: usize = r.views.iter().map(|v| v.consensus_seeds).sum();
        let share = agreeing_share(&take, 100);
        eprintln!("two-person demo, consensus {name}: the views agree in {:.0}% of the frames; {seeds} consensus seeds; {:?}", 100.0 * share, r.views.iter().map(|v| v.detected).collect::<Vec<_>>());
        assert_eq!(seeds > 0, consensus, "{:?}", r.views);
        shares.push(share);
        if consensus {
            let tk = ehm_gpu::pipeline::open_take_inputs(&take).unwrap();
            let rep = common::hold_out(&tk);
            let o = &rep.overall;
            assert!(o.fit_coverage == 1.0 && o.dlt_coverage < 0.8, "{o:?}");
            assert!(o.fit_px.unwrap() < o.dlt_px.unwrap(), "{o:?}");
            assert!(o.fit_px_common.unwrap() < o.dlt_px_common.unwrap(), "{o:?}");
        }
    }
    // README (Stage 1): 0-100 agree.
    assert!(shares[0] < 0.6 && shares[1] > 0.9, "{shares:?}");
}

fn main() {
    let ort = [Need::Ort, Need::Shared(MODELS), Need::Shared(ASTRONAUT)];
    let video = [
        Need::Ort,
        Need::Shared(MODELS),
        Need::Shared(DATA),
        Need::Ffmpeg,
    ];
    let errors = [
        Need::Ort,
        Need::Shared(MODELS),
        Need::Shared(ASTRONAUT),
        Need::Ffmpeg,
    ];
    let mut trials = common::on_backends(
        "detect_crop_warp_samples_where_the_crop_maps",
        &[],
        crop_warp_samples_where_the_crop_maps,
    );
    trials.extend(vec![
        common::trial(
            "detect_mediapipe_finds_the_astronauts_face_and_shoulders",
            &ort,
            mediapipe_finds_the_astronauts_face_and_shoulders,
        ),
        common::trial(
            "detect_triangulates_and_fits_the_real_videos",
            &video,
            detects_triangulates_and_fits_the_real_videos,
        ),
        common::trial("detect_clear_errors", &errors, clear_errors),
        common::trial(
            "detect_a_view_that_loses_the_person_is_seeded_by_the_others",
            &video,
            a_view_that_loses_the_person_is_seeded_by_the_others,
        ),
        common::trial(
            "detect_the_head_track_picks_the_wearer_among_two_people",
            &ort,
            the_head_track_picks_the_wearer_among_two_people,
        ),
        common::trial(
            "detect_the_gpu_crop_warp_detects_what_the_cpu_does",
            &[
                Need::Ort,
                Need::Shared(MODELS),
                Need::Shared(ASTRONAUT),
                Need::Gpu,
            ],
            the_gpu_crop_warp_detects_what_the_cpu_does,
        ),
        common::trial(
            "detect_a_person_detector_seeds_the_search",
            &ort,
            a_person_detector_seeds_the_search,
        ),
        common::trial(
            "detect_a_body_without_hand_points_gets_hands_from_palms",
            &video,
            a_body_without_hand_points_gets_hands_from_palms,
        ),
        common::trial(
            "detect_detects_and_evaluates_the_walking_demo",
            &[
                Need::Ort,
                Need::Shared(MODELS),
                Need::Shared(DATA),
                Need::Ffmpeg,
                Need::Pose2simWalk,
            ],
            detects_and_evaluates_the_walking_demo,
        ),
        common::trial(
            "detect_keeps_the_views_on_one_person_among_two",
            &[
                Need::Ort,
                Need::Shared(MODELS),
                Need::Ffmpeg,
                Need::Pose2simMulti,
            ],
            keeps_the_views_on_one_person_among_two,
        ),
        common::trial(
            "detect_heatmap_and_simcc_models_decode_to_sub_pixel_accuracy",
            &[Need::Ort],
            heatmap_and_simcc_models_decode_to_sub_pixel_accuracy,
        ),
        common::trial(
            "detect_batches_follow_the_model_and_a_missing_provider_falls_back",
            &ort,
            batches_follow_the_model_and_a_missing_provider_falls_back,
        ),
    ]);
    common::run(trials)
}
