//! The wgpu context: adapter selection, device with the adapter's limits, buffers, cached
//! pipelines, 2-D dispatch and readback.

use crate::error::{Error, Result};
use bytemuck::Pod;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use wgpu::util::DeviceExt;

/// Environment variable naming the wgpu backend(s): `vulkan`, `metal`, `dx12`, `gl` (comma list).
pub const ENV_BACKEND: &str = "EHM_GPU_BACKEND";
/// Environment variable holding a case-insensitive substring of the adapter name to use.
pub const ENV_ADAPTER: &str = "EHM_GPU_ADAPTER";

/// Which adapter to open.
#[derive(Clone, Debug, Default)]
pub struct AdapterRequest {
    /// Backends to search; `None` means all (or `EHM_GPU_BACKEND`, then `WGPU_BACKEND`).
    pub backends: Option<wgpu::Backends>,
    /// Substring of the adapter name (or `EHM_GPU_ADAPTER`).
    pub name: Option<String>,
    /// Whether software rasterisers (lavapipe, WARP, SwiftShader) may be chosen.
    pub allow_software: bool,
}

impl AdapterRequest {
    /// A request that reads `EHM_GPU_BACKEND` and `EHM_GPU_ADAPTER`.
    pub fn from_env(allow_software: bool) -> Result<Self> {
        let backends = match std::env::var(ENV_BACKEND) {
            Ok(s) if !s.trim().is_empty() => Some(parse_backends(&s)?),
            _ => None,
        };
        let name = std::env::var(ENV_ADAPTER)
            .ok()
            .filter(|s| !s.trim().is_empty());
        Ok(AdapterRequest {
            backends,
            name,
            allow_software,
        })
    }
}

/// Parses a comma-separated backend list such as `vulkan,metal`.
pub fn parse_backends(s: &str) -> Result<wgpu::Backends> {
    let mut b = wgpu::Backends::empty();
    for part in s.split(',').map(|p| p.trim().to_ascii_lowercase()) {
        b |= match part.as_str() {
            "vulkan" | "vk" => wgpu::Backends::VULKAN,
            "metal" | "mtl" => wgpu::Backends::METAL,
            "dx12" | "d3d12" => wgpu::Backends::DX12,
            "gl" | "gles" | "opengl" => wgpu::Backends::GL,
            "all" => wgpu::Backends::all(),
            other => {
                return Err(Error::usage(format!(
                    "{ENV_BACKEND}: unknown backend '{other}' (expected vulkan, metal, dx12, gl or all)"
                )))
            }
        };
    }
    Ok(b)
}

fn instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    desc.backends = backends;
    wgpu::Instance::new(desc)
}

fn default_backends(req: &AdapterRequest) -> wgpu::Backends {
    req.backends
        .or_else(wgpu::Backends::from_env)
        .unwrap_or(wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12)
}

/// Whether an adapter is a software rasteriser.
pub fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
        || [
            "llvmpipe",
            "lavapipe",
            "swiftshader",
            "warp",
            "microsoft basic render",
        ]
        .iter()
        .any(|s| info.name.to_ascii_lowercase().contains(s))
}

/// All adapters the request's backends expose.
pub fn list_adapters(req: &AdapterRequest) -> Vec<wgpu::AdapterInfo> {
    let inst = instance(default_backends(req));
    pollster::block_on(inst.enumerate_adapters(default_backends(req)))
        .iter()
        .map(|a| a.get_info())
        .collect()
}

/// Ranks adapters: discrete, integrated, virtual, other, software.
fn rank(info: &wgpu::AdapterInfo) -> u8 {
    if is_software(info) {
        return 4;
    }
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        _ => 3,
    }
}

/// A compiled compute kernel.
pub struct Kernel {
    /// The pipeline.
    pub pipeline: wgpu::ComputePipeline,
    /// Its bind group 0 layout (derived from the shader).
    pub layout: wgpu::BindGroupLayout,
    /// The group-0 bindings the entry point uses (the derived layout holds only these).
    pub used: Vec<u32>,
    /// A label for errors.
    pub label: String,
}

/// The group-0 binding indices that entry point `entry` of a validated module uses.
fn used_bindings(
    module: &naga::Module,
    info: &naga::valid::ModuleInfo,
    entry: &str,
) -> Result<Vec<u32>> {
    let idx = module
        .entry_points
        .iter()
        .position(|e| e.name == entry)
        .ok_or_else(|| Error::gpu(format!("no entry point {entry}")))?;
    let fi = info.get_entry_point(idx);
    let mut used: Vec<u32> = module
        .global_variables
        .iter()
        .filter(|(h, _)| !fi[*h].is_empty())
        .filter_map(|(_, g)| {
            g.binding
                .as_ref()
                .filter(|b| b.group == 0)
                .map(|b| b.binding)
        })
        .collect();
    used.sort_unstable();
    Ok(used)
}

/// What the device was asked to do, counted as it happens (read with [`GpuContext::stats`]).
#[derive(Debug, Default)]
pub struct Stats {
    dispatches: AtomicU64,
    submits: AtomicU64,
    waits: AtomicU64,
    uploaded: AtomicU64,
    read_back: AtomicU64,
    buffers: AtomicU64,
    buffer_bytes: AtomicU64,
    bind_groups: AtomicU64,
}

/// A snapshot of [`Stats`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StatsSnapshot {
    /// Compute dispatches recorded.
    pub dispatches: u64,
    /// Queue submissions.
    pub submits: u64,
    /// Blocking waits (polls that wait, buffer maps).
    pub waits: u64,
    /// Bytes written to buffers (initial contents included).
    pub uploaded: u64,
    /// Bytes read back.
    pub read_back: u64,
    /// Buffers created.
    pub buffers: u64,
    /// Bytes of the buffers created.
    pub buffer_bytes: u64,
    /// Bind groups created.
    pub bind_groups: u64,
}

impl std::ops::Sub for StatsSnapshot {
    type Output = StatsSnapshot;
    fn sub(self, o: StatsSnapshot) -> StatsSnapshot {
        StatsSnapshot {
            dispatches: self.dispatches - o.dispatches,
            submits: self.submits - o.submits,
            waits: self.waits - o.waits,
            uploaded: self.uploaded - o.uploaded,
            read_back: self.read_back - o.read_back,
            buffers: self.buffers - o.buffers,
            buffer_bytes: self.buffer_bytes - o.buffer_bytes,
            bind_groups: self.bind_groups - o.bind_groups,
        }
    }
}

fn bump(c: &AtomicU64, n: u64) {
    c.fetch_add(n, Ordering::Relaxed);
}

/// An open GPU device with its queue.
pub struct GpuContext {
    /// The chosen adapter's description.
    pub info: wgpu::AdapterInfo,
    /// Device limits (the adapter's own).
    pub limits: wgpu::Limits,
    /// Device features.
    pub features: wgpu::Features,
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    kernels: Mutex<HashMap<String, Arc<Kernel>>>,
    errors: Arc<Mutex<Option<String>>>,
    lost: Arc<Mutex<Option<String>>>,
    stats: Stats,
}

impl GpuContext {
    /// Opens the best adapter matching `req`, with the adapter's full limits.
    pub fn new(req: &AdapterRequest) -> Result<Self> {
        let backends = default_backends(req);
        let inst = instance(backends);
        let adapters = pollster::block_on(inst.enumerate_adapters(backends));
        let found: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?})", i.name, i.backend)
            })
            .collect();
        let mut candidates: Vec<wgpu::Adapter> = adapters
            .into_iter()
            .filter(|a| {
                let i = a.get_info();
                let name_ok = req.name.as_ref().is_none_or(|n| {
                    i.name
                        .to_ascii_lowercase()
                        .contains(&n.to_ascii_lowercase())
                });
                name_ok && (req.allow_software || !is_software(&i))
            })
            .collect();
        candidates.sort_by_key(|a| rank(&a.get_info()));
        let adapter = candidates.into_iter().next().ok_or_else(|| {
            let what = match &req.name {
                Some(n) => format!("no adapter matching '{n}'"),
                None if req.allow_software => "no GPU adapter".to_string(),
                None => "no hardware GPU adapter".to_string(),
            };
            if found.is_empty() {
                Error::gpu(format!(
                    "{what}: no adapters found (is a Vulkan, Metal or DX12 driver installed?)"
                ))
            } else {
                Error::gpu(format!("{what}; found: {}", found.join(", ")))
            }
        })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let features = adapter.features()
            & (wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("ehm-gpu"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::gpu(format!("{}: cannot open device: {e}", info.name)))?;
        let errors: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut g = sink.lock().unwrap_or_else(|p| p.into_inner());
            if g.is_none() {
                *g = Some(e.to_string());
            }
        }));
        // A lost device (driver reset, unplugged, destroyed) fails the next wait, and every later
        // call, with its reason.
        let lost: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        let (sink, lost_sink) = (errors.clone(), lost.clone());
        device.set_device_lost_callback(move |reason, msg| {
            let text = format!("the GPU device was lost ({reason:?}): {msg}");
            *sink.lock().unwrap_or_else(|p| p.into_inner()) = Some(text.clone());
            *lost_sink.lock().unwrap_or_else(|p| p.into_inner()) = Some(text);
        });
        Ok(GpuContext {
            info,
            limits,
            features,
            device,
            queue,
            kernels: Mutex::new(HashMap::new()),
            errors,
            lost,
            stats: Stats::default(),
        })
    }

    /// A one-line description: name, backend, type.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.info.name, self.info.backend, self.info.device_type
        )
    }

    /// An error if the device has been lost (checked before work is recorded, since a lost
    /// device's buffers cannot be created or mapped).
    pub fn alive(&self) -> Result<()> {
        let _ = self.device.poll(wgpu::PollType::Poll);
        match &*self.lost.lock().unwrap_or_else(|p| p.into_inner()) {
            Some(e) => Err(Error::gpu(e.clone())),
            None => Ok(()),
        }
    }

    /// Returns the first uncaptured device error since the last call, as an error.
    pub fn check(&self) -> Result<()> {
        let mut g = self.errors.lock().unwrap_or_else(|p| p.into_inner());
        match g.take() {
            Some(e) => Err(Error::gpu(e)),
            None => Ok(()),
        }
    }

    /// Largest storage binding in bytes.
    pub fn max_binding(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }

    /// Compiles (once) and returns the kernel `entry` of the library shader `shader`.
    pub fn kernel(&self, shader: &str, entry: &str) -> Result<Arc<Kernel>> {
        let key = format!("{shader}:{entry}");
        if let Some(k) = self
            .kernels
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&key)
        {
            return Ok(k.clone());
        }
        let source = super::shaders::source(shader)?;
        let (module, info) = source.validate(shader)?;
        let used = used_bindings(&module, &info, entry)?;
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(shader),
                source: wgpu::ShaderSource::Wgsl(source.text.as_str().into()),
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&key),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
        self.check()
            .map_err(|e| Error::gpu(format!("compiling {key}: {e}")))?;
        let layout = pipeline.get_bind_group_layout(0);
        let k = Arc::new(Kernel {
            pipeline,
            layout,
            used,
            label: key.clone(),
        });
        self.kernels
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(key, k.clone());
        Ok(k)
    }

    /// What the device was asked to do so far.
    pub fn stats(&self) -> StatsSnapshot {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let st = &self.stats;
        StatsSnapshot {
            dispatches: g(&st.dispatches),
            submits: g(&st.submits),
            waits: g(&st.waits),
            uploaded: g(&st.uploaded),
            read_back: g(&st.read_back),
            buffers: g(&st.buffers),
            buffer_bytes: g(&st.buffer_bytes),
            bind_groups: g(&st.bind_groups),
        }
    }

    /// Counts `n` recorded dispatches (for passes recorded outside [`GpuContext::dispatch`]).
    pub fn count_dispatches(&self, n: u64) {
        bump(&self.stats.dispatches, n);
    }

    /// Counts `n` bytes read back outside [`GpuContext::map_read`].
    pub fn count_read_back(&self, n: u64) {
        bump(&self.stats.read_back, n);
    }

    /// A buffer of `bytes` bytes (rounded up to 4) with `usage`, zeroed.
    pub fn buffer(&self, label: &str, bytes: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        let size = bytes.max(4).div_ceil(4) * 4;
        bump(&self.stats.buffers, 1);
        bump(&self.stats.buffer_bytes, size);
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage,
            mapped_at_creation: false,
        })
    }

    /// A storage buffer initialised with `data` (at least 4 bytes).
    pub fn upload<T: Pod>(&self, label: &str, data: &[T]) -> wgpu::Buffer {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let contents: Vec<u8> = if bytes.is_empty() {
            vec![0; 4]
        } else {
            bytes.to_vec()
        };
        bump(&self.stats.buffers, 1);
        bump(&self.stats.buffer_bytes, contents.len() as u64);
        bump(&self.stats.uploaded, contents.len() as u64);
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: &contents,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// A zeroed storage buffer of `bytes` bytes (rounded up to 4).
    pub fn storage(&self, label: &str, bytes: u64) -> wgpu::Buffer {
        self.buffer(
            label,
            bytes,
            wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
        )
    }

    /// A uniform buffer holding `value`.
    pub fn uniform<T: Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        let contents = bytemuck::bytes_of(value);
        bump(&self.stats.buffers, 1);
        bump(&self.stats.buffer_bytes, contents.len() as u64);
        bump(&self.stats.uploaded, contents.len() as u64);
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// A bind group of `kernel` binding `buffers[i]` to binding i where the kernel uses it.
    pub fn bind(&self, kernel: &Kernel, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .filter(|(i, _)| kernel.used.contains(&(*i as u32)))
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        bump(&self.stats.bind_groups, 1);
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&kernel.label),
            layout: &kernel.layout,
            entries: &entries,
        })
    }

    /// A bind group of `layout` from explicit entries.
    pub fn bind_entries(
        &self,
        layout: &wgpu::BindGroupLayout,
        label: &str,
        entries: &[wgpu::BindGroupEntry],
    ) -> wgpu::BindGroup {
        bump(&self.stats.bind_groups, 1);
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout,
            entries,
        })
    }

    /// Records one dispatch of `kernel` over `groups` workgroups (split over x and y so that no
    /// dimension exceeds the device limit), binding `buffers` to bindings 0, 1, 2, ... of group 0.
    pub fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        kernel: &Kernel,
        buffers: &[&wgpu::Buffer],
        groups: u32,
    ) {
        let (x, y) = grid(groups, self.limits.max_compute_workgroups_per_dimension);
        self.dispatch_xy(encoder, kernel, buffers, x, y);
    }

    /// Records one dispatch of `kernel` over an explicit `x` by `y` grid; `buffers[i]` is bound to
    /// binding i when the kernel uses that binding.
    pub fn dispatch_xy(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        kernel: &Kernel,
        buffers: &[&wgpu::Buffer],
        x: u32,
        y: u32,
    ) {
        if x == 0 || y == 0 {
            return;
        }
        let bind = self.bind(kernel, buffers);
        bump(&self.stats.dispatches, 1);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(&kernel.label),
            timestamp_writes: None,
        });
        pass.set_pipeline(&kernel.pipeline);
        pass.set_bind_group(0, &bind, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    /// A new command encoder.
    pub fn encoder(&self) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("ehm-gpu"),
            })
    }

    /// Submits `encoder` without waiting.
    pub fn submit(&self, encoder: wgpu::CommandEncoder) {
        bump(&self.stats.submits, 1);
        self.queue.submit(Some(encoder.finish()));
    }

    /// Blocks until the device has finished everything submitted (one host wait).
    pub fn wait(&self) -> Result<()> {
        bump(&self.stats.waits, 1);
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::gpu(format!("waiting for the GPU: {e}")))?;
        self.check()
    }

    /// Submits `encoder` and waits for the GPU to finish.
    pub fn submit_wait(&self, encoder: wgpu::CommandEncoder) -> Result<()> {
        self.submit(encoder);
        self.wait()
    }

    /// Maps `staging` (a MAP_READ buffer the submitted work has written), waits, and returns its
    /// first `bytes` bytes as `T`s (one host wait).
    pub fn map_read<T: Pod>(&self, staging: &wgpu::Buffer, bytes: u64) -> Result<Vec<T>> {
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        rx.recv()
            .map_err(|_| Error::gpu("readback callback dropped"))?
            .map_err(|e| Error::gpu(format!("mapping a readback buffer: {e}")))?;
        bump(&self.stats.read_back, bytes);
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| Error::gpu(format!("mapping a readback buffer: {e}")))?;
        let out: Vec<T> = bytemuck::cast_slice::<u8, T>(&view[..bytes as usize]).to_vec();
        drop(view);
        staging.unmap();
        Ok(out)
    }

    /// Copies `count` elements of `T` starting at element `offset` of `buffer` back to the host.
    pub fn read<T: Pod>(&self, buffer: &wgpu::Buffer, offset: u64, count: u64) -> Result<Vec<T>> {
        let sz = std::mem::size_of::<T>() as u64;
        let bytes = count * sz;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let padded = bytes.div_ceil(wgpu::COPY_BUFFER_ALIGNMENT) * wgpu::COPY_BUFFER_ALIGNMENT;
        let staging = self.buffer(
            "readback",
            padded,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        let mut enc = self.encoder();
        enc.copy_buffer_to_buffer(buffer, offset * sz, &staging, 0, padded);
        self.submit(enc);
        self.map_read(&staging, bytes)
    }

    /// Overwrites `buffer` from byte `offset` with `data`.
    pub fn write_at<T: Pod>(&self, buffer: &wgpu::Buffer, offset: u64, data: &[T]) {
        if !data.is_empty() {
            let bytes: &[u8] = bytemuck::cast_slice(data);
            bump(&self.stats.uploaded, bytes.len() as u64);
            self.queue.write_buffer(buffer, offset, bytes);
        }
    }

    /// Overwrites the start of `buffer` with `data`.
    pub fn write<T: Pod>(&self, buffer: &wgpu::Buffer, data: &[T]) {
        self.write_at(buffer, 0, data);
    }
}

/// Splits `groups` workgroups into an (x, y) grid with x, y <= `max_dim`.
pub fn grid(groups: u32, max_dim: u32) -> (u32, u32) {
    if groups <= max_dim {
        (groups, 1)
    } else {
        let y = groups.div_ceil(max_dim);
        (groups.div_ceil(y), y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_splits_large_dispatches() {
        assert_eq!(grid(10, 65535), (10, 1));
        let (x, y) = grid(200_000, 65535);
        assert!(x <= 65535 && y <= 65535 && x as u64 * y as u64 >= 200_000);
        assert_eq!(
            parse_backends("vulkan, gl").unwrap(),
            wgpu::Backends::VULKAN | wgpu::Backends::GL
        );
        assert!(parse_backends("cuda").is_err());
    }
}
