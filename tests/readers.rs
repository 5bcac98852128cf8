//! Readers and writers of every file format, on files in the documented layouts and on broken
//! variants; writer -> reader round trips.

use ehm_gpu::geometry::camera::{Camera, Distortion, Intrinsics, Pose};
use ehm_gpu::io::camera_pose::{CameraPoseEntry, CameraPoses, Extrinsics};
use ehm_gpu::io::cameras_npz::CamerasNpz;
use ehm_gpu::io::ego_pose::{Annotation, FrameAnnotation, Joint2d, Joint3d, Part};
use ehm_gpu::io::gopro_calibs::{read_gopro_calibs, write_gopro_calibs, ExoCalib, HEADER};
use ehm_gpu::io::npz::NpzOut;
use ehm_gpu::io::openpose::{self, Keypoints67, Layout, PersonSelect, EMPTY};
use ehm_gpu::io::released::{read_released, write_released, Released};
use ehm_gpu::io::takes_json::{find_take, read_takes, write_takes};
use ehm_gpu::io::timesync::{aria_rgb_column, Timesync};
use ehm_gpu::io::trajectory::{Sample, Trajectory};
use ehm_gpu::model::Motion;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use ndarray::{Array2, Array3, Array4};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[path = "readers/take.rs"]
mod take;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(&p, text).unwrap();
    p
}

/// Asserts that an error message names every part (file, field, ...).
#[track_caller]
fn assert_err<T: std::fmt::Debug>(r: ehm_gpu::Result<T>, parts: &[&str]) {
    let e = r.expect_err("expected an error").to_string();
    eprintln!("ERR {e}");
    for p in parts {
        assert!(e.contains(p), "error {e:?} does not name {p:?}");
    }
}

// ------------------------------------------------------------------------------------------------
// gopro_calibs.csv

const CALIB_ROW: &str = "cam01,g1,1.0,2.0,1.5,0,0,0.7071067811865476,0.7071067811865476,3840,2160,KANNALABRANDTK3,1800.1,1800.3,1920.5,1080.2,0.03,-0.01,0.002,-0.0005,-1,-1,1";

fn calib_text(rows: &[&str]) -> String {
    let mut s = HEADER.join(",");
    for r in rows {
        s.push('\n');
        s.push_str(r);
    }
    s.push('\n');
    s
}

#[test]
fn gopro_calibs_documented_layout() {
    let d = tempfile::tempdir().unwrap();
    let p = write(
        d.path(),
        "gopro_calibs.csv",
        &calib_text(&[
            CALIB_ROW,
            "cam02,g1,0,0,0,0,0,0,2,1920,1080,KANNALABRANDTK3,900,900,960,540,0,0,0,0,10,20,1.0",
            "cam03,g1,0,0,0,0,0,0,1,3840,2160,KANNALABRANDTK3,nan,,x,y,0,0,0,0,-1,-1,0",
        ]),
    );
    let g = read_gopro_calibs(&p).unwrap();
    assert_eq!(g.cameras.len(), 2);
    assert_eq!(g.skipped, vec!["cam03".to_string()]);
    assert!(g.warnings[0].contains("cam03") && g.warnings[0].contains("quality 0"));
    let c = &g.cameras[0];
    assert_eq!(c.cam_uid, "cam01");
    assert_eq!(c.graph_uid, "g1");
    assert_eq!((c.start_frame_idx, c.end_frame_idx), (-1, -1));
    let i = c.camera.intrinsics;
    assert_eq!(
        (i.width, i.height, i.fx, i.cy),
        (3840, 2160, 1800.1, 1080.2)
    );
    assert_eq!(
        i.distortion,
        Distortion::Fisheye([0.03, -0.01, 0.002, -0.0005])
    );
    // Camera-to-world: 90 degrees about world z, centre (1, 2, 1.5).
    assert!((c.camera.center() - Vector3::new(1.0, 2.0, 1.5)).norm() < 1e-12);
    let r_wc = c.camera.pose.r.transpose();
    assert!((r_wc * Vector3::x() - Vector3::y()).norm() < 1e-12);
    // A quaternion of norm 2 is normalised.
    assert!((g.cameras[1].camera.pose.r - Matrix3::identity()).norm() < 1e-12);
    assert_eq!(g.cameras[1].start_frame_idx, 10);
}

#[test]
fn gopro_calibs_reordered_quoted_crlf_bom_extra_columns() {
    let d = tempfile::tempdir().unwrap();
    let mut cols: Vec<&str> = HEADER.to_vec();
    let vals: Vec<&str> = CALIB_ROW.split(',').collect();
    let mut pairs: Vec<(String, String)> = cols
        .iter()
        .zip(&vals)
        .map(|(c, v)| (c.to_string(), format!("\"{v}\"")))
        .collect();
    pairs.reverse();
    pairs.insert(3, ("extra".into(), "\"a, b\"".into()));
    cols.clear();
    let header: Vec<String> = pairs.iter().map(|p| format!("\"{}\"", p.0)).collect();
    let row: Vec<String> = pairs.iter().map(|p| p.1.clone()).collect();
    let text = format!("\u{feff}{}\r\n{}\r\n", header.join(","), row.join(","));
    let p = write(d.path(), "gopro_calibs.csv", &text);
    let g = read_gopro_calibs(&p).unwrap();
    assert_eq!(g.cameras.len(), 1);
    assert_eq!(g.cameras[0].camera.intrinsics.fx, 1800.1);
    assert!((g.cameras[0].camera.center() - Vector3::new(1.0, 2.0, 1.5)).norm() < 1e-12);
}

#[test]
fn gopro_calibs_legacy_names() {
    let d = tempfile::tempdir().unwrap();
    let text = "gopro_uid,tx_world_gopro,ty_world_gopro,tz_world_gopro,qx_world_gopro,qy_world_gopro,qz_world_gopro,qw_world_gopro,image_width,image_height,intrinsics_0,intrinsics_1,intrinsics_2,intrinsics_3,intrinsics_4,intrinsics_5,intrinsics_6,intrinsics_7\ncam01,1,2,3,0,0,0,1,3840,2160,1800,1800,1920,1080,0,0,0,0\n";
    let g = read_gopro_calibs(write(d.path(), "g.csv", text)).unwrap();
    assert_eq!(g.cameras[0].cam_uid, "cam01");
    assert!((g.cameras[0].camera.center() - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
}

#[test]
fn gopro_calibs_malformed() {
    let d = tempfile::tempdir().unwrap();
    let f = "gopro_calibs.csv";
    let bad = |row: &str| calib_text(&[row]);
    let case = |text: &str, parts: &[&str]| {
        let p = write(d.path(), f, text);
        assert_err(read_gopro_calibs(&p), &[&[f][..], parts].concat());
    };
    case("", &["line 1", "empty file"]);
    case(
        &calib_text(&[]).replace("qw_world_cam", "qw"),
        &["column qw_world_cam", "required column"],
    );
    case(
        &bad(&CALIB_ROW.replace("KANNALABRANDTK3", "FISHEYE624")),
        &["line 2", "column intrinsics_type", "KANNALABRANDTK3"],
    );
    case(
        &bad(&CALIB_ROW.replace("1800.1", "NaN")),
        &["line 2", "column intrinsics_0", "finite"],
    );
    case(
        &bad(&CALIB_ROW.replace("1800.3", "abc")),
        &["line 2", "column intrinsics_1", "number"],
    );
    case(
        &bad(&CALIB_ROW.replace("1800.1", "-5")),
        &["column intrinsics_0", "positive focal"],
    );
    case(
        &bad(&CALIB_ROW.replace("3840", "0")),
        &["column image_width", "positive image size"],
    );
    case(
        &bad(&CALIB_ROW.replace("3840", "3840.5")),
        &["column image_width", "integer"],
    );
    case(
        &bad(&CALIB_ROW.replace("0,0,0.7071067811865476,0.7071067811865476", "0,0,0.1,0.1")),
        &["column qw_world_cam", "unit quaternion"],
    );
    case(
        &bad(&CALIB_ROW[..CALIB_ROW.len() - 10]),
        &["line 2", "23 fields", "truncated"],
    );
    case(
        &calib_text(&[CALIB_ROW, CALIB_ROW]),
        &["line 3", "column cam_uid", "unique", "cam01"],
    );
}

#[test]
fn gopro_calibs_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let cams: Vec<ExoCalib> = rig()
        .into_iter()
        .enumerate()
        .map(|(i, camera)| ExoCalib {
            cam_uid: format!("gp{:02}", i + 1),
            graph_uid: "graph".into(),
            camera,
            start_frame_idx: -1,
            end_frame_idx: -1,
            quality: 1.0,
        })
        .collect();
    let p = d.path().join("g.csv");
    write_gopro_calibs(&p, &cams).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.starts_with(&HEADER.join(",")));
    let back = read_gopro_calibs(&p).unwrap();
    assert_eq!(back.cameras.len(), cams.len());
    for (a, b) in cams.iter().zip(&back.cameras) {
        assert_eq!(a.cam_uid, b.cam_uid);
        assert_eq!(a.camera.intrinsics, b.camera.intrinsics);
        assert!((a.camera.pose.r - b.camera.pose.r).norm() < 1e-12);
        assert!((a.camera.pose.t - b.camera.pose.t).norm() < 1e-12);
    }
    let pinhole = Camera {
        intrinsics: Intrinsics {
            distortion: Distortion::None,
            ..cams[0].camera.intrinsics
        },
        ..cams[0].camera
    };
    let mut c = cams[0].clone();
    c.camera = pinhole;
    assert_err(write_gopro_calibs(&p, &[c]), &["fisheye"]);
}

// ------------------------------------------------------------------------------------------------
// closed_loop_trajectory.csv

const TRAJ_HEADER: &str = "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device,device_linear_velocity_x_device,device_linear_velocity_y_device,device_linear_velocity_z_device,angular_velocity_x_device,angular_velocity_y_device,angular_velocity_z_device,gravity_x_world,gravity_y_world,gravity_z_world,quality_score,geo_available,tx_ecef_device,ty_ecef_device,tz_ecef_device,qx_ecef_device,qy_ecef_device,qz_ecef_device,qw_ecef_device";

fn traj_row(ts_us: i64, x: f64) -> String {
    format!("g1,{ts_us},-1,{x},0.5,1.6,0,0,0,1,0.1,0.2,0.3,0,0,0,0,0,-9.81,1.0,0,1,2,3,0,0,0,1")
}

/// A trajectory sample with identity rotation and no optional values.
fn sample(tracking_timestamp_us: i64, t_world_device: [f64; 3]) -> Sample {
    Sample {
        graph_uid: "g".into(),
        tracking_timestamp_us,
        utc_timestamp_ns: -1,
        t_world_device,
        q_world_device: [0.0, 0.0, 0.0, 1.0],
        linear_velocity_device: None,
        angular_velocity_device: None,
        gravity_world: None,
        quality_score: None,
    }
}

#[test]
fn trajectory_documented_layout_unsorted_with_duplicates() {
    let d = tempfile::tempdir().unwrap();
    let rows = [
        traj_row(3000, 3.0),
        traj_row(1000, 1.0),
        traj_row(2000, 2.0),
        traj_row(2000, 2.5),
    ];
    let p = write(
        d.path(),
        "closed_loop_trajectory.csv",
        &format!("{TRAJ_HEADER}\r\n{}\r\n", rows.join("\r\n")),
    );
    let t = Trajectory::read(&p).unwrap();
    let ts: Vec<i64> = t.samples.iter().map(|s| s.tracking_timestamp_us).collect();
    assert_eq!(ts, vec![1000, 2000, 2000, 3000]);
    let s = &t.samples[0];
    assert_eq!(s.gravity_world, Some([0.0, 0.0, -9.81]));
    assert_eq!(s.linear_velocity_device, Some([0.1, 0.2, 0.3]));
    assert_eq!(s.quality_score, Some(1.0));
    assert_eq!(s.utc_timestamp_ns, -1);
    // nearest: by tracking_timestamp_us * 1000, ties to the earlier, clamped at the ends.
    assert_eq!(t.nearest(0).unwrap().tracking_timestamp_us, 1000);
    assert_eq!(t.nearest(1_400_000).unwrap().tracking_timestamp_us, 1000);
    assert_eq!(t.nearest(1_500_000).unwrap().tracking_timestamp_us, 1000);
    assert_eq!(t.nearest(1_600_000).unwrap().tracking_timestamp_us, 2000);
    assert_eq!(t.nearest(9_000_000).unwrap().tracking_timestamp_us, 3000);
    assert_eq!(t.head_at(2_900_000), Some([3.0, 0.5, 1.6]));
    assert!(t.nearest_within(9_000_000, 1_000_000).is_none());
    assert!(Trajectory::default().nearest(5).is_none());
}

#[test]
fn trajectory_missing_optional_columns() {
    let d = tempfile::tempdir().unwrap();
    let text = "tracking_timestamp_us,graph_uid,utc_timestamp_ns,qw_world_device,tx_world_device,ty_world_device,tz_world_device,qx_world_device,qy_world_device,qz_world_device\n5,g,7,1,1,2,3,0,0,0\n";
    let t = Trajectory::read(write(d.path(), "t.csv", text)).unwrap();
    assert_eq!(t.samples[0].t_world_device, [1.0, 2.0, 3.0]);
    assert_eq!(t.samples[0].gravity_world, None);
    assert_eq!(t.samples[0].quality_score, None);
    assert_eq!(
        t.samples[0].world_to_device().t,
        -Vector3::new(1.0, 2.0, 3.0)
    );
}

#[test]
fn trajectory_malformed() {
    let d = tempfile::tempdir().unwrap();
    let f = "closed_loop_trajectory.csv";
    let case = |text: &str, parts: &[&str]| {
        let p = write(d.path(), f, text);
        assert_err(Trajectory::read(&p), &[&[f][..], parts].concat());
    };
    case(
        &format!(
            "{}\n{}\n",
            TRAJ_HEADER.replace("tracking_timestamp_us", "ts"),
            traj_row(1, 0.0)
        ),
        &["column tracking_timestamp_us"],
    );
    case(
        &format!(
            "{TRAJ_HEADER}\n{}\n",
            traj_row(1, 0.0).replace(",1,-1,", ",1.5,-1,")
        ),
        &["line 2", "column tracking_timestamp_us", "integer"],
    );
    case(
        &format!(
            "{TRAJ_HEADER}\n{}\n{}\n",
            traj_row(1, 0.0),
            traj_row(2, f64::NAN)
        ),
        &["line 3", "column tx_world_device", "finite"],
    );
    case(
        &format!("{TRAJ_HEADER}\n{}\n", &traj_row(1, 0.0)[..20]),
        &["line 2", "fields"],
    );
}

#[test]
fn trajectory_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
    let samples: Vec<Sample> = (0..5)
        .map(|i| Sample {
            graph_uid: "g".into(),
            tracking_timestamp_us: 1000 * i,
            utc_timestamp_ns: -1,
            t_world_device: [0.1 * i as f64, -0.3, 1.7],
            q_world_device: [q.i, q.j, q.k, q.w],
            linear_velocity_device: (i % 2 == 0).then_some([1.0, 2.0, 3.0]),
            angular_velocity_device: None,
            gravity_world: Some([0.0, 0.0, -9.81]),
            quality_score: Some(0.5),
        })
        .collect();
    let t = Trajectory::new(samples);
    let p = d.path().join("t.csv");
    t.write(&p).unwrap();
    let back = Trajectory::read(&p).unwrap();
    assert_eq!(back.len(), 5);
    for (a, b) in t.samples.iter().zip(&back.samples) {
        assert_eq!(a.t_world_device, b.t_world_device);
        assert_eq!(a.linear_velocity_device, b.linear_velocity_device);
        assert_eq!(a.angular_velocity_device, b.angular_velocity_device);
        for k in 0..4 {
            assert!((a.q_world_device[k] - b.q_world_device[k]).abs() < 1e-15);
        }
    }
}

// ------------------------------------------------------------------------------------------------
// timesync.csv and takes.json

#[test]
fn timesync_reads_nan_and_empty_and_maps_frames() {
    let d = tempfile::tempdir().unwrap();
    let text = ",cam01_pts,cam01_frame_number,cam01_global_time,aria01_214-1_capture_timestamp_ns,aria01_214-1_frame_number,aria01_1201-1_capture_timestamp_ns\n\
0,0,0,0.0,1000000000,0,\n\
1,1001,1,0.033,1033333333,1,NaN\n\
2,2002,2,0.066,,2,5\n\
3,3003,3,0.1,1100000000.0,3,6\n";
    let t = Timesync::read(write(d.path(), "timesync.csv", text)).unwrap();
    assert_eq!(t.rows(), 4);
    assert_eq!(t.aria_cameras(), vec!["aria01".to_string()]);
    assert_eq!(
        t.column("aria01_1201-1_capture_timestamp_ns").unwrap()[1],
        None
    );
    // Frame k -> row start + 1 + k.
    let ts = t.frame_timestamps_ns("aria01", 0, 4).unwrap();
    assert_eq!(ts, vec![Some(1033333333), None, Some(1100000000), None]);
    assert_err(
        t.frame_timestamps_ns("aria02", 0, 1),
        &[
            "timesync.csv",
            "column aria02_214-1_capture_timestamp_ns",
            "aria01",
        ],
    );
    // Frame k -> row -> timestamp -> nearest trajectory sample.
    let traj = Trajectory::new(
        (0..3)
            .map(|i| sample(1_000_000 + 50_000 * i, [i as f64, 0.0, 0.0]))
            .collect(),
    );
    let s0 = t.frame_sample(&traj, "aria01", 0, 0, 20_000_000).unwrap();
    assert_eq!(s0.unwrap().t_world_device[0], 1.0); // 1.0333 s -> sample at 1.05 s
    assert!(t
        .frame_sample(&traj, "aria01", 0, 1, 20_000_000)
        .unwrap()
        .is_none()); // empty cell
    let too_far = t.frame_sample(&traj, "aria01", 0, 0, 1_000).unwrap();
    assert!(too_far.is_none());
    let exact = t.frame_sample(&traj, "aria01", 0, 2, 0).unwrap().unwrap();
    assert_eq!(exact.t_world_device[0], 2.0);
    let p = d.path().join("t2.csv");
    t.write(&p).unwrap();
    assert_eq!(Timesync::read(&p).unwrap().columns, t.columns);
    let bad = write(d.path(), "bad.csv", "a,b\n1,x\n");
    assert_err(
        Timesync::read(bad),
        &["bad.csv", "line 2, column b", "number"],
    );
}

const TAKES: &str = r#"[
 {"take_uid": "uid-1", "take_name": "cmu_bike01_5", "root_dir": "takes/cmu_bike01_5", "duration_sec": 21.3,
  "best_exo": "cam04", "timesync_start_idx": 10, "timesync_end_idx": 20, "is_dropped": false, "unknown": {"x": [1]},
  "capture": {"capture_name": "cmu_bike01", "cameras": [
     {"cam_id": "cam01", "is_ego": false, "device_type": "hero10"},
     {"cam_id": "aria02", "is_ego": true, "device_type": "aria"},
     {"cam_id": "aria01", "is_ego": true, "device_type": "aria"}]},
  "frame_aligned_videos": {"aria01": {"rgb": {}}, "cam01": {"0": {}}, "collage": {}}},
 {"take_uid": "uid-2", "take_name": "minimal", "capture_name": "cap2"}
]"#;

#[test]
fn takes_json_fields_and_aria_resolution() {
    let d = tempfile::tempdir().unwrap();
    let p = write(d.path(), "takes.json", TAKES);
    let takes = read_takes(&p).unwrap();
    let t = find_take(&takes, "uid-1", "takes.json").unwrap();
    assert_eq!(t.take_name, "cmu_bike01_5");
    assert_eq!(t.capture_name.as_deref(), Some("cmu_bike01"));
    assert_eq!(t.frame_count(), Some(9));
    assert_eq!(t.timesync_row(0), Some(11));
    assert_eq!(t.best_exo.as_deref(), Some("cam04"));
    assert_eq!(t.frame_aligned_videos, vec!["aria01", "cam01", "collage"]);
    // Two ego Aria cameras: the one with frame-aligned videos wins.
    assert_eq!(t.aria_camera().as_deref(), Some("aria01"));
    let m = find_take(&takes, "minimal", "takes.json").unwrap();
    assert_eq!(m.root_dir, "takes/minimal");
    assert_eq!(m.capture_name.as_deref(), Some("cap2"));
    assert_eq!(m.frame_count(), None);
    assert_eq!(m.aria_camera(), None);
    assert_err(
        find_take(&takes, "nope", "takes.json"),
        &["takes.json", "nope"],
    );
    let p2 = d.path().join("takes2.json");
    write_takes(&p2, &takes).unwrap();
    assert_eq!(read_takes(&p2).unwrap(), takes);
}

#[test]
fn takes_json_malformed() {
    let d = tempfile::tempdir().unwrap();
    let case = |text: &str, parts: &[&str]| {
        let p = write(d.path(), "takes.json", text);
        assert_err(read_takes(&p), &[&["takes.json"][..], parts].concat());
    };
    case("", &["line 1", "valid JSON"]);
    case("{\"take_uid\": 1}", &["an array"]);
    case("[{\"take_name\": \"a\"}]", &["[0].take_uid", "missing"]);
    case(
        "[{\"take_name\": \"a\", \"take_uid\": \"u\", \"timesync_start_idx\": \"12\"}]",
        &["[0].timesync_start_idx", "integer"],
    );
    case(
        "[{\"take_name\": \"a\", \"take_uid\": \"u\", \"capture\": {\"cameras\": [{\"is_ego\": true}]}}]",
        &["[0].capture.cameras[0].cam_id"],
    );
    case(
        "[{\"take_name\": \"a\", \"take_uid\": \"u\"",
        &["valid JSON"],
    );
}

// ------------------------------------------------------------------------------------------------
// camera_pose JSON

const CAMERA_POSE: &str = r#"{
 "metadata": {"take_uid": "uid-1", "take_name": "cmu_bike01_5"},
 "aria01": {"camera_intrinsics": [[150, 0, 255.5], [0, 150, 255.5], [0, 0, 1]],
            "camera_extrinsics": {"3": [[1,0,0,0.1],[0,1,0,0.2],[0,0,1,0.3]], "10": [[0,-1,0,0],[1,0,0,0],[0,0,1,1]]}},
 "cam01": {"camera_intrinsics": [[1200, 0, 1920], [0, 1201, 1080], [0, 0, 1]],
           "camera_extrinsics": [[1,0,0,1],[0,1,0,2],[0,0,1,3]],
           "distortion_coeffs": [0.01, 0.02, 0.0, 0.0]},
 "cam02": {"camera_intrinsics": [[1200, 0, 1920], [0, 1201, 1080], [0, 0, 1]],
           "camera_extrinsics": [[1,0,0,1],[0,1,0,2],[0,0,1,3],[0,0,0,1]],
           "distortion_coeffs": [0.1, 0.01, 0.001, 0.002, 0.0003]}
}"#;

#[test]
fn camera_pose_static_per_frame_and_distortion() {
    let d = tempfile::tempdir().unwrap();
    let c = CameraPoses::read(write(d.path(), "camera_pose.json", CAMERA_POSE)).unwrap();
    assert_eq!(c.take_name.as_deref(), Some("cmu_bike01_5"));
    assert_eq!(c.aria_key(), Some("aria01"));
    let aria = &c.cameras["aria01"];
    assert_eq!(aria.distortion, None);
    assert_eq!(aria.k[(0, 2)], 255.5);
    let Extrinsics::PerFrame(m) = &aria.extrinsics else {
        panic!("aria extrinsics are per frame")
    };
    assert_eq!(m.keys().copied().collect::<Vec<_>>(), vec![3, 10]);
    assert_eq!(
        aria.extrinsics.at(3).unwrap().t,
        Vector3::new(0.1, 0.2, 0.3)
    );
    assert!(aria.extrinsics.at(4).is_none());
    let cam01 = &c.cameras["cam01"];
    assert_eq!(
        cam01.distortion,
        Some(Distortion::Fisheye([0.01, 0.02, 0.0, 0.0]))
    );
    assert_eq!(
        cam01.extrinsics.at(99).unwrap().t,
        Vector3::new(1.0, 2.0, 3.0)
    );
    assert!(matches!(
        c.cameras["cam02"].distortion,
        Some(Distortion::RadTan(_))
    ));
    let i = cam01.intrinsics(3840, 2160);
    assert_eq!((i.width, i.fy), (3840, 1201.0));
    // Round trip.
    let p = d.path().join("out.json");
    c.write(&p).unwrap();
    assert_eq!(CameraPoses::read(&p).unwrap(), c);
}

#[test]
fn camera_pose_malformed() {
    let d = tempfile::tempdir().unwrap();
    let case = |text: &str, parts: &[&str]| {
        let p = write(d.path(), "camera_pose.json", text);
        assert_err(
            CameraPoses::read(&p),
            &[&["camera_pose.json"][..], parts].concat(),
        );
    };
    let k = r#""camera_intrinsics": [[1200, 0, 1920], [0, 1201, 1080], [0, 0, 1]]"#;
    let e = r#""camera_extrinsics": [[1,0,0,1],[0,1,0,2],[0,0,1,3]]"#;
    case(
        &format!(r#"{{"cam01": {{{k}, {e}, "distortion_coeffs": [1, 2, 3]}}}}"#),
        &["cam01.distortion_coeffs", "found 3"],
    );
    case(
        &format!(r#"{{"cam01": {{{k}, "camera_extrinsics": [[1,0,0],[0,1,0],[0,0,1]]}}}}"#),
        &["cam01.camera_extrinsics[0]", "4 numbers"],
    );
    case(
        &format!(r#"{{"cam01": {{{k}, "camera_extrinsics": [[2,0,0,0],[0,1,0,0],[0,0,1,0]]}}}}"#),
        &["cam01.camera_extrinsics", "rotation"],
    );
    case(
        &format!(
            r#"{{"cam01": {{{k}, "camera_extrinsics": {{"x1": [[1,0,0,0],[0,1,0,0],[0,0,1,0]]}}}}}}"#
        ),
        &["cam01.camera_extrinsics.x1", "frame number"],
    );
    case(
        &format!(
            r#"{{"cam01": {{"camera_intrinsics": [[1200, 5, 1920], [0, 1201, 1080], [0, 0, 1]], {e}}}}}"#
        ),
        &["cam01.camera_intrinsics", "skew"],
    );
    case(
        &format!(
            r#"{{"cam01": {{"camera_intrinsics": [[NaN, 0, 1920], [0, 1201, 1080], [0, 0, 1]], {e}}}}}"#
        ),
        &["cam01.camera_intrinsics[0][0]", "finite"],
    );
    case(
        &format!(r#"{{"cam01": {{{k}}}}}"#),
        &["cam01.camera_extrinsics", "missing"],
    );
    case("[]", &["an object"]);
}

// ------------------------------------------------------------------------------------------------
// body / hand annotation JSON

const BODY: &str = r#"{
 "metadata": {"take_uid": "uid-1"},
 "12": [{"metadata": {"frame_number": 12},
         "annotation3D": {"nose": {"x": 1.0, "y": 2.0, "z": 3.0, "num_views_for_3d": 3},
                          "left-wrist": {"x": 0.5, "y": 0.6, "z": 0.7},
                          "tail": {"x": 0, "y": 0, "z": 0}},
         "annotation2D": {"cam01": {"nose": {"x": 100.5, "y": 200.25, "placement": "manual"},
                                    "Right-Ankle": {"x": -3, "y": 4}}}}],
 "40": [{"annotation3D": {"right_hip": {"x": 0.1, "y": 0.2, "z": 0.3, "num_views_for_3d": 2.0}}}],
 "41": []
}"#;

#[test]
fn ego_pose_body_and_hand() {
    let d = tempfile::tempdir().unwrap();
    let a = Annotation::read(write(d.path(), "body.json", BODY), Part::Body).unwrap();
    assert_eq!(a.frames.keys().copied().collect::<Vec<_>>(), vec![12, 40]);
    assert_eq!(a.unknown_joints, 1);
    let f = &a.frames[&12];
    assert_eq!(f.joints3d.len(), 17);
    assert_eq!(
        f.joints3d[0],
        Some(Joint3d {
            position: [1.0, 2.0, 3.0],
            num_views: Some(3)
        })
    );
    assert_eq!(f.joints3d[9].unwrap().num_views, None); // left-wrist
    assert!(f.joints3d[1].is_none());
    let c = &f.joints2d["cam01"];
    assert_eq!(c[0].as_ref().unwrap().placement.as_deref(), Some("manual"));
    assert_eq!(c[16].as_ref().unwrap().xy, [-3.0, 4.0]); // right-ankle, case-insensitive
    assert_eq!(a.frames[&40].joints3d[12].unwrap().num_views, Some(2)); // right_hip
                                                                        // Round trip.
    let p = d.path().join("b2.json");
    a.write(&p).unwrap();
    let back = Annotation::read(&p, Part::Body).unwrap();
    assert_eq!(back.frames, a.frames);

    let hand = r#"{"0": [{"annotation3D": {"right_wrist": {"x": 1, "y": 2, "z": 3, "num_views_for_3d": 4},
                          "left_pinky_4": {"x": 4, "y": 5, "z": 6}}, "annotation2D": {"aria01": {}}}]}"#;
    let h = Annotation::read(write(d.path(), "hand.json", hand), Part::Hand).unwrap();
    let j = &h.frames[&0].joints3d;
    assert_eq!(j.len(), 42);
    assert_eq!(j[0].unwrap().position, [1.0, 2.0, 3.0]);
    assert_eq!(j[41].unwrap().position, [4.0, 5.0, 6.0]);
    assert_eq!(Part::Hand.keypoint_indices()[0], 46);
}

#[test]
fn ego_pose_malformed() {
    let d = tempfile::tempdir().unwrap();
    let case = |text: &str, parts: &[&str]| {
        let p = write(d.path(), "body.json", text);
        assert_err(
            Annotation::read(&p, Part::Body),
            &[&["body.json"][..], parts].concat(),
        );
    };
    case(
        r#"{"12": [{"annotation3D": {"nose": {"x": "1", "y": 2, "z": 3}}}]}"#,
        &["12[0].annotation3D.nose.x", "number"],
    );
    case(
        r#"{"12": [{"annotation3D": {"nose": {"x": NaN, "y": 2, "z": 3}}}]}"#,
        &["12[0].annotation3D.nose.x", "finite"],
    );
    case(
        r#"{"12": [{"annotation3D": {"nose": {"x": 1, "y": 2}}}]}"#,
        &["12[0].annotation3D.nose.z", "missing"],
    );
    case(r#"{"frame12": []}"#, &["frame12", "frame number"]);
    case(r#"{"12": {"annotation3D": {}}}"#, &["12", "an array"]);
    case(
        r#"{"12": [{"annotation2D": {"cam01": {"nose": {"x": 1, "y": -1.5, "placement": 3}}}}]}"#,
        &["12[0].annotation2D.cam01.nose.placement", "string"],
    );
}

// ------------------------------------------------------------------------------------------------
// OpenPose JSON

fn person(seed: f64, conf: f64) -> Keypoints67 {
    let mut k = EMPTY;
    for (j, p) in k.iter_mut().enumerate() {
        if j == 1 || j == 8 {
            continue; // neck, mid-hip: missing
        }
        *p = [seed + j as f64 * 10.25, -(seed + j as f64), conf];
    }
    k
}

#[test]
fn openpose_layouts_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let k = person(5.0, 0.75);
    for layout in [Layout::Standard, Layout::Hm67] {
        let p = d.path().join("f.json");
        openpose::write_frame(&p, &[k], layout).unwrap();
        let (people, sanitized) = openpose::read_people(&p).unwrap();
        assert_eq!(people, vec![k]);
        assert_eq!(sanitized, 0);
    }
    // Standard layout, hands absent, face and version ignored.
    let text = format!(
        r#"{{"version": 1.3, "people": [{{"person_id": [-1], "pose_keypoints_2d": {:?}, "face_keypoints_2d": [1, 2, 3]}}]}}"#,
        (0..75).map(|i| i as f64).collect::<Vec<_>>()
    );
    let f = openpose::parse_people(&text, "x.json").unwrap().0;
    assert_eq!(f[0][24], [72.0, 73.0, 1.0]); // confidence 74 clamped to 1
    assert_eq!(f[0][30], [0.0; 3]);
    // OpenPose's 18-point COCO model: mapped into BODY_25 (no MidHip, no feet), hands kept.
    let text = format!(
        r#"{{"people": [{{"pose_keypoints_2d": {:?}, "hand_right_keypoints_2d": {:?}}}]}}"#,
        (0..18)
            .flat_map(|i| [i as f64 * 10.0, 5.0, 0.5])
            .collect::<Vec<_>>(),
        (0..21)
            .flat_map(|i| [i as f64, 1.0, 0.8])
            .collect::<Vec<_>>()
    );
    let f = openpose::parse_people(&text, "coco.json").unwrap().0;
    assert_eq!(f[0][7], [70.0, 5.0, 0.5]); // LWrist
    assert_eq!(f[0][8], [0.0; 3]); // no MidHip
    assert_eq!(f[0][9], [80.0, 5.0, 0.5]); // RHip
    assert_eq!(f[0][18], [170.0, 5.0, 0.5]); // LEar
    assert!(f[0][19..25].iter().all(|p| *p == [0.0; 3])); // no feet
    assert_eq!(f[0][46 + 20], [20.0, 1.0, 0.8]);
    let (p, _) = openpose::parse_people(r#"{"people": []}"#, "e.json").unwrap();
    assert!(p.is_empty());
    let (e, _) = openpose::read_people(write(d.path(), "e.json", r#"{"people": []}"#)).unwrap();
    assert!(e.is_empty());
    assert_eq!(ehm_gpu::select::pick(&e, PersonSelect::default()), None);
}

#[test]
fn openpose_person_selection() {
    let a = person(0.0, 0.3);
    let b = person(1000.0, 0.9);
    let people = [a, b];
    assert_eq!(
        ehm_gpu::select::pick(&people, PersonSelect::HighestConfidence),
        Some(&b)
    );
    assert_eq!(
        ehm_gpu::select::pick(&people, PersonSelect::Index(0)),
        Some(&a)
    );
    assert_eq!(ehm_gpu::select::pick(&people, PersonSelect::Index(2)), None);
    assert_eq!(
        ehm_gpu::select::pick(&people, PersonSelect::Nearest([10.0, -10.0])),
        Some(&a)
    );
    assert_eq!(
        ehm_gpu::select::pick(&people, PersonSelect::Nearest([1100.0, -1000.0])),
        Some(&b)
    );
    assert_eq!(ehm_gpu::select::pick(&[], PersonSelect::default()), None);
}

#[test]
fn openpose_confidences_are_sanitized() {
    let mut v: Vec<String> = (0..75)
        .map(|i| format!("{}", i as f64 * 0.5 - 3.0))
        .collect();
    for c in 0..25 {
        v[3 * c + 2] = "0.5".into();
    }
    v[2] = "NaN".into(); // -> 0, point zeroed
    v[5] = "1.5".into(); // -> 1
    v[8] = "-0.2".into(); // -> 0
    v[9] = "NaN".into(); // x NaN, but conf...
    v[11] = "0".into(); // ... is 0: fine
    let text = format!(
        r#"{{"people": [{{"pose_keypoints_2d": [{}]}}]}}"#,
        v.join(",")
    );
    let (p, s) = openpose::parse_people(&text, "f.json").unwrap();
    assert_eq!(s, 3);
    assert_eq!(p[0][0], [0.0; 3]);
    assert_eq!(p[0][1], [-1.5, -1.0, 1.0]);
    assert_eq!(p[0][2], [0.0; 3]);
    assert_eq!(p[0][3], [0.0; 3]);
    assert_eq!(p[0][4], [3.0, 3.5, 0.5]); // negative coordinates stay legal elsewhere
    assert!(p.iter().flatten().flatten().all(|x| x.is_finite()));
}

#[test]
fn openpose_malformed() {
    let case = |text: &str, parts: &[&str]| {
        assert_err(
            openpose::parse_people(text, "000003_keypoints.json"),
            &[&["000003_keypoints.json"][..], parts].concat(),
        );
    };
    let n = |k: usize| (0..k).map(|_| "0.5").collect::<Vec<_>>().join(",");
    case(
        &format!(r#"{{"people": [{{"pose_keypoints_2d": [{}]}}]}}"#, n(57)),
        &["people[0].pose_keypoints_2d", "75 or 54 or 201", "found 57"],
    );
    case(
        &format!(
            r#"{{"people": [{{"pose_keypoints_2d": [{}], "hand_left_keypoints_2d": [{}]}}]}}"#,
            n(75),
            n(60)
        ),
        &["people[0].hand_left_keypoints_2d", "63"],
    );
    case(
        &format!(
            r#"{{"people": [{{}}, {{"pose_keypoints_2d": [NaN, 1, 0.9, {}]}}]}}"#,
            n(72)
        ),
        &["people[1].pose_keypoints_2d", "finite x and y"],
    );
    case(
        &format!(
            r#"{{"people": [{{"pose_keypoints_2d": ["a", {}]}}]}}"#,
            n(74)
        ),
        &["people[0].pose_keypoints_2d[0]", "number"],
    );
    case(r#"{"version": 1.3}"#, &["people", "missing"]);
    case(
        r#"{"people": [{"pose_keypoints_2d": [1, 2"#,
        &["valid JSON"],
    );
    case("", &["valid JSON"]);
}

#[test]
fn openpose_folder_with_gaps() {
    let d = tempfile::tempdir().unwrap();
    let frames = vec![person(1.0, 0.5), EMPTY, person(3.0, 0.25)];
    openpose::write_dir(d.path(), &frames, Layout::Standard).unwrap();
    std::fs::remove_file(d.path().join("000001_keypoints.json")).unwrap();
    write(d.path(), "000005_keypoints.json", r#"{"people": []}"#);
    write(d.path(), "notes.txt", "ignored");
    let s = openpose::read_dir(d.path(), None, Default::default()).unwrap();
    assert_eq!(s.people.len(), 6);
    assert_eq!(s.missing, 3);
    assert_eq!(s.people[0], vec![frames[0]]);
    assert_eq!(s.people[2], vec![frames[2]]);
    assert!(s.people[5].is_empty());
    let s = openpose::read_dir(d.path(), Some(2), Default::default()).unwrap();
    assert_eq!((s.people.len(), s.beyond), (2, 2));
    write(d.path(), "000004_keypoints.json", "{");
    assert_err(
        openpose::read_dir(d.path(), None, Default::default()),
        &["000004_keypoints.json", "valid JSON"],
    );
}

// ------------------------------------------------------------------------------------------------
// cameras.npz and the released result npz

fn rig() -> Vec<Camera> {
    let base = Intrinsics {
        width: 3840,
        height: 2160,
        fx: 1800.0,
        fy: 1797.0,
        cx: 1921.3,
        cy: 1079.2,
        distortion: Distortion::Fisheye([0.03, -0.01, 0.002, -0.0005]),
    };
    let target = Vector3::new(0.0, 0.0, 1.0);
    (0..3)
        .map(|i| {
            let a = i as f64 * 2.1;
            let eye = Vector3::new(3.0 * a.cos(), 3.0 * a.sin(), 1.4 + 0.1 * i as f64);
            Camera {
                intrinsics: Intrinsics {
                    cx: base.cx + i as f64,
                    ..base
                },
                pose: Pose::look_at(&eye, &target, &Vector3::z()),
            }
        })
        .collect()
}

fn pinhole_rig() -> Vec<Camera> {
    rig()
        .into_iter()
        .enumerate()
        .map(|(i, c)| Camera {
            intrinsics: Intrinsics {
                width: 1920,
                height: 1080,
                fx: 900.0,
                fy: 901.0,
                cx: 960.0,
                cy: 540.0,
                distortion: if i == 0 {
                    Distortion::None
                } else {
                    Distortion::RadTan([-0.1, 0.01, 0.001, -0.001, 0.0])
                },
            },
            ..c
        })
        .collect()
}

#[test]
fn cameras_npz_round_trip_and_defaults() {
    let d = tempfile::tempdir().unwrap();
    let cams: Vec<Vec<Camera>> = pinhole_rig().into_iter().map(|c| vec![c, c]).collect();
    let c = CamerasNpz {
        names: Some(vec!["cam01".into(), "cam02".into(), "cam03".into()]),
        cameras: cams.clone(),
        sizes_from_file: true,
    };
    let p = d.path().join("cameras.npz");
    c.write(&p).unwrap();
    let back = CamerasNpz::read(&p, None).unwrap();
    assert_eq!(back.names, c.names);
    assert_eq!((back.views(), back.frames()), (3, 2));
    for (a, b) in cams.iter().flatten().zip(back.cameras.iter().flatten()) {
        assert_eq!(a.intrinsics, b.intrinsics);
        assert!((a.pose.r - b.pose.r).norm() < 1e-15 && (a.pose.t - b.pose.t).norm() < 1e-15);
    }
    // The Ego-Exo4D-HM file: float32, no names, no sizes.
    let (v, t) = (2, 3);
    let mut k = Array4::<f32>::zeros((v, t, 3, 3));
    let mut w2c = Array4::<f32>::zeros((v, t, 4, 4));
    for a in 0..v {
        for f in 0..t {
            k[[a, f, 0, 0]] = 960.0;
            k[[a, f, 1, 1]] = 960.0;
            k[[a, f, 0, 2]] = 960.0;
            k[[a, f, 1, 2]] = 540.0;
            k[[a, f, 2, 2]] = 1.0;
            for i in 0..4 {
                w2c[[a, f, i, i]] = 1.0;
            }
            w2c[[a, f, 2, 3]] = 3.0;
        }
    }
    let hm = |w2c: &Array4<f32>, dist: Option<Array3<f32>>| {
        let mut o = NpzOut::create(&p).unwrap();
        o.add("intrins", &k).unwrap();
        o.add("w2c", w2c).unwrap();
        if let Some(dd) = dist {
            o.add("dist", &dd).unwrap();
        }
        o.finish().unwrap();
    };
    hm(&w2c, Some(Array3::zeros((v, t, 5))));
    let c = CamerasNpz::read(&p, None).unwrap();
    assert_eq!(c.names, None);
    let i = c.cameras[1][2].intrinsics;
    assert_eq!(
        (i.width, i.height, i.distortion),
        (1920, 1080, Distortion::None)
    );
    assert_eq!(
        CamerasNpz::read(&p, Some((100, 50))).unwrap().cameras[0][0]
            .intrinsics
            .width,
        100
    );
    // Malformed.
    hm(&w2c, Some(Array3::zeros((v, t, 4))));
    assert_err(
        CamerasNpz::read(&p, None),
        &["cameras.npz", "dist", "shape (2, 3, 5)"],
    );
    let mut bad = w2c.clone();
    bad[[1, 2, 0, 0]] = 2.0;
    hm(&bad, None);
    assert_err(
        CamerasNpz::read(&p, None),
        &["cameras.npz", "w2c[1, 2]", "rotation"],
    );
    let mut bad = w2c.clone();
    bad[[0, 1, 3, 0]] = 1.0;
    hm(&bad, None);
    assert_err(CamerasNpz::read(&p, None), &["w2c[0, 1]", "last row"]);
    let mut bad = w2c.clone();
    bad[[0, 0, 0, 3]] = f32::NAN;
    hm(&bad, None);
    assert_err(
        CamerasNpz::read(&p, None),
        &["cameras.npz", "w2c", "finite"],
    );
    let mut o = NpzOut::create(&p).unwrap();
    o.add("intrins", &k).unwrap();
    o.finish().unwrap();
    assert_err(
        CamerasNpz::read(&p, None),
        &["cameras.npz", "w2c", "required array"],
    );
    std::fs::write(&p, b"PK\x03\x04 truncated").unwrap();
    assert_err(CamerasNpz::read(&p, None), &["cameras.npz"]);
}

#[test]
fn released_npz_round_trip_and_released_layout() {
    let d = tempfile::tempdir().unwrap();
    let t = 4;
    let mut m = Motion::zeros(t);
    m.trans[[1, 0]] = 0.5;
    m.pose_body[[2, 5]] = 0.25;
    m.pose_hand[[3, 7]] = -0.5;
    m.betas[[0, 3]] = 1.5;
    let cams: Vec<Vec<Camera>> = pinhole_rig().into_iter().map(|c| vec![c; t]).collect();
    let r = Released {
        motion: m.clone(),
        hand_pca: Some(Array2::from_elem((t, 90), 0.125)),
        cameras: Some(cams.clone()),
        joints3d: Some(Array3::from_elem((t, 67, 3), 0.5)),
        joints2d: Some(Array4::from_elem((3, t, 67, 2), 100.5)),
        valid: Some(vec![true, false, true, true]),
    };
    let p = d.path().join("result.npz");
    write_released(&p, &r).unwrap();
    let back = read_released(&p).unwrap();
    assert_eq!(back.motion, m);
    assert_eq!(back.hand_pca, r.hand_pca);
    assert_eq!(back.joints3d, r.joints3d);
    assert_eq!(back.joints2d, r.joints2d);
    assert_eq!(back.valid, r.valid);
    let bc = back.cameras.unwrap();
    assert_eq!(bc.len(), 3);
    assert_eq!(bc[1][2].intrinsics.width, 1920);
    assert!((bc[1][2].pose.t - cams[1][2].pose.t).norm() < 1e-5);
    assert!(matches!(
        bc[1][2].intrinsics.distortion,
        Distortion::RadTan(_)
    ));

    // As released: hand_pose only (flat hands), float32, pose_body with a wrong width -> error.
    let write_hm = |body: usize| {
        let mut o = NpzOut::create(&p).unwrap();
        o.add("trans", &Array3::<f32>::zeros((1, t, 3))).unwrap();
        o.add("root_orient", &Array3::<f32>::zeros((1, t, 3)))
            .unwrap();
        o.add("pose_body", &Array3::<f32>::zeros((1, t, body)))
            .unwrap();
        o.add("hand_pose", &Array3::<f32>::ones((1, t, 90)))
            .unwrap();
        o.add("betas_per_frame", &Array3::<f32>::ones((1, t, 16)))
            .unwrap();
        o.add("cam_R", &Array4::<f32>::zeros((2, t, 3, 3))).unwrap();
        o.finish().unwrap();
    };
    write_hm(63);
    assert_err(
        read_released(&p),
        &["result.npz", "cam_t", "required array"],
    );
    write_hm(60);
    assert_err(read_released(&p), &["result.npz", "pose_body", "shape"]);
}

// ------------------------------------------------------------------------------------------------
// misc writer round trips

#[test]
fn annotation_writer_round_trip_with_2d() {
    let d = tempfile::tempdir().unwrap();
    let mut a = Annotation::new(Part::Hand);
    let mut joints3d = vec![None; 42];
    joints3d[5] = Some(Joint3d {
        position: [0.1, 0.2, 0.3],
        num_views: Some(5),
    });
    let mut j2 = vec![None; 42];
    j2[5] = Some(Joint2d {
        xy: [10.0, 20.0],
        placement: Some("auto".into()),
    });
    let mut joints2d = BTreeMap::new();
    joints2d.insert("aria01".to_string(), j2);
    a.frames.insert(7, FrameAnnotation { joints3d, joints2d });
    let p = d.path().join("hand.json");
    a.write(&p).unwrap();
    assert_eq!(Annotation::read(&p, Part::Hand).unwrap(), a);
    let cp = CameraPoses {
        take_uid: None,
        take_name: None,
        cameras: [(
            "aria01".to_string(),
            CameraPoseEntry {
                k: Matrix3::new(150.0, 0.0, 255.5, 0.0, 150.0, 255.5, 0.0, 0.0, 1.0),
                extrinsics: Extrinsics::PerFrame(
                    [(0, Pose::identity()), (12, Pose::identity())].into(),
                ),
                distortion: None,
            },
        )]
        .into(),
    };
    let p = d.path().join("cp.json");
    cp.write(&p).unwrap();
    assert_eq!(CameraPoses::read(&p).unwrap(), cp);
    assert!(!std::fs::read_to_string(&p).unwrap().contains("metadata"));
    // No temporary files are left behind.
    let names: Vec<String> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    let _ = aria_rgb_column("aria01");
}
