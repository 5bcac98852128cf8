//! Loading the AMASS "extended SMPL+H" `model.npz` (spec/smplh.md 1.1), with validation.

use super::{Csr, SmplhModel, NUM_BETAS, NUM_JOINTS, NUM_POSE_DIRS, NUM_VERTICES};
use crate::error::{Error, Result};
use crate::io::npz::NpzIn;
use ndarray::{Array2, Ix2, Ix3};
use std::path::Path;

impl SmplhModel {
    /// Loads and validates an SMPL-H `model.npz`: f32 or f64 arrays, int or uint kintree with
    /// either root sentinel, 10 or 16 (or more; the first 16 are kept) betas; extra keys ignored.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let mut npz = NpzIn::open(path)?;
        let file = path.display().to_string();
        let bad = |key: &str, what: String| Error::invalid(&file, key, what);

        let v_template = npz
            .float("v_template", &[Some(NUM_VERTICES), Some(3)])?
            .into_dimensionality::<Ix2>()
            .expect("checked rank");
        let nv = NUM_VERTICES;

        let f = npz.int("f", &[None, Some(3)])?;
        if f.shape()[0] == 0 {
            return Err(bad("f", "at least one face, found 0".into()));
        }
        let mut faces = Vec::with_capacity(f.shape()[0]);
        for (i, tri) in f.outer_iter().enumerate() {
            let mut out = [0u32; 3];
            for (k, &v) in tri.iter().enumerate() {
                if v < 0 || v as usize >= nv {
                    return Err(bad(
                        "f",
                        format!("vertex indices in 0..{nv}, found {v} in face {i}"),
                    ));
                }
                out[k] = v as u32;
            }
            faces.push(out);
        }

        let jr = npz.float("J_regressor", &[Some(NUM_JOINTS), Some(nv)])?;
        let j_regressor = Csr::from_dense(NUM_JOINTS, nv, jr.as_slice().expect("standard layout"));
        for j in 0..NUM_JOINTS {
            if j_regressor.row(j).next().is_none() {
                return Err(bad(
                    "J_regressor",
                    format!("a non-zero row for every joint, row {j} is all zero"),
                ));
            }
        }

        let w = npz.float("weights", &[Some(nv), Some(NUM_JOINTS)])?;
        for (v, row) in w.outer_iter().enumerate() {
            let s: f64 = row.sum();
            if let Some(neg) = row.iter().find(|&&x| x < -1e-6) {
                return Err(bad(
                    "weights",
                    format!("non-negative weights, found {neg} for vertex {v}"),
                ));
            }
            if (s - 1.0).abs() > 1e-3 {
                return Err(bad(
                    "weights",
                    format!("rows summing to 1, vertex {v} sums to {s}"),
                ));
            }
        }
        let weights = Csr::from_dense(nv, NUM_JOINTS, w.as_slice().expect("standard layout"));

        let kt = npz.int("kintree_table", &[Some(2), Some(NUM_JOINTS)])?;
        for j in 1..NUM_JOINTS {
            let p = kt[[0, j]];
            if p < 0 || p as usize >= j {
                return Err(bad(
                    "kintree_table",
                    format!("parents[{j}] in 0..{j} (parents before children), found {p}"),
                ));
            }
            if p != super::PARENTS[j] as i64 {
                return Err(bad(
                    "kintree_table",
                    format!(
                        "the SMPL-H kinematic tree, parents[{j}] = {}, found {p}",
                        super::PARENTS[j]
                    ),
                ));
            }
        }

        let sd = npz.float("shapedirs", &[Some(nv), Some(3), None])?;
        let k = sd.shape()[2];
        if k == 0 {
            return Err(bad(
                "shapedirs",
                "at least one shape direction, found 0".into(),
            ));
        }
        let sd = sd.into_dimensionality::<Ix3>().expect("checked rank");
        let used = k.min(NUM_BETAS);
        let mut shapedirs = Array2::zeros((nv * 3, NUM_BETAS));
        for v in 0..nv {
            for c in 0..3 {
                for l in 0..used {
                    shapedirs[[3 * v + c, l]] = sd[[v, c, l]];
                }
            }
        }

        let pd = npz.float("posedirs", &[Some(nv), Some(3), Some(NUM_POSE_DIRS)])?;
        let posedirs = pd
            .into_shape_with_order((nv * 3, NUM_POSE_DIRS))
            .map_err(|e| bad("posedirs", format!("a contiguous array ({e})")))?;

        Ok(SmplhModel::from_parts(
            file,
            v_template,
            faces,
            j_regressor,
            weights,
            shapedirs,
            posedirs,
            used,
        ))
    }
}
