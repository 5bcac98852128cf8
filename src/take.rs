//! The [`Take`]: cameras, 2D keypoints, head track and ground truth of one capture, as every
//! later stage consumes them.
//!
//! # Take folder
//! ```text
//! take.json                               optional manifest (crate::io::manifest)
//! trajectory/gopro_calibs.csv             cameras (KB4, quality 1 only) ... or
//! cameras.npz                             ... cameras (Ego-Exo4D-HM layout) ... or
//! [calibration/]Calib*.toml, *.qca.txt    ... cameras (Pose2Sim; Qualisys, as Pose2Sim reads it)
//! camera_array.toml                       ... cameras (Caliscope's project calibration)
//! keypoints2d/<view>/%06d_keypoints.json  OpenPose JSON per frame (0-based), one folder per view
//!                                         (or take.json `keypoints`: a Caliscope xy_<TRACKER>.csv)
//! trajectory/closed_loop_trajectory.csv   optional Aria trajectory -> head track
//! timesync.csv                            optional, used when take.json names a timesync mapping
//! annotations/body.json, hand.json        optional Ego-Exo4D pose annotations -> ground truth
//! annotations/camera_pose.json            optional: per-frame extrinsics, camera_pose-only views
//! annotations/smplh_gt.npz                optional ground-truth motion (synthetic takes)
//! ```
//! Without take.json: 30 fps; the frame count is the cameras.npz frame count when it has more
//! than one, else 1 + the largest keypoint file index over all views; keypoints are raw pixels
//! (distorted pixels of the gopro_calibs camera at its calibration size; for cameras.npz, pixels
//! of its pinhole camera with the stated radial-tangential distortion). Every keypoint folder
//! needs a camera and every calibrated camera a keypoint folder, unless take.json lists `views`.
//! A keypoint folder with no calibrated camera but an entry in camera_pose.json becomes a view
//! with that pinhole K (and distortion) and its extrinsics.
//!
//! Every person of every keypoint file is kept ([`Take::people`]); which one is the wearer is
//! decided by the [`crate::select`] stage (take.json `person`: highest mean confidence by
//! default; `"head"`: the person nearest the projected head track, the wearer test of the paper),
//! which fills [`Take::keypoints`]. [`crate::pipeline::open_take`] does both.
//!
//! Head track: per frame the Aria device translation at the frame's device time, from
//! take.json `head_timestamps_ns`, or its `timesync` mapping, or else by fps from the first
//! trajectory sample (frame k at first + k/fps). A frame whose nearest sample is more than
//! [`HEAD_MAX_GAP_NS`] away has no head position.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Distortion, Intrinsics, Pose};
use crate::io::camera_pose::{CameraPoses, Extrinsics};
use crate::io::cameras_npz::{size_from_principal_point, CamerasNpz};
use crate::io::ego_pose::{Annotation, GroundTruth, Part};
use crate::io::gopro_calibs::read_gopro_calibs;
use crate::io::manifest::{SpaceSpec, SyncMode, SyncSpec, TakeManifest};
use crate::io::openpose::{self, Keypoints67, PersonSelect};
use crate::io::takes_json::{find_take, read_takes};
use crate::io::timesync::Timesync;
use crate::io::trajectory::Trajectory;
use crate::model::skeleton::{kp, NUM_KEYPOINTS};
use crate::model::Motion;
use nalgebra::Vector2;
use ndarray::Array4;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Frame rate when nothing says otherwise (every Ego-Exo4D frame-aligned video runs at 30 fps).
pub const DEFAULT_FPS: f64 = 30.0;

/// The largest distance in time from a frame to its nearest trajectory sample (50 ms).
pub const HEAD_MAX_GAP_NS: u64 = 50_000_000;

/// How a view's keypoint pixels relate to its calibrated camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KeypointSpace {
    /// Distorted pixels of the calibrated camera at its image size.
    Raw,
    /// Pinhole pixels of `intrinsics` (no distortion), e.g. new_K with balance 0.8 at 1920x1080.
    Undistorted {
        /// The pinhole camera of the keypoint images.
        intrinsics: Intrinsics,
    },
}

/// One camera view of a take.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// Camera id (`cam01`, ...).
    pub name: String,
    /// The camera as calibrated (e.g. KB4 at 3840x2160), with its (first) world-to-camera pose.
    pub calib: Camera,
    /// The pixel space of this view's keypoints.
    pub space: KeypointSpace,
    /// Per-frame world-to-camera poses when the source has them (one per take frame).
    pub per_frame: Option<Vec<Pose>>,
}

impl View {
    /// The world-to-camera pose at `frame` (past the end: the last per-frame pose).
    pub fn pose(&self, frame: usize) -> Pose {
        match &self.per_frame {
            Some(p) if !p.is_empty() => p[frame.min(p.len() - 1)],
            _ => self.calib.pose,
        }
    }

    /// The intrinsics of the keypoint pixel space.
    pub fn observation_intrinsics(&self) -> Intrinsics {
        match self.space {
            KeypointSpace::Raw => self.calib.intrinsics,
            KeypointSpace::Undistorted { intrinsics } => intrinsics,
        }
    }

    /// The observation camera at `frame`: world points project through it to keypoint pixels.
    pub fn camera(&self, frame: usize) -> Camera {
        Camera {
            intrinsics: self.observation_intrinsics(),
            pose: self.pose(frame),
        }
    }
}

/// A take: everything the reconstruction stages consume.
#[derive(Clone, Debug)]
pub struct Take {
    /// Take name.
    pub name: String,
    /// Frame rate.
    pub fps: f64,
    /// Number of frames.
    pub frames: usize,
    /// Camera views, in keypoint order.
    pub views: Vec<View>,
    /// (V, T, 67, 3): x, y, confidence of the selected person; missing observations are
    /// (0, 0, 0). Empty (all zero) until [`crate::select::select_people`] has run.
    pub keypoints: Array4<f32>,
    /// Every person detected, per view and frame, as read (confidences sanitised).
    pub people: Vec<Vec<Vec<Keypoints67>>>,
    /// How the wearer is chosen among them (take.json `person`).
    pub person: PersonSelect,
    /// Whether `person: "head"` picks are checked across views (take.json `wearer_check`).
    pub wearer_check: bool,
    /// Per frame the wearer's head position in world, when a trajectory is present.
    pub head: Option<Vec<Option<[f64; 3]>>>,
    /// Annotated 3D body (17) and hand (42) joints.
    pub ground_truth: Option<GroundTruth>,
    /// Ground-truth SMPL-H motion (synthetic takes).
    pub gt_motion: Option<Motion>,
    /// Things the user should know (skipped cameras, sanitised confidences, ...).
    pub warnings: Vec<String>,
    /// The body layout the keypoint files were read in (all but BODY_25: COCO-style hips; BODY_25B
    /// and COCO-17 have no neck or mid-hip).
    pub body_layout: openpose::BodyLayout,
    /// The detector take.json declares (`detector`; `None` where it declares none or `auto`).
    pub detector: Option<crate::io::manifest::Detector>,
    /// How the views' clocks are to be aligned (take.json `sync`; default auto for a take
    /// folder, off for an Ego-Exo4D release take, whose views the release synchronises).
    pub sync: SyncSpec,
    /// Per view the time offset in frames applied to its keypoints ([`crate::sync`]); empty
    /// until [`crate::pipeline`] has synchronised the take (or all zero).
    pub time_offsets: Vec<f64>,
}

/// A calibrated camera available to a take, before view selection.
struct Source {
    name: String,
    calib: Camera,
    per_frame: Option<Vec<Pose>>,
}

/// How frame times for the head track are found.
enum HeadTimes {
    Given(Vec<Option<i64>>),
    FromTimesync {
        table: Timesync,
        aria: Option<String>,
        start_idx: usize,
    },
    ByFps,
}

/// Everything gathered from disk, to be assembled into a [`Take`].
struct Parts {
    name: String,
    manifest: TakeManifest,
    /// Where take.json is (or would be).
    manifest_path: PathBuf,
    sources: Vec<Source>,
    skipped: Vec<String>,
    camera_pose: Option<CameraPoses>,
    keypoints_dir: PathBuf,
    /// Keypoints given per view and frame instead of read from `keypoints_dir` (the release's
    /// 2D pose annotations).
    given: Option<GivenKeypoints>,
    strict: bool,
    default_frames: Option<usize>,
    trajectory: Option<PathBuf>,
    head_times: HeadTimes,
    ground_truth: Option<GroundTruth>,
    gt_motion: Option<Motion>,
    warnings: Vec<String>,
    /// A take folder whose videos may tell the frame rate (`None`: an Ego-Exo4D release take,
    /// whose frame-aligned videos all run at 30 fps).
    frames_dir: Option<PathBuf>,
}

impl Parts {
    /// Adds a source for every keypoint folder that has no calibrated camera but a
    /// camera_pose.json entry; returns their names.
    fn add_camera_pose_views(&mut self, kp_names: &[String]) -> Vec<String> {
        let Some(cp) = &self.camera_pose else {
            return vec![];
        };
        let mut added = vec![];
        for n in kp_names {
            if self.sources.iter().any(|s| &s.name == n) {
                continue;
            }
            let Some(e) = cp.cameras.get(n) else { continue };
            let pose = match &e.extrinsics {
                Extrinsics::Static(p) => Some(*p),
                Extrinsics::PerFrame(m) => m.values().next().copied(),
            };
            let Some(pose) = pose else { continue };
            let (w, h) = self
                .manifest
                .image_size
                .map(|s| (s[0], s[1]))
                .unwrap_or_else(|| size_from_principal_point(e.k[(0, 2)], e.k[(1, 2)]));
            self.sources.push(Source {
                name: n.clone(),
                calib: Camera {
                    intrinsics: e.intrinsics(w, h),
                    pose,
                },
                per_frame: None,
            });
            added.push(n.clone());
        }
        added
    }

    fn no_camera(&self, view: &str) -> Error {
        let why = if self.skipped.iter().any(|s| s == view) {
            "its camera was skipped for calibration quality != 1"
        } else {
            "there is no calibrated camera of that name"
        };
        Error::invalid(
            self.keypoints_dir.display(),
            view,
            format!("a view with a camera, but {why}"),
        )
    }

    /// The view names: take.json's `views`, else the calibrated cameras with keypoints (in
    /// calibration order). Strict: a keypoint folder without camera or a camera without
    /// keypoints is an error; otherwise a warning.
    fn select_views(&mut self, kp_names: &[String]) -> Result<Vec<String>> {
        let kp_file = self.keypoints_dir.display().to_string();
        let has_camera = |n: &str| self.sources.iter().any(|s| s.name == n);
        let has_kp = |n: &str| kp_names.iter().any(|k| k == n);
        let names: Vec<String> = if let Some(v) = &self.manifest.views {
            if let Some(n) = v.iter().find(|n| !has_camera(n)) {
                return Err(self.no_camera(n));
            }
            if let Some(n) = v.iter().find(|n| !has_kp(n)) {
                return Err(Error::invalid(
                    &kp_file,
                    n,
                    "a keypoint folder for this view (listed in take.json views)",
                ));
            }
            v.clone()
        } else {
            let mut warnings = vec![];
            for n in kp_names.iter().filter(|n| !has_camera(n)) {
                if self.strict {
                    return Err(self.no_camera(n));
                }
                warnings.push(format!(
                    "{kp_file}: {n} has keypoints but no usable camera; left out"
                ));
            }
            let mut names = vec![];
            for s in &self.sources {
                if has_kp(&s.name) {
                    names.push(s.name.clone());
                } else if self.strict {
                    return Err(Error::invalid(
                        &kp_file,
                        &s.name,
                        "a keypoint folder for every calibrated camera (or take.json views)",
                    ));
                } else {
                    warnings.push(format!(
                        "{}: calibrated but has no keypoints; left out",
                        s.name
                    ));
                }
            }
            self.warnings.extend(warnings);
            names
        };
        if names.is_empty() {
            return Err(Error::invalid(
                &kp_file,
                "views",
                "at least one view with a camera and keypoints",
            ));
        }
        Ok(names)
    }

    /// take.json's frame count, else the source's, else 1 + the largest keypoint file index;
    /// bounded by [`check_frame_count`] against the keypoint files present.
    fn frame_count(&self, names: &[String]) -> Result<usize> {
        if let Some(g) = &self.given {
            // Annotated frames (sparse for manual annotations) bound nothing: the release's own
            // frame count rules, within the maximum.
            let count = self
                .manifest
                .frames
                .or(self.default_frames)
                .unwrap_or_else(|| g.values().map(Vec::len).max().unwrap_or(0));
            let file = self.keypoints_dir.display().to_string();
            check_frame_count(count, None, &file, "frames")?;
            return Ok(count);
        }
        let (mut last_file, mut files) = (None::<(usize, PathBuf)>, 0);
        for v in names {
            let dir = self.keypoints_dir.join(v);
            let present = openpose::frame_files(&dir)?;
            files = files.max(present.len());
            if let Some((last, path)) = present.last() {
                if last_file.as_ref().is_none_or(|(l, _)| last >= l) {
                    last_file = Some((*last, path.clone()));
                }
            }
        }
        let (count, what) = match self.manifest.frames.or(self.default_frames) {
            Some(f) => (f, None),
            None => match &last_file {
                Some((last, file)) => (last + 1, Some(file.clone())),
                None => {
                    return Err(Error::invalid(
                        self.keypoints_dir.display(),
                        "frames",
                        "at least one %06d_keypoints.json file (or a frame count in take.json)",
                    ))
                }
            },
        };
        let (file, field) = match (&what, self.manifest.frames) {
            (Some(f), _) => (f.display().to_string(), "file name".to_string()),
            (None, Some(_)) => (
                self.manifest_path.display().to_string(),
                "frames".to_string(),
            ),
            (None, None) => (
                self.keypoints_dir.display().to_string(),
                "frames (of the cameras)".to_string(),
            ),
        };
        check_frame_count(count, Some(files), &file, &field)?;
        Ok(count)
    }

    /// Builds view `n`: its calibration, per-frame poses and keypoint space.
    fn view(&mut self, n: &str, frames: usize, pose_only: bool) -> Result<View> {
        let Some(src) = self.sources.iter().find(|s| s.name == n) else {
            return Err(self.no_camera(n));
        };
        let mut per_frame = src.per_frame.clone();
        if let Some(pf) = &per_frame {
            if pf.len() != frames {
                return Err(Error::invalid(
                    "cameras.npz",
                    format!("frames of view {n}"),
                    format!(
                        "{frames} per-frame cameras as the take has frames, found {}",
                        pf.len()
                    ),
                ));
            }
        }
        if let Some(e) = self.camera_pose.as_ref().and_then(|c| c.cameras.get(n)) {
            match &e.extrinsics {
                Extrinsics::PerFrame(m) if per_frame.is_none() => per_frame = fill_poses(m, frames),
                Extrinsics::Static(p) if !pose_only => {
                    let c = Camera {
                        intrinsics: src.calib.intrinsics,
                        pose: *p,
                    };
                    let d = (c.center() - src.calib.center()).norm();
                    if d > 0.05 {
                        self.warnings.push(format!(
                            "camera_pose.json: {n} is {d:.3} m from its calibration; using the calibration"
                        ));
                    }
                }
                _ => {}
            }
        }
        Ok(View {
            name: n.to_string(),
            calib: src.calib,
            space: KeypointSpace::from_spec(&self.manifest.space_of(n), &src.calib, n)?,
            per_frame,
        })
    }
}

fn opt_path(p: PathBuf) -> Option<PathBuf> {
    p.is_file().then_some(p)
}

fn gopro_sources(path: &Path, warnings: &mut Vec<String>) -> Result<(Vec<Source>, Vec<String>)> {
    let g = read_gopro_calibs(path)?;
    warnings.extend(g.warnings);
    let sources = g
        .cameras
        .into_iter()
        .map(|c| Source {
            name: c.cam_uid,
            calib: c.camera,
            per_frame: None,
        })
        .collect();
    Ok((sources, g.skipped))
}

/// The Pose2Sim calibration in `dir` or `dir/calibration` (Pose2Sim's places), if any: the one
/// `Calib*.toml` or Caliscope `camera_array.toml`, else the one Qualisys export `*.qca.txt`
/// (Pose2Sim's demos ship one; its calibration step writes the TOML beside it and reads only that
/// afterwards). Several of the
/// kind chosen are an error (take.json `calibration` picks one).
fn find_pose2sim_calib(dir: &Path) -> Result<Option<PathBuf>> {
    let (mut tomls, mut qcas) = (vec![], vec![]);
    for d in [dir.to_path_buf(), dir.join("calibration")] {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if (name.starts_with("Calib") && name.to_ascii_lowercase().ends_with(".toml"))
                || name == "camera_array.toml"
            {
                tomls.push(e.path());
            } else if crate::io::qualisys_calib::is_qca(&e.path()) {
                qcas.push(e.path());
            }
        }
    }
    let (mut found, kind) = if tomls.is_empty() {
        (qcas, "*.qca.txt")
    } else {
        (tomls, "Calib*.toml or camera_array.toml")
    };
    found.sort();
    match found.len() {
        0 => Ok(None),
        1 => Ok(found.pop()),
        _ => Err(Error::invalid(
            dir.display(),
            "cameras",
            format!(
                "one {kind} (take.json `calibration` picks one), found {}",
                found
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}

/// A view name reduced for matching calibration names to keypoint folders: lower case, a
/// trailing `_json` (Pose2Sim's `cam01_json` folders) and every non-alphanumeric dropped
/// (`cam_01` and `cam01` match).
pub fn view_key(name: &str) -> String {
    let n = name.to_ascii_lowercase();
    let n = n.strip_suffix("_json").unwrap_or(&n);
    n.chars().filter(|c| c.is_ascii_alphanumeric()).collect()
}

/// A take folder's cameras (see the module docs): take.json `calibration`, else
/// `trajectory/gopro_calibs.csv`, `cameras.npz` or a Pose2Sim `Calib*.toml`; `kp_names` are the
/// keypoint folders names are matched to. Also the calibrated cameras skipped and the frame
/// count the cameras imply (per-frame poses).
fn camera_sources(
    dir: &Path,
    manifest: &TakeManifest,
    kp_names: &[String],
    warnings: &mut Vec<String>,
) -> Result<(Vec<Source>, Vec<String>, Option<usize>)> {
    let named = manifest.calibration.as_ref().map(|c| dir.join(c));
    if let Some(p) = named.as_ref().filter(|p| !p.is_file()) {
        return Err(Error::invalid(
            "take.json",
            "calibration",
            format!("an existing file, {} is none", p.display()),
        ));
    }
    let ext = |p: &Path, e: &str| p.extension().is_some_and(|x| x.eq_ignore_ascii_case(e));
    let pose2sim = |p: &Path| ext(p, "toml") || crate::io::qualisys_calib::is_qca(p);
    if let Some(p) = named
        .as_ref()
        .filter(|p| !(pose2sim(p) || ext(p, "csv") || ext(p, "npz")))
    {
        return Err(Error::invalid(
            "take.json",
            "calibration",
            format!(
                "a .toml (Pose2Sim), .qca.txt (Qualisys), .csv (gopro_calibs) or .npz (cameras) file, found {}",
                p.display()
            ),
        ));
    }
    let calib_csv = named
        .clone()
        .filter(|p| ext(p, "csv"))
        .unwrap_or_else(|| dir.join("trajectory").join("gopro_calibs.csv"));
    let npz = named
        .clone()
        .filter(|p| ext(p, "npz"))
        .unwrap_or_else(|| dir.join("cameras.npz"));
    let pose2sim_file = match &named {
        Some(p) if pose2sim(p) => Some(p.clone()),
        Some(_) => None,
        None if calib_csv.is_file() || npz.is_file() => None,
        None => find_pose2sim_calib(dir)?,
    };
    let found = if let Some(t) = pose2sim_file {
        (pose2sim_sources(&t, kp_names, warnings)?, vec![], None)
    } else if calib_csv.is_file() && named.as_ref().is_none_or(|n| *n == calib_csv) {
        if npz.is_file() {
            warnings.push(format!(
                "{}: both gopro_calibs.csv and cameras.npz; using gopro_calibs.csv",
                dir.display()
            ));
        }
        let (s, k) = gopro_sources(&calib_csv, warnings)?;
        (s, k, None)
    } else if npz.is_file() {
        let s = npz_sources(&npz, manifest.image_size, kp_names, warnings)?;
        let t = s.iter().find_map(|s| s.per_frame.as_ref().map(Vec::len));
        (s, vec![], t)
    } else {
        return Err(Error::invalid(
            dir.display(),
            "cameras",
            "trajectory/gopro_calibs.csv or cameras.npz in the take folder, or a Pose2Sim Calib*.toml, Caliscope camera_array.toml or Qualisys *.qca.txt there or in calibration/ (or take.json `calibration`)",
        ));
    };
    Ok(found)
}

/// The calibrated cameras of a take folder (with its take.json `manifest`) by name, whether or
/// not it has keypoints yet (the detect stage undistorts crops through them); warnings of the
/// readers are dropped.
pub fn calibrated_cameras(dir: &Path, manifest: &TakeManifest) -> Result<Vec<(String, Camera)>> {
    let (sources, _, _) = camera_sources(dir, manifest, &[], &mut vec![])?;
    Ok(sources.into_iter().map(|s| (s.name, s.calib)).collect())
}

/// Views from a Pose2Sim calibration (its TOML, or the Qualisys export it converts): each camera
/// named after the keypoint folder it matches
/// ([`view_key`]); when names do not match but the counts do, in sorted order (as Pose2Sim
/// pairs them), with a warning.
fn pose2sim_sources(
    path: &Path,
    kp_names: &[String],
    warnings: &mut Vec<String>,
) -> Result<Vec<Source>> {
    let cams = if crate::io::qualisys_calib::is_qca(path) {
        crate::io::qualisys_calib::read_qualisys_calib(path)?
    } else {
        crate::io::pose2sim_calib::read_pose2sim_calib(path)?
    };
    let matched: Vec<Option<&String>> = cams
        .iter()
        .map(|(n, _)| {
            let mut m = kp_names.iter().filter(|k| view_key(k) == view_key(n));
            match (m.next(), m.next()) {
                (Some(k), None) => Some(k),
                _ => None,
            }
        })
        .collect();
    let names: Vec<String> = if matched.iter().all(Option::is_some) || kp_names.len() != cams.len()
    {
        cams.iter()
            .zip(&matched)
            .map(|((n, _), m)| m.map_or_else(|| n.clone(), |k| k.clone()))
            .collect()
    } else {
        let mut sorted: Vec<&String> = kp_names.iter().collect();
        sorted.sort();
        warnings.push(format!(
            "{}: camera names [{}] do not match the keypoint folders [{}]; pairing them in sorted order",
            path.display(),
            cams.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", "),
            kp_names.join(", ")
        ));
        let mut order: Vec<usize> = (0..cams.len()).collect();
        order.sort_by(|&a, &b| cams[a].0.cmp(&cams[b].0));
        let mut names = vec![String::new(); cams.len()];
        for (slot, &i) in order.iter().enumerate() {
            names[i] = sorted[slot].clone();
        }
        names
    };
    Ok(cams
        .into_iter()
        .zip(names)
        .map(|((_, calib), name)| Source {
            name,
            calib,
            per_frame: None,
        })
        .collect())
}

/// Views from cameras.npz; names from the file, else the sorted keypoint folders (same count).
fn npz_sources(
    path: &Path,
    image_size: Option<[u32; 2]>,
    kp_names: &[String],
    warnings: &mut Vec<String>,
) -> Result<Vec<Source>> {
    let file = path.display().to_string();
    let c = CamerasNpz::read(path, image_size.map(|s| (s[0], s[1])))?;
    let names = match c.names.clone() {
        Some(n) => n,
        None if kp_names.len() == c.views() => {
            warnings.push(format!(
                "{file}: no view names; assuming the sorted keypoints2d folders [{}]",
                kp_names.join(", ")
            ));
            kp_names.to_vec()
        }
        None => {
            return Err(Error::invalid(
                &file,
                "names",
                format!(
                    "view names (the file has {} views and keypoints2d has {} folders)",
                    c.views(),
                    kp_names.len()
                ),
            ))
        }
    };
    let mut out = vec![];
    for (name, cams) in names.into_iter().zip(c.cameras) {
        let first = cams[0];
        if cams.iter().any(|k| k.intrinsics != first.intrinsics) {
            return Err(Error::invalid(
                &file,
                format!("intrins / dist of view {name}"),
                "the same intrinsics in every frame (per-frame intrinsics are not supported)",
            ));
        }
        out.push(Source {
            name,
            calib: first,
            per_frame: (cams.len() > 1).then(|| cams.iter().map(|k| k.pose).collect()),
        });
    }
    Ok(out)
}

/// Subfolder names of `dir`, sorted.
fn subdirs(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = vec![];
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, e))?;
        if e.path().is_dir() {
            if let Some(n) = e.file_name().to_str() {
                out.push(n.to_string());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Where a take's 2D keypoints come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum KeypointSource {
    /// OpenPose files, `<dir>/<cam>/%06d_keypoints.json`.
    Dir(PathBuf),
    /// The release's own 2D pose annotations.
    EgoPose(EgoPoseKind),
}

/// Which of the release's pose annotations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EgoPoseKind {
    /// `automatic/`: the dense pseudo-ground truth of the Ego4d pipeline.
    Automatic,
    /// `annotation/`: the sparse human-corrected annotation.
    Manual,
}

impl EgoPoseKind {
    /// The annotation folder.
    pub fn folder(self) -> &'static str {
        match self {
            EgoPoseKind::Automatic => "automatic",
            EgoPoseKind::Manual => "annotation",
        }
    }
}

/// The balance of the new camera matrix of the release's exo 2D annotations.
pub const EGO_POSE_BALANCE: f64 = 0.8;

/// Keypoints per view name and frame: the people of each frame.
type GivenKeypoints = BTreeMap<String, Vec<Vec<Keypoints67>>>;

/// Per exo camera and frame, one person from the 2D annotations of a body and a hand file (the
/// Aria camera left out).
fn ego_pose_keypoints(body: Option<&Path>, hand: Option<&Path>) -> Result<GivenKeypoints> {
    let mut out: GivenKeypoints = BTreeMap::new();
    for (path, part) in [(body, Part::Body), (hand, Part::Hand)] {
        let Some(path) = path else { continue };
        let a = Annotation::read(path, part)?;
        let map = part.keypoint_indices();
        for (&f, fa) in &a.frames {
            if f >= MAX_FRAMES {
                return Err(Error::invalid(
                    path.display(),
                    format!("frame {f}"),
                    format!("a frame number below {MAX_FRAMES}"),
                ));
            }
            for (cam, joints) in &fa.joints2d {
                if cam.to_ascii_lowercase().contains("aria") {
                    continue;
                }
                let seq = out.entry(cam.clone()).or_default();
                if seq.len() <= f {
                    seq.resize(f + 1, Vec::new());
                }
                if seq[f].is_empty() {
                    seq[f].push(crate::io::openpose::EMPTY);
                }
                for (j, k) in joints.iter().zip(&map) {
                    if let Some(j) = j {
                        if j.xy.iter().all(|v| v.is_finite()) {
                            seq[f][0][*k] = [j.xy[0], j.xy[1], 1.0];
                        }
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Most frames a take may have (about 39 hours at 30 fps).
pub const MAX_FRAMES: usize = 1 << 22;

/// The frame count rule: a take's frame count (from take.json, the cameras or 1 + the largest
/// keypoint file index) is at most [`MAX_FRAMES`] and at most 4 x the keypoint files of its
/// fullest view + 300, so missing frame files stay legal gaps (up to three quarters of a take,
/// or 10 s at 30 fps) but a stray file name or count cannot make a reader allocate for frames
/// that do not exist.
/// `files: None` (keypoints not read from files) leaves only the maximum.
pub fn check_frame_count(
    count: usize,
    files: Option<usize>,
    file: &str,
    field: &str,
) -> Result<()> {
    let (limit, why) = match files {
        Some(files) => (
            (4 * files + 300).min(MAX_FRAMES),
            format!("4 x the {files} keypoint files of the fullest view + 300, and at most {MAX_FRAMES}"),
        ),
        None => (MAX_FRAMES, "the most a take may have".to_string()),
    };
    if count > limit {
        return Err(Error::invalid(
            file,
            field,
            format!("a frame count of at most {limit} ({why}), found {count}"),
        ));
    }
    Ok(())
}

/// Fills per-frame poses for `frames` frames from a sparse map: each frame takes the nearest
/// earlier entry, frames before the first entry take the first.
fn fill_poses(map: &BTreeMap<usize, Pose>, frames: usize) -> Option<Vec<Pose>> {
    let first = *map.values().next()?;
    Some(
        (0..frames)
            .map(|f| map.range(..=f).next_back().map_or(first, |(_, p)| *p))
            .collect(),
    )
}

/// The warning for ground truth annotated past the take's `frames` frames, if any.
fn gt_past_warning(gt: &Option<GroundTruth>, frames: usize) -> Option<String> {
    let past = gt
        .as_ref()?
        .frames()
        .iter()
        .filter(|&&f| f >= frames)
        .count();
    (past > 0).then(|| {
        format!("ground truth: {past} annotated frames are past the take's {frames} frames")
    })
}

fn ground_truth(body: Option<PathBuf>, hand: Option<PathBuf>) -> Result<Option<GroundTruth>> {
    let (body, hand) = rayon::join(
        || body.map(|p| Annotation::read_3d(p, Part::Body)).transpose(),
        || hand.map(|p| Annotation::read_3d(p, Part::Hand)).transpose(),
    );
    let gt = GroundTruth {
        body: body?,
        hand: hand?,
    };
    Ok((gt.body.is_some() || gt.hand.is_some()).then_some(gt))
}

impl KeypointSpace {
    /// The keypoint space `spec` (take.json) describes for a view calibrated as `calib`; `view`
    /// names it in errors.
    pub fn from_spec(spec: &SpaceSpec, calib: &Camera, view: &str) -> Result<Self> {
        let i = &calib.intrinsics;
        match spec {
            SpaceSpec::Raw => Ok(KeypointSpace::Raw),
            SpaceSpec::Undistorted {
                balance,
                width,
                height,
            } => {
                let size = match (width, height) {
                    (Some(w), Some(h))
                        if i.width != i.height && w != h && (i.height > i.width) != (h > w) =>
                    {
                        (*h, *w) // keep the calibration's orientation (vertical GoPros)
                    }
                    (Some(w), Some(h)) => (*w, *h),
                    _ => (i.width, i.height),
                };
                let k = i.new_camera_matrix(*balance, Some(size)).ok_or_else(|| {
                    Error::invalid(
                        "take.json",
                        format!("keypoint_space of view {view}"),
                        "a camera whose new camera matrix exists (undistortion failed)",
                    )
                })?;
                Ok(KeypointSpace::Undistorted { intrinsics: k })
            }
            SpaceSpec::Pinhole { k, width, height } => {
                let m = nalgebra::Matrix3::from_fn(|r, c| k[r][c]);
                Ok(KeypointSpace::Undistorted {
                    intrinsics: Intrinsics::pinhole(&m, *width, *height),
                })
            }
        }
    }

    /// A raw pixel of the calibration `calib` in this space: undistorted through `calib`, then
    /// projected with the pinhole; `None` where the undistortion fails (at or past 90 degrees
    /// off axis).
    pub fn from_raw(&self, calib: &Intrinsics, uv: &Vector2<f64>) -> Option<Vector2<f64>> {
        match self {
            KeypointSpace::Raw => Some(*uv),
            KeypointSpace::Undistorted { intrinsics: k } => {
                let n = calib.undistort_point(uv)?;
                Some(Vector2::new(k.fx * n.x + k.cx, k.fy * n.y + k.cy))
            }
        }
    }
}

impl Take {
    /// Opens a take folder (see the module docs for the layout).
    pub fn open(dir: impl AsRef<Path>) -> Result<Take> {
        Self::open_with(dir, true)
    }

    /// Opens a take folder without its ground truth (`annotations/body.json`, `hand.json`,
    /// `smplh_gt.npz` are not read: triangulating or fitting does not use them, and on a long
    /// take they are the largest files).
    pub fn open_inputs(dir: impl AsRef<Path>) -> Result<Take> {
        Self::open_with(dir, false)
    }

    fn open_with(dir: impl AsRef<Path>, with_gt: bool) -> Result<Take> {
        let dir = dir.as_ref();
        if !dir.is_dir() {
            return Err(Error::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such take folder"),
            ));
        }
        let mut manifest = match opt_path(dir.join("take.json")) {
            Some(p) => TakeManifest::read(p)?,
            None => TakeManifest::default(),
        };
        let mut warnings = vec![];
        let (kp_dir, given) = match &manifest.keypoints {
            Some(f) => {
                let path = dir.join(f);
                if !path.is_file() {
                    return Err(Error::invalid(
                        "take.json",
                        "keypoints",
                        format!(
                            "an existing Caliscope xy_<TRACKER>.csv, {} is none",
                            path.display()
                        ),
                    ));
                }
                let layout = manifest.keypoint_layout.unwrap_or_default();
                let points = crate::io::caliscope_points::read_caliscope_points(&path, layout)?;
                if dir.join("keypoints2d").is_dir() {
                    warnings.push(format!(
                        "{}: keypoints2d/ is not read; take.json `keypoints` names {f}",
                        dir.display()
                    ));
                }
                if manifest.fps.is_none() {
                    manifest.fps = points.fps.map(|r| (r * 100.0).round() / 100.0);
                }
                (path, Some(points.views))
            }
            None => (dir.join("keypoints2d"), None),
        };
        let kp_names = match &given {
            Some(g) => g.keys().cloned().collect(),
            None if kp_dir.is_dir() => subdirs(&kp_dir)?,
            None => vec![],
        };
        let (sources, skipped, default_frames) =
            camera_sources(dir, &manifest, &kp_names, &mut warnings)?;
        let ann = dir.join("annotations");
        let head_times = head_times(dir, &manifest)?;
        let name = manifest.name.clone().unwrap_or_else(|| {
            dir.canonicalize()
                .ok()
                .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .unwrap_or_else(|| "take".to_string())
        });
        // The large files are read side by side: the ground-truth motion and the two annotation
        // files here, while the take itself is assembled (the trajectory beside the keypoints).
        let camera_pose = opt_path(ann.join("camera_pose.json"))
            .map(CameraPoses::read)
            .transpose()?;
        let parts = Parts {
            name,
            manifest_path: dir.join("take.json"),
            sources,
            skipped,
            camera_pose,
            keypoints_dir: kp_dir,
            given,
            strict: true,
            default_frames,
            trajectory: opt_path(dir.join("trajectory").join("closed_loop_trajectory.csv")),
            head_times,
            ground_truth: None,
            gt_motion: None,
            manifest,
            warnings,
            frames_dir: Some(dir.to_path_buf()),
        };
        let (take, (gt_motion, ground_truth)) = rayon::join(
            || Take::assemble(parts),
            || {
                rayon::join(
                    || {
                        opt_path(ann.join("smplh_gt.npz"))
                            .filter(|_| with_gt)
                            .map(Motion::load)
                            .transpose()
                    },
                    || match with_gt {
                        true => ground_truth(
                            opt_path(ann.join("body.json")),
                            opt_path(ann.join("hand.json")),
                        ),
                        false => Ok(None),
                    },
                )
            },
        );
        let mut take = take?;
        take.ground_truth = ground_truth?;
        take.gt_motion = gt_motion?;
        take.warnings
            .extend(gt_past_warning(&take.ground_truth, take.frames));
        Ok(take)
    }

    /// Opens a take of an Ego-Exo4D release at `root` by name or uid, with 2D keypoints from
    /// `keypoints_dir/<cam>/%06d_keypoints.json` (and an optional `keypoints_dir/take.json`
    /// manifest for the keypoint space, views, person selection, ...).
    ///
    /// Resolved through `takes.json`: cameras from `takes/<take>/trajectory/gopro_calibs.csv`
    /// (else the capture's `trajectory/`), the trajectory likewise, `captures/<capture>/
    /// timesync.csv` for frame times (frame k = row `timesync_start_idx + 1 + k`, +-1 frame
    /// caveat in [`crate::io::timesync`]), and `annotations/ego_pose/<split>/{body,hand}/
    /// annotation/<uid>.json` and `camera_pose/<uid>.json` from whichever split has them. The
    /// frame count is `timesync_end_idx - timesync_start_idx - 1`. Views are the calibrated
    /// cameras that have keypoints; the others are reported as warnings.
    pub fn open_egoexo(
        root: impl AsRef<Path>,
        take_name_or_uid: &str,
        keypoints_dir: impl AsRef<Path>,
    ) -> Result<Take> {
        Self::open_egoexo_with(
            root,
            take_name_or_uid,
            &KeypointSource::Dir(keypoints_dir.as_ref().to_path_buf()),
        )
    }

    /// [`Take::open_egoexo`] with the 2D keypoints from `source`: a folder of OpenPose files, or
    /// the release's own body and hand pose annotations ([`KeypointSource::EgoPose`]: the
    /// `annotation2D` of `annotations/ego_pose/<split>/{body,hand}/{automatic,annotation}/
    /// <uid>.json` as observations of confidence 1, COCO-17 body and 21 points per hand in the
    /// 67-point layout, exo cameras only, in the undistorted new-K pixels of each camera's
    /// calibration at balance 0.8; one person per frame).
    pub fn open_egoexo_with(
        root: impl AsRef<Path>,
        take_name_or_uid: &str,
        source: &KeypointSource,
    ) -> Result<Take> {
        let root = root.as_ref();
        let kp_dir = match source {
            KeypointSource::Dir(d) => d.clone(),
            KeypointSource::EgoPose(_) => PathBuf::new(),
        };
        let takes_path = root.join("takes.json");
        let takes = read_takes(&takes_path)?;
        let info = find_take(&takes, take_name_or_uid, &takes_path.display().to_string())?;
        let take_dir = root.join(&info.root_dir);
        let capture_dir = info
            .capture_name
            .as_ref()
            .map(|c| root.join("captures").join(c));
        let in_take_or_capture = |rel: &str| {
            opt_path(take_dir.join("trajectory").join(rel)).or_else(|| {
                capture_dir
                    .as_ref()
                    .and_then(|c| opt_path(c.join("trajectory").join(rel)))
            })
        };
        let calib = in_take_or_capture("gopro_calibs.csv").ok_or_else(|| {
            Error::invalid(
                take_dir.display(),
                "trajectory/gopro_calibs.csv",
                "the exo calibration in the take or its capture folder",
            )
        })?;
        let mut manifest = match opt_path(kp_dir.join("take.json")) {
            Some(p) if matches!(source, KeypointSource::Dir(_)) => TakeManifest::read(p)?,
            _ => TakeManifest::default(),
        };
        if let Some(f) = &manifest.keypoints {
            return Err(Error::invalid(
                kp_dir.join("take.json").display(),
                "keypoints",
                format!("no `keypoints` file ({f}) with --egoexo: the release take's keypoints are the folders of --keypoints"),
            ));
        }
        let mut warnings = vec![];
        let (sources, skipped) = gopro_sources(&calib, &mut warnings)?;
        let annotation = |kind: &str| {
            ["train", "val", "test"].iter().find_map(|split| {
                opt_path(
                    root.join("annotations/ego_pose")
                        .join(split)
                        .join(kind)
                        .join(format!("{}.json", info.take_uid)),
                )
            })
        };
        let given = match source {
            KeypointSource::Dir(_) => None,
            KeypointSource::EgoPose(kind) => {
                let folder = kind.folder();
                let (body, hand) = (
                    annotation(&format!("body/{folder}")),
                    annotation(&format!("hand/{folder}")),
                );
                if body.is_none() && hand.is_none() {
                    return Err(Error::invalid(
                        root.display(),
                        format!(
                            "annotations/ego_pose/<split>/{{body,hand}}/{folder}/{}.json",
                            info.take_uid
                        ),
                        format!("the take's {folder} pose annotations (none in any split)"),
                    ));
                }
                manifest.keypoint_space = Some(SpaceSpec::Undistorted {
                    balance: EGO_POSE_BALANCE,
                    width: None,
                    height: None,
                });
                Some(ego_pose_keypoints(body.as_deref(), hand.as_deref())?)
            }
        };
        let timesync = capture_dir
            .as_ref()
            .and_then(|c| opt_path(c.join("timesync.csv")));
        let head_times = match (&manifest.head_timestamps_ns, &manifest.timesync) {
            (Some(t), _) => HeadTimes::Given(t.clone()),
            (None, Some(ts)) => HeadTimes::FromTimesync {
                table: Timesync::read(timesync.as_ref().ok_or_else(|| {
                    Error::invalid(root.display(), "captures/<capture>/timesync.csv", "present")
                })?)?,
                aria: ts.aria.clone(),
                start_idx: ts.start_idx,
            },
            (None, None) => match (&timesync, info.timesync_start_idx) {
                (Some(p), Some(start_idx)) => HeadTimes::FromTimesync {
                    table: Timesync::read(p)?,
                    aria: info.aria_camera(),
                    start_idx,
                },
                _ => HeadTimes::ByFps,
            },
        };
        Take::assemble(Parts {
            name: manifest
                .name
                .clone()
                .unwrap_or_else(|| info.take_name.clone()),
            manifest_path: kp_dir.join("take.json"),
            sources,
            skipped,
            camera_pose: annotation("camera_pose")
                .map(CameraPoses::read)
                .transpose()?,
            keypoints_dir: kp_dir,
            given,
            strict: false,
            default_frames: info.frame_count(),
            trajectory: in_take_or_capture("closed_loop_trajectory.csv"),
            head_times,
            ground_truth: ground_truth(
                annotation("body/annotation"),
                annotation("hand/annotation"),
            )?,
            gt_motion: None,
            manifest,
            warnings,
            frames_dir: None,
        })
    }

    /// Picks the views, reads the keypoints and builds the head track.
    fn assemble(mut p: Parts) -> Result<Take> {
        let kp_names = if let Some(g) = &p.given {
            g.keys().cloned().collect()
        } else if p.keypoints_dir.is_dir() {
            subdirs(&p.keypoints_dir)?
        } else {
            vec![]
        };
        let pose_only = p.add_camera_pose_views(&kp_names);
        let names = p.select_views(&kp_names)?;
        let frames = p.frame_count(&names)?;
        let person = p.manifest.person.unwrap_or_default();
        let fps = match (p.manifest.fps, &p.frames_dir) {
            (Some(f), _) => f,
            (None, None) => DEFAULT_FPS,
            (None, Some(dir)) => {
                let from_video = names.iter().find_map(|n| {
                    let src = crate::io::frames::FrameSource::find(dir, n)?;
                    let fps = src.info().ok()?.fps?;
                    Some((fps, src.path().display().to_string()))
                });
                match from_video {
                    Some((f, _)) => f,
                    None => {
                        p.warnings.push(format!(
                            "no fps in take.json and no video that tells it: assuming {DEFAULT_FPS} fps"
                        ));
                        DEFAULT_FPS
                    }
                }
            }
        };
        let body_layout = p.manifest.keypoint_layout.unwrap_or_default();
        // The trajectory (one large file) is read beside the views' keypoint files.
        // Each view's keypoints: given, or read from its folder.
        let traj_file = p.trajectory.take();
        let mut given = p.given.take();
        let kp_dir = &p.keypoints_dir;
        let (traj, seqs) = rayon::join(
            || traj_file.map(Trajectory::read).transpose(),
            || -> Vec<Result<openpose::KeypointSequence>> {
                names
                    .iter()
                    .map(|n| match &mut given {
                        Some(g) => Ok(openpose::sequence(g.remove(n).unwrap_or_default(), frames)),
                        None => openpose::read_dir(kp_dir.join(n), Some(frames), body_layout),
                    })
                    .collect()
            },
        );
        let head = match traj? {
            Some(traj) => {
                let times = std::mem::replace(&mut p.head_times, HeadTimes::ByFps);
                Some(head_track(&traj, times, frames, fps, &mut p.warnings)?)
            }
            None => None,
        };
        if person == PersonSelect::Head && head.is_none() {
            return Err(Error::invalid(
                "take.json",
                "person",
                "a head track (trajectory/closed_loop_trajectory.csv) for the \"head\" selection",
            ));
        }
        let keypoints = Array4::<f32>::zeros((names.len(), frames, NUM_KEYPOINTS, 3));
        let mut views = Vec::with_capacity(names.len());
        let mut people = Vec::with_capacity(names.len());
        for (n, seq) in names.iter().zip(seqs) {
            let view = p.view(n, frames, pose_only.contains(n))?;
            let seq = seq?;
            views.push(view);
            if seq.sanitized > 0 {
                p.warnings.push(format!(
                    "{n}: {} keypoint confidences were NaN or outside [0, 1]; set to 0 or clamped",
                    seq.sanitized
                ));
            }
            if seq.beyond > 0 {
                p.warnings.push(format!(
                    "{n}: {} keypoint files at or past frame {frames} ignored",
                    seq.beyond
                ));
            }
            people.push(seq.people);
        }
        p.warnings.extend(gt_past_warning(&p.ground_truth, frames));
        Ok(Take {
            name: p.name,
            fps,
            frames,
            views,
            keypoints,
            people,
            person,
            wearer_check: p.manifest.wearer_check.unwrap_or(true),
            head,
            ground_truth: p.ground_truth,
            gt_motion: p.gt_motion,
            warnings: p.warnings,
            body_layout,
            detector: p
                .manifest
                .detector
                .filter(|&d| d != crate::io::manifest::Detector::Auto),
            sync: p.manifest.sync.clone().unwrap_or(match p.frames_dir {
                Some(_) => SyncSpec::Mode(SyncMode::Auto),
                None => SyncSpec::Mode(SyncMode::Off),
            }),
            time_offsets: vec![],
        })
    }

    /// Adds a warning naming the views whose detections are the same in every frame of a take
    /// of three or more frames: one frame's detections repeated (Pose2Sim's static demo ships
    /// its OpenPose files so). Such a take has nothing that moves, so the fit has no temporal
    /// context, whatever its frame count says (the keypoint calibration's default, for one,
    /// counts frames). Call it once the people are selected.
    pub fn warn_repeated_frames(&mut self) {
        let t_n = self.frames;
        if t_n < 3 {
            return;
        }
        let same = |a: f32, b: f32| a == b || (a.is_nan() && b.is_nan());
        let kp = &self.keypoints;
        let repeated: Vec<&str> = (0..self.views.len())
            .filter(|&v| {
                let seen = kp.slice(ndarray::s![v, .., .., 2]).iter().any(|&c| c > 0.0);
                seen && (1..t_n).all(|t| {
                    let (a, b) = (
                        kp.slice(ndarray::s![v, t, .., ..]),
                        kp.slice(ndarray::s![v, t - 1, .., ..]),
                    );
                    a.iter().zip(b.iter()).all(|(&x, &y)| same(x, y))
                })
            })
            .map(|v| self.views[v].name.as_str())
            .collect();
        if !repeated.is_empty() {
            let w = format!(
                "{}: the detections are the same in all {t_n} frames (one frame's, repeated): nothing moves, so the fit has no temporal context",
                repeated.join(", ")
            );
            self.warnings.push(w);
        }
    }

    /// This take without view `h` (its camera, keypoints and people), for holding it out.
    pub fn without_view(&self, h: usize) -> Take {
        let keep: Vec<usize> = (0..self.views.len()).filter(|&v| v != h).collect();
        let mut t = self.clone();
        t.views = keep.iter().map(|&v| self.views[v].clone()).collect();
        t.people = keep.iter().map(|&v| self.people[v].clone()).collect();
        t.keypoints = self.keypoints.select(ndarray::Axis(0), &keep);
        if !self.time_offsets.is_empty() {
            t.time_offsets = keep.iter().map(|&v| self.time_offsets[v]).collect();
        }
        t
    }

    /// Sets the selected person of `view` at `frame` (all confidences 0 for nobody).
    pub fn set_person(&mut self, view: usize, frame: usize, k: &Keypoints67) {
        for (j, pt) in k.iter().enumerate() {
            for (c, x) in pt.iter().enumerate() {
                self.keypoints[[view, frame, j, c]] = *x as f32;
            }
        }
    }

    /// The observation camera of `view` at `frame` (see [`View::camera`]). Panics if `view` is
    /// out of range.
    pub fn camera(&self, view: usize, frame: usize) -> Camera {
        self.views[view].camera(frame)
    }

    /// The index of the view called `name`.
    pub fn view_index(&self, name: &str) -> Option<usize> {
        self.views.iter().position(|v| v.name == name)
    }

    /// Share of body (BODY_25) and hand (2 x 21) keypoints with confidence > 0 in `view`.
    pub fn coverage(&self, view: usize) -> (f64, f64) {
        let k = self.keypoints.index_axis(ndarray::Axis(0), view);
        let (mut body, mut hand) = (0usize, 0usize);
        for t in 0..self.frames {
            for j in 0..NUM_KEYPOINTS {
                if k[[t, j, 2]] > 0.0 {
                    if j < kp::LEFT_HAND {
                        body += 1;
                    } else {
                        hand += 1;
                    }
                }
            }
        }
        let share = |n: usize, per: usize| {
            if self.frames == 0 {
                0.0
            } else {
                n as f64 / (per * self.frames) as f64
            }
        };
        (
            share(body, kp::LEFT_HAND),
            share(hand, NUM_KEYPOINTS - kp::LEFT_HAND),
        )
    }

    /// A human-readable summary (what `ehm-gpu info --take` prints).
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "take {}: {} frames at {} fps ({:.1} s), {} views",
            self.name,
            self.frames,
            self.fps,
            self.frames as f64 / self.fps,
            self.views.len()
        );
        for (i, v) in self.views.iter().enumerate() {
            let c = &v.calib.intrinsics;
            let space = match v.space {
                KeypointSpace::Raw => "raw pixels".to_string(),
                KeypointSpace::Undistorted { intrinsics: k } => format!(
                    "undistorted pinhole {}x{} (fx {:.1}, fy {:.1})",
                    k.width, k.height, k.fx, k.fy
                ),
            };
            let (body, hand) = self.coverage(i);
            let _ = writeln!(
                s,
                "  {:<8} {:<8} {}x{}  keypoints: {}{}; body {:.1}%, hands {:.1}%",
                v.name,
                model_name(&c.distortion),
                c.width,
                c.height,
                space,
                if v.per_frame.is_some() {
                    ", per-frame extrinsics"
                } else {
                    ""
                },
                100.0 * body,
                100.0 * hand
            );
        }
        match &self.head {
            Some(h) => {
                let n = h.iter().flatten().count();
                let _ = writeln!(s, "head track: {n}/{} frames", self.frames);
            }
            None => s.push_str("head track: none\n"),
        }
        match &self.ground_truth {
            Some(gt) => {
                let [(bf, bj), (hf, hj)] = gt.counts();
                let _ = writeln!(
                    s,
                    "ground truth: {} frames; body {bf} frames, {bj} joints; hands {hf} frames, {hj} joints",
                    gt.frames().len()
                );
            }
            None => s.push_str("ground truth: none\n"),
        }
        if let Some(m) = &self.gt_motion {
            let _ = writeln!(s, "ground-truth motion: {} frames", m.frames());
        }
        for w in &self.warnings {
            let _ = writeln!(s, "warning: {w}");
        }
        s
    }
}

fn model_name(d: &Distortion) -> &'static str {
    match d {
        Distortion::None => "pinhole",
        Distortion::Fisheye(_) => "KB4",
        Distortion::RadTan(_) => "radtan",
    }
}

/// How a take folder's frames are timed for the head track: take.json `head_timestamps_ns`,
/// else its `timesync` mapping into timesync.csv, else by fps.
fn head_times(dir: &Path, manifest: &TakeManifest) -> Result<HeadTimes> {
    Ok(if let Some(t) = &manifest.head_timestamps_ns {
        HeadTimes::Given(t.clone())
    } else if let Some(ts) = &manifest.timesync {
        HeadTimes::FromTimesync {
            table: Timesync::read(dir.join("timesync.csv"))?,
            aria: ts.aria.clone(),
            start_idx: ts.start_idx,
        }
    } else {
        HeadTimes::ByFps
    })
}

/// The head track of a take folder (with its take.json `manifest`) for `frames` frames at
/// `fps` (where frames are timed by fps), when it has `trajectory/closed_loop_trajectory.csv`,
/// whether or not it has keypoints yet (the detect stage places the wearer's first crop with
/// it). With take.json `head_timestamps_ns`, as many frames as it lists.
pub fn head_track_of(
    dir: &Path,
    manifest: &TakeManifest,
    frames: usize,
    fps: f64,
) -> Result<Option<Vec<Option<[f64; 3]>>>> {
    let Some(traj) = opt_path(dir.join("trajectory").join("closed_loop_trajectory.csv")) else {
        return Ok(None);
    };
    let times = head_times(dir, manifest)?;
    let frames = match &times {
        HeadTimes::Given(t) => t.len(),
        _ => frames,
    };
    let traj = Trajectory::read(traj)?;
    head_track(&traj, times, frames, fps, &mut vec![]).map(Some)
}

/// The head position per frame from the trajectory and the frames' device times.
fn head_track(
    traj: &Trajectory,
    times: HeadTimes,
    frames: usize,
    fps: f64,
    warnings: &mut Vec<String>,
) -> Result<Vec<Option<[f64; 3]>>> {
    let ts: Vec<Option<i64>> = match times {
        HeadTimes::Given(t) => {
            if t.len() != frames {
                return Err(Error::invalid(
                    "take.json",
                    "head_timestamps_ns",
                    format!("{frames} timestamps (one per frame), found {}", t.len()),
                ));
            }
            t
        }
        HeadTimes::FromTimesync {
            table,
            aria,
            start_idx,
        } => {
            let aria = match aria {
                Some(a) => a,
                None => match table.aria_cameras().as_slice() {
                    [one] => one.clone(),
                    other => {
                        return Err(Error::invalid(
                            &table.file,
                            "aria camera",
                            format!(
                                "exactly one <aria>_214-1_capture_timestamp_ns column, found [{}]",
                                other.join(", ")
                            ),
                        ))
                    }
                },
            };
            table.frame_timestamps_ns(&aria, start_idx, frames)?
        }
        HeadTimes::ByFps => {
            let Some(first) = traj.samples.first() else {
                return Ok(vec![None; frames]);
            };
            warnings.push(format!(
                "head track: no frame timestamps; frame k mapped to the first trajectory sample + k / {fps} s"
            ));
            let t0 = first.timestamp_ns();
            (0..frames)
                .map(|k| Some(t0.saturating_add((k as f64 * 1e9 / fps).round() as i64)))
                .collect()
        }
    };
    Ok(ts
        .into_iter()
        .map(|t| {
            t.and_then(|t| traj.nearest_within(t, HEAD_MAX_GAP_NS))
                .map(|s| s.head())
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn undistorted_space_keeps_the_calibration_orientation() {
        let portrait = Camera {
            intrinsics: Intrinsics {
                width: 2160,
                height: 3840,
                fx: 1800.0,
                fy: 1800.0,
                cx: 1080.0,
                cy: 1920.0,
                distortion: Distortion::Fisheye([0.03, -0.01, 0.002, -0.0005]),
            },
            pose: Pose::identity(),
        };
        let spec = SpaceSpec::Undistorted {
            balance: 0.8,
            width: Some(1920),
            height: Some(1080),
        };
        let KeypointSpace::Undistorted { intrinsics } =
            KeypointSpace::from_spec(&spec, &portrait, "cam01").unwrap()
        else {
            panic!("undistorted")
        };
        assert_eq!((intrinsics.width, intrinsics.height), (1080, 1920));
        assert_eq!(intrinsics.distortion, Distortion::None);
    }

    #[test]
    fn sparse_poses_are_held() {
        let at = |x: f64| Pose {
            r: nalgebra::Matrix3::identity(),
            t: Vector3::new(x, 0.0, 0.0),
        };
        let m: BTreeMap<usize, Pose> = [(2, at(2.0)), (4, at(4.0))].into();
        let xs: Vec<f64> = fill_poses(&m, 6).unwrap().iter().map(|p| p.t.x).collect();
        assert_eq!(xs, [2.0, 2.0, 2.0, 2.0, 4.0, 4.0]);
        assert!(fill_poses(&BTreeMap::new(), 3).is_none());
    }

    /// A Caliscope project opens as a take: its camera_array.toml found, its points CSV named by
    /// take.json `keypoints`, the views `cam_<id>`, the frame rate from the clocks (take.json's
    /// wins), keypoints2d/ beside it ignored with a warning, a missing CSV named.
    #[test]
    fn opens_a_caliscope_project() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let cam = |id: usize, tx: f64| {
            format!(
                "[cameras.{id}]\ncam_id = {id}\nsize = [1280, 720]\n\
                 matrix = [[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]]\n\
                 distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\ntranslation = [{tx}, 0.0, 3.0]\n\
                 rotation = [0.0, 0.0, 0.0]\n\n"
            )
        };
        std::fs::write(d.join("camera_array.toml"), cam(0, 0.5) + &cam(1, -0.5)).unwrap();
        let mut xy =
            String::from("sync_index,cam_id,frame_index,frame_time,point_id,img_loc_x,img_loc_y\n");
        for f in 0..20 {
            for c in 0..2 {
                xy += &format!(
                    "{f},{c},{f},{},0,{},300\n",
                    5.0 + f as f64 / 25.0,
                    600 + 10 * c
                );
            }
        }
        std::fs::create_dir_all(d.join("rec")).unwrap();
        std::fs::write(d.join("rec/xy_POSE.csv"), xy).unwrap();
        std::fs::create_dir_all(d.join("keypoints2d")).unwrap();
        let manifest = |extra: &str| {
            std::fs::write(
                d.join("take.json"),
                format!(
                    r#"{{"keypoints": "rec/xy_POSE.csv", "keypoint_layout": "blazepose33"{extra}}}"#
                ),
            )
            .unwrap()
        };
        manifest("");
        let take = Take::open(d).unwrap();
        let names: Vec<&str> = take.views.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["cam_0", "cam_1"]);
        assert_eq!(take.frames, 20);
        assert_eq!(take.fps, 25.0);
        assert_eq!(take.people[1][3][0][kp::NOSE], [610.0, 300.0, 1.0]);
        assert!(
            take.warnings
                .iter()
                .any(|w| w.contains("keypoints2d/ is not read")),
            "{:?}",
            take.warnings
        );
        manifest(r#", "fps": 50"#);
        assert_eq!(Take::open(d).unwrap().fps, 50.0);
        std::fs::write(
            d.join("take.json"),
            r#"{"keypoints": "rec/xy_HOLISTIC.csv", "keypoint_layout": "blazepose33"}"#,
        )
        .unwrap();
        let e = Take::open(d).unwrap_err().to_string();
        assert!(
            e.contains("keypoints") && e.contains("xy_HOLISTIC.csv"),
            "{e}"
        );
    }
}
