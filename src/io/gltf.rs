//! glTF 2.0 export of a motion on an SMPL-H model: the skeleton as 52 joint nodes (named as in
//! spec/smplh.md, rest offsets from the betas of the first exported frame: a fit has one shape), one skinned mesh (the shaped rest
//! vertices, every non-zero skinning weight as a joint influence: `JOINTS_0`/`WEIGHTS_0` and
//! further sets where a vertex has more than 4, inverse bind matrices), and one animation with a
//! rotation channel per joint and the root's translation, at the given frame rate. With
//! `correctives`, the 459 pose blend shapes are morph targets of the mesh (applied before the
//! skin, as in SMPL-H) and a `weights` channel drives them with each frame's pose feature
//! (R_j - I, row-major, joints 1..51); about 37.9 MB of targets for the 6,890-vertex model, plus
//! 1.8 KB per frame. Without them the mesh is plain linear blend skinning.
//!
//! Axes: glTF is Y-up in metres; the Ego-Exo4D world (and the fit) is Z-up, and the SMPL-H rest
//! frame is Y-up. The mesh, the skin and the joints' rest offsets stay in the model's rest frame
//! (so the bind pose is an upright T-pose); the root joint's animated rotation and translation
//! carry the world's turn to Y-up, W = -90 degrees about X, (x, y, z) -> (x, z, -y): root
//! rotation W R_root, translation W (J_root + trans).
//!
//! `.glb` is one binary file; `.gltf` is JSON with its buffer beside it (`<name>.bin`).

use crate::error::{Error, Result};
use crate::geometry::rotation::exp_so3_slice;
use crate::model::skeleton::JOINT_NAMES;
use crate::model::{Motion, SmplhModel, NUM_JOINTS, NUM_POSE_DIRS, PARENTS};
use nalgebra::{Matrix3, UnitQuaternion};
use serde_json::{json, Value};
use std::ops::Range;
use std::path::Path;

/// The Ego-Exo4D world's Z-up turned to Y-up: (x, y, z) -> (x, z, -y).
pub fn z_up_to_y_up() -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0)
}

/// What to export.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Frames of the motion.
    pub frames: Range<usize>,
    /// Frames per second of the animation.
    pub fps: f64,
    /// Export the pose blend shapes as morph targets driven per frame.
    pub correctives: bool,
}

/// The binary buffer being laid out, with its buffer views and accessors.
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    /// Appends `bytes` as a buffer view (4-byte aligned), returns its index.
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let mut v = json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// An accessor of `count` elements of `kind` (SCALAR, VEC3, ...) over f32 `data`.
    fn floats(&mut self, data: &[f32], kind: &str, target: Option<u32>, bounds: bool) -> usize {
        let n = components(kind);
        let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let mut a = json!({ "bufferView": view, "componentType": 5126, "count": data.len() / n, "type": kind });
        if bounds {
            let (mut lo, mut hi) = (vec![f32::INFINITY; n], vec![f32::NEG_INFINITY; n]);
            for c in data.chunks_exact(n) {
                for k in 0..n {
                    lo[k] = lo[k].min(c[k]);
                    hi[k] = hi[k].max(c[k]);
                }
            }
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    /// An accessor over u16 or u32 integers.
    fn ints(&mut self, data: &[u32], kind: &str, u16s: bool, target: Option<u32>) -> usize {
        let bytes: Vec<u8> = if u16s {
            data.iter()
                .flat_map(|&x| (x as u16).to_le_bytes())
                .collect()
        } else {
            data.iter().flat_map(|x| x.to_le_bytes()).collect()
        };
        let view = self.view(&bytes, target);
        let ct = if u16s { 5123 } else { 5125 };
        self.accessors.push(json!({
            "bufferView": view, "componentType": ct, "count": data.len() / components(kind), "type": kind
        }));
        self.accessors.len() - 1
    }
}

fn components(kind: &str) -> usize {
    match kind {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT4" => 16,
        _ => unreachable!("accessor type {kind}"),
    }
}

fn quat(r: &Matrix3<f64>) -> [f32; 4] {
    let q = UnitQuaternion::from_matrix(r);
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

/// The glTF JSON and binary buffer of `motion` on `model`.
pub fn build(
    model: &SmplhModel,
    motion: &Motion,
    opts: &ExportOptions,
) -> Result<(Value, Vec<u8>)> {
    let t_n = motion.frames();
    let range = opts.frames.clone();
    if range.start >= range.end || range.end > t_n {
        return Err(Error::usage(format!(
            "export: frames {}..{} outside the motion's {t_n} frames",
            range.start, range.end
        )));
    }
    if !(opts.fps.is_finite() && opts.fps > 0.0) {
        return Err(Error::usage(format!(
            "export: fps must be positive, got {}",
            opts.fps
        )));
    }
    let betas = motion.betas_at(range.start);
    let rest = model.rest_joints(&betas);
    let nv = model.num_vertices();
    let mut b = Builder {
        bin: Vec::new(),
        views: Vec::new(),
        accessors: Vec::new(),
    };

    // The mesh: shaped rest vertices, triangles, skinning sets of 4 influences.
    let positions: Vec<f32> = (0..nv)
        .flat_map(|v| model.shaped_vertex(v, &betas))
        .map(|x| x as f32)
        .collect();
    let pos = b.floats(&positions, "VEC3", Some(34962), true);
    let indices: Vec<u32> = model.faces.iter().flatten().copied().collect();
    let idx = b.ints(&indices, "SCALAR", false, Some(34963));
    let influences: Vec<Vec<(usize, f64)>> = (0..nv)
        .map(|v| {
            let mut w: Vec<(usize, f64)> = model.weights.row(v).filter(|(_, w)| *w > 0.0).collect();
            w.sort_by(|a, c| c.1.total_cmp(&a.1).then(a.0.cmp(&c.0)));
            w
        })
        .collect();
    let sets = influences
        .iter()
        .map(|w| w.len().div_ceil(4))
        .max()
        .unwrap_or(1)
        .max(1);
    let mut attributes = json!({ "POSITION": pos });
    for s in 0..sets {
        let (mut joints, mut weights) = (Vec::with_capacity(4 * nv), Vec::with_capacity(4 * nv));
        for w in &influences {
            for k in 0..4 {
                let (j, x) = w.get(4 * s + k).copied().unwrap_or((0, 0.0));
                joints.push(j as u32);
                weights.push(x as f32);
            }
        }
        attributes[format!("JOINTS_{s}")] = json!(b.ints(&joints, "VEC4", true, Some(34962)));
        attributes[format!("WEIGHTS_{s}")] = json!(b.floats(&weights, "VEC4", Some(34962), false));
    }

    // The skeleton: node j joint j, the mesh node last.
    let joint_node = |j: usize| j;
    let mut nodes = vec![];
    for j in 0..NUM_JOINTS {
        let t = if j == 0 {
            rest[0]
        } else {
            let p = rest[PARENTS[j] as usize];
            [rest[j][0] - p[0], rest[j][1] - p[1], rest[j][2] - p[2]]
        };
        let children: Vec<usize> = (1..NUM_JOINTS)
            .filter(|&c| PARENTS[c] as usize == j)
            .map(joint_node)
            .collect();
        let mut n = json!({ "name": JOINT_NAMES[j], "translation": t.map(|x| x as f32) });
        if !children.is_empty() {
            n["children"] = json!(children);
        }
        nodes.push(n);
    }
    // Inverse bind matrices: the mesh and the joints' bind pose are in the model's rest frame, so
    // joint j's is the translation by -J_j (column-major).
    let mut ibm = Vec::with_capacity(16 * NUM_JOINTS);
    for r in rest.iter() {
        let mut m = nalgebra::Matrix4::<f64>::identity();
        m[(0, 3)] = -r[0];
        m[(1, 3)] = -r[1];
        m[(2, 3)] = -r[2];
        ibm.extend(m.as_slice().iter().map(|&x| x as f32));
    }
    let ibm_acc = b.floats(&ibm, "MAT4", None, false);
    // Pose correctives: one morph target per pose direction.
    let mut targets = vec![];
    if opts.correctives {
        for k in 0..NUM_POSE_DIRS {
            let d: Vec<f32> = model.posedirs.column(k).iter().map(|&x| x as f32).collect();
            targets.push(json!({ "POSITION": b.floats(&d, "VEC3", Some(34962), true) }));
        }
    }
    let mesh_node = nodes.len();
    nodes.push(json!({ "name": "body", "mesh": 0, "skin": 0 }));

    // The animation: times, the root translation, every joint's rotation.
    let w = z_up_to_y_up();
    let times: Vec<f32> = (0..range.len())
        .map(|i| (i as f64 / opts.fps) as f32)
        .collect();
    let input = b.floats(&times, "SCALAR", None, true);
    let mut trans = Vec::with_capacity(3 * range.len());
    let mut weights = Vec::with_capacity(if opts.correctives {
        NUM_POSE_DIRS * range.len()
    } else {
        0
    });
    let mut rots: Vec<Vec<f32>> = (0..NUM_JOINTS)
        .map(|_| Vec::with_capacity(4 * range.len()))
        .collect();
    for t in range.clone() {
        let tr = motion.trans_at(t);
        let root =
            w * nalgebra::Vector3::new(rest[0][0] + tr[0], rest[0][1] + tr[1], rest[0][2] + tr[2]);
        trans.extend([root.x as f32, root.y as f32, root.z as f32]);
        let pose = motion.full_pose(t);
        for (j, r) in rots.iter_mut().enumerate() {
            let rot = exp_so3_slice(&pose[3 * j..3 * j + 3]);
            r.extend(quat(&if j == 0 { w * rot } else { rot }));
            if opts.correctives && j > 0 {
                for a in 0..3 {
                    for c in 0..3 {
                        weights.push((rot[(a, c)] - if a == c { 1.0 } else { 0.0 }) as f32);
                    }
                }
            }
        }
    }
    let mut samplers = vec![];
    let mut channels = vec![];
    let out = b.floats(&trans, "VEC3", None, false);
    samplers.push(json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
    channels
        .push(json!({ "sampler": 0, "target": { "node": joint_node(0), "path": "translation" } }));
    for (j, r) in rots.iter().enumerate() {
        let out = b.floats(r, "VEC4", None, false);
        samplers.push(json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
        channels.push(json!({ "sampler": samplers.len() - 1, "target": { "node": joint_node(j), "path": "rotation" } }));
    }
    if opts.correctives {
        let out = b.floats(&weights, "SCALAR", None, false);
        samplers.push(json!({ "input": input, "output": out, "interpolation": "LINEAR" }));
        channels.push(json!({ "sampler": samplers.len() - 1, "target": { "node": mesh_node, "path": "weights" } }));
    }
    while b.bin.len() % 4 != 0 {
        b.bin.push(0);
    }
    let mut primitive = json!({ "attributes": attributes, "indices": idx, "mode": 4 });
    let mut mesh = json!({ "name": "smplh" });
    if opts.correctives {
        primitive["targets"] = json!(targets);
        mesh["weights"] = json!(vec![0.0f32; NUM_POSE_DIRS]);
    }
    mesh["primitives"] = json!([primitive]);
    let doc = json!({
        "asset": { "version": "2.0", "generator": format!("ehm-gpu {}", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [{ "name": "take", "nodes": [joint_node(0), mesh_node] }],
        "nodes": nodes,
        "meshes": [mesh],
        "skins": [{ "name": "smplh", "inverseBindMatrices": ibm_acc, "skeleton": joint_node(0),
                    "joints": (0..NUM_JOINTS).map(joint_node).collect::<Vec<_>>() }],
        "animations": [{ "name": "fit", "samplers": samplers, "channels": channels }],
        "buffers": [{ "byteLength": b.bin.len() }],
        "bufferViews": b.views,
        "accessors": b.accessors,
    });
    Ok((doc, b.bin))
}

/// Writes `motion` on `model` to `path` (`.glb` or `.gltf` with `<name>.bin` beside it),
/// atomically.
pub fn write(
    path: impl AsRef<Path>,
    model: &SmplhModel,
    motion: &Motion,
    opts: &ExportOptions,
) -> Result<()> {
    let path = path.as_ref();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let (mut doc, bin) = build(model, motion, opts)?;
    match ext.as_deref() {
        Some("glb") => {
            let mut text =
                serde_json::to_vec(&doc).map_err(|e| Error::usage(format!("glTF JSON: {e}")))?;
            while text.len() % 4 != 0 {
                text.push(b' ');
            }
            let total = 12 + 8 + text.len() + 8 + bin.len();
            let total = u32::try_from(total).map_err(|_| {
                Error::usage(format!(
                    "export: {total} bytes is past glb's 4 GB; export fewer frames"
                ))
            })?;
            let mut out = Vec::with_capacity(total as usize);
            out.extend(0x4654_6C67u32.to_le_bytes());
            out.extend(2u32.to_le_bytes());
            out.extend(total.to_le_bytes());
            out.extend((text.len() as u32).to_le_bytes());
            out.extend(0x4E4F_534Au32.to_le_bytes());
            out.extend(&text);
            out.extend((bin.len() as u32).to_le_bytes());
            out.extend(0x004E_4942u32.to_le_bytes());
            out.extend(&bin);
            crate::io::atomic::write_bytes(path, &out)
        }
        Some("gltf") => {
            let bin_path = path.with_extension("bin");
            let name = bin_path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or("take.bin")
                .to_string();
            doc["buffers"][0]["uri"] = json!(name);
            crate::io::atomic::write_bytes(&bin_path, &bin)?;
            let text = serde_json::to_string_pretty(&doc)
                .map_err(|e| Error::usage(format!("glTF JSON: {e}")))?;
            crate::io::atomic::write_string(path, &text)
        }
        _ => Err(Error::usage(format!(
            "{}: export writes .glb or .gltf",
            path.display()
        ))),
    }
}
