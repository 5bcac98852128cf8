// The overlay renderer: a view's background frame, the fitted mesh projected through the real
// camera model (vertex by vertex in the vertex shader: pinhole, KB4 fisheye or radial-tangential,
// as lib/camera.wgsl), and 2D markers, drawn into one image per view and frame.

// #include camera.wgsl
// RenderStyle is generated from backend/gpu/render.rs.
// #include gen/render.wgsl

@group(0) @binding(0) var<uniform> cam: Cam;
@group(0) @binding(1) var<uniform> style: RenderStyle;
@group(0) @binding(2) var background: texture_2d<f32>;

// Pixel coordinates (OpenCV: the centre of pixel (0, 0) is at (0, 0)) and camera depth to clip
// space; the depth z / (z + 1) grows with distance and stays in (0, 1).
fn pixel_to_clip(uv: vec2<f32>, z: f32) -> vec4<f32> {
    let size = style.size.xy;
    return vec4<f32>((uv.x + 0.5) / size.x * 2.0 - 1.0, 1.0 - (uv.y + 0.5) / size.y * 2.0, z / (z + 1.0), 1.0);
}

struct MeshOut {
    @builtin(position) pos: vec4<f32>,
    // The point in the camera frame, for the face normal.
    @location(0) p: vec3<f32>,
    // The projected pixel and the vertex id of the triangle's first vertex (the probe target).
    @location(1) @interpolate(flat) uv: vec2<f32>,
    @location(2) @interpolate(flat) id: u32,
}

@vertex
fn vs_mesh(@builtin(vertex_index) id: u32, @location(0) x: vec3<f32>) -> MeshOut {
    let pr = cam_project(cam, x);
    let p = cam_point(cam, x);
    var out: MeshOut;
    out.p = p;
    out.uv = pr.uv;
    out.id = id;
    if (pr.ok) {
        out.pos = pixel_to_clip(pr.uv, p.z);
    } else {
        // Behind the camera: outside the depth range, so the rasteriser clips it.
        out.pos = vec4<f32>(0.0, 0.0, -1.0, 1.0);
    }
    return out;
}

@fragment
fn fs_mesh(in: MeshOut) -> @location(0) vec4<f32> {
    let n = normalize(cross(dpdx(in.p), dpdy(in.p)));
    // Headlight shading: faces towards the camera are bright.
    let shade = abs(dot(n, normalize(in.p)));
    return vec4<f32>(style.colour.rgb * (0.25 + 0.75 * shade), style.colour.a);
}

// The probe target (Rgba32Float): each covered pixel holds the vertex shader's projection of its
// triangle's first vertex, and that vertex's id, so a test reads what the shader computed.
@fragment
fn fs_probe(in: MeshOut) -> @location(0) vec4<f32> {
    return vec4<f32>(in.uv, f32(in.id), 1.0);
}

struct BackgroundOut {
    @builtin(position) pos: vec4<f32>,
}

// One triangle covering the target.
@vertex
fn vs_background(@builtin(vertex_index) i: u32) -> BackgroundOut {
    let x = f32((i << 1u) & 2u);
    let y = f32(i & 2u);
    return BackgroundOut(vec4<f32>(x * 2.0 - 1.0, 1.0 - y * 2.0, 1.0, 1.0));
}

@fragment
fn fs_background(in: BackgroundOut) -> @location(0) vec4<f32> {
    let c = textureLoad(background, vec2<i32>(in.pos.xy), 0);
    return vec4<f32>(c.rgb, 1.0);
}

struct MarkerOut {
    @builtin(position) pos: vec4<f32>,
    @location(0) local: vec2<f32>,
    @location(1) colour: vec4<f32>,
}

// A disc of radius centre.z pixels at pixel centre.xy (instanced: six vertices per marker).
@vertex
fn vs_marker(@builtin(vertex_index) i: u32, @location(0) centre: vec4<f32>, @location(1) colour: vec4<f32>) -> MarkerOut {
    let corners = array<vec2<f32>, 6>(vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
                                      vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0));
    let c = corners[i % 6u];
    var out: MarkerOut;
    out.pos = pixel_to_clip(centre.xy + c * (centre.z + 1.0), 0.0);
    out.local = c * (centre.z + 1.0) / max(centre.z, 0.5);
    out.colour = colour;
    return out;
}

@fragment
fn fs_marker(in: MarkerOut) -> @location(0) vec4<f32> {
    let r = length(in.local);
    if (r > 1.0) {
        discard;
    }
    // A dark rim makes markers readable on any background.
    let rim = select(1.0, 0.25, r > 0.7);
    return vec4<f32>(in.colour.rgb * rim, in.colour.a);
}
