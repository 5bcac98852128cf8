//! The camera-keyed `camera_pose/<take_uid>.json` of Ego-Exo4D (spec/egoexo4d.md section 4).
//!
//! Per camera: `camera_intrinsics` (3x3 K), `camera_extrinsics` (world-to-camera), either one 3x4
//! (static) or an object keyed by frame-number strings (per frame), and optionally
//! `distortion_coeffs` (4 = OpenCV fisheye, 5 = OpenCV k1, k2, p1, p2, k3). A top-level `metadata`
//! object is optional. The image size is not in the file.

use crate::error::{Error, Result};
use crate::geometry::camera::{Distortion, Intrinsics, Pose};
use crate::io::json::{frame_key, parse_frame_key, read_json, write_json, At};
use nalgebra::{Matrix3, Vector3};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::Path;

/// How far R^T R may be from I for a rotation read from a file.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// A camera's extrinsics: one pose, or one per annotated frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Extrinsics {
    /// One world-to-camera pose for the whole take.
    Static(Pose),
    /// World-to-camera poses by frame number (frames may be sparse).
    PerFrame(BTreeMap<usize, Pose>),
}

impl Extrinsics {
    /// The pose at `frame`: the static pose, or the per-frame entry (`None` if absent).
    pub fn at(&self, frame: usize) -> Option<Pose> {
        match self {
            Extrinsics::Static(p) => Some(*p),
            Extrinsics::PerFrame(m) => m.get(&frame).copied(),
        }
    }
}

/// One camera of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraPoseEntry {
    /// Pinhole matrix K (zero skew).
    pub k: Matrix3<f64>,
    /// World-to-camera extrinsics.
    pub extrinsics: Extrinsics,
    /// Distortion, when the file gives coefficients.
    pub distortion: Option<Distortion>,
}

impl CameraPoseEntry {
    /// Intrinsics with this K and distortion for an image of `width` x `height`.
    pub fn intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        Intrinsics {
            distortion: self.distortion.unwrap_or(Distortion::None),
            ..Intrinsics::pinhole(&self.k, width, height)
        }
    }
}

/// A camera_pose file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraPoses {
    /// `metadata.take_uid`, when present.
    pub take_uid: Option<String>,
    /// `metadata.take_name`, when present.
    pub take_name: Option<String>,
    /// Cameras by id.
    pub cameras: BTreeMap<String, CameraPoseEntry>,
}

/// Checks a 3x3 K: finite, positive focal lengths, zero skew, last row (0, 0, 1).
pub(crate) fn check_k(k: &Matrix3<f64>, err: impl Fn(String) -> Error) -> Result<()> {
    let tol = 1e-6;
    if k.iter().any(|v| !v.is_finite()) {
        return Err(err("finite values".into()));
    }
    if !(k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
        return Err(err(format!(
            "positive focal lengths, found fx {} fy {}",
            k[(0, 0)],
            k[(1, 1)]
        )));
    }
    let bottom_ok = k[(1, 0)].abs() <= tol
        && k[(2, 0)].abs() <= tol
        && k[(2, 1)].abs() <= tol
        && (k[(2, 2)] - 1.0).abs() <= tol
        && k[(0, 1)].abs() <= tol * k[(0, 0)];
    if !bottom_ok {
        return Err(err(format!(
            "a pinhole matrix [[fx,0,cx],[0,fy,cy],[0,0,1]] with zero skew, found {:?}",
            k.transpose().as_slice()
        )));
    }
    Ok(())
}

/// Builds a pose from row-major [R | t] values, checking that R is a rotation.
pub(crate) fn pose_from_rt(
    r: &[f64; 9],
    t: [f64; 3],
    err: impl Fn(String) -> Error,
) -> Result<Pose> {
    let r = Matrix3::from_row_slice(r);
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if !(off <= ROTATION_TOLERANCE && r.determinant() > 0.0) {
        return Err(err(format!(
            "a rotation matrix (R^T R = I within {ROTATION_TOLERANCE}, det +1), found R^T R off by {off:.3e}, det {:.4}",
            r.determinant()
        )));
    }
    Ok(Pose {
        r,
        t: Vector3::from(t),
    })
}

/// Reads a world-to-camera 3x4 (a 4x4 with last row 0 0 0 1 is accepted).
fn read_rt(a: At) -> Result<Pose> {
    let rows = a.arr()?.len();
    if rows != 3 && rows != 4 {
        return Err(a.wrong("a 3x4 world-to-camera matrix"));
    }
    let m = a.matrix(rows, 4)?;
    if rows == 4 && m[12..16] != [0.0, 0.0, 0.0, 1.0] {
        return Err(a.err("a 4x4 matrix with last row [0, 0, 0, 1]"));
    }
    let r = [m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]];
    pose_from_rt(&r, [m[3], m[7], m[11]], |e| a.err(e))
}

/// Reads `distortion_coeffs`: 4 numbers = fisheye, 5 = radial-tangential.
fn read_distortion(a: At) -> Result<Distortion> {
    let d = a.f64s()?;
    match d.len() {
        4 => Ok(Distortion::Fisheye([d[0], d[1], d[2], d[3]])),
        5 => Ok(Distortion::RadTan([d[0], d[1], d[2], d[3], d[4]])),
        n => Err(a.err(format!(
            "4 (fisheye k1..k4) or 5 (k1, k2, p1, p2, k3) coefficients, found {n}"
        ))),
    }
}

fn read_entry(a: At) -> Result<CameraPoseEntry> {
    let k = a.key("camera_intrinsics", |k| {
        let m = Matrix3::from_row_slice(&k.matrix(3, 3)?);
        check_k(&m, |e| k.err(e))?;
        Ok(m)
    })?;
    let extrinsics = a.key("camera_extrinsics", |e| {
        if e.value().is_object() {
            let mut map = BTreeMap::new();
            e.each_entry(|key, p| {
                map.insert(parse_frame_key(key, &p)?, read_rt(p)?);
                Ok(())
            })?;
            Ok(Extrinsics::PerFrame(map))
        } else {
            read_rt(e).map(Extrinsics::Static)
        }
    })?;
    Ok(CameraPoseEntry {
        k,
        extrinsics,
        distortion: a.opt("distortion_coeffs", read_distortion)?,
    })
}

impl CameraPoses {
    /// Reads a camera_pose JSON.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let v = read_json(path)?;
        let file = path.display().to_string();
        let root = At::root(&file, &v);
        let mut out = CameraPoses::default();
        root.each_entry(|key, a| {
            if key == "metadata" {
                out.take_uid = a.opt("take_uid", |v| v.str().map(str::to_string))?;
                out.take_name = a.opt("take_name", |v| v.str().map(str::to_string))?;
            } else {
                out.cameras.insert(key.to_string(), read_entry(a)?);
            }
            Ok(())
        })?;
        Ok(out)
    }

    /// The Aria camera's key: the first key containing "aria".
    pub fn aria_key(&self) -> Option<&str> {
        self.cameras
            .keys()
            .find(|k| k.contains("aria"))
            .map(String::as_str)
    }

    /// Writes the file (with `metadata` when a take uid or name is set).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let rt = |p: &Pose| -> Value {
            json!((0..3)
                .map(|i| vec![p.r[(i, 0)], p.r[(i, 1)], p.r[(i, 2)], p.t[i]])
                .collect::<Vec<_>>())
        };
        let mut root = Map::new();
        if self.take_uid.is_some() || self.take_name.is_some() {
            let mut m = Map::new();
            if let Some(u) = &self.take_uid {
                m.insert("take_uid".into(), json!(u));
            }
            if let Some(n) = &self.take_name {
                m.insert("take_name".into(), json!(n));
            }
            root.insert("metadata".into(), Value::Object(m));
        }
        for (name, c) in &self.cameras {
            let k: Vec<Vec<f64>> = (0..3)
                .map(|i| (0..3).map(|j| c.k[(i, j)]).collect())
                .collect();
            let ext = match &c.extrinsics {
                Extrinsics::Static(p) => rt(p),
                Extrinsics::PerFrame(m) => Value::Object(
                    m.iter()
                        .map(|(f, p)| (frame_key(*f), rt(p)))
                        .collect::<Map<_, _>>(),
                ),
            };
            let mut cam = Map::new();
            cam.insert("camera_intrinsics".into(), json!(k));
            cam.insert("camera_extrinsics".into(), ext);
            match c.distortion {
                Some(Distortion::Fisheye(d)) => {
                    cam.insert("distortion_coeffs".into(), json!(d));
                }
                Some(Distortion::RadTan(d)) => {
                    cam.insert("distortion_coeffs".into(), json!(d));
                }
                Some(Distortion::None) | None => {}
            }
            root.insert(name.clone(), Value::Object(cam));
        }
        write_json(path, &Value::Object(root), false)
    }
}
