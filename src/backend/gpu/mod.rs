//! The GPU backend: WGSL compute kernels dispatched through wgpu, in f32.

pub mod camera;
pub mod context;
pub mod fit;
pub mod fit_solve;
pub mod shaders;
pub mod skin;
pub mod triangulate;

pub use context::{AdapterRequest, GpuContext};

use super::{Backend, SkinOutput, Skinned};
use crate::error::Result;
use crate::fit::{FitEngine, FitProblem, FitState};
use crate::model::{Motion, SmplhModel};
use crate::progress::Progress;
use crate::triangulate::{TriInput, TriOptions, TriOutput};
use std::sync::{Arc, Mutex};

/// The GPU backend: a device and the models uploaded to it.
pub struct GpuBackend {
    /// The device.
    pub ctx: Arc<GpuContext>,
    model: Mutex<Option<Arc<skin::GpuModel>>>,
}

impl GpuBackend {
    /// Opens the adapter `req` selects.
    pub fn new(req: &AdapterRequest) -> Result<Self> {
        Ok(GpuBackend {
            ctx: Arc::new(GpuContext::new(req)?),
            model: Mutex::new(None),
        })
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
        let gm = self.model(model)?;
        skin::skin(&self.ctx, &gm, motion, output)
    }

    fn triangulate(
        &self,
        input: &TriInput,
        opts: &TriOptions,
        progress: &Progress,
    ) -> Result<TriOutput> {
        triangulate::run(&self.ctx, input, opts, progress)
    }

    fn fit_engine<'a>(
        &'a self,
        problem: &'a FitProblem,
        start: FitState,
    ) -> Result<Box<dyn FitEngine + 'a>> {
        Ok(Box::new(fit::GpuEngine::new(&self.ctx, problem, &start)?))
    }
}
