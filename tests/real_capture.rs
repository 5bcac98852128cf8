//! The real 4-camera capture in ../shared/data/pose2sim_static (Pose2Sim's demo static trial):
//! opened as a take folder in its own formats (Pose2Sim's TOML calibration, OpenPose BODY_25B
//! files named `Static_cam_01.00005.json` in `cam01_json` folders, the videos), triangulated
//! against Pose2Sim's own triangulation, and measured by leaving one camera out.

mod common;

use common::Need;
use ehm_gpu::backend::CpuBackend;
use ehm_gpu::progress::Progress;
use std::path::{Path, PathBuf};

const DATA: &str = "data/pose2sim_static";

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// The four views' OpenPose folders `from/cam0N_json` into the take's `keypoints2d`.
fn copy_views(from: &Path, take: &Path) {
    for c in 1..=4 {
        copy_dir(
            &from.join(format!("cam0{c}_json")),
            &take.join(format!("keypoints2d/cam0{c}_json")),
        );
    }
}

/// A take folder made of the capture's files as Pose2Sim lays them out, plus a take.json that
/// declares the BODY_25B layout (the frame rate comes from the videos).
fn take_dir() -> (tempfile::TempDir, PathBuf) {
    let src = common::shared_path(DATA);
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("static");
    copy_views(&src.join("pose-associated"), &take);
    copy_dir(&src.join("videos"), &take.join("videos"));
    std::fs::copy(
        src.join("Calib_qualisys.toml"),
        take.join("Calib_qualisys.toml"),
    )
    .unwrap();
    std::fs::write(take.join("take.json"), r#"{"keypoint_layout": "body25b"}"#).unwrap();
    (dir, take)
}

/// The take's BODY_25B files rewritten, person by person, into `layout`'s array as Pose2Sim
/// writes it after RTMLib (every point in `pose_keypoints_2d`, empty hand arrays), from the
/// datasets' orders (COCO-17 first in all three), with zeros for the points BODY_25B lacks
/// (HALPE_26's Head, Neck and Hip; COCO-WholeBody's face and hands); take.json declares it.
fn rewrite_as(take: &Path, layout: &str) {
    // BODY_25B after COCO-17: UpperNeck, HeadTop, LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe,
    // RHeel.
    let (l_big, l_small, l_heel, r_big, r_small, r_heel) = (19, 20, 21, 22, 23, 24);
    let order: Vec<Option<usize>> = match layout {
        // HALPE_26: COCO-17, Head, Neck, Hip, LBigToe, RBigToe, LSmallToe, RSmallToe, LHeel,
        // RHeel.
        "halpe26" => (0..17)
            .map(Some)
            .chain([None, None, None])
            .chain([l_big, r_big, l_small, r_small, l_heel, r_heel].map(Some))
            .collect(),
        "coco17" => (0..17).map(Some).collect(),
        // COCO-WholeBody: COCO-17, LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe, RHeel, 68 face
        // points, 21 left-hand and 21 right-hand points.
        "coco133" => (0..17)
            .map(Some)
            .chain([l_big, l_small, l_heel, r_big, r_small, r_heel].map(Some))
            .chain(std::iter::repeat_n(None, 68 + 42))
            .collect(),
        _ => unreachable!(),
    };
    for c in 1..=4 {
        let dir = take.join(format!("keypoints2d/cam0{c}_json"));
        for e in std::fs::read_dir(&dir).unwrap() {
            let path = e.unwrap().path();
            let mut v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            for p in v["people"].as_array_mut().unwrap() {
                let b: Vec<serde_json::Value> = p["pose_keypoints_2d"].as_array().unwrap().clone();
                assert_eq!(b.len(), 75, "{}", path.display());
                let pose: Vec<serde_json::Value> = order
                    .iter()
                    .flat_map(|o| match o {
                        Some(i) => b[3 * i..3 * i + 3].to_vec(),
                        None => vec![0.0.into(); 3],
                    })
                    .collect();
                p["pose_keypoints_2d"] = pose.into();
                p["hand_left_keypoints_2d"] = serde_json::json!([]);
                p["hand_right_keypoints_2d"] = serde_json::json!([]);
            }
            std::fs::write(&path, v.to_string()).unwrap();
        }
    }
    std::fs::write(
        take.join("take.json"),
        format!(r#"{{"keypoint_layout": "{layout}"}}"#),
    )
    .unwrap();
}

/// The same detections in the layouts Pose2Sim writes after RTMLib (HALPE_26, its default;
/// COCO-17; COCO-WholeBody) open as the same take: every point lands on the same keypoint of
/// the 67, and the fit's hip adjustment follows the layout's COCO hips.
fn reads_the_layouts_pose2sim_writes() {
    let (_d, dir) = take_dir();
    let want = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
    let feet = ehm_gpu::model::kp::FEET..ehm_gpu::model::kp::FEET + 6;
    for layout in ["halpe26", "coco17", "coco133"] {
        let (_d, dir) = take_dir();
        rewrite_as(&dir, layout);
        let take = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
        assert_eq!(take.body_layout.key(), layout);
        assert_eq!(take.keypoints.shape(), want.keypoints.shape());
        let mut compared = 0;
        for ((v, t, k, c), &x) in take.keypoints.indexed_iter() {
            let expect = if layout == "coco17" && feet.contains(&k) {
                0.0
            } else {
                want.keypoints[[v, t, k, c]]
            };
            assert_eq!(
                x, expect,
                "{layout}: view {v} frame {t} keypoint {k} value {c}"
            );
            compared += usize::from(c == 2 && x > 0.0);
        }
        assert!(compared > 500, "{layout}: {compared} detections");
        // Without the keypoint calibration, whose hip offsets would replace it.
        let off = ehm_gpu::fit::FitOptions {
            keypoint_calibration: ehm_gpu::fit::Calibration::Off,
            ..Default::default()
        };
        let (opts, notice) = ehm_gpu::pipeline::options_for_take(&off, &take);
        let notice = notice.unwrap_or_default();
        assert!(opts.hip_adjust, "{layout}: COCO hips");
        assert!(notice.contains(take.body_layout.name()), "{notice}");
    }
}

/// Pose2Sim's triangulated markers (the raw .trc): name -> per frame world (Z-up) position.
fn read_trc(path: &Path) -> Vec<(String, Vec<[f64; 3]>)> {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let names: Vec<String> = lines[3]
        .split('\t')
        .skip(2)
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().to_string())
        .collect();
    let mut out: Vec<(String, Vec<[f64; 3]>)> = names.into_iter().map(|n| (n, vec![])).collect();
    for l in &lines[5..] {
        let v: Vec<f64> = l
            .split('\t')
            .filter_map(|x| x.trim().parse().ok())
            .collect();
        if v.len() < 2 + 3 * out.len() {
            continue;
        }
        for (m, (_, pts)) in out.iter_mut().enumerate() {
            let (x, y, z) = (v[2 + 3 * m], v[3 + 3 * m], v[4 + 3 * m]);
            pts.push([z, x, y]); // Y-up trc to the Z-up world
        }
    }
    out
}

fn opens_in_its_own_formats() {
    let (_d, dir) = take_dir();
    let take = ehm_gpu::pipeline::open_take(&dir).unwrap();
    assert_eq!(take.views.len(), 4);
    assert_eq!(take.frames, 12);
    assert!(
        (take.fps - 60.0).abs() < 0.5,
        "fps {} (from the videos)",
        take.fps
    );
    assert_eq!(
        take.views[0].name, "cam01_json",
        "the calibration's cam_01 matched its folder"
    );
    let i = &take.views[0].calib.intrinsics;
    assert_eq!((i.width, i.height), (1088, 1920));
    // BODY_25B: the nose, shoulders and hips are there; BODY_25's neck and mid-hip are not.
    let k = take
        .keypoints
        .slice(ndarray::s![0usize, 5usize, .., 2usize]);
    for p in [0usize, 2, 5, 9, 12] {
        assert!(k[p] > 0.0, "keypoint {p} missing");
    }
    assert_eq!((k[1], k[8]), (0.0, 0.0));
    // A held pose tells no clock apart: the views keep their frames (sync auto finds nothing).
    assert_eq!(take.time_offsets, vec![0.0; 4]);
    // Its twelve detection files per view hold one frame's detections: the take says so, every
    // view named.
    let w: Vec<&String> = take
        .warnings
        .iter()
        .filter(|w| w.contains("the same in all 12 frames"))
        .collect();
    assert_eq!(w.len(), 1, "{:?}", take.warnings);
    assert!(
        (1..=4).all(|c| w[0].contains(&format!("cam0{c}_json"))),
        "{w:?}"
    );
}

/// Triangulated from the same detections, ehm-gpu's points and Pose2Sim's (its raw .trc) agree
/// to a few centimetres, and ehm-gpu's reproject closer to the detections.
fn triangulation_agrees_with_pose2sim() {
    let (_d, dir) = take_dir();
    let take = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
    let cams = ehm_gpu::pipeline::camera_table(&take);
    let tri = ehm_gpu::pipeline::triangulate_take(
        &CpuBackend::new(),
        &take,
        &cams,
        &Default::default(),
        &Progress::hidden(),
    )
    .unwrap();
    let trc = read_trc(&common::shared_path(DATA).join("pose-3d/S00_P00_T00_StaticTrial_0-12.trc"));
    // BODY_25 index of the markers both have.
    let pairs: [(&str, usize); 17] = [
        ("RHip", 9),
        ("RKnee", 10),
        ("RAnkle", 11),
        ("LHip", 12),
        ("LKnee", 13),
        ("LAnkle", 14),
        ("Nose", 0),
        ("RShoulder", 2),
        ("RElbow", 3),
        ("RWrist", 4),
        ("LShoulder", 5),
        ("LElbow", 6),
        ("LWrist", 7),
        ("RBigToe", 22),
        ("LBigToe", 19),
        ("RHeel", 24),
        ("LHeel", 21),
    ];
    let mut d = Vec::new();
    let mut reproj: Vec<(f64, f64)> = Vec::new();
    for (name, k) in pairs {
        let before = d.len();
        let (_, pts) = trc
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("{name}"));
        for (t, p) in pts.iter().enumerate().take(take.frames) {
            let q = tri.points.slice(ndarray::s![t, k, ..]);
            if q.iter().all(|x| x.is_finite()) {
                let e = ((q[0] as f64 - p[0]).powi(2)
                    + (q[1] as f64 - p[1]).powi(2)
                    + (q[2] as f64 - p[2]).powi(2))
                .sqrt();
                d.push(e);
                for v in 0..take.views.len() {
                    let det = take.keypoints.slice(ndarray::s![v, t, k, ..]);
                    if det[2] > 0.5 {
                        let cam = take.camera(v, t);
                        let uv = nalgebra::Vector2::new(det[0] as f64, det[1] as f64);
                        let a = cam
                            .project(&nalgebra::Vector3::new(
                                q[0] as f64,
                                q[1] as f64,
                                q[2] as f64,
                            ))
                            .unwrap();
                        let b = cam
                            .project(&nalgebra::Vector3::new(p[0], p[1], p[2]))
                            .unwrap();
                        reproj.push(((a - uv).norm(), (b - uv).norm()));
                    }
                }
            }
        }
        let mut mine: Vec<f64> = d[before..].to_vec();
        mine.sort_by(f64::total_cmp);
        if let Some(m) = mine.get(mine.len() / 2) {
            eprintln!(
                "  {name:<10} median {:.1} mm over {} frames",
                1e3 * m,
                mine.len()
            );
        }
    }
    d.sort_by(f64::total_cmp);
    let median = d[d.len() / 2];
    let mut ra: Vec<f64> = reproj.iter().map(|r| r.0).collect();
    let mut rb: Vec<f64> = reproj.iter().map(|r| r.1).collect();
    ra.sort_by(f64::total_cmp);
    rb.sort_by(f64::total_cmp);
    eprintln!(
        "reprojection median: ours {:.2} px, Pose2Sim's {:.2} px",
        ra[ra.len() / 2],
        rb[rb.len() / 2]
    );
    eprintln!(
        "{} points; ehm-gpu vs Pose2Sim: median {:.1} mm, max {:.1} mm",
        d.len(),
        1e3 * median,
        1e3 * d[d.len() - 1]
    );
    assert!(d.len() >= 150, "only {} points compared", d.len());
    // The same body to about a centimetre (README: 9.4 mm median; 26 mm when the inlier
    // threshold scaled with these portrait views' width, 9.9 px against Pose2Sim's 15 px), and
    // ehm-gpu's points closer to the detections through this calibration than Pose2Sim's own.
    assert!(median < 0.015, "median {median} m");
    assert!(
        ra[ra.len() / 2] < rb[rb.len() / 2],
        "ours {} px, Pose2Sim's {} px",
        ra[ra.len() / 2],
        rb[rb.len() / 2]
    );
    assert!(ra[ra.len() / 2] < 8.0);
}

/// Leave one camera out: every held-out view measured, every detection covered; the mean of the
/// views' medians is lower for the fit than for a plain weighted DLT (README: the numbers).
fn leave_one_out_on_the_real_capture() {
    let (_d, dir) = take_dir();
    let take = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
    // 12 frames: the keypoint calibration runs by default, and its hip offsets replace the
    // hip adjustment that BODY_25B's COCO hips would otherwise get.
    let (opts, notice) = ehm_gpu::pipeline::options_for_take(&Default::default(), &take);
    assert!(opts.calibrates(take.frames) && !opts.hip_adjust && notice.is_none());
    let r = common::hold_out(&take);
    assert_eq!(r.views.len(), 4);
    assert_eq!(
        r.overall.samples,
        r.views.iter().map(|v| v.stats.samples).sum::<usize>()
    );
    for v in &r.views {
        let s = &v.stats;
        assert!(s.samples > 100 && s.fit_coverage == 1.0, "{v:?}");
        assert!(
            s.fit_px.unwrap() < 40.0 && s.dlt_px.unwrap() < 40.0,
            "{v:?}"
        );
        // The views' own disagreement, the view included (README: 14.6, 7.3, 12.5 and 6.9 px),
        // under what the DLT leaves holding it out.
        let floor = s.dlt_in_sample_px.unwrap();
        assert!(floor > 3.0 && floor < s.dlt_px.unwrap(), "{v:?}");
        // Pose2Sim's static trial ships one frame's OpenPose detections twelve times: nothing
        // changes between frames.
        assert!(
            s.dlt_in_sample_jitter_px.unwrap() < ehm_gpu::holdout::REPEATED_PX,
            "{v:?}"
        );
    }
    assert!(r.text().contains("in sample"), "{}", r.text());
    assert!(
        r.text().contains("one frame's detections repeated"),
        "{}",
        r.text()
    );
    // The mean of the views' medians, not the pooled median: two views are held out at 6-12 px
    // and two at 21-25 px by every method, so the pooled median of 912 detections falls in the
    // gap between them and jumps with a few detections (fit 19.6, DLT 18.3 px pooled).
    let mean = |px: fn(&ehm_gpu::holdout::HoldoutStats) -> Option<f64>| {
        r.views.iter().map(|v| px(&v.stats).unwrap()).sum::<f64>() / r.views.len() as f64
    };
    let (fit, dlt) = (mean(|v| v.fit_px), mean(|v| v.dlt_px));
    assert!(fit < dlt, "fit {fit} px, DLT {dlt} px");
    // Every method covers every detection here, so like for like is the same comparison.
    let o = &r.overall;
    assert_eq!(o.common_samples, o.samples, "{o:?}");
    // Each held-out detection is in one group's row and one keypoint's; BODY_25B has no hands.
    let sum = |n: Vec<usize>| n.iter().sum::<usize>();
    assert_eq!(
        sum(r.groups.iter().map(|g| g.stats.samples).collect()),
        o.samples
    );
    assert_eq!(
        sum(r.keypoints.iter().map(|k| k.stats.samples).collect()),
        o.samples
    );
    assert!(
        r.groups.iter().all(|g| g.group != "hands"),
        "{:?}",
        r.groups
    );
}

/// The paper's quality filter on the fit of all four views: it passes wherever the triangulation
/// alone (a point-wise reconstruction of the same detections) passes, with no more detections
/// off.
fn fit_passes_where_the_triangulation_does() {
    let (_d, dir) = take_dir();
    let take = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
    let cams = ehm_gpu::pipeline::camera_table(&take);
    let backend = CpuBackend::new();
    let tri = ehm_gpu::pipeline::triangulate_take(
        &backend,
        &take,
        &cams,
        &Default::default(),
        &Progress::hidden(),
    )
    .unwrap();
    let run = common::fit_real_take(&take, &tri);
    let (q, tq) = (&run.quality, &run.triangulation_quality);
    assert_eq!(q.samples, tq.samples);
    assert!(tq.passed && q.passed, "{}\n{}", q.text(), tq.text());
    assert!(q.failures <= tq.failures, "{}\n{}", q.text(), tq.text());
}

/// The Qualisys export the Pose2Sim demos ship for this rig (`calibration/Calib.qca.txt` in the
/// pose2sim wheel; `EHM_POSE2SIM_WALK` names the walking demo's videos beside it) gives the
/// cameras of Pose2Sim's own conversion, the capture's `Calib_qualisys.toml`; a take folder with
/// only the export opens as the one with the TOML, and with both the TOML is read.
fn qualisys_export_gives_pose2sims_cameras() {
    let qca = PathBuf::from(std::env::var_os("EHM_POSE2SIM_WALK").unwrap())
        .join("../calibration/Calib.qca.txt");
    let from_qca = ehm_gpu::io::qualisys_calib::read_qualisys_calib(&qca).unwrap();
    let from_toml = ehm_gpu::io::pose2sim_calib::read_pose2sim_calib(
        common::shared_path(DATA).join("Calib_qualisys.toml"),
    )
    .unwrap();
    assert_eq!(from_qca.len(), 4);
    let same = |a: &ehm_gpu::geometry::camera::Camera, b: &ehm_gpu::geometry::camera::Camera| {
        let (i, j) = (&a.intrinsics, &b.intrinsics);
        assert_eq!((i.width, i.height), (j.width, j.height));
        for (x, y) in [(i.fx, j.fx), (i.fy, j.fy), (i.cx, j.cx), (i.cy, j.cy)] {
            assert!((x - y).abs() < 1e-6, "{x} {y}");
        }
        assert_eq!(
            format!("{:.10?}", i.distortion),
            format!("{:.10?}", j.distortion)
        );
        // The TOML prints the Rodrigues vector and translation to about 8 digits.
        assert!(
            (a.pose.r - b.pose.r).abs().max() < 1e-7,
            "{} {}",
            a.pose.r,
            b.pose.r
        );
        assert!(
            (a.pose.t - b.pose.t).norm() < 1e-7,
            "{} {}",
            a.pose.t,
            b.pose.t
        );
    };
    for ((qn, q), (tn, t)) in from_qca.iter().zip(&from_toml) {
        assert_eq!(qn.replace('_', ""), tn.replace('_', ""), "cam01 is cam_01");
        same(q, t);
    }
    let (_d, dir) = take_dir();
    let with_toml = ehm_gpu::pipeline::open_take(&dir).unwrap();
    std::fs::create_dir_all(dir.join("calibration")).unwrap();
    std::fs::copy(&qca, dir.join("calibration/Calib.qca.txt")).unwrap();
    let both = ehm_gpu::pipeline::open_take(&dir).unwrap();
    std::fs::remove_file(dir.join("Calib_qualisys.toml")).unwrap();
    let with_qca = ehm_gpu::pipeline::open_take(&dir).unwrap();
    for take in [&both, &with_qca] {
        assert_eq!(take.views.len(), 4);
        for (a, b) in take.views.iter().zip(&with_toml.views) {
            assert_eq!(
                a.name, b.name,
                "the export's cam01 matched the cam01_json folder"
            );
            same(&a.calib, &b.calib);
        }
    }
    for (a, b) in both.views.iter().zip(&with_toml.views) {
        assert_eq!(
            a.calib.pose.t, b.calib.pose.t,
            "with both files the TOML is read"
        );
    }
}

/// Pose2Sim's walking trial with the OpenPose BODY_25B detections Pose2Sim shipped for it (the
/// pose2sim 0.6.1 wheel's `S00_P00_T01_BalancingTrial/pose`: 100 frames per view of the walking
/// demo's videos, a bystander in cam01 and cam02; `EHM_POSE2SIM_OPENPOSE` names the folder), as
/// a take folder with the rig's Qualisys export and take.json's `person` as given.
fn openpose_walk_dir(person: &str) -> (tempfile::TempDir, PathBuf) {
    let src = PathBuf::from(std::env::var_os("EHM_POSE2SIM_OPENPOSE").unwrap());
    let qca = PathBuf::from(std::env::var_os("EHM_POSE2SIM_WALK").unwrap())
        .join("../calibration/Calib.qca.txt");
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("walk_openpose");
    copy_views(&src, &take);
    std::fs::create_dir_all(take.join("calibration")).unwrap();
    std::fs::copy(&qca, take.join("calibration/Calib.qca.txt")).unwrap();
    std::fs::write(
        take.join("take.json"),
        format!(r#"{{"keypoint_layout": "body25b", "fps": 60, "person": {person}}}"#),
    )
    .unwrap();
    (dir, take)
}

/// The person consensus on a real rig whose views disagree beyond the inlier threshold (the
/// subject's held-out DLT error is a median 26-31 px in cam01 and cam03 at 1920 px): it keeps
/// the subject in every view-frame (the bystander is never picked, no view-frame is dropped),
/// as picking OpenPose's first person does here; then leave one camera out through the CLI:
/// every view measured on all its detections, and the fit below the weighted DLT (README: the
/// numbers).
fn openpose_walk_consensus_and_leave_one_out() {
    let (_d, dir) = openpose_walk_dir(r#""consensus""#);
    // The picks as made: without the clock offsets, which are estimated from them and resample
    // them (cam03's, by 2.3 frames).
    let open = |d: &Path| {
        ehm_gpu::pipeline::open_take_as(d, false, Some(ehm_gpu::io::manifest::SyncMode::Off))
            .unwrap()
    };
    let take = open(&dir);
    assert_eq!((take.views.len(), take.frames), (4, 100));
    assert!(
        !take.warnings.iter().any(|w| w.contains("person consensus")),
        "nothing switched or dropped: {:?}",
        take.warnings
    );
    let (_d0, dir0) = openpose_walk_dir(r#"{"index": 0}"#);
    let first = open(&dir0);
    // OpenPose's first person is the subject in every file but one (cam01's frame 37, where it
    // splits the subject in two partial people): the same picks.
    let mut differ = vec![];
    for v in 0..4 {
        for t in 0..take.frames {
            let same = (0..ehm_gpu::model::NUM_KEYPOINTS).all(|k| {
                let a = |c: usize| take.keypoints[[v, t, k, c]];
                let b = |c: usize| first.keypoints[[v, t, k, c]];
                let (a, b) = ([a(0), a(1), a(2)], [b(0), b(1), b(2)]);
                a == b
            });
            if !same {
                differ.push((v, t));
            }
        }
    }
    assert!(differ.len() <= 1, "{differ:?}");
    let json = dir.join("loo.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ehm-gpu"))
        .args(["eval", "--leave-one-out", "--backend", "cpu", "--take"])
        .arg(&dir)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let px = |row: &serde_json::Value, key: &str| row[key].as_f64().unwrap();
    let views = r["views"].as_array().unwrap();
    assert_eq!(views.len(), 4);
    for row in views {
        // OpenPose's confidences: its thresholds (0.3) keep most detections of every view.
        assert!(row["samples"].as_u64().unwrap() > 1500, "{row}");
        assert_eq!(px(row, "fit_coverage"), 1.0, "{row}");
    }
    // The case: cam01 and cam03 lie beyond the 17.5 px inlier threshold from the others.
    for name in ["cam01_json", "cam03_json"] {
        let row = views.iter().find(|v| v["view"] == name).unwrap();
        assert!(px(row, "dlt_px") > 17.5, "{row}");
    }
    let o = &r["overall"];
    assert!(px(o, "fit_px") < px(o, "dlt_px"), "{o}");
}

/// `refine-cameras` on the OpenPose walk (100 frames of Pose2Sim's rig) gives the rig poses that
/// hold the static trial (another take of the same rig, 12 frames) out far better than the
/// Qualisys calibration it ships, for the fit and the DLT alike (README, Real captures: 19.8 ->
/// 9.7 px pooled for the fit, 18.3 -> 8.3 for the DLT); the static trial itself is refused, as
/// a held pose cannot tell the poses from the points.
fn refined_cameras_from_the_walk_hold_the_static_trial_out_better() {
    let (_w, walk) = openpose_walk_dir(r#""consensus""#);
    let rig = walk.join("Calib_refined.toml");
    let report = walk.join("refine.json");
    let out = common::cli::ok(&[
        "refine-cameras",
        "--take",
        common::cli::arg(&walk),
        "--out",
        common::cli::arg(&rig),
        "--json",
        common::cli::arg(&report),
    ]);
    eprintln!("{out}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let (before, after) = (
        r["overall"]["before_px"].as_f64().unwrap(),
        r["overall"]["after_px"].as_f64().unwrap(),
    );
    assert!(after < 0.95 * before, "in sample {before} -> {after} px");
    let views = r["views"].as_array().unwrap();
    assert_eq!(views.len(), 4);
    for v in views {
        // A real correction, not a new rig: under 3 degrees and 20 cm per camera.
        let (deg, mm) = (
            v["rotation_deg"].as_f64().unwrap(),
            v["center_mm"].as_f64().unwrap(),
        );
        assert!(deg < 3.0 && mm < 200.0, "{v}");
    }
    // The refined calibration reads back as the take's cameras, named as its views.
    let cams = ehm_gpu::io::pose2sim_calib::read_pose2sim_calib(&rig).unwrap();
    let names: Vec<&str> = cams.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        ["cam01_json", "cam02_json", "cam03_json", "cam04_json"]
    );

    let (_d, st) = take_dir();
    let held = |dir: &Path| {
        let take = ehm_gpu::pipeline::open_take_inputs(dir).unwrap();
        let r = common::hold_out(&take);
        (r.overall.fit_px.unwrap(), r.overall.dlt_px.unwrap())
    };
    let (fit0, dlt0) = held(&st);
    std::fs::write(
        st.join("take.json"),
        serde_json::json!({"keypoint_layout": "body25b", "calibration": rig.display().to_string()})
            .to_string(),
    )
    .unwrap();
    let (fit1, dlt1) = held(&st);
    eprintln!(
        "static trial held out, px pooled: fit {fit0:.2} -> {fit1:.2}, DLT {dlt0:.2} -> {dlt1:.2}"
    );
    assert!(
        fit1 < 0.7 * fit0 && dlt1 < 0.7 * dlt0,
        "fit {fit0} -> {fit1}, DLT {dlt0} -> {dlt1}"
    );
    let err = common::cli::fails(&[
        "refine-cameras",
        "--take",
        common::cli::arg(&st),
        "--out",
        common::cli::arg(&st.join("Calib_x.toml")),
    ]);
    assert!(err.contains("barely moves"), "{err}");
    assert!(!st.join("Calib_x.toml").exists());
}

fn main() {
    let needs = [Need::Shared(DATA), Need::Ffmpeg];
    common::run(vec![
        common::trial(
            "real_capture_opens_in_its_own_formats",
            &needs,
            opens_in_its_own_formats,
        ),
        common::trial(
            "real_capture_triangulation_agrees_with_pose2sim",
            &needs,
            triangulation_agrees_with_pose2sim,
        ),
        common::trial(
            "real_capture_fit_passes_where_the_triangulation_does",
            &needs,
            fit_passes_where_the_triangulation_does,
        ),
        common::trial(
            "real_capture_reads_the_layouts_pose2sim_writes",
            &needs,
            reads_the_layouts_pose2sim_writes,
        ),
        common::trial(
            "real_capture_leave_one_out",
            &needs,
            leave_one_out_on_the_real_capture,
        ),
        common::trial(
            "real_capture_qualisys_export_gives_pose2sims_cameras",
            &[Need::Shared(DATA), Need::Ffmpeg, Need::Pose2simWalk],
            qualisys_export_gives_pose2sims_cameras,
        ),
        common::trial(
            "real_capture_openpose_walk_consensus_and_leave_one_out",
            &[Need::Pose2simWalk, Need::Pose2simOpenpose],
            openpose_walk_consensus_and_leave_one_out,
        ),
        common::trial(
            "real_capture_refined_cameras_from_the_walk_hold_the_static_trial_out_better",
            &[
                Need::Shared(DATA),
                Need::Pose2simWalk,
                Need::Pose2simOpenpose,
            ],
            refined_cameras_from_the_walk_hold_the_static_trial_out_better,
        ),
    ])
}
