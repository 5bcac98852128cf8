//! The SMPL-H body model: loading and validation, the skeleton constants, linear blend skinning
//! (the CPU reference), motion parameters, and a synthetic model generator.

pub mod hand_pca;
pub mod lbs;
pub mod limits;
mod load;
pub mod motion;
pub mod skeleton;
pub mod sparse;
pub mod synth;

pub use motion::{Motion, FULL_POSE};
pub use skeleton::*;
pub use sparse::Csr;

use ndarray::{Array2, Array3};
use std::sync::atomic::{AtomicU64, Ordering};

static NEXT_MODEL_ID: AtomicU64 = AtomicU64::new(1);

/// An SMPL-H model in f64, validated, with the shape directions padded to 16.
#[derive(Clone, Debug)]
pub struct SmplhModel {
    /// A process-unique id, so backends can cache uploaded copies.
    pub id: u64,
    /// Where it came from (a path or "synthetic").
    pub source: String,
    /// Rest-pose template vertices (V, 3).
    pub v_template: Array2<f64>,
    /// Triangle faces.
    pub faces: Vec<[u32; 3]>,
    /// Joint regressor: 52 rows over the vertices.
    pub j_regressor: Csr,
    /// Skinning weights: one row per vertex over the 52 joints.
    pub weights: Csr,
    /// Shape directions (V*3, 16); row `3v + k`.
    pub shapedirs: Array2<f64>,
    /// Pose directions (V*3, 459); row `3v + k`, column `9(j-1) + 3r + c`.
    pub posedirs: Array2<f64>,
    /// How many betas the file had (10 or 16); the rest are zero directions.
    pub file_betas: usize,
    /// Regressed rest joints of the template (52, 3).
    pub j_template: Array2<f64>,
    /// Regressed shape directions of the joints (52, 3, 16).
    pub j_shapedirs: Array3<f64>,
}

impl SmplhModel {
    /// Assembles a model from validated parts and derives the regressed joint quantities.
    #[allow(clippy::too_many_arguments)] // the model file's arrays, one argument each
    pub fn from_parts(
        source: String,
        v_template: Array2<f64>,
        faces: Vec<[u32; 3]>,
        j_regressor: Csr,
        weights: Csr,
        shapedirs: Array2<f64>,
        posedirs: Array2<f64>,
        file_betas: usize,
    ) -> Self {
        let mut j_template = Array2::zeros((NUM_JOINTS, 3));
        let mut j_shapedirs = Array3::zeros((NUM_JOINTS, 3, NUM_BETAS));
        for j in 0..NUM_JOINTS {
            for (v, w) in j_regressor.row(j) {
                for k in 0..3 {
                    j_template[[j, k]] += w * v_template[[v, k]];
                    for l in 0..NUM_BETAS {
                        j_shapedirs[[j, k, l]] += w * shapedirs[[3 * v + k, l]];
                    }
                }
            }
        }
        SmplhModel {
            id: NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed),
            source,
            v_template,
            faces,
            j_regressor,
            weights,
            shapedirs,
            posedirs,
            file_betas,
            j_template,
            j_shapedirs,
        }
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.v_template.nrows()
    }

    /// Rest joints for shape `betas`: J = J_template + J_shapedirs * betas.
    pub fn rest_joints(&self, betas: &[f64; NUM_BETAS]) -> [[f64; 3]; NUM_JOINTS] {
        let mut out = [[0.0; 3]; NUM_JOINTS];
        for (j, o) in out.iter_mut().enumerate() {
            for (k, ok) in o.iter_mut().enumerate() {
                let mut s = self.j_template[[j, k]];
                for (l, b) in betas.iter().enumerate() {
                    s += self.j_shapedirs[[j, k, l]] * b;
                }
                *ok = s;
            }
        }
        out
    }

    /// Shaped, unposed vertex `v` for `betas`.
    pub fn shaped_vertex(&self, v: usize, betas: &[f64; NUM_BETAS]) -> [f64; 3] {
        let mut p = [0.0; 3];
        for (k, pk) in p.iter_mut().enumerate() {
            let row = self.shapedirs.row(3 * v + k);
            *pk = self.v_template[[v, k]] + row.iter().zip(betas).map(|(a, b)| a * b).sum::<f64>();
        }
        p
    }
}
