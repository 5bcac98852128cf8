//! `takes.json` of an Ego-Exo4D release (spec/egoexo4d.md section 1.2): only the fields ehm-gpu
//! needs are read; unknown fields are ignored and optional ones may be missing.

use crate::error::{Error, Result};
use crate::io::json::{read_json, write_json, At};
use crate::io::timesync;
use serde_json::{json, Map, Value};
use std::path::Path;

/// A camera of the take's capture.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureCamera {
    /// Camera id, e.g. `aria01`, `cam01`.
    pub cam_id: String,
    /// Whether this is the wearer's (ego) camera.
    pub is_ego: bool,
    /// `aria`, `hero10`, ...
    pub device_type: Option<String>,
}

/// One take of `takes.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct TakeInfo {
    /// Take uid.
    pub take_uid: String,
    /// Take name, e.g. `cmu_bike01_5`.
    pub take_name: String,
    /// Take folder relative to the release root (default `takes/<take_name>`).
    pub root_dir: String,
    /// Capture name (`capture.capture_name`, else top-level `capture_name`).
    pub capture_name: Option<String>,
    /// First timesync row of the take (exclusive; frame 0 is the next row).
    pub timesync_start_idx: Option<usize>,
    /// Last timesync row of the take (exclusive).
    pub timesync_end_idx: Option<usize>,
    /// Keys of `frame_aligned_videos` (camera ids, plus `collage`, `best_exo`).
    pub frame_aligned_videos: Vec<String>,
    /// Cameras of the capture.
    pub cameras: Vec<CaptureCamera>,
    /// The best exo camera id.
    pub best_exo: Option<String>,
}

impl TakeInfo {
    fn parse(a: At) -> Result<Self> {
        let opt_str = |k: &str| a.opt(k, |v| v.str().map(str::to_string));
        let take_name = a.key("take_name", |v| v.str().map(str::to_string))?;
        let capture = a.opt("capture", |c| {
            let name = c.opt("capture_name", |v| v.str().map(str::to_string))?;
            let mut cams = vec![];
            c.opt("cameras", |l| {
                l.each_item(|_, cam| {
                    cams.push(CaptureCamera {
                        cam_id: cam.key("cam_id", |v| v.str().map(str::to_string))?,
                        is_ego: cam.opt("is_ego", |v| v.bool())?.unwrap_or(false),
                        device_type: cam.opt("device_type", |v| v.str().map(str::to_string))?,
                    });
                    Ok(())
                })
            })?;
            Ok((name, cams))
        })?;
        let (cap_name, cameras) = capture.unwrap_or((None, vec![]));
        Ok(TakeInfo {
            take_uid: a.key("take_uid", |v| v.str().map(str::to_string))?,
            root_dir: opt_str("root_dir")?.unwrap_or_else(|| format!("takes/{take_name}")),
            capture_name: match cap_name {
                Some(n) => Some(n),
                None => opt_str("capture_name")?,
            },
            timesync_start_idx: a.opt("timesync_start_idx", |v| v.usize())?,
            timesync_end_idx: a.opt("timesync_end_idx", |v| v.usize())?,
            frame_aligned_videos: a
                .opt("frame_aligned_videos", |v| {
                    Ok(v.obj()?.keys().cloned().collect::<Vec<_>>())
                })?
                .unwrap_or_default(),
            cameras,
            best_exo: opt_str("best_exo")?,
            take_name,
        })
    }

    /// Number of frames of the frame-aligned videos, `end - start - 1`, when both are known.
    pub fn frame_count(&self) -> Option<usize> {
        Some(timesync::frame_count(
            self.timesync_start_idx?,
            self.timesync_end_idx?,
        ))
    }

    /// The timesync row of frame `k` (`timesync_start_idx + 1 + k`; see [`crate::io::timesync`]
    /// for the +-1 frame caveat).
    pub fn timesync_row(&self, k: usize) -> Option<usize> {
        Some(timesync::frame_row(self.timesync_start_idx?, k))
    }

    /// The wearer's Aria camera (spec section 1.1): ego cameras whose id starts with "aria";
    /// if none, any ego camera. Among several, those in `frame_aligned_videos` are preferred,
    /// then those whose id contains "aria", then the first. Without capture cameras, a
    /// `frame_aligned_videos` key starting with "aria".
    pub fn aria_camera(&self) -> Option<String> {
        let ego: Vec<&CaptureCamera> = self.cameras.iter().filter(|c| c.is_ego).collect();
        let mut pool: Vec<&CaptureCamera> = ego
            .iter()
            .copied()
            .filter(|c| c.cam_id.starts_with("aria"))
            .collect();
        if pool.is_empty() {
            pool = ego;
        }
        if pool.len() > 1 {
            let in_videos: Vec<_> = pool
                .iter()
                .copied()
                .filter(|c| self.frame_aligned_videos.contains(&c.cam_id))
                .collect();
            if !in_videos.is_empty() {
                pool = in_videos;
            }
        }
        if pool.len() > 1 {
            let named: Vec<_> = pool
                .iter()
                .copied()
                .filter(|c| c.cam_id.contains("aria"))
                .collect();
            if !named.is_empty() {
                pool = named;
            }
        }
        if let Some(c) = pool.first() {
            return Some(c.cam_id.clone());
        }
        self.frame_aligned_videos
            .iter()
            .find(|k| k.starts_with("aria"))
            .cloned()
    }
}

/// Reads `takes.json` (a JSON array of take objects).
pub fn read_takes(path: impl AsRef<Path>) -> Result<Vec<TakeInfo>> {
    let path = path.as_ref();
    let v = read_json(path)?;
    let file = path.display().to_string();
    let root = At::root(&file, &v);
    let mut out = vec![];
    root.each_item(|_, t| {
        out.push(TakeInfo::parse(t)?);
        Ok(())
    })?;
    Ok(out)
}

/// The take whose name or uid is `name_or_uid`; an error listing a few names otherwise.
pub fn find_take<'a>(takes: &'a [TakeInfo], name_or_uid: &str, file: &str) -> Result<&'a TakeInfo> {
    takes
        .iter()
        .find(|t| t.take_name == name_or_uid || t.take_uid == name_or_uid)
        .ok_or_else(|| {
            let some: Vec<&str> = takes.iter().take(5).map(|t| t.take_name.as_str()).collect();
            Error::invalid(
                file,
                "take_name / take_uid",
                format!(
                    "a take called {name_or_uid:?}, but it is not among the {} takes (e.g. {})",
                    takes.len(),
                    some.join(", ")
                ),
            )
        })
}

/// Writes a `takes.json` holding the fields [`read_takes`] reads (synthetic releases).
pub fn write_takes(path: impl AsRef<Path>, takes: &[TakeInfo]) -> Result<()> {
    let list: Vec<Value> = takes
        .iter()
        .map(|t| {
            let mut o = Map::new();
            o.insert("take_uid".into(), json!(t.take_uid));
            o.insert("take_name".into(), json!(t.take_name));
            o.insert("root_dir".into(), json!(t.root_dir));
            let opt = |v: Option<usize>| v.map_or(Value::Null, |v| json!(v));
            o.insert("timesync_start_idx".into(), opt(t.timesync_start_idx));
            o.insert("timesync_end_idx".into(), opt(t.timesync_end_idx));
            if let Some(b) = &t.best_exo {
                o.insert("best_exo".into(), json!(b));
            }
            let cams: Vec<Value> = t
                .cameras
                .iter()
                .map(|c| json!({"cam_id": c.cam_id, "is_ego": c.is_ego, "device_type": c.device_type}))
                .collect();
            o.insert(
                "capture".into(),
                json!({"capture_name": t.capture_name, "cameras": cams}),
            );
            let videos: Map<String, Value> = t
                .frame_aligned_videos
                .iter()
                .map(|k| (k.clone(), json!({})))
                .collect();
            o.insert("frame_aligned_videos".into(), Value::Object(videos));
            Value::Object(o)
        })
        .collect();
    write_json(path, &Value::Array(list), true)
}
