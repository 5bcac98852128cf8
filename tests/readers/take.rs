//! Take folders written with the writers open with `Take::open` / `Take::open_egoexo`, and the
//! observation cameras reproduce the written 2D keypoints.

use super::{assert_err, pinhole_rig, rig, sample, write};
use ehm_gpu::geometry::camera::{Camera, Intrinsics, Pose};
use ehm_gpu::io::camera_pose::{CameraPoseEntry, CameraPoses, Extrinsics};
use ehm_gpu::io::cameras_npz::CamerasNpz;
use ehm_gpu::io::ego_pose::{Annotation, FrameAnnotation, Joint3d, Part};
use ehm_gpu::io::gopro_calibs::{write_gopro_calibs, ExoCalib};
use ehm_gpu::io::manifest::{SpaceSpec, TakeManifest};
use ehm_gpu::io::openpose::{self, Keypoints67, Layout, PersonSelect, EMPTY};
use ehm_gpu::io::timesync::Timesync;
use ehm_gpu::io::trajectory::Trajectory;
use ehm_gpu::model::Motion;
use ehm_gpu::take::{KeypointSpace, Take};
use nalgebra::{Matrix3, Vector2, Vector3};
use std::path::Path;

/// 67 world points of frame `t`, in a box around (0, 0, 1).
fn points(t: usize) -> Vec<Vector3<f64>> {
    (0..67)
        .map(|j| {
            let a = j as f64 * 0.37 + t as f64 * 0.05;
            Vector3::new(
                0.4 * a.sin(),
                0.3 * (1.3 * a).cos(),
                1.0 + 0.6 * (0.7 * a).sin(),
            )
        })
        .collect()
}

/// Projects the points; keypoint 1 and 8 are left out (conf 0) as in the Ego-Exo4D-HM layout.
fn observe(cam: &Camera, pts: &[Vector3<f64>]) -> Keypoints67 {
    let mut k = EMPTY;
    for (j, p) in pts.iter().enumerate() {
        if j == 1 || j == 8 {
            continue;
        }
        if let Some(uv) = cam.project(p) {
            k[j] = [uv.x, uv.y, 0.5 + 0.005 * j as f64];
        }
    }
    k
}

fn write_calibs(dir: &Path, cams: &[Camera]) {
    let mut exo: Vec<ExoCalib> = cams
        .iter()
        .enumerate()
        .map(|(i, c)| ExoCalib {
            cam_uid: format!("cam{:02}", i + 1),
            graph_uid: "g".into(),
            camera: *c,
            start_frame_idx: -1,
            end_frame_idx: -1,
            quality: 1.0,
        })
        .collect();
    let mut bad = exo[0].clone();
    bad.cam_uid = "cam09".into();
    bad.quality = 0.0;
    exo.push(bad);
    write_gopro_calibs(dir.join("trajectory/gopro_calibs.csv"), &exo).unwrap();
}

/// Writes `keypoints2d/<name>/` for a view observed through `cam_at(t)`.
fn write_view(kp_dir: &Path, name: &str, frames: usize, cam_at: impl Fn(usize) -> Camera) {
    let seq: Vec<Keypoints67> = (0..frames)
        .map(|t| observe(&cam_at(t), &points(t)))
        .collect();
    openpose::write_dir(kp_dir.join(name), &seq, Layout::Standard).unwrap();
}

fn trajectory(t0_ns: i64, n: usize) -> Trajectory {
    Trajectory::new(
        (0..n)
            .map(|i| sample(t0_ns / 1000 + i as i64 * 1000, [0.001 * i as f64, 0.0, 1.7]))
            .collect(),
    )
}

/// Every observed keypoint is reproduced by the take's observation camera to 1e-3 px.
#[track_caller]
fn assert_reprojects(take: &Take) {
    let mut checked = 0;
    for v in 0..take.views.len() {
        for t in 0..take.frames {
            let cam = take.camera(v, t);
            for (j, p) in points(t).iter().enumerate() {
                let k = take.keypoints.slice(ndarray::s![v, t, j, ..]);
                if k[2] == 0.0 {
                    continue;
                }
                let uv = cam.project(p).expect("in front of the camera");
                let d = (uv - Vector2::new(k[0] as f64, k[1] as f64)).norm();
                assert!(d < 1e-3, "view {v} frame {t} keypoint {j}: {d} px");
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "only {checked} keypoints checked");
}

#[test]
fn raw_fisheye_take_folder() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let cams = rig();
    write_calibs(dir, &cams);
    let frames = 6;
    for (i, c) in cams.iter().enumerate() {
        write_view(
            &dir.join("keypoints2d"),
            &format!("cam{:02}", i + 1),
            frames,
            |_| *c,
        );
    }
    trajectory(5_000_000_000, 400)
        .write(dir.join("trajectory/closed_loop_trajectory.csv"))
        .unwrap();
    let mut body = Annotation::new(Part::Body);
    let mut joints3d = vec![None; 17];
    joints3d[0] = Some(Joint3d {
        position: [0.0, 0.0, 1.6],
        num_views: Some(3),
    });
    body.frames.insert(
        2,
        FrameAnnotation {
            joints3d,
            joints2d: Default::default(),
        },
    );
    body.write(dir.join("annotations/body.json")).unwrap();
    Motion::zeros(frames)
        .save(dir.join("annotations/smplh_gt.npz"))
        .unwrap();

    let take = ehm_gpu::pipeline::open_take(dir).unwrap();
    assert_eq!((take.frames, take.fps), (frames, 30.0));
    let names: Vec<&str> = take.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["cam01", "cam02", "cam03"]);
    assert_eq!(take.keypoints.shape(), &[3, frames, 67, 3]);
    assert!(take
        .views
        .iter()
        .all(|v| v.space == KeypointSpace::Raw && v.per_frame.is_none()));
    assert_eq!(take.views[1].calib.intrinsics, cams[1].intrinsics);
    assert_reprojects(&take);
    // Missing keypoints read as (0, 0, 0).
    assert_eq!(take.keypoints[[0, 0, 1, 2]], 0.0);
    // Head track by fps from the first sample: frame k at +k/30 s -> sample round(k * 33.33).
    let head = take.head.as_ref().unwrap();
    for (k, h) in head.iter().enumerate() {
        let i = (k as f64 * 1000.0 / 30.0).round();
        assert!((h.unwrap()[0] - 0.001 * i).abs() < 1e-12, "frame {k}");
    }
    assert_eq!(take.ground_truth.as_ref().unwrap().counts()[0], (1, 1));
    assert_eq!(take.gt_motion.as_ref().unwrap().frames(), frames);
    assert!(take.warnings.iter().any(|w| w.contains("cam09")));
    assert!(take.warnings.iter().any(|w| w.contains("head track")));
    let s = take.summary();
    for part in [
        "6 frames",
        "cam02",
        "KB4",
        "3840x2160",
        "raw pixels",
        "head track: 6/6",
        "ground truth: 1 frames",
    ] {
        assert!(s.contains(part), "summary lacks {part:?}:\n{s}");
    }
    let (body_cov, hand_cov) = take.coverage(0);
    assert!(
        (body_cov - 23.0 / 25.0).abs() < 1e-9 && hand_cov == 1.0,
        "{body_cov} {hand_cov}"
    );
}

#[test]
fn undistorted_take_folder_with_manifest() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let cams = rig();
    write_calibs(dir, &cams);
    let frames = 5;
    let k3 = Intrinsics::pinhole(
        &Matrix3::new(700.0, 0.0, 640.0, 0.0, 700.0, 360.0, 0.0, 0.0, 1.0),
        1280,
        720,
    );
    for (i, c) in cams.iter().enumerate() {
        let intr = if i == 2 {
            k3
        } else {
            c.intrinsics
                .new_camera_matrix(0.8, Some((1920, 1080)))
                .unwrap()
        };
        let obs = Camera {
            intrinsics: intr,
            pose: c.pose,
        };
        write_view(
            &dir.join("keypoints2d"),
            &format!("cam{:02}", i + 1),
            frames - 1,
            |_| obs,
        );
    }
    let m = TakeManifest {
        name: Some("demo".into()),
        fps: Some(25.0),
        frames: Some(frames),
        views: Some(vec!["cam03".into(), "cam01".into(), "cam02".into()]),
        keypoint_space: Some(SpaceSpec::Undistorted {
            balance: 0.8,
            width: Some(1920),
            height: Some(1080),
        }),
        view_keypoint_space: [(
            "cam03".to_string(),
            SpaceSpec::Pinhole {
                k: [[700.0, 0.0, 640.0], [0.0, 700.0, 360.0], [0.0, 0.0, 1.0]],
                width: 1280,
                height: 720,
            },
        )]
        .into(),
        person: Some(PersonSelect::Index(0)),
        wearer_check: Some(false),
        head_timestamps_ns: Some(vec![
            Some(5_000_000_000),
            None,
            Some(5_010_000_000),
            Some(9_000_000_000),
            Some(5_040_000_000),
        ]),
        timesync: None,
        image_size: None,
        keypoint_layout: None,
        calibration: None,
        sync: Some(ehm_gpu::io::manifest::SyncSpec::Mode(
            ehm_gpu::io::manifest::SyncMode::Off,
        )),
        keypoints: None,
        detector: Some(ehm_gpu::io::manifest::Detector::Mediapipe),
    };
    m.write(dir.join("take.json")).unwrap();
    assert_eq!(TakeManifest::read(dir.join("take.json")).unwrap(), m);
    trajectory(5_000_000_000, 20)
        .write(dir.join("trajectory/closed_loop_trajectory.csv"))
        .unwrap();

    let take = ehm_gpu::pipeline::open_take(dir).unwrap();
    assert_eq!(
        (take.name.as_str(), take.frames, take.fps),
        ("demo", frames, 25.0)
    );
    assert_eq!(take.views[0].name, "cam03");
    assert_eq!(
        take.detector,
        Some(ehm_gpu::io::manifest::Detector::Mediapipe)
    );
    assert_eq!(
        take.views[0].space,
        KeypointSpace::Undistorted { intrinsics: k3 }
    );
    let KeypointSpace::Undistorted { intrinsics } = take.views[1].space else {
        panic!("undistorted")
    };
    assert_eq!((intrinsics.width, intrinsics.height), (1920, 1080));
    assert_eq!(take.views[1].calib.intrinsics, cams[0].intrinsics);
    assert!((take.views[1].calib.pose.r - cams[0].pose.r).norm() < 1e-12);
    assert_reprojects(&take);
    // The last frame has no files: all zero.
    assert!(take
        .keypoints
        .slice(ndarray::s![.., frames - 1, .., ..])
        .iter()
        .all(|&x| x == 0.0));
    // Head from the given timestamps; further than 50 ms from every sample -> None.
    let head = take.head.unwrap();
    assert_eq!(head[0], Some([0.0, 0.0, 1.7]));
    assert_eq!(head[1], None);
    assert!((head[2].unwrap()[0] - 0.010).abs() < 1e-12);
    assert_eq!(head[3], None);
    assert!((head[4].unwrap()[0] - 0.019).abs() < 1e-12); // past the end: the last sample, 21 ms away
}

#[test]
fn cameras_npz_take_with_per_frame_extrinsics() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let frames = 4;
    let base = pinhole_rig();
    let moving: Vec<Vec<Camera>> = base
        .iter()
        .map(|c| {
            (0..frames)
                .map(|t| Camera {
                    pose: Pose {
                        t: c.pose.t + Vector3::new(0.02 * t as f64, 0.0, 0.0),
                        ..c.pose
                    },
                    ..*c
                })
                .collect()
        })
        .collect();
    let names: Vec<String> = ["a", "b", "c"].iter().map(|s| s.to_string()).collect();
    CamerasNpz {
        names: Some(names.clone()),
        cameras: moving.clone(),
        sizes_from_file: true,
    }
    .write(dir.join("cameras.npz"))
    .unwrap();
    for (n, cams) in names.iter().zip(&moving) {
        write_view(&dir.join("keypoints2d"), n, frames - 2, |t| cams[t]);
    }
    let take = ehm_gpu::pipeline::open_take(dir).unwrap();
    assert_eq!(take.frames, frames); // from cameras.npz, not from the keypoint files
    assert_eq!(take.views[2].per_frame.as_ref().unwrap().len(), frames);
    assert_eq!(take.camera(1, 3).pose, moving[1][3].pose);
    assert_eq!(take.camera(1, 3).intrinsics, base[1].intrinsics); // radial-tangential, raw
    assert!(take.head.is_none() && take.ground_truth.is_none() && take.gt_motion.is_none());
    assert_reprojects(&take);
    assert!(take.summary().contains("per-frame extrinsics"));
}

#[test]
fn take_folder_errors_name_the_view() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    assert_err(ehm_gpu::pipeline::open_take(dir.join("nope")), &["nope"]);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["cameras", "gopro_calibs.csv or cameras.npz"],
    );
    let cams = rig();
    write_calibs(dir, &cams);
    let kp = dir.join("keypoints2d");
    write_view(&kp, "cam01", 2, |_| cams[0]);
    write_view(&kp, "cam02", 2, |_| cams[1]);
    // cam03 is calibrated but has no keypoints.
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["keypoints2d", "cam03", "keypoint folder"],
    );
    // take.json restricts the views: fine.
    write(dir, "take.json", r#"{"views": ["cam02"]}"#);
    let t = ehm_gpu::pipeline::open_take(dir).unwrap();
    assert_eq!((t.views.len(), t.frames), (1, 2));
    write(dir, "take.json", r#"{"views": ["cam03"]}"#);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["cam03", "keypoint folder"],
    );
    write(dir, "take.json", r#"{"views": ["cam01", "cam01"]}"#);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["take.json", "views", "twice"],
    );
    write(dir, "take.json", r#"{"view": ["cam01"]}"#);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["take.json", "view", "one of the keys"],
    );
    write(
        dir,
        "take.json",
        r#"{"keypoint_space": {"undistorted": {"balance": 2}}}"#,
    );
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["take.json", "keypoint_space", "balance"],
    );
    write(dir, "take.json", r#"{"keypoint_space": "fisheye"}"#);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["take.json", "keypoint_space", "unknown variant"],
    );
    write(dir, "take.json", r#"{"fps": -1}"#);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["take.json", "fps", "positive"],
    );
    // The detector is one of --detector's names.
    write(dir, "take.json", r#"{"detector": "yolo"}"#);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["take.json", "detector", "unknown variant", "mediapipe"],
    );
    std::fs::remove_file(dir.join("take.json")).unwrap();
    write_view(&kp, "cam03", 2, |_| cams[2]);
    ehm_gpu::pipeline::open_take(dir).unwrap();
    // A keypoint folder whose camera was skipped for quality, and one without any camera.
    write_view(&kp, "cam09", 2, |_| cams[2]);
    assert_err(ehm_gpu::pipeline::open_take(dir), &["cam09", "quality"]);
    std::fs::remove_dir_all(kp.join("cam09")).unwrap();
    write_view(&kp, "cam07", 2, |_| cams[2]);
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["keypoints2d", "cam07", "no calibrated camera"],
    );
    std::fs::remove_dir_all(kp.join("cam07")).unwrap();
    // A broken keypoint file names itself.
    write(
        &kp,
        "cam02/000001_keypoints.json",
        r#"{"people": [{"pose_keypoints_2d": [1, 2]}]}"#,
    );
    assert_err(
        ehm_gpu::pipeline::open_take(dir),
        &["cam02", "000001_keypoints.json", "pose_keypoints_2d"],
    );
}

#[test]
fn egoexo_release_layout() {
    let d = tempfile::tempdir().unwrap();
    let root = d.path();
    let (uid, name, cap) = ("uid-7", "upenn_piano_3", "upenn_piano");
    let (start, frames) = (2usize, 5usize);
    write(
        root,
        "takes.json",
        &format!(
            r#"[{{"take_uid": "other", "take_name": "x"}},
                {{"take_uid": "{uid}", "take_name": "{name}", "root_dir": "takes/{name}",
                 "timesync_start_idx": {start}, "timesync_end_idx": {},
                 "capture": {{"capture_name": "{cap}", "cameras": [{{"cam_id": "aria01", "is_ego": true}}, {{"cam_id": "cam01", "is_ego": false}}]}},
                 "frame_aligned_videos": {{"aria01": {{}}, "cam01": {{}}, "cam02": {{}}, "cam03": {{}}}}}}]"#,
            start + frames + 1
        ),
    );
    let cams = rig();
    write_calibs(&root.join("takes").join(name), &cams);
    // Timesync: row r holds 6 s + r * 33.3 ms; the trajectory starts at 6 s, 1 kHz.
    let rows = start + frames + 3;
    let ts: Vec<Option<f64>> = (0..rows)
        .map(|r| Some(6e9 + r as f64 * 33_333_333.0))
        .collect();
    Timesync {
        file: String::new(),
        columns: vec![
            (
                "cam01_pts".into(),
                (0..rows).map(|r| Some(r as f64)).collect(),
            ),
            ("aria01_214-1_capture_timestamp_ns".into(), ts.clone()),
        ],
    }
    .write(root.join("captures").join(cap).join("timesync.csv"))
    .unwrap();
    trajectory(6_000_000_000, 600)
        .write(
            root.join("captures")
                .join(cap)
                .join("trajectory/closed_loop_trajectory.csv"),
        )
        .unwrap();
    let mut body = Annotation::new(Part::Body);
    body.frames.insert(
        1,
        FrameAnnotation {
            joints3d: vec![None; 17],
            joints2d: Default::default(),
        },
    );
    body.write(root.join(format!(
        "annotations/ego_pose/val/body/annotation/{uid}.json"
    )))
    .unwrap();
    // Aria: pinhole 512x512 with per-frame extrinsics at frames 0 and 3 only.
    let aria_k = Matrix3::new(150.0, 0.0, 255.5, 0.0, 150.0, 255.5, 0.0, 0.0, 1.0);
    let p0 = Pose::look_at(
        &Vector3::new(0.0, -1.5, 1.6),
        &Vector3::new(0.0, 0.0, 1.0),
        &Vector3::z(),
    );
    let p3 = Pose::look_at(
        &Vector3::new(0.1, -1.4, 1.6),
        &Vector3::new(0.0, 0.0, 1.0),
        &Vector3::z(),
    );
    CameraPoses {
        take_uid: Some(uid.into()),
        take_name: Some(name.into()),
        cameras: [(
            "aria01".to_string(),
            CameraPoseEntry {
                k: aria_k,
                extrinsics: Extrinsics::PerFrame([(0, p0), (3, p3)].into()),
                distortion: None,
            },
        )]
        .into(),
    }
    .write(root.join(format!("annotations/ego_pose/val/camera_pose/{uid}.json")))
    .unwrap();
    let kp = d.path().join("my_keypoints");
    write_view(&kp, "cam01", frames, |_| cams[0]);
    write_view(&kp, "cam02", frames, |_| cams[1]);
    write_view(&kp, "aria01", frames, |t| Camera {
        intrinsics: Intrinsics::pinhole(&aria_k, 512, 512),
        pose: if t < 3 { p0 } else { p3 },
    });

    let take = ehm_gpu::pipeline::open_egoexo_take(root, uid, &kp).unwrap();
    assert_eq!((take.name.as_str(), take.frames), (name, frames));
    let names: Vec<&str> = take.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["cam01", "cam02", "aria01"]);
    assert!(take
        .warnings
        .iter()
        .any(|w| w.contains("cam03") && w.contains("no keypoints")));
    assert_reprojects(&take);
    // The camera_pose-only Aria view: pinhole 512x512, extrinsics held between entries.
    let aria = &take.views[2];
    assert_eq!(
        (aria.calib.intrinsics.width, aria.calib.intrinsics.height),
        (512, 512)
    );
    let near = |a: Pose, b: Pose| (a.r - b.r).norm() + (a.t - b.t).norm() < 1e-12;
    assert!(near(take.camera(2, 2).pose, p0) && near(take.camera(2, 4).pose, p3));
    // Head: frame k -> timesync row start + 1 + k -> nearest 1 kHz sample.
    let head = take.head.as_ref().unwrap();
    assert_eq!(head.len(), frames);
    for (k, h) in head.iter().enumerate() {
        let row = start + 1 + k;
        let i = (row as f64 * 33.333333).round();
        assert!((h.unwrap()[0] - 0.001 * i).abs() < 1e-12, "frame {k}");
    }
    assert_eq!(take.ground_truth.as_ref().unwrap().frames(), vec![1]);
    // By name too; an unknown take names takes.json.
    assert_eq!(
        ehm_gpu::pipeline::open_egoexo_take(root, name, &kp)
            .unwrap()
            .frames,
        frames
    );
    assert_err(
        ehm_gpu::pipeline::open_egoexo_take(root, "missing", &kp),
        &["takes.json", "missing"],
    );
    // A Caliscope points file is for take folders: refused beside --keypoints.
    std::fs::write(kp.join("take.json"), r#"{"keypoints": "xy_POSE.csv"}"#).unwrap();
    assert_err(
        ehm_gpu::pipeline::open_egoexo_take(root, uid, &kp),
        &["take.json", "keypoints", "xy_POSE.csv", "--egoexo"],
    );
}
