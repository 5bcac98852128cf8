//! The CPU backend: the f64 reference implementations, parallel over frames with rayon.

use super::{Backend, SkinOutput, Skinned};
use crate::error::Result;
use crate::fit::{FitBatch, FitJob};
use crate::model::{lbs, Motion, SmplhModel};
use crate::progress::Progress;
use crate::triangulate::{TriInput, TriOptions, TriOutput};
use ndarray::Array3;

/// The CPU reference backend.
#[derive(Clone, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    /// The CPU backend on rayon's global pool.
    pub fn new() -> Self {
        CpuBackend
    }
}

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn is_gpu(&self) -> bool {
        false
    }

    fn skin(&self, model: &SmplhModel, motion: &Motion, output: SkinOutput) -> Result<Skinned> {
        motion.validate("motion")?;
        let nv = model.num_vertices();
        let mut vertices = (output == SkinOutput::Vertices)
            .then(|| Array3::<f32>::zeros((motion.frames(), nv, 3)));
        let joints = lbs::skin_chunked(
            model,
            motion,
            output != SkinOutput::Joints,
            |range, chunk| {
                if let Some(v) = vertices.as_mut() {
                    let dst = &mut v.as_slice_mut().expect("standard layout")
                        [range.start * nv * 3..range.end * nv * 3];
                    for (d, s) in dst.iter_mut().zip(chunk.iter()) {
                        *d = *s as f32;
                    }
                }
            },
        );
        Ok(Skinned {
            vertices,
            joints: joints.mapv(|x| x as f32),
        })
    }

    fn crop(
        &self,
        frame: &image::RgbImage,
        jobs: &[crate::detect::crop::CropJob],
        model: &crate::detect::config::ModelConfig,
    ) -> Result<Vec<f32>> {
        Ok(crate::detect::crop::warp_jobs(frame, jobs, model))
    }

    fn triangulate(
        &self,
        input: &TriInput,
        opts: &TriOptions,
        progress: &Progress,
    ) -> Result<TriOutput> {
        Ok(crate::triangulate::cpu::run(input, opts, progress))
    }

    fn fit_batch(&self, jobs: &[FitJob], progress: &Progress) -> Result<FitBatch> {
        crate::fit::calibrate::fit_batch(jobs, &mut |j| {
            Ok(crate::fit::engine::fit_batch_cpu(j, progress))
        })
    }
}
