//! A real capture in Caliscope's formats: its test session `4_cam_recording` (four 1280 x 720
//! webcams around a person at a desk, Caliscope's ChArUco calibration `camera_array.toml`,
//! MediaPipe Holistic points per frame `xy_HOLISTIC.csv`, 268 frames at 30 fps), opened as a take
//! folder with only a take.json added, checked against Caliscope's own triangulation, and measured
//! by leaving one camera out. `EHM_CALISCOPE_SESSION` names the session folder (.ci/run unpacks it
//! from the caliscope 0.7.5 source archive on PyPI).

mod common;

use common::Need;
use ehm_gpu::io::table::CsvIn;
use nalgebra::{Vector2, Vector3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The session's folder.
fn session() -> PathBuf {
    PathBuf::from(std::env::var_os("EHM_CALISCOPE_SESSION").unwrap())
}

/// The session as a take folder: its calibration and points where Caliscope writes them, plus
/// take.json naming the points and their layout.
fn take_dir() -> (tempfile::TempDir, PathBuf) {
    let src = session();
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("4_cam_recording");
    let holistic = "recordings/recording_1/HOLISTIC";
    std::fs::create_dir_all(take.join(holistic)).unwrap();
    std::fs::copy(
        src.join("camera_array.toml"),
        take.join("camera_array.toml"),
    )
    .unwrap();
    let xy = format!("{holistic}/xy_HOLISTIC.csv");
    std::fs::copy(src.join(&xy), take.join(&xy)).unwrap();
    std::fs::write(
        take.join("take.json"),
        format!(r#"{{"keypoints": "{xy}", "keypoint_layout": "blazepose33"}}"#),
    )
    .unwrap();
    (dir, take)
}

/// Rows of a Caliscope CSV: `key` columns as integers, `vals` as numbers.
fn rows<const K: usize, const V: usize>(
    path: &Path,
    key: [&str; K],
    vals: [&str; V],
) -> Vec<([i64; K], [f64; V])> {
    let mut csv = CsvIn::open(path).unwrap();
    let k = csv.cols(key).unwrap();
    let v = csv.cols(vals).unwrap();
    let mut out = vec![];
    csv.for_each_row(|r| {
        let mut a = [0; K];
        for (x, c) in a.iter_mut().zip(&k) {
            *x = r.i64(c)?;
        }
        let mut b = [0.0; V];
        for (x, c) in b.iter_mut().zip(&v) {
            *x = r.f64(c)?;
        }
        out.push((a, b));
        Ok(())
    })
    .unwrap();
    out
}

/// The take opens with Caliscope's four cameras (`cam_0` .. `cam_3`), the frame rate its clocks
/// show and MediaPipe's points in the 67 layout; Caliscope's own triangulation of the face mesh
/// (468 points a frame, which ehm-gpu does not fit) projects through the cameras read onto the
/// face points each view tracked within 2 px (median), so the calibration is read as Caliscope
/// uses it (world to camera, radial-tangential k1 k2 p1 p2 k3; README: 1.5-1.6 px).
fn opens_with_caliscopes_cameras() {
    let (_d, dir) = take_dir();
    let take = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
    let names: Vec<&str> = take.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["cam_0", "cam_1", "cam_2", "cam_3"]);
    assert_eq!(take.frames, 268);
    assert!((take.fps - 30.0).abs() < 0.5, "{}", take.fps);
    assert_eq!(
        take.body_layout,
        ehm_gpu::io::keypoint_layout::BodyLayout::Blazepose33
    );
    // cam_1 is Caliscope's origin: its rotation the identity to 1e-2.
    assert!(
        (take.views[1].calib.pose.r - nalgebra::Matrix3::identity())
            .abs()
            .max()
            < 1e-2
    );
    let h = session().join("recordings/recording_1/HOLISTIC");
    let xyz: HashMap<(i64, i64), Vector3<f64>> = rows(
        &h.join("xyz_HOLISTIC.csv"),
        ["sync_index", "point_id"],
        ["x_coord", "y_coord", "z_coord"],
    )
    .into_iter()
    .map(|(k, v)| ((k[0], k[1]), Vector3::from(v)))
    .collect();
    let mut err: Vec<Vec<f64>> = vec![vec![]; 4];
    for (k, uv) in rows(
        &h.join("xy_HOLISTIC.csv"),
        ["sync_index", "cam_id", "point_id"],
        ["img_loc_x", "img_loc_y"],
    ) {
        let [s, c, p] = k;
        if p < 500 {
            continue; // the face mesh only: Caliscope's body and hands carry the detector's errors
        }
        if let Some(x) = xyz.get(&(s, p)) {
            let cam = &take.views[c as usize].calib;
            let q = cam.project(x).expect("in front of the camera");
            err[c as usize].push((q - Vector2::from(uv)).norm());
        }
    }
    for (c, e) in err.iter_mut().enumerate() {
        if c == 1 {
            // The far camera tracks no face.
            assert!(e.is_empty());
            continue;
        }
        e.sort_by(f64::total_cmp);
        assert!(e.len() > 100_000, "cam_{c}: {}", e.len());
        let median = e[e.len() / 2];
        eprintln!(
            "cam_{c}: Caliscope's face triangulation reprojects at {median:.2} px (median of {})",
            e.len()
        );
        assert!(median < 2.0, "cam_{c}: {median} px");
    }
    // MediaPipe's points: the body in every view, the hands from the Holistic hand models.
    let seen = |v: usize, k: usize| {
        (0..take.frames)
            .filter(|&t| take.keypoints[[v, t, k, 2]] > 0.0)
            .count()
    };
    use ehm_gpu::model::skeleton::kp;
    for v in 0..4 {
        assert!(
            seen(v, kp::NOSE) > 250 && seen(v, kp::R_SHOULDER) > 250,
            "view {v}"
        );
        assert!(
            seen(v, kp::RIGHT_HAND) > 100 && seen(v, kp::LEFT_HAND + 8) > 100,
            "view {v}"
        );
        assert_eq!(
            seen(v, kp::NECK) + seen(v, kp::MID_HIP),
            0,
            "BlazePose has neither"
        );
    }
}

/// Leave one camera out on a capture calibrated to 1.5 px, where the views' disagreement is the
/// detector's: the fit covers the held-out detections (all but a few feet), including the hips and legs
/// that only one other view sees (the initialisation then starts from the shoulders and the head), and its
/// pooled median is at least 10% below the plain weighted DLT's at the DLT's lower coverage, and
/// so is its median like for like (README: 28.2 against 35.6 px, 24.3 against 34.6, with
/// MediaPipe's defaults, which its BlazePose-33 points select).
fn leave_one_out_beats_the_dlt() {
    let (_d, dir) = take_dir();
    let take = ehm_gpu::pipeline::open_take_inputs(&dir).unwrap();
    let r = common::hold_out(&take);
    assert_eq!(r.views.len(), 4);
    let o = &r.overall;
    // All but the few feet the fit may put behind a held-out camera (10 of 46,252 with the
    // paper's smoothing, none with MediaPipe's).
    assert!(o.fit_coverage > 0.999, "{o:?}");
    assert!(o.dlt_coverage < 0.95, "{o:?}");
    let (fit, dlt) = (o.fit_px.unwrap(), o.dlt_px.unwrap());
    assert!(fit < 0.9 * dlt, "fit {fit} px, DLT {dlt} px");
    let (fit_c, dlt_c) = (o.fit_px_common.unwrap(), o.dlt_px_common.unwrap());
    assert!(
        fit_c < 0.9 * dlt_c,
        "like for like: fit {fit_c} px, DLT {dlt_c} px"
    );
    for v in &r.views {
        assert!(
            v.stats.samples > 5000 && v.stats.fit_coverage > 0.99,
            "{v:?}"
        );
    }
}

fn main() {
    let needs = [Need::Caliscope];
    common::run(vec![
        common::trial(
            "caliscope_opens_with_caliscopes_cameras",
            &needs,
            opens_with_caliscopes_cameras,
        ),
        common::trial(
            "caliscope_leave_one_out_beats_the_dlt",
            &needs,
            leave_one_out_beats_the_dlt,
        ),
    ])
}
