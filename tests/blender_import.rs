//! Blender's own glTF importer reads ehm-gpu's export (Blender found as `blender` on PATH or
//! through `EHM_BLENDER`; `.ci/run` installs Debian's): one armature of the 52 SMPL-H joints, the
//! skinned mesh with a vertex group per joint, the animation's channels (and the pose correctives
//! as shape keys), and Blender's evaluated mesh at a frame against ehm-gpu's skinning.

mod common;

use common::Need;
use ehm_gpu::backend::{Backend, CpuBackend, SkinOutput};
use ehm_gpu::io::gltf::{write, ExportOptions};
use ehm_gpu::io::npz::NpzOut;
use ehm_gpu::model::synth;
use std::process::Command;

/// The Blender script: imports the file, prints `RESULT key value` lines, and the largest
/// distance of its evaluated mesh at take frame 10 (Blender's scene runs at 24 fps: frame 8) to
/// the reference vertices.
const SCRIPT: &str = r#"
import sys, numpy
if not hasattr(numpy, "bool"):
    numpy.bool = bool  # Blender 3.4's importer still uses the alias newer numpy removed
import bpy
args = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=args[0])
arms = [o for o in bpy.data.objects if o.type == 'ARMATURE']
meshes = [o for o in bpy.data.objects if o.type == 'MESH']
print("RESULT armatures", len(arms))
print("RESULT bones", sum(len(a.data.bones) for a in arms))
print("RESULT meshes", len(meshes))
print("RESULT vertices", sum(len(m.data.vertices) for m in meshes))
print("RESULT faces", sum(len(m.data.polygons) for m in meshes))
print("RESULT groups", sum(len(m.vertex_groups) for m in meshes))
print("RESULT shape_keys", sum(len(m.data.shape_keys.key_blocks) if m.data.shape_keys else 0 for m in meshes))
print("RESULT channels", sum(len(a.fcurves) for a in bpy.data.actions))
ref = numpy.load(args[1])["vertices"].astype(numpy.float64)
sc = bpy.context.scene
sc.frame_set(int(round(float(args[2]) * sc.render.fps / sc.render.fps_base)))
e = meshes[0].evaluated_get(bpy.context.evaluated_depsgraph_get())
got = numpy.array([tuple(e.matrix_world @ v.co) for v in e.data.vertices])
print("RESULT max_error_m", numpy.abs(got - ref).max())
"#;

fn blender() -> String {
    std::env::var("EHM_BLENDER").unwrap_or_else(|_| "blender".into())
}

fn imports(correctives: bool) {
    let dir = tempfile::tempdir().unwrap();
    let model = synth::model(0);
    // A smooth motion (Blender resamples the animation to its 24 fps scene, so a motion that
    // jumps between frames would measure timing, not skinning): every joint turning at a
    // constant rate towards a random pose, one shape for the take.
    let target = common::random_motion(1, 11, 0.9);
    let mut motion = ehm_gpu::model::Motion::zeros(30);
    for t in 0..30 {
        let s = t as f64 / 29.0;
        let p: Vec<f64> = target.full_pose(0).iter().map(|x| x * s).collect();
        motion.set_full_pose(t, &p);
        for k in 0..3 {
            motion.trans[[t, k]] = 0.3 * s * target.trans[[0, k]];
        }
    }
    motion.betas = target.betas.clone();
    let glb = dir.path().join("take.glb");
    write(
        &glb,
        &model,
        &motion,
        &ExportOptions {
            frames: 0..30,
            fps: 30.0,
            correctives,
        },
    )
    .unwrap();
    // Take frame 10 at 30 fps is 1/3 s.
    let v = CpuBackend::new()
        .skin(&model, &motion.slice(10..11), SkinOutput::Vertices)
        .unwrap()
        .vertices
        .unwrap()
        .index_axis_move(ndarray::Axis(0), 0);
    let refp = dir.path().join("ref.npz");
    let mut out = NpzOut::create(&refp).unwrap();
    out.add("vertices", &v).unwrap();
    out.finish().unwrap();
    let script = dir.path().join("check.py");
    std::fs::write(&script, SCRIPT).unwrap();
    let o = Command::new(blender())
        .args([
            "-b",
            "--factory-startup",
            "--python-exit-code",
            "1",
            "--python",
        ])
        .arg(&script)
        .arg("--")
        .arg(&glb)
        .arg(&refp)
        .arg((10.0f64 / 30.0).to_string())
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "blender failed:\n{text}");
    let get = |k: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("RESULT {k} ")))
            .unwrap_or_else(|| panic!("no {k} in:\n{text}"))
            .trim()
            .parse()
            .unwrap()
    };
    assert_eq!(get("armatures"), 1.0);
    assert_eq!(get("bones"), 52.0);
    assert_eq!(get("meshes"), 1.0);
    assert_eq!(get("vertices"), 6890.0);
    assert_eq!(get("faces"), model.faces.len() as f64);
    assert_eq!(get("groups"), 52.0);
    let err = get("max_error_m");
    eprintln!(
        "correctives {correctives}: Blender's mesh at frame 10 within {:.2} mm of ehm-gpu's",
        1e3 * err
    );
    if correctives {
        assert_eq!(get("shape_keys"), 460.0, "basis + 459 pose blend shapes");
        assert_eq!(get("channels"), 52.0 * 4.0 + 3.0 + 459.0);
        assert!(err < 2e-3, "{err} m");
    } else {
        assert_eq!(get("shape_keys"), 0.0);
        assert_eq!(get("channels"), 52.0 * 4.0 + 3.0);
        // Linear blend skinning without the correctives: off by their size, no more.
        assert!(err < 0.05, "{err} m");
    }
}

fn main() {
    let needs = [Need::Blender];
    common::run(vec![
        common::trial("blender_imports_the_glb", &needs, || imports(false)),
        common::trial("blender_imports_the_glb_with_correctives", &needs, || {
            imports(true)
        }),
    ])
}
