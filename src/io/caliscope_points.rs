//! Caliscope's tracked 2D points (`recordings/<recording>/<TRACKER>/xy_<TRACKER>.csv`): one row
//! per point a tracker found in a frame of a camera,
//!
//! ```text
//! sync_index,cam_id,frame_index,frame_time,point_id,img_loc_x,img_loc_y,obj_loc_x,obj_loc_y
//! 0,0,0,47389.90246235,0,520,193,,
//! ```
//!
//! `sync_index` the synchronised frame (the take's frame), `cam_id` the camera (the view
//! `cam_<id>`, as Caliscope's `camera_array.toml` names it), `point_id` (later releases:
//! `keypoint_id`, with an `object_id` per person) the tracker's point, `img_loc_x`/`img_loc_y` its
//! pixel in the sensor's orientation; other columns are ignored. Point ids: below 100 the body
//! point of the take's declared `keypoint_layout` (`blazepose33` for the MediaPipe `POSE`,
//! `HOLISTIC` and `SIMPLE_HOLISTIC` trackers, `halpe26` for its RTMPose trackers); 100-120 the
//! right and 200-220 the left hand in MediaPipe's (OpenPose's) hand-21 order (`HOLISTIC`); 500
//! and above the face mesh, not fitted. The file has no scores: a point present has confidence 1
//! (Caliscope keeps every landmark inside the image, MediaPipe's guesses at occluded ones
//! included; the fit's robust terms and the triangulation's RANSAC handle those).

use super::keypoint_layout::BodyLayout;
use super::openpose::{Keypoints67, EMPTY};
use super::table::CsvIn;
use crate::error::{Error, Result};
use crate::model::skeleton::kp;
use std::collections::BTreeMap;
use std::path::Path;

/// Point ids of the right hand's 21 points (then the left's at [`LEFT_HAND_ID`]).
const RIGHT_HAND_ID: i64 = 100;
/// Point ids of the left hand's 21 points.
const LEFT_HAND_ID: i64 = 200;
/// Point ids from here on are the face mesh's.
const FACE_ID: i64 = 500;
/// The largest camera id and person (`object_id`) accepted.
const MAX_ID: i64 = 9999;

/// The points of a Caliscope take, per view and frame, and the frame rate its clocks show.
pub struct CaliscopePoints {
    /// Per view (`cam_<id>`) and frame, the people (by `object_id`; one without the column).
    pub views: BTreeMap<String, Vec<Vec<Keypoints67>>>,
    /// Frames per second from `frame_time` (the median over cameras of frames over seconds from
    /// their first to their last frame), where the file has it and it is sensible.
    pub fps: Option<f64>,
}

/// Reads `path` with body points in `layout` (declared; BODY_25 is refused, Caliscope has no
/// BODY_25 tracker).
pub fn read_caliscope_points(
    path: impl AsRef<Path>,
    layout: BodyLayout,
) -> Result<CaliscopePoints> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let Some(map) = layout.to_67() else {
        return Err(Error::invalid(
            &file,
            "take.json keypoint_layout",
            "a declared layout for Caliscope's points: \"blazepose33\" (its POSE, HOLISTIC and SIMPLE_HOLISTIC trackers) or \"halpe26\" (its RTMPose trackers)",
        ));
    };
    let mut csv = CsvIn::open(path)?;
    let [sync, cam, x, y] = csv.cols(["sync_index", "cam_id", "img_loc_x", "img_loc_y"])?;
    let point = csv.col(&["point_id", "keypoint_id"])?;
    let object = csv.opt_col(&["object_id"])?;
    let time = csv.opt_col(&["frame_time"])?;
    // (camera, person, frame) -> points, then the frames' times per camera.
    let mut found: BTreeMap<(i64, i64, usize), Keypoints67> = BTreeMap::new();
    let mut times: BTreeMap<i64, BTreeMap<usize, f64>> = BTreeMap::new();
    csv.for_each_row(|row| {
        let s = row.i64(&sync)?;
        if !(0..crate::take::MAX_FRAMES as i64).contains(&s) {
            return Err(row.err(&sync, format!("a frame 0..{}", crate::take::MAX_FRAMES)));
        }
        let c = row.i64(&cam)?;
        if !(0..=MAX_ID).contains(&c) {
            return Err(row.err(&cam, format!("a camera id 0..={MAX_ID}")));
        }
        let o = match &object {
            Some(col) => {
                let o = row.opt_i64(col)?.unwrap_or(0);
                if !(0..=MAX_ID).contains(&o) {
                    return Err(row.err(col, format!("a person id 0..={MAX_ID}")));
                }
                o
            }
            None => 0,
        };
        let id = row.i64(&point)?;
        let slot = match id {
            i if i >= FACE_ID => return Ok(()),
            i if (0..map.len() as i64).contains(&i) => map[i as usize],
            i if (RIGHT_HAND_ID..RIGHT_HAND_ID + 21).contains(&i) => {
                Some(kp::RIGHT_HAND + (i - RIGHT_HAND_ID) as usize)
            }
            i if (LEFT_HAND_ID..LEFT_HAND_ID + 21).contains(&i) => {
                Some(kp::LEFT_HAND + (i - LEFT_HAND_ID) as usize)
            }
            _ => {
                return Err(row.err(
                    &point,
                    format!(
                        "a point of {} (0..{}), a hand's (100..=120, 200..=220) or the face's (500 and above)",
                        layout.name(),
                        map.len()
                    ),
                ))
            }
        };
        let xy = [row.f64(&x)?, row.f64(&y)?];
        if let Some((bad, v)) = [(&x, xy[0]), (&y, xy[1])].into_iter().find(|(_, v)| !v.is_finite()) {
            return Err(row.err(bad, format!("a finite pixel, found {v}")));
        }
        if let Some(tc) = &time {
            if let Some(t) = row.opt_f64(tc)? {
                times.entry(c).or_default().insert(s as usize, t);
            }
        }
        let Some(slot) = slot else { return Ok(()) };
        let k = found.entry((c, o, s as usize)).or_insert(EMPTY);
        if k[slot][2] > 0.0 {
            return Err(row.err(
                &point,
                format!("one row per camera, frame and point; point {id} of camera {c} in frame {s} twice"),
            ));
        }
        k[slot] = [xy[0], xy[1], 1.0];
        Ok(())
    })?;
    if found.is_empty() {
        return Err(Error::invalid(
            &file,
            "rows",
            "at least one body or hand point",
        ));
    }
    // The frame count (1 + the last frame) is bounded by the frames present, as for keypoint
    // folders, before anything is allocated for it.
    let frames: std::collections::BTreeSet<usize> = found.keys().map(|k| k.2).collect();
    let last = *frames.last().expect("a point was found");
    crate::take::check_frame_count(last + 1, Some(frames.len()), &file, "sync_index")?;
    let mut views: BTreeMap<String, Vec<Vec<Keypoints67>>> = BTreeMap::new();
    for ((c, _, s), k) in found {
        let seq = views.entry(format!("cam_{c}")).or_default();
        if seq.len() <= s {
            seq.resize(s + 1, Vec::new());
        }
        seq[s].push(k);
    }
    Ok(CaliscopePoints {
        views,
        fps: fps_of(&times),
    })
}

/// The frame rate the cameras' clocks show: per camera (at least 10 frames), frames over seconds
/// from its first to its last timed frame; the median, if within 1..=1000 fps.
fn fps_of(times: &BTreeMap<i64, BTreeMap<usize, f64>>) -> Option<f64> {
    let mut rates: Vec<f64> = times
        .values()
        .filter(|t| t.len() >= 10)
        .filter_map(|t| {
            let (f0, t0) = t.first_key_value()?;
            let (f1, t1) = t.last_key_value()?;
            let rate = (f1 - f0) as f64 / (t1 - t0);
            rate.is_finite().then_some(rate)
        })
        .collect();
    if rates.is_empty() {
        return None;
    }
    rates.sort_by(f64::total_cmp);
    let m = rates[rates.len() / 2];
    (1.0..=1000.0).contains(&m).then_some(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let dir = tempfile::tempdir().unwrap().keep();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const HEADER: &str =
        "sync_index,cam_id,frame_index,frame_time,point_id,img_loc_x,img_loc_y,obj_loc_x,obj_loc_y\n";

    /// Body points by the declared layout, hands by their offsets, the face dropped; views
    /// `cam_<id>`; missing frames empty; the frame rate from the clocks.
    #[test]
    fn reads_holistic_points() {
        let mut text = HEADER.to_string();
        for s in 0..12 {
            let t = 100.0 + s as f64 / 30.0;
            text += &format!("{s},0,{s},{t},0,520,193,,\n"); // nose
            text += &format!("{s},0,{s},{t},23,500,400,,\n"); // left hip
            text += &format!("{s},0,{s},{t},1,1,1,,\n"); // left eye inner: no counterpart
            text += &format!("{s},0,{s},{t},100,600,300,,\n"); // right wrist of the hand model
            text += &format!("{s},0,{s},{t},220,610,310,,\n"); // left pinky tip
            text += &format!("{s},0,{s},{t},700,1,2,,\n"); // face
            if s != 5 {
                text += &format!("{s},3,{s},{t},12,50.5,60.25,,\n"); // right shoulder
            }
        }
        let p = read_caliscope_points(write("xy_HOLISTIC.csv", &text), BodyLayout::Blazepose33)
            .unwrap();
        assert_eq!(p.views.keys().collect::<Vec<_>>(), ["cam_0", "cam_3"]);
        let c0 = &p.views["cam_0"];
        assert_eq!(c0.len(), 12);
        let k = &c0[4][0];
        assert_eq!(k[kp::NOSE], [520.0, 193.0, 1.0]);
        assert_eq!(k[kp::L_HIP], [500.0, 400.0, 1.0]);
        assert_eq!(k[kp::RIGHT_HAND], [600.0, 300.0, 1.0]);
        assert_eq!(k[kp::LEFT_HAND + 20], [610.0, 310.0, 1.0]);
        assert_eq!(k.iter().filter(|q| q[2] > 0.0).count(), 4);
        let c3 = &p.views["cam_3"];
        assert!(c3[5].is_empty());
        assert_eq!(c3[6][0][kp::R_SHOULDER], [50.5, 60.25, 1.0]);
        assert!((p.fps.unwrap() - 30.0).abs() < 1e-6);
    }

    /// Bad files are refused with the file, the line and the column named.
    #[test]
    fn bad_rows_are_named() {
        let cases = [
            ("0,0,0,1.0,0,520,193,,\n0,0,0,1.0,0,521,193,,\n", "twice"),
            ("0,0,0,1.0,40,520,193,,\n", "column point_id"),
            ("0,0,0,1.0,0,nan,193,,\n", "column img_loc_x"),
            ("-1,0,0,1.0,0,520,193,,\n", "column sync_index"),
            ("0,x,0,1.0,0,520,193,,\n", "column cam_id"),
            ("0,0,0,1.0,0,520\n", "fields"),
            ("4000000,0,0,1.0,0,520,193,,\n", "sync_index"),
            ("", "at least one"),
        ];
        for (rows, want) in cases {
            let p = write("xy_POSE.csv", &(HEADER.to_string() + rows));
            let e = read_caliscope_points(&p, BodyLayout::Blazepose33)
                .err()
                .unwrap_or_else(|| panic!("{rows:?} was accepted"))
                .to_string();
            assert!(
                e.contains(want) && e.contains("xy_POSE.csv"),
                "{rows:?}: {e}"
            );
        }
        let p = write(
            "xy_POSE.csv",
            &(HEADER.to_string() + "0,0,0,1.0,0,520,193,,\n"),
        );
        let e = read_caliscope_points(&p, BodyLayout::Body25)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("blazepose33"), "{e}");
        let p = write(
            "xy_POSE.csv",
            "sync_index,cam_id,img_loc_x,img_loc_y\n0,0,1,1\n",
        );
        let e = read_caliscope_points(&p, BodyLayout::Blazepose33)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("point_id or keypoint_id"), "{e}");
    }

    /// Later releases: `keypoint_id` and one person per `object_id`.
    #[test]
    fn reads_people_by_object_id() {
        let text =
            "sync_index,cam_id,frame_index,frame_time,object_id,keypoint_id,img_loc_x,img_loc_y\n\
                    0,1,0,0.0,0,0,10,20\n0,1,0,0.0,1,0,300,20\n";
        let p = read_caliscope_points(write("xy_rtmpose.csv", text), BodyLayout::Halpe26).unwrap();
        let f = &p.views["cam_1"][0];
        assert_eq!(
            (f.len(), f[0][kp::NOSE][0], f[1][kp::NOSE][0]),
            (2, 10.0, 300.0)
        );
        assert_eq!(p.fps, None);
    }
}
