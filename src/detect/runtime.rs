//! ONNX Runtime through `ort` with `load-dynamic`: the runtime library is found at run time
//! (`ORT_DYLIB_PATH`, else `libonnxruntime.so` / `.dylib` / `onnxruntime.dll` on the loader's
//! path), once per process; sessions run on a chosen execution provider, falling back to the CPU
//! with a notice when the library lacks it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::ep::ExecutionProvider;

use crate::error::{Error, Result};

/// Execution providers `detect` can ask for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Ep {
    /// ONNX Runtime's own CPU kernels (every build has them).
    #[default]
    Cpu,
    /// NVIDIA CUDA (the `onnxruntime-gpu` wheel's library).
    Cuda,
    /// Apple Core ML.
    Coreml,
    /// DirectML (Windows).
    Directml,
}

impl Ep {
    /// ONNX Runtime's name of the provider.
    fn ort_name(self) -> &'static str {
        match self {
            Ep::Cpu => ort::ep::CPU::NAME,
            Ep::Cuda => ort::ep::CUDA::NAME,
            Ep::Coreml => ort::ep::CoreML::NAME,
            Ep::Directml => ort::ep::DirectML::NAME,
        }
    }

    fn available(self) -> bool {
        let r = match self {
            Ep::Cpu => Ok(true),
            Ep::Cuda => ort::ep::CUDA::is_available(),
            Ep::Coreml => ort::ep::CoreML::is_available(),
            Ep::Directml => ort::ep::DirectML::is_available(),
        };
        r.unwrap_or(false)
    }

    fn dispatch(self) -> ort::ep::ExecutionProviderDispatch {
        match self {
            Ep::Cpu => ort::ep::CPU::default().build(),
            Ep::Cuda => ort::ep::CUDA::default().build().error_on_failure(),
            Ep::Coreml => ort::ep::CoreML::default().build().error_on_failure(),
            Ep::Directml => ort::ep::DirectML::default().build().error_on_failure(),
        }
    }
}

/// The library file name the loader looks for when `ORT_DYLIB_PATH` is not set.
fn default_library() -> &'static str {
    if cfg!(target_os = "windows") {
        "onnxruntime.dll"
    } else if cfg!(target_os = "macos") {
        "libonnxruntime.dylib"
    } else {
        "libonnxruntime.so"
    }
}

/// The process's ONNX Runtime environment (one per process), or why there is none.
static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();

/// Loads the runtime library (once per process) and returns the environment. A missing or
/// unloadable library is an error that names `ORT_DYLIB_PATH` and where it looked.
pub fn environment() -> Result<&'static ort::environment::Environment> {
    let env = ENV.get_or_init(|| {
        let (path, from_env) = match std::env::var_os("ORT_DYLIB_PATH") {
            Some(p) if !p.is_empty() => (PathBuf::from(p), true),
            _ => (PathBuf::from(default_library()), false),
        };
        if from_env && !path.is_file() {
            return Err(format!(
                "ORT_DYLIB_PATH={}: no such file; point ORT_DYLIB_PATH at ONNX Runtime's library (libonnxruntime.so.1.* from the onnxruntime wheel on PyPI, or onnxruntime-gpu's for CUDA)",
                path.display()
            ));
        }
        let builder = ort::init_from(&path).map_err(|e| {
            format!(
                "the ONNX Runtime library could not be loaded ({e}); {} (ORT_DYLIB_PATH: the path of libonnxruntime.so.1.* from the onnxruntime wheel on PyPI, or onnxruntime-gpu's for CUDA)",
                if from_env {
                    "check ORT_DYLIB_PATH".to_string()
                } else {
                    format!("ORT_DYLIB_PATH is not set and {} is not on the loader's path; set ORT_DYLIB_PATH", default_library())
                }
            )
        })?;
        builder
            .with_name("ehm-gpu")
            .build()
            .map_err(|e| format!("ONNX Runtime environment: {e}"))
    });
    env.as_ref().map_err(|e| Error::usage(e.clone()))
}

/// A loaded model: an ONNX Runtime session, its input's name and shape.
pub struct Session {
    session: ort::session::Session,
    /// The file, for messages.
    pub path: PathBuf,
    /// The provider the session runs on.
    pub ep: Ep,
    /// The input's name.
    pub input: String,
    /// The input's shape as the file declares it (-1: dynamic).
    pub input_shape: Vec<i64>,
}

/// Opens the model at `path` on `ep` (the CPU, with a notice in `notices`, where the library
/// lacks `ep`), with `threads` intra-op threads (0: ONNX Runtime's default). `input` names the
/// input to feed (`None`: the model's first).
pub fn open(
    path: &Path,
    ep: Ep,
    threads: usize,
    input: Option<&str>,
    notices: &mut Vec<String>,
) -> Result<Session> {
    if !path.is_file() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such model file"),
        ));
    }
    let env = environment()?;
    let mut ep_used = ep;
    if ep != Ep::Cpu && !ep.available() {
        notices.push(format!(
            "the ONNX Runtime library has no {} execution provider; running {} on the CPU",
            ep.ort_name(),
            path.display()
        ));
        ep_used = Ep::Cpu;
    }
    let err = |e: String| Error::invalid(path.display(), "ONNX model", e);
    let mut builder = ort::session::Session::builder(env).map_err(|e| err(e.to_string()))?;
    if threads > 0 {
        builder = builder
            .with_intra_threads(threads)
            .map_err(|e| err(e.to_string()))?;
    }
    builder = builder
        .with_execution_providers([ep_used.dispatch()])
        .map_err(|e| err(format!("execution provider {}: {e}", ep_used.ort_name())))?;
    let session = builder
        .commit_from_file(path)
        .map_err(|e| err(format!("a model ONNX Runtime loads ({e})")))?;
    let inputs = session.inputs();
    let chosen = match input {
        Some(name) => inputs.iter().find(|i| i.name() == name).ok_or_else(|| {
            err(format!(
                "an input named {name:?}; the model has [{}]",
                inputs
                    .iter()
                    .map(|i| i.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?,
        None => inputs
            .first()
            .ok_or_else(|| err("at least one input".to_string()))?,
    };
    let input_shape: Vec<i64> = chosen
        .dtype()
        .tensor_shape()
        .map(|s| s.iter().copied().collect())
        .ok_or_else(|| err(format!("input {:?} to be a tensor", chosen.name())))?;
    let input = chosen.name().to_string();
    Ok(Session {
        session,
        path: path.to_path_buf(),
        ep: ep_used,
        input,
        input_shape,
    })
}

/// One output tensor of a run: its shape and values (f32).
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

impl Session {
    /// The largest batch one run takes: the input's first dimension where the file fixes it,
    /// else `want`.
    pub fn max_batch(&self, want: usize) -> usize {
        match self.input_shape.first() {
            Some(&d) if d > 0 => d as usize,
            _ => want.max(1),
        }
    }

    /// Runs one batch: `data` holds `shape` (batch first) row-major; returns the outputs named
    /// `names`. The shape must match the model's declared input (dynamic dimensions aside).
    pub fn run(&mut self, shape: &[usize], data: Vec<f32>, names: &[&str]) -> Result<Vec<Output>> {
        let declared = &self.input_shape;
        let matches = declared.len() == shape.len()
            && declared
                .iter()
                .zip(shape)
                .all(|(&d, &s)| d < 0 || d as usize == s);
        if !matches {
            return Err(Error::invalid(
                self.path.display(),
                format!("input {:?}", self.input),
                format!(
                    "a shape the config's input matches: the model declares {declared:?}, the config gives {shape:?} (check size, layout and batch in the model config)"
                ),
            ));
        }
        let path = self.path.display().to_string();
        let err = |e: String| Error::invalid(&path, "inference", e);
        let tensor = ort::value::Tensor::from_array((shape.to_vec(), data.into_boxed_slice()))
            .map_err(|e| err(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input.as_str() => tensor])
            .map_err(|e| err(e.to_string()))?;
        names
            .iter()
            .map(|n| {
                let v = outputs.get(*n).ok_or_else(|| {
                    Error::invalid(
                        &path,
                        "outputs",
                        format!("an output named {n:?} (see the model config's output names)"),
                    )
                })?;
                let (s, d) = v
                    .try_extract_tensor::<f32>()
                    .map_err(|e| err(format!("output {n:?} as f32: {e}")))?;
                Ok(Output {
                    shape: s.iter().map(|&x| x.max(0) as usize).collect(),
                    data: d.to_vec(),
                })
            })
            .collect()
    }
}
