//! The Ego-Exo4D-HM `cameras.npz`: per view and frame, `intrins` (V,T,3,3), `w2c` (V,T,4,4)
//! world-to-camera and `dist` (V,T,5) OpenCV k1, k2, p1, p2, k3 (all zero = pinhole).
//!
//! Optional keys (written by ehm-gpu): `names`, the view names as a numpy unicode array (V,) or a
//! scalar string with one name per line; `image_size` (V,2) integers (width, height). Without
//! `image_size` the size is the caller's default or, failing that, estimated from the principal
//! point ([`size_from_principal_point`]). `dist` may be absent (pinhole). T = 1 means static cameras.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, Distortion, Intrinsics};
use crate::io::camera_pose::{check_k, pose_from_rt};
use crate::io::npz::{NpzIn, NpzOut};
use ndarray::{Array2, Array3, Array4, ArrayD};
use std::io::Read;
use std::path::Path;

/// Cameras per view and frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CamerasNpz {
    /// View names, when the file has them.
    pub names: Option<Vec<String>>,
    /// `cameras[v][t]`; every view has the same number of frames (1 = static).
    pub cameras: Vec<Vec<Camera>>,
    /// Whether the image sizes came from the file (not the default or an estimate).
    pub sizes_from_file: bool,
}

/// Image size estimated from a principal point: 2c rounded, or 2c + 1 when 2c is an odd
/// integer (the c = (W - 1) / 2 convention, e.g. 255.5 for the 512-pixel Aria image); at least 1.
pub fn size_from_principal_point(cx: f64, cy: f64) -> (u32, u32) {
    let f = |c: f64| {
        let v = 2.0 * c;
        let r = v.round();
        let odd = (v - r).abs() < 1e-6 && r.rem_euclid(2.0) == 1.0;
        (if odd { r + 1.0 } else { r }).clamp(1.0, u32::MAX as f64) as u32
    };
    (f(cx), f(cy))
}

/// Builds `cameras[v][t]` from K (V,T,3,3), R (V,T,3,3), t (V,T,3), optional distortion (V,T,5)
/// and per-view sizes; `keys` name the arrays (K, R, t) in errors.
pub(crate) fn build_cameras(
    file: &str,
    keys: [&str; 3],
    k: &ArrayD<f64>,
    r: &ArrayD<f64>,
    t: &ArrayD<f64>,
    dist: Option<&ArrayD<f64>>,
    sizes: &[Option<(u32, u32)>],
) -> Result<Vec<Vec<Camera>>> {
    let (nv, nt) = (k.shape()[0], k.shape()[1]);
    let mut out = Vec::with_capacity(nv);
    for v in 0..nv {
        let mut row = Vec::with_capacity(nt);
        for f in 0..nt {
            let at = |key: &str| format!("{key}[{v}, {f}]");
            let km = nalgebra::Matrix3::from_fn(|i, j| k[[v, f, i, j]]);
            check_k(&km, |e| Error::invalid(file, at(keys[0]), e))?;
            let rm: [f64; 9] = std::array::from_fn(|i| r[[v, f, i / 3, i % 3]]);
            let pose = pose_from_rt(&rm, [t[[v, f, 0]], t[[v, f, 1]], t[[v, f, 2]]], |e| {
                Error::invalid(file, at(keys[1]), e)
            })?;
            let distortion = match dist {
                Some(d) => {
                    let c: [f64; 5] = std::array::from_fn(|i| d[[v, f, i]]);
                    if c.iter().all(|&x| x == 0.0) {
                        Distortion::None
                    } else {
                        Distortion::RadTan(c)
                    }
                }
                None => Distortion::None,
            };
            let (w, h) = sizes
                .get(v)
                .copied()
                .flatten()
                .unwrap_or_else(|| size_from_principal_point(km[(0, 2)], km[(1, 2)]));
            row.push(Camera {
                intrinsics: Intrinsics {
                    distortion,
                    ..Intrinsics::pinhole(&km, w, h)
                },
                pose,
            });
        }
        out.push(row);
    }
    Ok(out)
}

/// Reads a numpy unicode (`<U n`) entry of an npz: a 1-D array or a scalar split into lines.
/// `Ok(None)` if the key is absent.
pub fn read_npz_strings(path: &Path, key: &str) -> Result<Option<Vec<String>>> {
    let file = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(f))
        .map_err(|e| Error::invalid(&file, "archive", format!("a readable .npz ({e})")))?;
    let mut bytes = vec![];
    match zip.by_name(&format!("{key}.npy")) {
        Ok(mut e) => e
            .read_to_end(&mut bytes)
            .map_err(|e| Error::invalid(&file, key, format!("a readable entry ({e})")))?,
        Err(_) => return Ok(None),
    };
    let bad = |why: &str| Error::invalid(&file, key, format!("a numpy unicode array ({why})"));
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("no .npy header"));
    }
    let (hlen, start) = if bytes[6] == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else if bytes.len() >= 12 {
        (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        )
    } else {
        return Err(bad("truncated header"));
    };
    let header = bytes
        .get(start..start + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated header"))?;
    let descr = header
        .split("'descr':")
        .nth(1)
        .and_then(|s| s.split('\'').nth(1))
        .ok_or_else(|| bad("no descr"))?;
    let n: usize = descr
        .strip_prefix("<U")
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(&format!("dtype {descr}")))?;
    let shape = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(['(', ')']).nth(1))
        .ok_or_else(|| bad("no shape"))?;
    let dims: Vec<usize> = shape
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| bad("bad shape")))
        .collect::<Result<_>>()?;
    let count = match dims.as_slice() {
        [] => 1,
        [m] => *m,
        _ => return Err(bad("a scalar or 1-D array")),
    };
    let data = &bytes[start + hlen..];
    let need = count.checked_mul(n).and_then(|x| x.checked_mul(4));
    if need.is_none_or(|need| data.len() < need) {
        return Err(bad("truncated data"));
    }
    let mut out = vec![];
    for i in 0..count {
        let s: String = data[i * n * 4..(i + 1) * n * 4]
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .take_while(|&c| c != 0)
            .map(|c| char::from_u32(c).unwrap_or('\u{fffd}'))
            .collect();
        out.push(s);
    }
    if dims.is_empty() {
        out = out[0].lines().map(str::to_string).collect();
    }
    Ok(Some(out))
}

impl CamerasNpz {
    /// Reads `cameras.npz`; `default_size` is used for views without `image_size`.
    pub fn read(path: impl AsRef<Path>, default_size: Option<(u32, u32)>) -> Result<Self> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let mut npz = NpzIn::open(path)?;
        let k = npz.float("intrins", &[None, None, Some(3), Some(3)])?;
        let (nv, nt) = (k.shape()[0], k.shape()[1]);
        if nv == 0 || nt == 0 {
            return Err(Error::invalid(
                &file,
                "intrins",
                "at least one view and frame",
            ));
        }
        let w2c = npz.float("w2c", &[Some(nv), Some(nt), Some(4), Some(4)])?;
        for v in 0..nv {
            for f in 0..nt {
                let last = [0, 1, 2, 3].map(|j| w2c[[v, f, 3, j]]);
                if last
                    .iter()
                    .zip([0.0, 0.0, 0.0, 1.0])
                    .any(|(a, b)| (a - b).abs() > 1e-6)
                {
                    return Err(Error::invalid(
                        &file,
                        format!("w2c[{v}, {f}]"),
                        format!("a 4x4 rigid transform with last row [0, 0, 0, 1], found {last:?}"),
                    ));
                }
            }
        }
        let r = w2c
            .slice(ndarray::s![.., .., 0..3, 0..3])
            .to_owned()
            .into_dyn();
        let t = w2c
            .slice(ndarray::s![.., .., 0..3, 3])
            .to_owned()
            .into_dyn();
        let dist = if npz.has("dist") {
            Some(npz.float("dist", &[Some(nv), Some(nt), Some(5)])?)
        } else {
            None
        };
        let sizes_from_file = npz.has("image_size");
        let sizes: Vec<Option<(u32, u32)>> = if sizes_from_file {
            let s = npz.int("image_size", &[Some(nv), Some(2)])?;
            (0..nv)
                .map(|v| {
                    let (w, h) = (s[[v, 0]], s[[v, 1]]);
                    match (u32::try_from(w), u32::try_from(h)) {
                        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok(Some((w, h))),
                        _ => Err(Error::invalid(
                            &file,
                            format!("image_size[{v}]"),
                            format!("a positive width and height, found ({w}, {h})"),
                        )),
                    }
                })
                .collect::<Result<_>>()?
        } else {
            vec![default_size; nv]
        };
        let cameras = build_cameras(
            &file,
            ["intrins", "w2c", "w2c"],
            &k,
            &r,
            &t,
            dist.as_ref(),
            &sizes,
        )?;
        let names = read_npz_strings(path, "names")?;
        if let Some(n) = &names {
            if n.len() != nv {
                return Err(Error::invalid(
                    &file,
                    "names",
                    format!("{nv} view names, found {}", n.len()),
                ));
            }
        }
        Ok(CamerasNpz {
            names,
            cameras,
            sizes_from_file,
        })
    }

    /// Number of views.
    pub fn views(&self) -> usize {
        self.cameras.len()
    }

    /// Number of frames (1 for static cameras).
    pub fn frames(&self) -> usize {
        self.cameras.first().map_or(0, Vec::len)
    }

    /// Writes `intrins`, `w2c`, `dist` (f64), `image_size` and, when set, `names`. Every view
    /// must have the same number of frames; distortion must be pinhole or radial-tangential.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let a = CameraArrays::new(&self.cameras, "cameras.npz")?;
        let (nv, nt) = (a.k.shape()[0], a.k.shape()[1]);
        let mut w2c = Array4::<f64>::zeros((nv, nt, 4, 4));
        w2c.slice_mut(ndarray::s![.., .., 0..3, 0..3]).assign(&a.r);
        w2c.slice_mut(ndarray::s![.., .., 0..3, 3]).assign(&a.t);
        w2c.slice_mut(ndarray::s![.., .., 3, 3]).fill(1.0);
        let mut size = Array2::<i64>::zeros((nv, 2));
        for (v, row) in self.cameras.iter().enumerate() {
            if let Some(c) = row.first() {
                size[[v, 0]] = i64::from(c.intrinsics.width);
                size[[v, 1]] = i64::from(c.intrinsics.height);
            }
        }
        let mut out = NpzOut::create(path)?;
        out.add("intrins", &a.k)?;
        out.add("w2c", &w2c)?;
        out.add("dist", &a.dist)?;
        out.add("image_size", &size)?;
        if let Some(n) = &self.names {
            if n.iter().any(|s| s.contains('\n')) {
                return Err(Error::usage(
                    "cameras.npz: view names cannot contain newlines",
                ));
            }
            out.add_str("names", &n.join("\n"))?;
        }
        out.finish()
    }
}

/// The arrays of `cameras[v][t]`: K (V,T,3,3), R (V,T,3,3), t (V,T,3) and the OpenCV
/// k1, k2, p1, p2, k3 (V,T,5), zero for pinhole cameras.
pub(crate) struct CameraArrays {
    pub k: Array4<f64>,
    pub r: Array4<f64>,
    pub t: Array3<f64>,
    pub dist: Array3<f64>,
}

impl CameraArrays {
    /// Fails (naming `what`) if the views differ in frame count or a camera is fisheye.
    pub fn new(cameras: &[Vec<Camera>], what: &str) -> Result<Self> {
        let (nv, nt) = (cameras.len(), cameras.first().map_or(0, Vec::len));
        let mut a = CameraArrays {
            k: Array4::zeros((nv, nt, 3, 3)),
            r: Array4::zeros((nv, nt, 3, 3)),
            t: Array3::zeros((nv, nt, 3)),
            dist: Array3::zeros((nv, nt, 5)),
        };
        for (v, row) in cameras.iter().enumerate() {
            if row.len() != nt {
                return Err(Error::usage(format!(
                    "{what}: view {v} has {} frames, view 0 has {nt}",
                    row.len()
                )));
            }
            for (f, c) in row.iter().enumerate() {
                let km = c.intrinsics.k_matrix();
                for i in 0..3 {
                    for j in 0..3 {
                        a.k[[v, f, i, j]] = km[(i, j)];
                        a.r[[v, f, i, j]] = c.pose.r[(i, j)];
                    }
                    a.t[[v, f, i]] = c.pose.t[i];
                }
                match c.intrinsics.distortion {
                    Distortion::None => {}
                    Distortion::RadTan(d) => {
                        for (i, x) in d.iter().enumerate() {
                            a.dist[[v, f, i]] = *x;
                        }
                    }
                    Distortion::Fisheye(_) => {
                        return Err(Error::usage(format!(
                            "{what} holds pinhole or radial-tangential cameras, not fisheye"
                        )))
                    }
                }
            }
        }
        Ok(a)
    }
}
