//! The compute backends: one set of functions over whole takes, implemented twice.
//!
//! [`CpuBackend`] is plain Rust in f64 and is the specification; [`GpuBackend`] runs the same
//! functions as WGSL compute kernels through wgpu in f32. The pipeline and the CLI are written once
//! against [`Backend`].

pub mod cpu;
pub mod gpu;

pub use cpu::CpuBackend;
pub use gpu::GpuBackend;

use crate::error::Result;
use crate::fit::{FitBatch, FitJob};
use crate::model::{Motion, SmplhModel};
use crate::progress::Progress;
use crate::triangulate::{TriInput, TriOptions, TriOutput};
use ndarray::Array3;

/// What skinning returns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SkinOutput {
    /// Vertices and joints.
    Vertices,
    /// Only the 73 joints (skeleton and vertex keypoints); the full mesh is not computed.
    Joints,
    /// The full mesh is computed but only the joints are returned (throughput measurement).
    Discard,
}

/// Skinning results in f32.
#[derive(Clone, Debug)]
pub struct Skinned {
    /// Vertices (T, V, 3), when asked for.
    pub vertices: Option<Array3<f32>>,
    /// The 73 model joints (T, 73, 3): 52 skeleton joints, then the 21 vertex keypoints.
    pub joints: Array3<f32>,
}

/// The functions every backend implements.
pub trait Backend: Send + Sync {
    /// A one-line description (`cpu (2 threads)`, `gpu: NVIDIA H100 (Vulkan)`).
    fn name(&self) -> String;
    /// Whether this backend runs on a GPU.
    fn is_gpu(&self) -> bool;
    /// Linear blend skinning of all frames of `motion` (spec/smplh.md 1.5).
    fn skin(&self, model: &SmplhModel, motion: &Motion, output: SkinOutput) -> Result<Skinned>;
    /// Triangulation of every (frame, keypoint) of a take (stage 2).
    fn triangulate(
        &self,
        input: &TriInput,
        opts: &TriOptions,
        progress: &Progress,
    ) -> Result<TriOutput>;
    /// Fits every job (stage 3), as one batch where the backend can, with the keypoint
    /// calibration's rounds ([`crate::fit::calibrate`]) for problems that calibrate. A take that fails carries
    /// its own error in the result; an error of the whole batch (the device lost) is returned.
    fn fit_batch(&self, jobs: &[FitJob], progress: &Progress) -> Result<FitBatch>;
    /// The crop warp of stage 1: the crops `jobs` of `frame` as `model`'s inputs, one after
    /// another (each height x width x 3 values in the model's layout and channel order).
    fn crop(
        &self,
        frame: &image::RgbImage,
        jobs: &[crate::detect::crop::CropJob],
        model: &crate::detect::config::ModelConfig,
    ) -> Result<Vec<f32>>;
    /// Sets the device memory one fit batch may take, bytes (GPU; the CPU ignores it).
    fn set_memory_budget(&self, _bytes: u64) {}
    /// Compiles what the fit needs ahead of the first batch (GPU kernels; nothing on the CPU).
    fn prepare_fit(&self) -> Result<()> {
        Ok(())
    }
}

/// A shared backend is a backend (one device shared by threads, tests or a batch's workers).
impl<B: Backend + ?Sized> Backend for std::sync::Arc<B> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn is_gpu(&self) -> bool {
        (**self).is_gpu()
    }
    fn skin(&self, model: &SmplhModel, motion: &Motion, output: SkinOutput) -> Result<Skinned> {
        (**self).skin(model, motion, output)
    }
    fn triangulate(
        &self,
        input: &TriInput,
        opts: &TriOptions,
        progress: &Progress,
    ) -> Result<TriOutput> {
        (**self).triangulate(input, opts, progress)
    }
    fn fit_batch(&self, jobs: &[FitJob], progress: &Progress) -> Result<FitBatch> {
        (**self).fit_batch(jobs, progress)
    }
    fn crop(
        &self,
        frame: &image::RgbImage,
        jobs: &[crate::detect::crop::CropJob],
        model: &crate::detect::config::ModelConfig,
    ) -> Result<Vec<f32>> {
        (**self).crop(frame, jobs, model)
    }
    fn set_memory_budget(&self, bytes: u64) {
        (**self).set_memory_budget(bytes)
    }
    fn prepare_fit(&self) -> Result<()> {
        (**self).prepare_fit()
    }
}

/// The `--backend` choice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum BackendChoice {
    /// A hardware GPU adapter if there is one, else the CPU backend.
    #[default]
    Auto,
    /// A GPU adapter (software rasterisers such as lavapipe included); an error if there is none.
    Gpu,
    /// The CPU reference backend.
    Cpu,
}

/// A selected backend, with the notice to print when `auto` fell back to the CPU.
pub struct Selected {
    /// The backend.
    pub backend: Box<dyn Backend>,
    /// A one-line notice for the user, if any.
    pub notice: Option<String>,
}

/// Opens the backend for `choice`. GPU adapters can be narrowed with `EHM_GPU_BACKEND` and
/// `EHM_GPU_ADAPTER`.
pub fn select(choice: BackendChoice) -> Result<Selected> {
    match choice {
        BackendChoice::Cpu => Ok(Selected {
            backend: Box::new(CpuBackend::new()),
            notice: None,
        }),
        BackendChoice::Gpu => Ok(Selected {
            backend: Box::new(GpuBackend::new(&gpu::AdapterRequest::from_env(true)?)?),
            notice: None,
        }),
        BackendChoice::Auto => {
            let req = gpu::AdapterRequest::from_env(false)?;
            match GpuBackend::new(&req) {
                Ok(b) => Ok(Selected {
                    backend: Box::new(b),
                    notice: None,
                }),
                Err(e) => Ok(Selected {
                    backend: Box::new(CpuBackend::new()),
                    notice: Some(format!("note: using the CPU backend ({e}; --backend gpu accepts software adapters)")),
                }),
            }
        }
    }
}
