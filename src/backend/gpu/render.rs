//! The overlay renderer: a wgpu render pipeline (shaders/render/overlay.wgsl) that draws a view's
//! background frame, the mesh projected vertex by vertex through the real camera model (the
//! camera library the fit's kernels use: pinhole, KB4 fisheye, radial-tangential), and 2D markers.
//!
//! The CPU twin of what matters for correctness, the projection, is
//! [`crate::geometry::camera::Camera::project`]: the probe target ([`Renderer::probe`]) returns the
//! vertex shader's own pixel coordinates so that a test compares the two. Scenes are rendered in
//! batches: one submit and one wait per batch, one readback buffer per scene, resources made once
//! per renderer.

use super::camera::GpuCamera;
use super::context::GpuContext;
use super::shared::Vec4;
use crate::error::{Error, Result};
use image::{RgbImage, RgbaImage};
use std::sync::Arc;

crate::shared_struct! {
    /// What every draw of one scene shares besides the camera (`RenderStyle` in gen/render.wgsl).
    pub struct RenderStyle {
        /// Target width, height (pixels), then padding.
        pub size: Vec4,
        /// Mesh colour and opacity.
        pub colour: Vec4,
    }
}

/// The generated WGSL of this module.
pub fn wgsl() -> String {
    let mut c = super::shared::Consts::default();
    c.comment("Generated from backend/gpu/render.rs.")
        .structure::<RenderStyle>();
    c.text().to_string()
}

/// A disc drawn over the image.
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Marker {
    /// Centre x, y (target pixels), radius (pixels), padding.
    pub centre: [f32; 4],
    /// RGBA in 0..1.
    pub colour: [f32; 4],
}

impl Marker {
    /// A disc of `radius` pixels at (`x`, `y`).
    pub fn new(x: f32, y: f32, radius: f32, colour: [f32; 4]) -> Self {
        Marker {
            centre: [x, y, radius, 0.0],
            colour,
        }
    }
}

/// One image to draw.
pub struct Scene<'a> {
    /// The camera, with intrinsics at the target size, packed for the world frame (origin 0).
    pub camera: GpuCamera,
    /// The background at the target size, or `None` for the plain colour.
    pub background: Option<&'a RgbImage>,
    /// Mesh vertices (x, y, z per vertex, world frame), or empty for no mesh.
    pub vertices: &'a [f32],
    /// Discs drawn over everything.
    pub markers: &'a [Marker],
}

/// The look of the overlay.
#[derive(Clone, Copy, Debug)]
pub struct Style {
    /// Mesh RGBA (0..1); the alpha blends it over the background.
    pub mesh: [f32; 4],
    /// Background colour where a view has no frame.
    pub plain: [f32; 3],
}

impl Default for Style {
    fn default() -> Self {
        Style {
            mesh: [0.55, 0.75, 1.0, 0.7],
            plain: [0.12, 0.12, 0.14],
        }
    }
}

const COLOUR: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const PROBE: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
const DEPTH: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// What one scene's pass draws.
#[derive(Clone, Copy)]
struct Pass {
    /// Into the probe target (the mesh only, its projections as colours).
    probe: bool,
    /// The scene has a background frame.
    background: bool,
    /// The scene has a mesh.
    mesh: bool,
    /// Markers to draw.
    markers: u32,
    /// Readback row pitch, bytes.
    row: u32,
}

/// A probe pixel: the vertex shader's projection (pixels) of the covering triangle's first
/// vertex, and that vertex; `None` where the mesh does not cover the pixel.
pub type ProbePixel = Option<([f32; 2], u32)>;

/// Per-scene resources of a batch slot.
struct Slot {
    cam: wgpu::Buffer,
    style: wgpu::Buffer,
    background: wgpu::Texture,
    vertices: wgpu::Buffer,
    markers: wgpu::Buffer,
    marker_capacity: u64,
    readback: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

/// A render pipeline set for one target size and one mesh topology.
pub struct Renderer {
    ctx: Arc<GpuContext>,
    width: u32,
    height: u32,
    style: Style,
    layout: wgpu::BindGroupLayout,
    mesh: wgpu::RenderPipeline,
    probe: wgpu::RenderPipeline,
    background: wgpu::RenderPipeline,
    markers: wgpu::RenderPipeline,
    index: wgpu::Buffer,
    indices: u32,
    vertex_count: u64,
    colour: wgpu::Texture,
    depth: wgpu::Texture,
    slots: Vec<Slot>,
}

/// Bytes per readback row (wgpu wants multiples of 256).
fn padded_row(width: u32, bytes_per_pixel: u32) -> u32 {
    (width * bytes_per_pixel).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
        * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

/// A 2-D texture of `size` with `format` and `usage`.
fn texture(
    dev: &wgpu::Device,
    label: &str,
    size: (u32, u32),
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> wgpu::Texture {
    dev.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: size.0,
            height: size.1,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

impl Renderer {
    /// Scenes per batch (one submit, one wait).
    pub const BATCH: usize = 8;

    /// A renderer of `width` x `height` images of meshes with `faces` over `vertex_count` vertices.
    pub fn new(
        ctx: Arc<GpuContext>,
        width: u32,
        height: u32,
        faces: &[[u32; 3]],
        vertex_count: usize,
        style: Style,
    ) -> Result<Self> {
        let max = ctx.limits.max_texture_dimension_2d;
        if width == 0 || height == 0 || width > max || height > max {
            return Err(Error::usage(format!(
                "render size {width}x{height}: this device draws 1..={max} pixels a side"
            )));
        }
        if let Some(f) = faces
            .iter()
            .find(|f| f.iter().any(|&v| v as usize >= vertex_count))
        {
            return Err(Error::usage(format!(
                "a face {f:?} indexes past the {vertex_count} vertices"
            )));
        }
        let source = super::shaders::source("render/overlay.wgsl")?;
        source.validate("render/overlay.wgsl")?;
        let dev = &ctx.device;
        let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render/overlay.wgsl"),
            source: wgpu::ShaderSource::Wgsl(source.text.as_str().into()),
        });
        let uniform = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("overlay"),
            entries: &[
                uniform(0),
                uniform(1),
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let pipeline_layout = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("overlay"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let mesh_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: 12,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3],
        })];
        let marker_buffers = [Some(wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Marker>() as u64,
            step_mode: wgpu::VertexStepMode::Instance,
            attributes: &wgpu::vertex_attr_array![0 => Float32x4, 1 => Float32x4],
        })];
        let blend = Some(wgpu::BlendState::ALPHA_BLENDING);
        let pipeline = |label: &str,
                        vs: &str,
                        fs: &str,
                        buffers: &[Option<wgpu::VertexBufferLayout>],
                        format: wgpu::TextureFormat,
                        depth: bool| {
            dev.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some(vs),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH,
                    depth_write_enabled: Some(depth),
                    depth_compare: Some(if depth {
                        wgpu::CompareFunction::Less
                    } else {
                        wgpu::CompareFunction::Always
                    }),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: if format == COLOUR { blend } else { None },
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let mesh = pipeline("mesh", "vs_mesh", "fs_mesh", &mesh_buffers, COLOUR, true);
        let probe = pipeline("probe", "vs_mesh", "fs_probe", &mesh_buffers, PROBE, true);
        let background = pipeline(
            "background",
            "vs_background",
            "fs_background",
            &[],
            COLOUR,
            false,
        );
        let markers = pipeline(
            "markers",
            "vs_marker",
            "fs_marker",
            &marker_buffers,
            COLOUR,
            false,
        );
        let flat: Vec<u32> = faces.iter().flatten().copied().collect();
        let index = ctx.buffer(
            "faces",
            (flat.len() * 4) as u64,
            wgpu::BufferUsages::INDEX | wgpu::BufferUsages::COPY_DST,
        );
        ctx.write(&index, &flat);
        let target = |label, format, usage| texture(dev, label, (width, height), format, usage);
        let colour = target(
            "overlay colour",
            COLOUR,
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        );
        let depth = target(
            "overlay depth",
            DEPTH,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        ctx.check()
            .map_err(|e| Error::gpu(format!("building the overlay renderer: {e}")))?;
        Ok(Renderer {
            ctx,
            width,
            height,
            style,
            layout,
            mesh,
            probe,
            background,
            markers,
            index,
            indices: flat.len() as u32,
            vertex_count: vertex_count as u64,
            colour,
            depth,
            slots: Vec::new(),
        })
    }

    /// The target size.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn slot(&self, readback_row: u32) -> Slot {
        let ctx = &self.ctx;
        let cam = ctx.buffer(
            "overlay camera",
            std::mem::size_of::<GpuCamera>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let style = ctx.buffer(
            "overlay style",
            std::mem::size_of::<RenderStyle>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let background = texture(
            &ctx.device,
            "overlay background",
            (self.width, self.height),
            COLOUR,
            wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        );
        let view = background.create_view(&Default::default());
        let bind = ctx.bind_entries(
            &self.layout,
            "overlay",
            &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: cam.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: style.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
            ],
        );
        let vertices = ctx.buffer(
            "overlay vertices",
            self.vertex_count * 12,
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        );
        let marker_capacity = 256;
        let markers = ctx.buffer(
            "overlay markers",
            marker_capacity * std::mem::size_of::<Marker>() as u64,
            wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        );
        let readback = ctx.buffer(
            "overlay readback",
            readback_row as u64 * self.height as u64,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        Slot {
            cam,
            style,
            background,
            vertices,
            markers,
            marker_capacity,
            readback,
            bind,
        }
    }

    /// Uploads `scene` into slot `i`, growing the slot list as needed; returns whether it has a
    /// background and a mesh.
    fn stage(&mut self, i: usize, scene: &Scene, row: u32) -> Result<(bool, bool)> {
        while self.slots.len() <= i {
            let s = self.slot(row);
            self.slots.push(s);
        }
        let n = scene.vertices.len() as u64;
        if n != 0 && n != self.vertex_count * 3 {
            return Err(Error::usage(format!(
                "a scene has {} vertex coordinates, the renderer draws {} vertices",
                n, self.vertex_count
            )));
        }
        if scene.vertices.iter().any(|v| !v.is_finite()) {
            return Err(Error::Numerical(
                "a mesh to render has a non-finite vertex".into(),
            ));
        }
        let need = scene.markers.len() as u64;
        if need > self.slots[i].marker_capacity {
            let cap = need.next_power_of_two();
            self.slots[i].markers = self.ctx.buffer(
                "overlay markers",
                cap * std::mem::size_of::<Marker>() as u64,
                wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            );
            self.slots[i].marker_capacity = cap;
        }
        let (w, h) = (self.width, self.height);
        let slot = &self.slots[i];
        self.ctx
            .write(&slot.cam, std::slice::from_ref(&scene.camera));
        let style = RenderStyle {
            size: Vec4([w as f32, h as f32, 0.0, 0.0]),
            colour: Vec4(self.style.mesh),
        };
        self.ctx.write(&slot.style, std::slice::from_ref(&style));
        if n != 0 {
            self.ctx.write(&slot.vertices, scene.vertices);
        }
        if need != 0 {
            self.ctx.write(&slot.markers, scene.markers);
        }
        if let Some(bg) = scene.background {
            if bg.dimensions() != (w, h) {
                return Err(Error::usage(format!(
                    "a background of {:?} for a {w}x{h} render",
                    bg.dimensions()
                )));
            }
            let rgba = RgbaImage::from_fn(w, h, |x, y| {
                let p = bg.get_pixel(x, y).0;
                image::Rgba([p[0], p[1], p[2], 255])
            });
            self.ctx.queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &slot.background,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                rgba.as_raw(),
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(w * 4),
                    rows_per_image: Some(h),
                },
                wgpu::Extent3d {
                    width: w,
                    height: h,
                    depth_or_array_layers: 1,
                },
            );
        }
        Ok((scene.background.is_some(), n != 0))
    }

    /// Records scene `i`'s pass into `target` and its copy to the slot's readback buffer.
    fn record(&self, enc: &mut wgpu::CommandEncoder, i: usize, target: &wgpu::Texture, p: Pass) {
        let (probe, row) = (p.probe, p.row);
        let slot = &self.slots[i];
        let view = target.create_view(&Default::default());
        let depth = self.depth.create_view(&Default::default());
        let plain = self.style.plain;
        let clear = if probe {
            wgpu::Color {
                r: -1.0,
                g: -1.0,
                b: -1.0,
                a: 0.0,
            }
        } else {
            wgpu::Color {
                r: plain[0] as f64,
                g: plain[1] as f64,
                b: plain[2] as f64,
                a: 1.0,
            }
        };
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("overlay"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(clear),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_bind_group(0, &slot.bind, &[]);
            if p.background && !probe {
                pass.set_pipeline(&self.background);
                pass.draw(0..3, 0..1);
            }
            if p.mesh {
                pass.set_pipeline(if probe { &self.probe } else { &self.mesh });
                pass.set_vertex_buffer(0, slot.vertices.slice(..));
                pass.set_index_buffer(self.index.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..self.indices, 0, 0..1);
            }
            if p.markers != 0 && !probe {
                pass.set_pipeline(&self.markers);
                pass.set_vertex_buffer(0, slot.markers.slice(..));
                pass.draw(0..6, 0..p.markers);
            }
        }
        self.ctx.count_dispatches(1);
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: target,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &slot.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
    }

    /// Maps the first `n` slots' readback buffers (one wait) and hands each one's rows to `f`.
    fn read_slots(&self, n: usize, mut f: impl FnMut(&[u8])) -> Result<()> {
        let (tx, rx) = std::sync::mpsc::channel();
        for s in &self.slots[..n] {
            let tx = tx.clone();
            s.readback.map_async(wgpu::MapMode::Read, .., move |r| {
                let _ = tx.send(r);
            });
        }
        drop(tx);
        self.ctx.wait()?;
        for r in rx.iter() {
            r.map_err(|e| Error::gpu(format!("mapping an overlay readback buffer: {e}")))?;
        }
        for s in &self.slots[..n] {
            {
                let view = s
                    .readback
                    .get_mapped_range(..)
                    .map_err(|e| Error::gpu(format!("reading an overlay image: {e}")))?;
                f(&view);
            }
            s.readback.unmap();
        }
        Ok(())
    }

    /// Draws `scenes` (any number; [`Renderer::BATCH`] per submit) and returns their RGB images.
    pub fn render(&mut self, scenes: &[Scene]) -> Result<Vec<RgbImage>> {
        let row = padded_row(self.width, 4);
        let (w, h) = (self.width, self.height);
        let mut out = Vec::with_capacity(scenes.len());
        for batch in scenes.chunks(Self::BATCH) {
            let mut enc = self.ctx.encoder();
            for (i, scene) in batch.iter().enumerate() {
                let (background, mesh) = self.stage(i, scene, row)?;
                let target = self.colour.clone();
                let pass = Pass {
                    probe: false,
                    background,
                    mesh,
                    markers: scene.markers.len() as u32,
                    row,
                };
                self.record(&mut enc, i, &target, pass);
            }
            self.ctx.submit(enc);
            self.read_slots(batch.len(), |bytes| {
                let mut img = RgbImage::new(w, h);
                for (y, line) in img.chunks_exact_mut(w as usize * 3).enumerate() {
                    let src = &bytes[y * row as usize..][..w as usize * 4];
                    for (d, s) in line.chunks_exact_mut(3).zip(src.chunks_exact(4)) {
                        d.copy_from_slice(&s[..3]);
                    }
                }
                out.push(img);
            })?;
            self.ctx
                .count_read_back((batch.len() * row as usize * h as usize) as u64);
        }
        Ok(out)
    }

    /// The probe of one scene's mesh: per pixel, `Some((u, v, vertex))` where the mesh covers it,
    /// holding the vertex shader's projection of the covering triangle's first vertex.
    pub fn probe(&mut self, scene: &Scene) -> Result<Vec<ProbePixel>> {
        let row = padded_row(self.width, 16);
        // A probe needs a readback buffer four times a colour one's: a slot of its own.
        let saved = std::mem::take(&mut self.slots);
        let result = (|| {
            let (background, mesh) = self.stage(0, scene, row)?;
            let target = texture(
                &self.ctx.device,
                "overlay probe",
                (self.width, self.height),
                PROBE,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            );
            let mut enc = self.ctx.encoder();
            let pass = Pass {
                probe: true,
                background,
                mesh,
                markers: 0,
                row,
            };
            self.record(&mut enc, 0, &target, pass);
            self.ctx.submit(enc);
            let (w, h) = (self.width as usize, self.height as usize);
            let mut out = Vec::with_capacity(w * h);
            self.read_slots(1, |bytes| {
                for y in 0..h {
                    let line: &[f32] = bytemuck::cast_slice(&bytes[y * row as usize..][..w * 16]);
                    for px in line.chunks_exact(4) {
                        out.push((px[3] > 0.5).then(|| ([px[0], px[1]], px[2] as u32)));
                    }
                }
            })?;
            Ok(out)
        })();
        self.slots = saved;
        result
    }
}
