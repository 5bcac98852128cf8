//! `take.json`, the optional manifest of a take folder: what the files alone do not say.
//!
//! ```json
//! {
//!   "name": "demo", "fps": 30.0, "frames": 120,
//!   "views": ["cam01", "cam02"],
//!   "keypoint_space": "raw",
//!   "view_keypoint_space": { "cam02": { "undistorted": { "balance": 0.8, "width": 1920, "height": 1080 } } },
//!   "person": "highest_confidence",
//!   "head_timestamps_ns": [1000000, 34333333, null],
//!   "timesync": { "aria": "aria01", "start_idx": 6372 },
//!   "image_size": [1920, 1080]
//! }
//! ```
//! Every key is optional; unknown keys are an error (they are usually typos).
//! - `keypoint_space`: `"raw"` (distorted pixels of the calibrated camera at its image size),
//!   `{"undistorted": {"balance": b, "width": w, "height": h}}` (pinhole pixels of the OpenCV new
//!   camera matrix with balance b, scaled to w x h; a portrait camera swaps a landscape w x h; the
//!   size defaults to the calibration's) or `{"pinhole": {"K": [[..],[..],[..]], "width": w,
//!   "height": h}}` (pinhole pixels of the given K). `view_keypoint_space` overrides it per view.
//! - `person`: `"highest_confidence"`, `{"index": n}`, `{"nearest": [x, y]}`, `"consensus"` (the
//!   person the views agree on, without a head track; [`PersonSelect::Consensus`]) or `"head"`
//!   (per view and frame the person nearest the Aria head projected into the view; needs the
//!   trajectory; see [`PersonSelect::Head`]).
//! - `head_timestamps_ns`: per frame the Aria device time of the frame (null where unknown);
//!   `timesync`: read them from `timesync.csv` instead (frame k = row `start_idx + 1 + k`,
//!   column `<aria>_214-1_capture_timestamp_ns`; `aria` defaults to the file's only Aria camera).
//! - `image_size`: the image size of cameras that carry none (`cameras.npz` without
//!   `image_size`, camera_pose-only views).
//! - `keypoint_layout`: `"body25"` (default), `"body25b"` (OpenPose BODY_25B), `"halpe26"`
//!   (HALPE_26: AlphaPose, RTMPose, Pose2Sim's default), `"coco17"` or `"coco133"`
//!   (COCO-WholeBody): how `pose_keypoints_2d` arrays are ordered, which their length cannot
//!   always tell ([`crate::io::keypoint_layout`]).
//! - `calibration`: the cameras' file relative to the take folder: a Pose2Sim `Calib*.toml`
//!   ([`crate::io::pose2sim_calib`]), a `gopro_calibs.csv` or a `cameras.npz`.
//! - `sync`: `"auto"` (the default for a take folder: find views whose clocks are off from their
//!   own keypoints, [`crate::sync`]), `"off"`, or the offsets in frames, `{"cam03": 3.5}` (a
//!   view's frame t + offset shows what the other views show at frame t; views not named keep 0).
//! - `detector`: which detector made the keypoints (`"paper"`, `"openpose"`, `"vitpose"`,
//!   `"mediapipe"`; `"auto"` is the same as leaving it out): `--detector auto` then takes its
//!   defaults ([`crate::confidence`]) instead of guessing from the confidences. `ehm-gpu detect`
//!   writes `"mediapipe"` into the take.json it creates when its body model is MediaPipe's.

use crate::error::{Error, Result};
use crate::io::camera_pose::check_k;
use crate::io::json::{read_json, write_json, At};
use crate::io::openpose::PersonSelect;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Which detector made a take's keypoints (take.json `detector`, `--detector`); its defaults are
/// [`crate::confidence`]'s.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize, Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Detector {
    /// Chosen from the take: its take.json `detector`, its layout, else its confidences.
    #[default]
    Auto,
    /// The Ego-Exo4D-HM pipeline's thresholds.
    Paper,
    /// OpenPose (BODY_25, BODY_25B, COCO).
    Openpose,
    /// ViTPose and other heatmap detectors trained on COCO.
    Vitpose,
    /// MediaPipe pose and hand landmarks.
    Mediapipe,
}

/// How a view's keypoint pixel coordinates relate to its calibrated camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum SpaceSpec {
    /// Distorted pixels of the calibrated camera.
    Raw,
    /// Pinhole pixels of the new camera matrix with `balance`, scaled to `width` x `height`.
    Undistorted {
        /// OpenCV balance in [0, 1] (the paper uses 0.8).
        balance: f64,
        /// Image width (default: the calibration's).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        width: Option<u32>,
        /// Image height (default: the calibration's).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        height: Option<u32>,
    },
    /// Pinhole pixels of a given K.
    Pinhole {
        /// The 3x3 matrix, row-major.
        #[serde(rename = "K")]
        k: [[f64; 3]; 3],
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
}

/// Where the head track's frame timestamps come from in `timesync.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimesyncSpec {
    /// The Aria camera id (default: the only one in the file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aria: Option<String>,
    /// The take's `timesync_start_idx`.
    pub start_idx: usize,
}

/// Whether the views' clocks are to be aligned, and how.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SyncMode {
    /// Estimate each view's time offset from the keypoints; apply those that clearly help.
    Auto,
    /// The views are synchronised as they are.
    Off,
}

/// take.json `sync`: a mode, or the views' time offsets in frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SyncSpec {
    /// Estimate or leave as is.
    Mode(SyncMode),
    /// Given offsets per view name, in frames.
    Offsets(BTreeMap<String, f64>),
}

/// The manifest; every field is optional.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TakeManifest {
    /// Take name (default: the folder name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Frame rate (default 30).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// Frame count (default: from the cameras or the keypoint files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
    /// The views to use, in this order (default: every calibrated camera).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub views: Option<Vec<String>>,
    /// Keypoint space of every view (default raw).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoint_space: Option<SpaceSpec>,
    /// Per-view overrides of `keypoint_space`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub view_keypoint_space: BTreeMap<String, SpaceSpec>,
    /// Which person to keep from multi-person keypoint files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub person: Option<PersonSelect>,
    /// With `person: "head"`, check each view's pick against the other views (default true).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wearer_check: Option<bool>,
    /// Per-frame Aria device time for the head track.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head_timestamps_ns: Option<Vec<Option<i64>>>,
    /// Head-track timestamps from timesync.csv.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timesync: Option<TimesyncSpec>,
    /// Image size (width, height) for cameras that carry none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<[u32; 2]>,
    /// The body layout of the pose arrays (default BODY_25).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoint_layout: Option<crate::io::openpose::BodyLayout>,
    /// The calibration file, relative to the take folder (a Pose2Sim `.toml`, a
    /// `gopro_calibs.csv` or a `cameras.npz`; default: the usual places).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
    /// How the views' clocks are aligned (default auto).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sync: Option<SyncSpec>,
    /// The 2D keypoints as one Caliscope `xy_<TRACKER>.csv`, relative to the take folder, instead
    /// of keypoints2d/ (crate::io::caliscope_points).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<String>,
    /// Which detector made the keypoints (default: unknown, `auto` decides).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector: Option<Detector>,
}

const KEYS: [&str; 16] = [
    "name",
    "fps",
    "frames",
    "views",
    "keypoint_space",
    "view_keypoint_space",
    "person",
    "wearer_check",
    "head_timestamps_ns",
    "timesync",
    "image_size",
    "keypoint_layout",
    "calibration",
    "sync",
    "keypoints",
    "detector",
];

/// A non-blank file name (relative to the take folder).
fn file_name(a: At<'_>) -> Result<String> {
    let s: String = a.de()?;
    if s.trim().is_empty() {
        return Err(a.wrong("a file name"));
    }
    Ok(s)
}

fn check_space(s: &SpaceSpec, at: &At) -> Result<()> {
    match s {
        SpaceSpec::Raw => Ok(()),
        SpaceSpec::Undistorted {
            balance,
            width,
            height,
        } => {
            if !(0.0..=1.0).contains(balance) {
                return Err(at.err(format!("a balance in [0, 1], found {balance}")));
            }
            if *width == Some(0) || *height == Some(0) || width.is_some() != height.is_some() {
                return Err(at.err("both a positive width and height, or neither"));
            }
            Ok(())
        }
        SpaceSpec::Pinhole { k, width, height } => {
            if *width == 0 || *height == 0 {
                return Err(at.err("a positive width and height"));
            }
            let m = nalgebra::Matrix3::from_fn(|i, j| k[i][j]);
            check_k(&m, |e| at.err(format!("K: {e}")))
        }
    }
}

impl TakeManifest {
    /// Reads and validates `take.json`; errors name the key.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let v = read_json(path)?;
        let file = path.display().to_string();
        let root = At::root(&file, &v);
        root.each_entry(|k, a| {
            if KEYS.contains(&k) {
                Ok(())
            } else {
                Err(a.err(format!("one of the keys [{}]", KEYS.join(", "))))
            }
        })?;
        let m = TakeManifest {
            name: root.opt("name", |a| a.de())?,
            fps: root.opt("fps", |a| {
                let f = a.f64()?;
                if f > 0.0 {
                    Ok(f)
                } else {
                    Err(a.wrong("a positive frame rate"))
                }
            })?,
            frames: root.opt("frames", |a| a.usize())?,
            views: root.opt("views", |a| a.de())?,
            keypoint_space: root.opt("keypoint_space", |a| {
                let s = a.de()?;
                check_space(&s, &a)?;
                Ok(s)
            })?,
            view_keypoint_space: root
                .opt("view_keypoint_space", |a| {
                    let mut m = BTreeMap::new();
                    a.each_entry(|view, s| {
                        let sp = s.de()?;
                        check_space(&sp, &s)?;
                        m.insert(view.to_string(), sp);
                        Ok(())
                    })?;
                    Ok(m)
                })?
                .unwrap_or_default(),
            person: root.opt("person", |a| a.de())?,
            wearer_check: root.opt("wearer_check", |a| a.de())?,
            head_timestamps_ns: root.opt("head_timestamps_ns", |a| a.de())?,
            timesync: root.opt("timesync", |a| a.de())?,
            image_size: root.opt("image_size", |a| {
                let s: [u32; 2] = a.de()?;
                if s[0] == 0 || s[1] == 0 {
                    return Err(a.wrong("a positive [width, height]"));
                }
                Ok(s)
            })?,
            keypoint_layout: root.opt("keypoint_layout", |a| a.de())?,
            calibration: root.opt("calibration", file_name)?,
            sync: root.opt("sync", |a| {
                let s: SyncSpec = a.de()?;
                if let SyncSpec::Offsets(m) = &s {
                    if let Some((view, o)) = m.iter().find(|(_, o)| !o.is_finite()) {
                        return Err(
                            a.err(format!("finite offsets in frames, found {o} for {view}"))
                        );
                    }
                }
                Ok(s)
            })?,
            keypoints: root.opt("keypoints", file_name)?,
            detector: root.opt("detector", |a| a.de())?,
        };
        if let Some(v) = &m.views {
            if let Some(d) = v.iter().enumerate().find(|(i, n)| v[..*i].contains(n)) {
                return Err(Error::invalid(
                    &file,
                    "views",
                    format!("distinct view names, found {:?} twice", d.1),
                ));
            }
        }
        Ok(m)
    }

    /// Writes `take.json` (pretty-printed, absent fields left out).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let v =
            serde_json::to_value(self).map_err(|e| Error::io(path, std::io::Error::other(e)))?;
        write_json(path, &v, true)
    }

    /// The keypoint space of view `name`.
    pub fn space_of(&self, name: &str) -> SpaceSpec {
        self.view_keypoint_space
            .get(name)
            .or(self.keypoint_space.as_ref())
            .cloned()
            .unwrap_or(SpaceSpec::Raw)
    }
}
