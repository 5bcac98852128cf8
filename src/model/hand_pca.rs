//! MANO hand PCA: the basis that turns PCA hand coefficients into axis-angle hand poses, read from
//! an SMPL-X or MANO-merged model file (`hands_componentsl`, `hands_componentsr` (n, 45) and
//! `hands_meanl`, `hands_meanr` (45)). AMASS SMPL+H files have no such keys.
//!
//! For one hand, with c the coefficients (k <= n of them) and C the components:
//! `axis_angle = c C[..k] + mean`, the decoding of smplx's `use_pca=True` with
//! `flat_hand_mean=False`. The Ego-Exo4D-HM release's `hand_pose` (1, T, 90) holds 45
//! coefficients per hand, left then right (smplx's order), *without* the mean: the mean is added
//! when decoding, as here. A file whose coefficients were fitted with `flat_hand_mean=True`
//! decodes with `add_mean = false`.

use crate::error::{Error, Result};
use crate::io::npz::NpzIn;
use ndarray::{s, Array1, Array2, ArrayView2, Ix1, Ix2};
use std::path::Path;

/// Hand joints' axis-angle values per hand (15 joints x 3).
pub const HAND_DOF: usize = 45;

/// The PCA basis of both hands.
#[derive(Clone, Debug, PartialEq)]
pub struct HandPca {
    /// Left hand components (n, 45), one per row.
    pub components_l: Array2<f64>,
    /// Right hand components (n, 45).
    pub components_r: Array2<f64>,
    /// Left hand mean pose (45).
    pub mean_l: Array1<f64>,
    /// Right hand mean pose (45).
    pub mean_r: Array1<f64>,
}

impl HandPca {
    /// Reads the basis from an npz holding the four keys (an SMPL-X model npz, or an SMPL+H
    /// npz merged with MANO by smplx's tools/merge_smplh_mano.py).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let mut npz = NpzIn::open(path)?;
        if !npz.has("hands_componentsl") {
            return Err(Error::invalid(
                path.display(),
                "hands_componentsl",
                "a hand PCA basis (hands_componentsl/r, hands_meanl/r, as in SMPL-X's and MANO's \
                 model files; AMASS SMPL+H files have none)",
            ));
        }
        let mut comp = |key: &str| -> Result<Array2<f64>> {
            let a = npz.float(key, &[None, Some(HAND_DOF)])?;
            let n = a.shape()[0];
            if n == 0 || n > HAND_DOF {
                return Err(Error::invalid(
                    path.display(),
                    key,
                    format!("1..={HAND_DOF} components, found {n}"),
                ));
            }
            Ok(a.into_dimensionality::<Ix2>().expect("checked rank"))
        };
        let components_l = comp("hands_componentsl")?;
        let components_r = comp("hands_componentsr")?;
        let mut mean = |key: &str| -> Result<Array1<f64>> {
            let a = npz.float(key, &[Some(HAND_DOF)])?;
            Ok(a.into_dimensionality::<Ix1>().expect("checked rank"))
        };
        Ok(HandPca {
            mean_l: mean("hands_meanl")?,
            mean_r: mean("hands_meanr")?,
            components_l,
            components_r,
        })
    }

    /// Axis-angle hands (T, 90), left then right, from PCA coefficients (T, 2k), left then
    /// right, k per hand (at most the basis' component count); the mean is added when
    /// `add_mean`.
    pub fn to_axis_angle(&self, coeffs: ArrayView2<f64>, add_mean: bool) -> Result<Array2<f64>> {
        let width = coeffs.ncols();
        let n = self.components_l.nrows().min(self.components_r.nrows());
        if width % 2 != 0 || width / 2 > n || width == 0 {
            return Err(Error::usage(format!(
                "hand PCA: {width} coefficients per frame, expected 2 x k with k <= {n} (the basis' components)"
            )));
        }
        let k = width / 2;
        let mut out = Array2::zeros((coeffs.nrows(), 2 * HAND_DOF));
        for (h, (comp, mean)) in [
            (&self.components_l, &self.mean_l),
            (&self.components_r, &self.mean_r),
        ]
        .into_iter()
        .enumerate()
        {
            let c = coeffs.slice(s![.., h * k..(h + 1) * k]);
            let mut aa = c.dot(&comp.slice(s![..k, ..]));
            if add_mean {
                aa += &mean.view().insert_axis(ndarray::Axis(0));
            }
            out.slice_mut(s![.., h * HAND_DOF..(h + 1) * HAND_DOF])
                .assign(&aa);
        }
        Ok(out)
    }
}
