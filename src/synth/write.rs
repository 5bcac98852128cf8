//! A synthetic take written to disk in the real formats, as a take folder that
//! [`Take::open`](crate::take::Take::open) reads like any other:
//!
//! ```text
//! take.json                                   name, fps, frames, views, keypoint space, person
//!                                             "head", timesync {aria01, start_idx}
//! timesync.csv                                frame k = row start_idx + 1 + k
//! trajectory/gopro_calibs.csv                 KB4 cameras, quality 1, start/end -1
//! trajectory/closed_loop_trajectory.csv       the 1 kHz Aria head samples
//! keypoints2d/<cam>/%06d_keypoints.json       OpenPose files, wearer then bystander when detected
//! annotations/body.json, hand.json            ego_pose ground truth (17 COCO, 42 hand joints)
//! annotations/smplh_gt.npz                    the wearer's motion (Motion::save)
//! annotations/smplh_gt_bystander.npz          the bystander's motion, when there is one
//! ```
//!
//! The synthetic device frame is the central pupil frame just in front of the eyes (see
//! [`crate::synth::head`]), not the left SLAM camera of a real Aria: the head track is the eyes.
//!
//! Keypoint spaces: `raw` writes the detections as generated (distorted pixels of the KB4
//! calibration). An undistorted space converts every detection: undistorted through the KB4
//! camera, projected with the space's pinhole (new_K), and dropped (conf 0) where that fails or
//! lands outside the pinhole image, which a detector on the undistorted image could not return.
//! The annotations' 2D joints are exact projections in the take's keypoint space.
//!
//! Every file goes through the atomic writers, with shortest round-trip float formatting and
//! sorted JSON keys, so the same take and options give byte-identical folders.

use crate::error::{Error, Result};
use crate::geometry::camera::Camera;
use crate::io::ego_pose::{Annotation, FrameAnnotation, Joint2d, Joint3d, Part};
use crate::io::gopro_calibs::{write_gopro_calibs, ExoCalib};
use crate::io::manifest::{SpaceSpec, TakeManifest, TimesyncSpec};
use crate::io::openpose::{self, Keypoints67, Layout, PersonSelect};
use crate::io::timesync::{Timesync, ARIA_RGB_STREAM};
use crate::io::trajectory::{Sample, Trajectory};
use crate::model::NUM_KEYPOINTS;
use crate::synth::SynthTake;
use crate::take::KeypointSpace;
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The world-frame id shared by the calibration and the trajectory.
pub const GRAPH_UID: &str = "00000000-0000-4000-8000-5e17e5e17e50";
/// The Aria camera id.
pub const ARIA: &str = "aria01";
/// The take's `timesync_start_idx`: the table starts this many rows (plus one) before frame 0.
pub const TIMESYNC_START_IDX: usize = 15;
/// The Aria streams of the timesync table (RGB, SLAM left, SLAM right, eye tracking).
pub const ARIA_STREAMS: [&str; 4] = [ARIA_RGB_STREAM, "1201-1", "1201-2", "211-1"];
/// Gravity in the (Z-up) world, as MPS writes it.
const GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

/// Options of [`write_take`].
#[derive(Clone, Debug, PartialEq)]
pub struct WriteOptions {
    /// Take name (default `synth-s<seed>`).
    pub name: Option<String>,
    /// OpenPose layout (default Ego-Exo4D-HM, 67 points in `pose_keypoints_2d`); a declared
    /// layout is also written to take.json's `keypoint_layout`.
    pub layout: Layout,
    /// Keypoint space (default raw).
    pub space: SpaceSpec,
    /// The person selection take.json states (default the head test).
    pub person: PersonSelect,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            name: None,
            layout: Layout::Hm67,
            space: SpaceSpec::Raw,
            person: PersonSelect::Head,
        }
    }
}

impl WriteOptions {
    /// The paper's keypoint space: new_K with balance 0.8, at 1920x1080.
    pub fn paper_space() -> SpaceSpec {
        SpaceSpec::Undistorted {
            balance: 0.8,
            width: Some(1920),
            height: Some(1080),
        }
    }
}

/// What [`write_take`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct WrittenTake {
    /// The take folder.
    pub dir: PathBuf,
    /// Take name.
    pub name: String,
    /// Every file written, relative to `dir`, in writing order.
    pub files: Vec<PathBuf>,
    /// Their total size, bytes.
    pub bytes: u64,
    /// Number of views and frames.
    pub views: usize,
    /// Number of frames.
    pub frames: usize,
    /// Keypoint files (views x frames).
    pub keypoint_files: usize,
    /// Person entries over all keypoint files.
    pub people: usize,
    /// Of those, the wearer's.
    pub wearer_entries: usize,
    /// Keypoint files that hold the bystander.
    pub bystander_entries: usize,
    /// Detected keypoints dropped by the keypoint space conversion.
    pub dropped_keypoints: usize,
    /// Trajectory samples.
    pub trajectory_samples: usize,
}

impl WrittenTake {
    /// The absolute path of a written file given relative to the take folder.
    pub fn path(&self, rel: impl AsRef<Path>) -> PathBuf {
        self.dir.join(rel)
    }
}

/// One view's calibration and keypoint space.
struct ViewSpace<'a> {
    name: &'a str,
    calib: &'a Camera,
    space: KeypointSpace,
    /// The camera of the keypoint pixels.
    obs: Camera,
}

impl ViewSpace<'_> {
    /// A world point in keypoint pixels, when in front of the camera.
    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.obs.project(p)
    }

    /// A detected person in keypoint pixels; the number of keypoints dropped.
    fn person(&self, raw: &Keypoints67) -> (Keypoints67, usize) {
        let mut out = *raw;
        let mut dropped = 0;
        if self.space == KeypointSpace::Raw {
            return (out, 0);
        }
        for p in out.iter_mut().filter(|p| p[2] > 0.0) {
            let uv = Vector2::new(p[0], p[1]);
            match self
                .space
                .from_raw(&self.calib.intrinsics, &uv)
                .filter(|q| self.obs.in_image(q))
            {
                Some(q) => (p[0], p[1]) = (q.x, q.y),
                None => {
                    *p = [0.0; 3];
                    dropped += 1;
                }
            }
        }
        (out, dropped)
    }
}

/// Writes `take` as a take folder at `dir`, which must be absent or empty.
pub fn write_take(dir: &Path, take: &SynthTake, opts: &WriteOptions) -> Result<WrittenTake> {
    check_empty(dir)?;
    let frames = check_shapes(take)?;
    let spaces = take
        .cameras
        .iter()
        .map(|(name, calib)| {
            let space = KeypointSpace::from_spec(&opts.space, calib, name)?;
            let obs = Camera {
                intrinsics: match space {
                    KeypointSpace::Raw => calib.intrinsics,
                    KeypointSpace::Undistorted { intrinsics } => intrinsics,
                },
                pose: calib.pose,
            };
            Ok(ViewSpace {
                name,
                calib,
                space,
                obs,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let name = opts
        .name
        .clone()
        .unwrap_or_else(|| format!("synth-s{}", take.seed));
    let mut w = WrittenTake {
        dir: dir.to_path_buf(),
        name: name.clone(),
        files: vec![],
        bytes: 0,
        views: spaces.len(),
        frames,
        keypoint_files: 0,
        people: 0,
        wearer_entries: 0,
        bystander_entries: 0,
        dropped_keypoints: 0,
        trajectory_samples: take.head.len(),
    };
    let mut file = |rel: &str| {
        w.files.push(PathBuf::from(rel));
        dir.join(rel)
    };
    write_gopro_calibs(file("trajectory/gopro_calibs.csv"), &calibs(take))?;
    trajectory(take).write(file("trajectory/closed_loop_trajectory.csv"))?;
    timesync(take).write(file("timesync.csv"))?;
    manifest(take, opts, name, frames).write(file("take.json"))?;
    for part in [Part::Body, Part::Hand] {
        let rel = match part {
            Part::Body => "annotations/body.json",
            Part::Hand => "annotations/hand.json",
        };
        annotation(take, &spaces, part).write(file(rel))?;
    }
    take.motion.save(file("annotations/smplh_gt.npz"))?;
    if let Some(b) = &take.bystander {
        b.save(file("annotations/smplh_gt_bystander.npz"))?;
    }
    write_keypoints(dir, take, &spaces, opts.layout, &mut w)?;
    w.bytes = w
        .files
        .iter()
        .map(|f| {
            let p = dir.join(f);
            std::fs::metadata(&p)
                .map(|m| m.len())
                .map_err(|e| Error::io(&p, e))
        })
        .sum::<Result<u64>>()?;
    Ok(w)
}

/// The frame count, after checking that the parts of `take` agree on views and frames.
fn check_shapes(take: &SynthTake) -> Result<usize> {
    let (v, t) = (take.cameras.len(), take.frame_timestamps_ns.len());
    let d = &take.detections;
    let ok = v > 0
        && t > 0
        && d.people.len() == v
        && d.wearer.len() == v
        && d.people.iter().all(|p| p.len() == t)
        && d.wearer.iter().all(|w| w.len() == t)
        && d.clean.shape()[..2] == [v, t]
        && take.keypoints3d.shape() == [t, NUM_KEYPOINTS, 3]
        && take.device_poses.len() == t
        && take.motion.frames() == t;
    if ok {
        Ok(t)
    } else {
        Err(Error::usage(format!(
            "synthetic take: at least one view and frame, and {v} views x {t} frames in every part"
        )))
    }
}

/// An error unless `dir` is absent or an empty folder.
fn check_empty(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    let mut entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    if entries.next().is_some() {
        return Err(Error::usage(format!(
            "{}: not empty; a synthetic take is written into a new or empty folder",
            dir.display()
        )));
    }
    Ok(())
}

fn calibs(take: &SynthTake) -> Vec<ExoCalib> {
    take.cameras
        .iter()
        .map(|(name, cam)| ExoCalib {
            cam_uid: name.clone(),
            graph_uid: GRAPH_UID.to_string(),
            camera: *cam,
            start_frame_idx: -1,
            end_frame_idx: -1,
            quality: 1.0,
        })
        .collect()
}

fn trajectory(take: &SynthTake) -> Trajectory {
    Trajectory::new(
        take.head
            .iter()
            .map(|s| Sample {
                graph_uid: GRAPH_UID.to_string(),
                tracking_timestamp_us: s.tracking_timestamp_us,
                utc_timestamp_ns: -1,
                t_world_device: s.pose.t_world_device,
                q_world_device: s.pose.q_world_device,
                linear_velocity_device: Some(s.linear_velocity_device),
                angular_velocity_device: Some(s.angular_velocity_device),
                gravity_world: Some(GRAVITY),
                quality_score: Some(1.0),
            })
            .collect(),
    )
}

/// The timesync table: rows 0 ..= start + frames + 1, row r holding frame r - start - 1 (times
/// before and after the take extrapolated by fps). Exo columns hold the row as frame number and
/// pts, and the row time in seconds as global time; every Aria stream holds the frame's device
/// time and the row as frame number.
fn timesync(take: &SynthTake) -> Timesync {
    let frames = take.frame_timestamps_ns.len();
    let rows = TIMESYNC_START_IDX + frames + 2;
    let t0 = take.frame_timestamps_ns[0];
    let device_ns = |r: usize| {
        let k = r as i64 - TIMESYNC_START_IDX as i64 - 1;
        usize::try_from(k)
            .ok()
            .and_then(|k| take.frame_timestamps_ns.get(k).copied())
            .unwrap_or_else(|| t0 + (k as f64 * 1e9 / take.fps).round() as i64)
    };
    let col =
        |name: String, f: &dyn Fn(usize) -> f64| (name, (0..rows).map(|r| Some(f(r))).collect());
    let mut columns = vec![];
    for (cam, _) in &take.cameras {
        columns.push(col(format!("{cam}_pts"), &|r| r as f64));
        columns.push(col(format!("{cam}_frame_number"), &|r| r as f64));
        columns.push(col(format!("{cam}_global_time"), &|r| r as f64 / take.fps));
    }
    for s in ARIA_STREAMS {
        columns.push(col(format!("{ARIA}_{s}_capture_timestamp_ns"), &|r| {
            device_ns(r) as f64
        }));
        columns.push(col(format!("{ARIA}_{s}_frame_number"), &|r| r as f64));
    }
    Timesync {
        file: "timesync.csv".into(),
        columns,
    }
}

fn manifest(take: &SynthTake, opts: &WriteOptions, name: String, frames: usize) -> TakeManifest {
    TakeManifest {
        name: Some(name),
        fps: Some(take.fps),
        frames: Some(frames),
        views: Some(take.cameras.iter().map(|(n, _)| n.clone()).collect()),
        keypoint_space: Some(opts.space.clone()),
        person: Some(opts.person),
        timesync: Some(TimesyncSpec {
            aria: Some(ARIA.to_string()),
            start_idx: TIMESYNC_START_IDX,
        }),
        keypoint_layout: match opts.layout {
            Layout::Declared(l) => Some(l),
            Layout::Standard | Layout::Hm67 => None,
        },
        ..TakeManifest::default()
    }
}

/// The ground truth of `part` at every frame: world joints from `keypoints3d`, the number of
/// views that see each joint (in front, inside the keypoint image), and its exact projection in
/// every view where it is in front of the camera (placement "auto").
fn annotation(take: &SynthTake, spaces: &[ViewSpace], part: Part) -> Annotation {
    let idx = part.keypoint_indices();
    let mut a = Annotation::new(part);
    for t in 0..take.keypoints3d.shape()[0] {
        let world: Vec<Vector3<f64>> = idx
            .iter()
            .map(|&k| {
                let p = take.keypoints3d.slice(ndarray::s![t, k, ..]);
                Vector3::new(p[0], p[1], p[2])
            })
            .collect();
        let mut joints2d = BTreeMap::new();
        let mut seen = vec![0u32; idx.len()];
        for s in spaces {
            let uv: Vec<Option<Vector2<f64>>> = world.iter().map(|p| s.project(p)).collect();
            for (n, q) in seen.iter_mut().zip(&uv) {
                *n += u32::from(q.is_some_and(|q| s.obs.in_image(&q)));
            }
            let joints = uv
                .iter()
                .map(|q| {
                    q.map(|q| Joint2d {
                        xy: [q.x, q.y],
                        placement: Some("auto".into()),
                    })
                })
                .collect();
            joints2d.insert(s.name.to_string(), joints);
        }
        let joints3d = world
            .iter()
            .zip(seen)
            .map(|(p, n)| {
                Some(Joint3d {
                    position: [p.x, p.y, p.z],
                    num_views: Some(n),
                })
            })
            .collect();
        a.frames.insert(t, FrameAnnotation { joints3d, joints2d });
    }
    a
}

/// Counts of one view's keypoint files.
#[derive(Default)]
struct KpCounts {
    people: usize,
    wearer: usize,
    bystander: usize,
    dropped: usize,
}

/// Writes `keypoints2d/<cam>/%06d_keypoints.json` for every view and frame (views in parallel).
fn write_keypoints(
    dir: &Path,
    take: &SynthTake,
    spaces: &[ViewSpace],
    layout: Layout,
    w: &mut WrittenTake,
) -> Result<()> {
    let d = &take.detections;
    let per_view = spaces
        .par_iter()
        .enumerate()
        .map(|(v, s)| {
            let mut c = KpCounts::default();
            let mut files = Vec::with_capacity(d.people[v].len());
            for (t, people) in d.people[v].iter().enumerate() {
                let mut out = Vec::with_capacity(people.len());
                for (i, p) in people.iter().enumerate() {
                    let (q, dropped) = s.person(p);
                    c.dropped += dropped;
                    if q.iter().all(|k| k[2] == 0.0) {
                        continue;
                    }
                    if d.wearer[v][t] == Some(i) {
                        c.wearer += 1;
                    } else {
                        c.bystander += 1;
                    }
                    out.push(q);
                }
                c.people += out.len();
                let rel = Path::new("keypoints2d")
                    .join(s.name)
                    .join(openpose::frame_file_name(t));
                openpose::write_frame(dir.join(&rel), &out, layout)?;
                files.push(rel);
            }
            Ok((c, files))
        })
        .collect::<Result<Vec<_>>>()?;
    for (c, files) in per_view {
        w.keypoint_files += files.len();
        w.files.extend(files);
        w.people += c.people;
        w.wearer_entries += c.wearer;
        w.bystander_entries += c.bystander;
        w.dropped_keypoints += c.dropped;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{generate, test_model, SynthOptions};

    #[test]
    fn refuses_inconsistent_takes_and_full_folders() {
        let o = SynthOptions {
            frames: 8,
            views: 2,
            ..SynthOptions::default()
        };
        let take = generate(test_model(), &o).expect("take");
        let dir = tempfile::tempdir().expect("temp dir");
        let mut bad = take.clone();
        bad.detections.people[1].pop();
        let e = write_take(dir.path(), &bad, &WriteOptions::default()).unwrap_err();
        assert!(e.to_string().contains("2 views x 8 frames"), "{e}");
        let w = write_take(dir.path(), &take, &WriteOptions::default()).expect("write");
        assert_eq!(w.files.len(), 8 + 2 * 8);
        let e = write_take(dir.path(), &take, &WriteOptions::default()).unwrap_err();
        assert!(e.to_string().contains("not empty"), "{e}");
        // Frame k is timesync row start + 1 + k.
        let ts = Timesync::read(w.path("timesync.csv")).expect("timesync");
        let got = ts
            .frame_timestamps_ns(ARIA, TIMESYNC_START_IDX, 8)
            .expect("column");
        let want: Vec<Option<i64>> = take.frame_timestamps_ns.iter().map(|&t| Some(t)).collect();
        assert_eq!(got, want);
        assert_eq!(ts.rows(), TIMESYNC_START_IDX + 8 + 2);
    }
}
