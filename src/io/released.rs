//! The released Ego-Exo4D-HM result npz (spec/method.md "Released output"): the motion, the
//! cameras it was fitted with and its keypoints.
//!
//! Required: `trans`, `root_orient` (1,T,3), `pose_body` (1,T,63), `betas_per_frame` (1,T,16)
//! (or `betas`); (T,k) without the leading 1 is accepted too. Optional: `pose_hand` (axis-angle,
//! ehm-gpu) and `hand_pose` (the released 2x45 PCA coefficients, kept as they are: without the
//! licensed basis they cannot become axis-angle, so the motion then has flat hands); the cameras
//! `cam_R` (V,T,3,3), `cam_t` (V,T,3), `intrins` (V,T,3,3) and `cam_dist` (V,T,5), which come
//! together (`cam_dist` may be absent); `joints3d` (1,T,67,3), `joints2d` (V,T,67,2), `valid`
//! (1,T). The image size is not stored: it is estimated from the principal point
//! ([`crate::io::cameras_npz::size_from_principal_point`]).

use crate::error::{Error, Result};
use crate::geometry::camera::Camera;
use crate::io::cameras_npz::{build_cameras, CameraArrays};
use crate::io::npz::{NpzIn, NpzOut};
use crate::model::skeleton::NUM_KEYPOINTS;
use crate::model::Motion;
use ndarray::{Array2, Array3, Array4, ArrayD, Axis, Ix2, Ix3, Ix4};
use std::path::Path;

/// The contents of a released result file.
#[derive(Clone, Debug, PartialEq)]
pub struct Released {
    /// The motion (flat hands if only PCA hand coefficients were stored).
    pub motion: Motion,
    /// `hand_pose`: 2x45 PCA hand coefficients per frame (T,90), as released.
    pub hand_pca: Option<Array2<f64>>,
    /// `cameras[v][t]`, world-to-camera, when the file has them.
    pub cameras: Option<Vec<Vec<Camera>>>,
    /// World-frame model keypoints (T,67,3).
    pub joints3d: Option<Array3<f64>>,
    /// Their reprojections per view (V,T,67,2).
    pub joints2d: Option<Array4<f64>>,
    /// Frame validity (T).
    pub valid: Option<Vec<bool>>,
}

/// Reads `key` as (lead.., rest..) with an optional leading batch axis of 1 dropped.
fn batched(npz: &mut NpzIn, key: &str, spec: &[Option<usize>]) -> Result<ArrayD<f64>> {
    let a = npz.float_any(key)?;
    let a = if a.ndim() == spec.len() + 1 && a.shape()[0] == 1 {
        a.index_axis_move(Axis(0), 0)
    } else {
        a
    };
    npz.check_shape(key, a.shape(), spec)?;
    npz.check_finite(key, &a)?;
    Ok(a)
}

/// Converts an array already checked to rank `D`.
fn rank<D: ndarray::Dimension>(
    a: ArrayD<f64>,
    file: &str,
    key: &str,
) -> Result<ndarray::Array<f64, D>> {
    a.into_dimensionality::<D>().map_err(|e| {
        Error::invalid(
            file,
            key,
            format!("an array of rank {} ({e})", D::NDIM.unwrap_or(0)),
        )
    })
}

/// Reads a released result npz, validating every shape against T (and V).
pub fn read_released(path: impl AsRef<Path>) -> Result<Released> {
    let path = path.as_ref();
    let file = path.display().to_string();
    let motion = Motion::load(path)?;
    let t = motion.frames();
    let mut npz = NpzIn::open(path)?;
    let hand_pca = if npz.has("hand_pose") {
        Some(rank::<Ix2>(
            batched(&mut npz, "hand_pose", &[Some(t), Some(90)])?,
            &file,
            "hand_pose",
        )?)
    } else {
        None
    };
    let cameras = if npz.has("cam_R") || npz.has("cam_t") || npz.has("intrins") {
        let r = npz.float("cam_R", &[None, Some(t), Some(3), Some(3)])?;
        let v = r.shape()[0];
        let tr = npz.float("cam_t", &[Some(v), Some(t), Some(3)])?;
        let k = npz.float("intrins", &[Some(v), Some(t), Some(3), Some(3)])?;
        let d = if npz.has("cam_dist") {
            Some(npz.float("cam_dist", &[Some(v), Some(t), Some(5)])?)
        } else {
            None
        };
        Some(build_cameras(
            &file,
            ["intrins", "cam_R", "cam_t"],
            &k,
            &r,
            &tr,
            d.as_ref(),
            &[],
        )?)
    } else {
        None
    };
    let joints3d = if npz.has("joints3d") {
        let a = batched(
            &mut npz,
            "joints3d",
            &[Some(t), Some(NUM_KEYPOINTS), Some(3)],
        )?;
        Some(rank::<Ix3>(a, &file, "joints3d")?)
    } else {
        None
    };
    let joints2d = if npz.has("joints2d") {
        let v = cameras.as_ref().map(Vec::len);
        let a = npz.float("joints2d", &[v, Some(t), Some(NUM_KEYPOINTS), Some(2)])?;
        Some(rank::<Ix4>(a, &file, "joints2d")?)
    } else {
        None
    };
    let valid = if npz.has("valid") {
        let a = npz
            .int("valid", &[Some(1), Some(t)])
            .or_else(|_| npz.int("valid", &[Some(t)]))?;
        Some(a.iter().map(|&x| x != 0).collect())
    } else {
        None
    };
    Ok(Released {
        motion,
        hand_pca,
        cameras,
        joints3d,
        joints2d,
        valid,
    })
}

/// A motion file (any layout [`Motion::load`] reads) with its hands decoded: a file that holds
/// the release's PCA `hand_pose` and no axis-angle `pose_hand` gets its hands from `pca` (see
/// [`crate::model::hand_pca`]), or flat hands and a warning without a basis. Returns the motion
/// and the warning, if any.
pub fn load_motion(
    path: impl AsRef<Path>,
    pca: Option<(&crate::model::hand_pca::HandPca, bool)>,
) -> Result<(Motion, Option<String>)> {
    let path = path.as_ref();
    let mut motion = Motion::load(path)?;
    let mut npz = NpzIn::open(path)?;
    if npz.has("pose_hand") || npz.has("poses") || !npz.has("hand_pose") {
        return Ok((motion, None));
    }
    let t = motion.frames();
    let coeffs = rank::<Ix2>(
        batched(&mut npz, "hand_pose", &[Some(t), None])?,
        &path.display().to_string(),
        "hand_pose",
    )?;
    match pca {
        Some((basis, add_mean)) => {
            motion.pose_hand = basis
                .to_axis_angle(coeffs.view(), add_mean)
                .map_err(|e| Error::invalid(path.display(), "hand_pose", e.to_string()))?;
            motion.validate(&path.display().to_string())?;
            Ok((motion, None))
        }
        None => Ok((
            motion,
            Some(format!(
                "{}: the hands are PCA coefficients (hand_pose, {} per frame) and cannot be converted \
                 to axis-angle without a basis: the hands are flat (give --hand-pca FILE with \
                 hands_componentsl/r and hands_meanl/r, e.g. an SMPL-X model npz)",
                path.display(),
                coeffs.ncols()
            )),
        )),
    }
}

/// Writes a result npz in the released layout (float32, leading batch axis of 1; the motion's
/// axis-angle hands as `pose_hand`; `valid` as int8).
pub fn write_released(path: impl AsRef<Path>, r: &Released) -> Result<()> {
    let m = &r.motion;
    let t = m.frames();
    m.validate(&path.as_ref().display().to_string())?;
    let f32b = |a: &Array2<f64>| a.mapv(|x| x as f32).insert_axis(Axis(0));
    let mut out = NpzOut::create(path)?;
    out.add("trans", &f32b(&m.trans))?;
    out.add("root_orient", &f32b(&m.root_orient))?;
    out.add("pose_body", &f32b(&m.pose_body))?;
    out.add("pose_hand", &f32b(&m.pose_hand))?;
    let betas = Array2::from_shape_fn((t, m.betas.ncols()), |(f, l)| m.betas_at(f)[l]);
    out.add("betas_per_frame", &f32b(&betas))?;
    if let Some(h) = &r.hand_pca {
        out.add("hand_pose", &f32b(h))?;
    }
    if let Some(cams) = &r.cameras {
        let a = CameraArrays::new(cams, "released npz")?;
        if a.k.shape()[1] != t {
            return Err(Error::usage(format!(
                "released npz: {} cameras per view for {t} frames",
                a.k.shape()[1]
            )));
        }
        let f32s = |x: &f64| *x as f32;
        out.add("cam_R", &a.r.map(f32s))?;
        out.add("cam_t", &a.t.map(f32s))?;
        out.add("intrins", &a.k.map(f32s))?;
        out.add("cam_dist", &a.dist.map(f32s))?;
    }
    if let Some(j) = &r.joints3d {
        out.add("joints3d", &j.mapv(|x| x as f32).insert_axis(Axis(0)))?;
    }
    if let Some(j) = &r.joints2d {
        out.add("joints2d", &j.mapv(|x| x as f32))?;
    }
    if let Some(v) = &r.valid {
        let a = ndarray::Array2::from_shape_fn((1, v.len()), |(_, i)| i8::from(v[i]));
        out.add("valid", &a)?;
    }
    out.finish()
}
