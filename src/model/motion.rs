//! SMPL-H motion parameters (AMASS and Ego-Exo4D-HM names) and their npz layouts.

use super::{NUM_BETAS, NUM_BODY_JOINTS, NUM_HAND_JOINTS, NUM_JOINTS};
use crate::error::{Error, Result};
use crate::io::npz::{fmt_shape, NpzIn, NpzOut};
use ndarray::{s, Array2, ArrayD, Axis, Ix2};
use std::path::Path;

/// Length of the full axis-angle pose of one frame: root, 21 body, 2 x 15 hand joints.
pub const FULL_POSE: usize = 3 * NUM_JOINTS;

/// A motion: per-frame translation and axis-angle poses, and the shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// World translation (T, 3).
    pub trans: Array2<f64>,
    /// Root orientation, axis-angle (T, 3).
    pub root_orient: Array2<f64>,
    /// 21 body joints, axis-angle (T, 63).
    pub pose_body: Array2<f64>,
    /// Left then right hand, 15 joints each, full axis-angle with a flat mean (T, 90).
    pub pose_hand: Array2<f64>,
    /// Shape: one row for the whole motion, or one per frame (1 or T, 16).
    pub betas: Array2<f64>,
}

impl Motion {
    /// A motion of `frames` frames in the rest pose with zero shape.
    pub fn zeros(frames: usize) -> Self {
        Motion {
            trans: Array2::zeros((frames, 3)),
            root_orient: Array2::zeros((frames, 3)),
            pose_body: Array2::zeros((frames, 3 * NUM_BODY_JOINTS)),
            pose_hand: Array2::zeros((frames, 6 * NUM_HAND_JOINTS)),
            betas: Array2::zeros((1, NUM_BETAS)),
        }
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.trans.nrows()
    }

    /// The full 156-value axis-angle pose of frame `t`.
    pub fn full_pose(&self, t: usize) -> [f64; FULL_POSE] {
        let mut p = [0.0; FULL_POSE];
        let parts = [
            (0, &self.root_orient),
            (3, &self.pose_body),
            (66, &self.pose_hand),
        ];
        for (off, a) in parts {
            for (dst, src) in p[off..].iter_mut().zip(a.row(t)) {
                *dst = *src;
            }
        }
        p
    }

    /// Sets frame `t` from a full 156-value pose.
    pub fn set_full_pose(&mut self, t: usize, p: &[f64]) {
        for (off, a) in [
            (0, &mut self.root_orient),
            (3, &mut self.pose_body),
            (66, &mut self.pose_hand),
        ] {
            for (dst, src) in a.row_mut(t).iter_mut().zip(&p[off..]) {
                *dst = *src;
            }
        }
    }

    /// The shape of frame `t`.
    pub fn betas_at(&self, t: usize) -> [f64; NUM_BETAS] {
        let row = if self.betas.nrows() == 1 { 0 } else { t };
        let mut b = [0.0; NUM_BETAS];
        for (l, bl) in b.iter_mut().enumerate() {
            *bl = self.betas[[row, l]];
        }
        b
    }

    /// The translation of frame `t`.
    pub fn trans_at(&self, t: usize) -> [f64; 3] {
        [self.trans[[t, 0]], self.trans[[t, 1]], self.trans[[t, 2]]]
    }

    /// Frames `range` as a motion of their own.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Motion {
        let betas = if self.betas.nrows() == 1 {
            self.betas.clone()
        } else {
            self.betas.slice(s![range.clone(), ..]).to_owned()
        };
        Motion {
            trans: self.trans.slice(s![range.clone(), ..]).to_owned(),
            root_orient: self.root_orient.slice(s![range.clone(), ..]).to_owned(),
            pose_body: self.pose_body.slice(s![range.clone(), ..]).to_owned(),
            pose_hand: self.pose_hand.slice(s![range, ..]).to_owned(),
            betas,
        }
    }

    /// Every `step`-th frame (0, step, 2 step, ...) as a motion of its own.
    pub fn every(&self, step: usize) -> Motion {
        let step = step.max(1) as isize;
        let betas = if self.betas.nrows() == 1 {
            self.betas.clone()
        } else {
            self.betas.slice(s![..;step, ..]).to_owned()
        };
        Motion {
            trans: self.trans.slice(s![..;step, ..]).to_owned(),
            root_orient: self.root_orient.slice(s![..;step, ..]).to_owned(),
            pose_body: self.pose_body.slice(s![..;step, ..]).to_owned(),
            pose_hand: self.pose_hand.slice(s![..;step, ..]).to_owned(),
            betas,
        }
    }

    /// Checks shapes and finiteness; `file` names the source in errors.
    pub fn validate(&self, file: &str) -> Result<()> {
        let t = self.frames();
        let checks: [(&str, &Array2<f64>, usize); 4] = [
            ("root_orient", &self.root_orient, 3),
            ("pose_body", &self.pose_body, 63),
            ("pose_hand", &self.pose_hand, 90),
            ("trans", &self.trans, 3),
        ];
        for (name, a, k) in checks {
            if a.nrows() != t || a.ncols() != k {
                return Err(Error::invalid(
                    file,
                    name,
                    format!("shape ({t}, {k}), found {}", fmt_shape(a.shape())),
                ));
            }
            if a.iter().any(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    file,
                    name,
                    "finite values, found NaN or inf",
                ));
            }
        }
        if !(self.betas.nrows() == 1 || self.betas.nrows() == t) || self.betas.ncols() != NUM_BETAS
        {
            return Err(Error::invalid(
                file,
                "betas",
                format!(
                    "shape (1, 16) or ({t}, 16), found {}",
                    fmt_shape(self.betas.shape())
                ),
            ));
        }
        if self.betas.iter().any(|v| !v.is_finite()) {
            return Err(Error::invalid(
                file,
                "betas",
                "finite values, found NaN or inf",
            ));
        }
        Ok(())
    }

    /// Loads a motion npz in the AMASS layout (`poses` (T,156), `trans`, `betas`) or the
    /// ehm-gpu / Ego-Exo4D-HM layout (`root_orient`, `pose_body`, `pose_hand`, `trans`, `betas` or
    /// `betas_per_frame`), each per-frame array as (T,k) or (1,T,k). A missing `pose_hand` means
    /// flat hands.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let mut npz = NpzIn::open(path)?;
        let file = path.display().to_string();
        let m = if npz.has("poses") {
            let poses = per_frame(&mut npz, "poses", FULL_POSE, None)?;
            let t = poses.nrows();
            let trans = per_frame(&mut npz, "trans", 3, Some(t))?;
            let mut m = Motion::zeros(t);
            m.trans = trans;
            m.root_orient = poses.slice(s![.., 0..3]).to_owned();
            m.pose_body = poses.slice(s![.., 3..66]).to_owned();
            m.pose_hand = poses.slice(s![.., 66..156]).to_owned();
            m.betas = read_betas(&mut npz, "betas", t)?;
            m
        } else {
            let root_orient = per_frame(&mut npz, "root_orient", 3, None)?;
            let t = root_orient.nrows();
            let mut m = Motion::zeros(t);
            m.root_orient = root_orient;
            m.pose_body = per_frame(&mut npz, "pose_body", 63, Some(t))?;
            if npz.has("pose_hand") {
                m.pose_hand = per_frame(&mut npz, "pose_hand", 90, Some(t))?;
            }
            m.trans = per_frame(&mut npz, "trans", 3, Some(t))?;
            let key = if npz.has("betas") {
                "betas"
            } else {
                "betas_per_frame"
            };
            m.betas = read_betas(&mut npz, key, t)?;
            m
        };
        m.validate(&file)?;
        Ok(m)
    }

    /// Writes the ehm-gpu layout: root_orient, pose_body, pose_hand, trans (T,k) and betas (16,)
    /// (or (T,16) when the shape varies per frame).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let mut out = NpzOut::create(path)?;
        self.add_to(&mut out)?;
        out.finish()
    }

    /// Adds this motion's arrays to an archive being written.
    pub fn add_to(&self, out: &mut NpzOut) -> Result<()> {
        out.add("root_orient", &self.root_orient)?;
        out.add("pose_body", &self.pose_body)?;
        out.add("pose_hand", &self.pose_hand)?;
        out.add("trans", &self.trans)?;
        if self.betas.nrows() == 1 {
            out.add("betas", &self.betas.row(0).to_owned())?;
        } else {
            out.add("betas", &self.betas)?;
        }
        Ok(())
    }
}

/// Reads a per-frame array given as (T,k) or (1,T,k).
fn per_frame(npz: &mut NpzIn, key: &str, k: usize, frames: Option<usize>) -> Result<Array2<f64>> {
    let a = npz.float_any(key)?;
    let a: ArrayD<f64> = match a.ndim() {
        3 if a.shape()[0] == 1 => a.index_axis_move(Axis(0), 0),
        _ => a,
    };
    npz.check_shape(key, a.shape(), &[frames, Some(k)])?;
    npz.check_finite(key, &a)?;
    Ok(a.into_dimensionality::<Ix2>().expect("checked rank"))
}

/// Reads betas given as (n,) with n <= 16, (1,n), (T,n) or (1,T,n); pads to 16.
fn read_betas(npz: &mut NpzIn, key: &str, t: usize) -> Result<Array2<f64>> {
    let a = npz.float_any(key)?;
    npz.check_finite(key, &a)?;
    let rows: Array2<f64> = match a.ndim() {
        1 => a
            .into_dimensionality::<ndarray::Ix1>()
            .expect("rank")
            .insert_axis(Axis(0)),
        2 => a.into_dimensionality::<Ix2>().expect("rank"),
        3 if a.shape()[0] == 1 => a
            .index_axis_move(Axis(0), 0)
            .into_dimensionality::<Ix2>()
            .expect("rank"),
        _ => {
            return Err(Error::invalid(
                npz.path().display(),
                key,
                format!(
                    "shape (n,), (1, n), ({t}, n) or (1, {t}, n), found {}",
                    fmt_shape(a.shape())
                ),
            ))
        }
    };
    let n = rows.ncols();
    if n == 0 || n > NUM_BETAS || !(rows.nrows() == 1 || rows.nrows() == t) {
        return Err(Error::invalid(
            npz.path().display(),
            key,
            format!(
                "1..=16 shape coefficients for 1 or {t} frames, found {}",
                fmt_shape(rows.shape())
            ),
        ));
    }
    let mut out = Array2::zeros((rows.nrows(), NUM_BETAS));
    out.slice_mut(s![.., 0..n]).assign(&rows);
    // Collapse identical per-frame rows into one.
    if out.nrows() > 1 && out.outer_iter().all(|r| r == out.row(0)) {
        out = out.row(0).to_owned().insert_axis(Axis(0));
    }
    Ok(out)
}

impl Motion {
    /// A seeded random motion for tests and benchmarks: every joint rotated about a random axis
    /// by up to `max_angle`, translations within 2 m, one random shape with |beta| < 2.
    pub fn random(frames: usize, seed: u64, max_angle: f64) -> Motion {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut m = Motion::zeros(frames);
        let mut p = [0.0; FULL_POSE];
        for t in 0..frames {
            for j in 0..NUM_JOINTS {
                let axis = nalgebra::Vector3::new(
                    rng.random_range(-1.0..1.0f64),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                let axis = axis / axis.norm().max(1e-9);
                let a = rng.random_range(0.0..max_angle);
                for k in 0..3 {
                    p[3 * j + k] = axis[k] * a;
                }
            }
            m.set_full_pose(t, &p);
            for k in 0..3 {
                m.trans[[t, k]] = rng.random_range(-2.0..2.0);
            }
        }
        for l in 0..NUM_BETAS {
            m.betas[[0, l]] = rng.random_range(-2.0..2.0);
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array3};

    #[test]
    fn loads_amass_and_batched_layouts() {
        let dir = tempfile::tempdir().unwrap();
        let m = Motion::random(4, 1, 1.0);
        // AMASS: poses (T,156), trans, betas (16,), with the usual extra keys.
        let amass = dir.path().join("amass.npz");
        let mut out = NpzOut::create(&amass).unwrap();
        let poses = Array2::from_shape_fn((4, 156), |(t, i)| m.full_pose(t)[i]);
        out.add("poses", &poses).unwrap();
        out.add("trans", &m.trans).unwrap();
        out.add("betas", &m.betas.row(0).to_owned()).unwrap();
        out.add("mocap_framerate", &ndarray::arr0(120.0)).unwrap();
        out.add_str("gender", "neutral").unwrap();
        out.finish().unwrap();
        assert_eq!(Motion::load(&amass).unwrap(), m);
        // ehm-gpu / Ego-Exo4D-HM with a leading batch axis and per-frame betas.
        let hm = dir.path().join("hm.npz");
        let mut out = NpzOut::create(&hm).unwrap();
        let lead = |a: &Array2<f64>| a.clone().insert_axis(Axis(0)).mapv(|x| x as f32);
        out.add("root_orient", &lead(&m.root_orient)).unwrap();
        out.add("pose_body", &lead(&m.pose_body)).unwrap();
        out.add("pose_hand", &lead(&m.pose_hand)).unwrap();
        out.add("trans", &lead(&m.trans)).unwrap();
        let bpf = Array3::from_shape_fn((1, 4, 16), |(_, _, l)| m.betas[[0, l]] as f32);
        out.add("betas_per_frame", &bpf).unwrap();
        out.finish().unwrap();
        let back = Motion::load(&hm).unwrap();
        assert_eq!(
            back.betas.nrows(),
            1,
            "identical per-frame betas collapse to one row"
        );
        assert!((&back.pose_body - &m.pose_body)
            .iter()
            .all(|d| d.abs() < 1e-6));
        // 10 betas pad to 16; 17 are an error naming the key.
        let ten = dir.path().join("ten.npz");
        let mut out = NpzOut::create(&ten).unwrap();
        out.add("poses", &poses).unwrap();
        out.add("trans", &m.trans).unwrap();
        out.add("betas", &Array1::<f64>::ones(10)).unwrap();
        out.finish().unwrap();
        let b = Motion::load(&ten).unwrap().betas;
        assert_eq!((b[[0, 9]], b[[0, 10]]), (1.0, 0.0));
        let bad = dir.path().join("bad.npz");
        let mut out = NpzOut::create(&bad).unwrap();
        out.add("poses", &poses).unwrap();
        out.add("trans", &Array2::<f64>::zeros((3, 3))).unwrap();
        out.add("betas", &Array1::<f64>::ones(17)).unwrap();
        out.finish().unwrap();
        let e = Motion::load(&bad).unwrap_err().to_string();
        assert!(
            e.contains("bad.npz") && e.contains("trans") && e.contains("(4, 3)"),
            "{e}"
        );
    }
}
