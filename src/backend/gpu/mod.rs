//! The GPU backend: WGSL compute kernels dispatched through wgpu, in f32.

pub mod camera;
pub mod context;
pub mod crop;
pub mod fit;
pub mod render;
pub mod shaders;
pub mod shared;
pub mod skin;
pub mod triangulate;

pub use context::{AdapterRequest, GpuContext};

use super::{Backend, SkinOutput, Skinned};
use crate::error::Result;
use crate::fit::{FitBatch, FitJob};
use crate::model::{Motion, SmplhModel};
use crate::progress::Progress;
use crate::triangulate::{TriInput, TriOptions, TriOutput};
use std::sync::{Arc, Mutex};

/// The GPU backend: a device and the models uploaded to it.
pub struct GpuBackend {
    /// The device.
    pub ctx: Arc<GpuContext>,
    model: Mutex<Option<Arc<skin::GpuModel>>>,
    budget: std::sync::atomic::AtomicU64,
    crop_buffers: Mutex<Option<crop::CropBuffers>>,
}

impl GpuBackend {
    /// Opens the adapter `req` selects.
    pub fn new(req: &AdapterRequest) -> Result<Self> {
        Ok(GpuBackend {
            ctx: Arc::new(GpuContext::new(req)?),
            model: Mutex::new(None),
            budget: std::sync::atomic::AtomicU64::new(fit::DEFAULT_BUDGET),
            crop_buffers: Mutex::new(None),
        })
    }

    /// Sets the device memory one fit batch may take (bytes; default [`fit::DEFAULT_BUDGET`]).
    pub fn set_memory_budget(&self, bytes: u64) {
        self.budget
            .store(bytes.max(1), std::sync::atomic::Ordering::Relaxed);
    }

    /// The device memory one fit batch may take, bytes.
    pub fn memory_budget(&self) -> u64 {
        self.budget.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Compiles every fit kernel (a batch compiles them on first use otherwise).
    pub fn prepare_fit(&self) -> Result<()> {
        for (shader, entries) in fit::KERNELS {
            for e in *entries {
                self.ctx.kernel(shader, e)?;
            }
        }
        Ok(())
    }

    /// The uploaded copy of `model` (uploaded on first use; the last model is kept).
    pub fn model(&self, model: &SmplhModel) -> Result<Arc<skin::GpuModel>> {
        let mut g = self.model.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(m) = g.as_ref().filter(|m| m.id == model.id) {
            return Ok(m.clone());
        }
        let m = Arc::new(skin::GpuModel::upload(&self.ctx, model)?);
        *g = Some(m.clone());
        Ok(m)
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> String {
        format!("gpu: {}", self.ctx.describe())
    }

    fn is_gpu(&self) -> bool {
        true
    }

    fn skin(&self, model: &SmplhModel, motion: &Motion, output: SkinOutput) -> Result<Skinned> {
        motion.validate("motion")?;
        self.ctx.alive()?;
        let gm = self.model(model)?;
        skin::skin(&self.ctx, &gm, motion, output)
    }

    fn triangulate(
        &self,
        input: &TriInput,
        opts: &TriOptions,
        progress: &Progress,
    ) -> Result<TriOutput> {
        self.ctx.alive()?;
        triangulate::run(&self.ctx, input, opts, progress)
    }

    fn fit_batch(&self, jobs: &[FitJob], progress: &Progress) -> Result<FitBatch> {
        self.ctx.alive()?;
        if jobs.iter().any(|j| j.problem.calibrates_jointly()) {
            return Err(crate::error::Error::usage(
                "fit option calibration_solve \"joint\" runs on the CPU backend only (--backend \
                 cpu); the GPU backend calibrates with \"alternate\"",
            ));
        }
        let budget = self.memory_budget();
        crate::fit::calibrate::fit_batch(jobs, &mut |j| {
            fit::fit_batch(&self.ctx, j, budget, progress)
        })
    }

    fn crop(
        &self,
        frame: &image::RgbImage,
        jobs: &[crate::detect::crop::CropJob],
        model: &crate::detect::config::ModelConfig,
    ) -> Result<Vec<f32>> {
        self.ctx.alive()?;
        let mut buffers = self
            .crop_buffers
            .lock()
            .map_err(|_| crate::error::Error::gpu("the crop warp's buffers were poisoned"))?;
        crop::run(&self.ctx, &mut buffers, frame, jobs, model)
    }

    fn set_memory_budget(&self, bytes: u64) {
        GpuBackend::set_memory_budget(self, bytes)
    }

    fn prepare_fit(&self) -> Result<()> {
        GpuBackend::prepare_fit(self)
    }
}
