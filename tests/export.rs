//! glTF export: the file parses (the `gltf` crate), and its skin applied to its animated skeleton
//! in plain Rust reproduces linear blend skinning without pose correctives, in Y-up.

use ehm_gpu::io::gltf::{write, ExportOptions};
use ehm_gpu::model::lbs::FramePose;
use ehm_gpu::model::skeleton::JOINT_NAMES;
use ehm_gpu::model::{synth, Motion, NUM_JOINTS};
use nalgebra::{Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3, Vector4};

mod common;

/// The model's vertices for `motion` at frame `t` without pose blend shapes, Z-up rotated to
/// Y-up: (x, y, z) -> (x, z, -y).
fn expected(model: &ehm_gpu::model::SmplhModel, motion: &Motion, t: usize) -> Vec<Vector3<f64>> {
    let betas = motion.betas_at(t);
    let pose = FramePose::new(&model.rest_joints(&betas), &motion.full_pose(t));
    let xf: Vec<[f64; 12]> = (0..NUM_JOINTS)
        .map(|j| pose.skinning_transform(j))
        .collect();
    let tr = motion.trans_at(t);
    (0..model.num_vertices())
        .map(|v| {
            let p = model.shaped_vertex(v, &betas);
            let mut x = Vector3::zeros();
            for (j, w) in model.weights.row(v) {
                let m = &xf[j];
                for r in 0..3 {
                    x[r] += w
                        * (m[4 * r] * p[0]
                            + m[4 * r + 1] * p[1]
                            + m[4 * r + 2] * p[2]
                            + m[4 * r + 3]);
                }
            }
            let x = x + Vector3::from(tr);
            Vector3::new(x.x, x.z, -x.y)
        })
        .collect()
}

fn trs(t: [f32; 3], r: [f32; 4]) -> Matrix4<f64> {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(
        r[3] as f64,
        r[0] as f64,
        r[1] as f64,
        r[2] as f64,
    ));
    Translation3::new(t[0] as f64, t[1] as f64, t[2] as f64).to_homogeneous() * q.to_homogeneous()
}

#[test]
fn glb_skin_matches_lbs_without_correctives() {
    skin_matches(false);
}

/// With `correctives`, the morph targets and their weights channel reproduce the pose blend
/// shapes: the export matches full SMPL-H skinning (`lbs::skin`).
#[test]
fn glb_with_correctives_matches_lbs() {
    skin_matches(true);
}

fn skin_matches(correctives: bool) {
    let model = synth::model(0);
    let frames = 12;
    let mut motion = common::random_motion(frames, 4, 0.8);
    motion.betas = motion.betas.slice(ndarray::s![0..1, ..]).to_owned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.glb");
    let fps = 30.0;
    write(
        &path,
        &model,
        &motion,
        &ExportOptions {
            frames: 2..frames,
            fps,
            correctives,
        },
    )
    .unwrap();
    let g = gltf::Gltf::open(&path).unwrap();
    let buffers = [g.blob.clone().expect("a glb holds its buffer")];
    let doc = g.document;
    let read = |a: &gltf::Accessor| -> Vec<f32> {
        let v = a.view().unwrap();
        let b = &buffers[v.buffer().index()];
        let start = v.offset() + a.offset();
        let n = a.count() * a.dimensions().multiplicity();
        (0..n)
            .map(|i| f32::from_le_bytes(b[start + 4 * i..start + 4 * i + 4].try_into().unwrap()))
            .collect()
    };
    let skin = doc.skins().next().unwrap();
    let joints: Vec<usize> = skin.joints().map(|n| n.index()).collect();
    assert_eq!(joints.len(), NUM_JOINTS);
    let names: Vec<String> = skin
        .joints()
        .map(|n| n.name().unwrap().to_string())
        .collect();
    assert_eq!(names, JOINT_NAMES.map(str::to_string).to_vec());
    let anim = doc.animations().next().unwrap();
    assert_eq!(
        anim.channels().count(),
        NUM_JOINTS + 1 + usize::from(correctives)
    );
    let ibm = read(&skin.inverse_bind_matrices().unwrap());
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(positions.len(), model.num_vertices());
    let mut sets = vec![];
    for s in 0.. {
        let (Some(j), Some(w)) = (reader.read_joints(s), reader.read_weights(s)) else {
            break;
        };
        let j: Vec<[u16; 4]> = j.into_u16().collect();
        let w: Vec<[f32; 4]> = w.into_f32().collect();
        sets.push((j, w));
    }
    assert!(!sets.is_empty());
    let targets: Vec<Vec<[f32; 3]>> = reader
        .read_morph_targets()
        .map(|(p, _, _)| p.expect("position targets").collect())
        .collect();
    assert_eq!(
        targets.len(),
        if correctives {
            ehm_gpu::model::NUM_POSE_DIRS
        } else {
            0
        }
    );
    let full = ehm_gpu::model::lbs::skin(&model, &motion, true).vertices;
    // Per node: its rest TRS, overridden by the channels at frame i.
    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let parent: Vec<Option<usize>> = (0..nodes.len())
        .map(|i| {
            nodes
                .iter()
                .position(|n| n.children().any(|c| c.index() == i))
        })
        .collect();
    for i in [0usize, 5, frames - 3] {
        let mut t: Vec<[f32; 3]> = nodes.iter().map(|n| n.transform().decomposed().0).collect();
        let mut r: Vec<[f32; 4]> = nodes.iter().map(|n| n.transform().decomposed().1).collect();
        let mut morph = vec![0.0f32; targets.len()];
        for ch in anim.channels() {
            let out = read(&ch.sampler().output());
            let input = read(&ch.sampler().input());
            assert_eq!(input.len(), frames - 2);
            assert!((input[i] as f64 - i as f64 / fps).abs() < 1e-6);
            let n = ch.target().node().index();
            match ch.target().property() {
                gltf::animation::Property::Translation => {
                    t[n] = [out[3 * i], out[3 * i + 1], out[3 * i + 2]]
                }
                gltf::animation::Property::Rotation => {
                    r[n] = [out[4 * i], out[4 * i + 1], out[4 * i + 2], out[4 * i + 3]]
                }
                gltf::animation::Property::MorphTargetWeights => {
                    let m = morph.len();
                    morph.copy_from_slice(&out[m * i..m * (i + 1)])
                }
                p => panic!("unexpected channel {p:?}"),
            }
        }
        let mut world = vec![None::<Matrix4<f64>>; nodes.len()];
        fn global(
            k: usize,
            parent: &[Option<usize>],
            t: &[[f32; 3]],
            r: &[[f32; 4]],
            world: &mut Vec<Option<Matrix4<f64>>>,
        ) -> Matrix4<f64> {
            if let Some(m) = world[k] {
                return m;
            }
            let local = trs(t[k], r[k]);
            let m = match parent[k] {
                Some(p) => global(p, parent, t, r, world) * local,
                None => local,
            };
            world[k] = Some(m);
            m
        }
        let skinning: Vec<Matrix4<f64>> = joints
            .iter()
            .enumerate()
            .map(|(j, &n)| {
                let g = global(n, &parent, &t, &r, &mut world);
                g * Matrix4::from_column_slice(
                    &ibm[16 * j..16 * j + 16]
                        .iter()
                        .map(|&x| x as f64)
                        .collect::<Vec<_>>(),
                )
            })
            .collect();
        let want: Vec<Vector3<f64>> = if correctives {
            (0..model.num_vertices())
                .map(|v| {
                    let x = full.slice(ndarray::s![2 + i, v, ..]);
                    Vector3::new(x[0], x[2], -x[1])
                })
                .collect()
        } else {
            expected(&model, &motion, 2 + i)
        };
        let mut worst = 0.0f64;
        for (v, p) in positions.iter().enumerate() {
            let mut p = Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            for (t, w) in targets.iter().zip(&morph) {
                for c in 0..3 {
                    p[c] += *w as f64 * t[v][c] as f64;
                }
            }
            let mut x = Vector4::zeros();
            for (j, w) in &sets {
                for k in 0..4 {
                    x += skinning[j[v][k] as usize] * p * w[v][k] as f64;
                }
            }
            worst = worst.max((x.xyz() - want[v]).norm());
        }
        assert!(worst < 1e-5, "frame {i}: worst vertex {worst} m off");
    }
}

#[test]
fn gltf_with_a_bin_beside_it_and_bad_requests() {
    let model = synth::model(0);
    let motion = common::random_motion(3, 1, 0.5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.gltf");
    write(
        &path,
        &model,
        &motion,
        &ExportOptions {
            frames: 0..3,
            fps: 60.0,
            correctives: false,
        },
    )
    .unwrap();
    assert!(dir.path().join("take.bin").is_file());
    let g = gltf::Gltf::open(&path).unwrap();
    assert_eq!(g.document.nodes().count(), NUM_JOINTS + 1);
    let buffer = g.document.buffers().next().unwrap();
    let gltf::buffer::Source::Uri(uri) = buffer.source() else {
        panic!("a .gltf names its .bin")
    };
    assert_eq!(uri, "take.bin");
    assert_eq!(
        std::fs::metadata(dir.path().join(uri)).unwrap().len() as usize,
        buffer.length()
    );
    for (frames, fps) in [(0..4, 30.0), (2..2, 30.0), (0..3, 0.0), (0..3, f64::NAN)] {
        assert!(write(
            dir.path().join("x.glb"),
            &model,
            &motion,
            &ExportOptions {
                frames,
                fps,
                correctives: false
            }
        )
        .is_err());
    }
    assert!(write(
        dir.path().join("x.fbx"),
        &model,
        &motion,
        &ExportOptions {
            frames: 0..3,
            fps: 30.0,
            correctives: false
        }
    )
    .is_err());
}

/// The Khronos validator (npm `gltf-validator`, found through `EHM_GLTF_VALIDATOR`, the folder
/// holding `node_modules`; `.ci/run` installs it) reports no error, warning or info on an export.
#[test]
fn khronos_validator_finds_no_issue() {
    let Some(modules) = std::env::var_os("EHM_GLTF_VALIDATOR") else {
        assert!(
            !common::under_ci(),
            "CI=true but EHM_GLTF_VALIDATOR is not set"
        );
        eprintln!(
            "khronos_validator_finds_no_issue: EHM_GLTF_VALIDATOR not set; not run (CI runs it)"
        );
        return;
    };
    let model = synth::model(0);
    let motion = common::random_motion(8, 2, 0.8);
    let dir = tempfile::tempdir().unwrap();
    for name in ["take.glb", "take.gltf"] {
        let path = dir.path().join(name);
        write(
            &path,
            &model,
            &motion,
            &ExportOptions {
                frames: 0..8,
                fps: 30.0,
                correctives: name == "take.glb",
            },
        )
        .unwrap();
        let script =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/gltf_validate.js");
        let out = std::process::Command::new("node")
            .arg(&script)
            .arg(&path)
            .env(
                "NODE_PATH",
                std::path::Path::new(&modules).join("node_modules"),
            )
            .output()
            .expect("run node");
        let report = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{name}: {report}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
        for k in ["numErrors", "numWarnings", "numInfos"] {
            assert_eq!(v[k], 0, "{name}: {report}");
        }
    }
}

/// A BVH joint as the test's parser reads it.
struct BvhJoint {
    name: String,
    parent: Option<usize>,
    offset: Vector3<f64>,
    channels: Vec<String>,
}

/// A small BVH parser: the hierarchy (End Sites skipped) and the motion's rows.
fn parse_bvh(text: &str) -> (Vec<BvhJoint>, Vec<Vec<f64>>, f64) {
    let mut tok = text.split_whitespace().peekable();
    assert_eq!(tok.next(), Some("HIERARCHY"));
    let mut joints: Vec<BvhJoint> = vec![];
    let mut stack: Vec<Option<usize>> = vec![];
    let mut pending: Option<(String, bool)> = None;
    loop {
        let t = tok.next().unwrap();
        match t {
            "ROOT" | "JOINT" => pending = Some((tok.next().unwrap().to_string(), false)),
            "End" => {
                assert_eq!(tok.next(), Some("Site"));
                pending = Some((String::new(), true));
            }
            "{" => {
                let (name, end) = pending.take().unwrap();
                if end {
                    stack.push(None);
                } else {
                    joints.push(BvhJoint {
                        name,
                        parent: stack.iter().rev().flatten().next().copied(),
                        offset: Vector3::zeros(),
                        channels: vec![],
                    });
                    stack.push(Some(joints.len() - 1));
                }
            }
            "OFFSET" => {
                let v: Vec<f64> = (0..3)
                    .map(|_| tok.next().unwrap().parse().unwrap())
                    .collect();
                if let Some(Some(j)) = stack.last() {
                    joints[*j].offset = Vector3::new(v[0], v[1], v[2]);
                }
            }
            "CHANNELS" => {
                let n: usize = tok.next().unwrap().parse().unwrap();
                let j = stack.last().unwrap().unwrap();
                joints[j].channels = (0..n).map(|_| tok.next().unwrap().to_string()).collect();
            }
            "}" => {
                stack.pop();
            }
            "MOTION" => break,
            other => panic!("unexpected {other}"),
        }
    }
    assert_eq!(tok.next(), Some("Frames:"));
    let frames: usize = tok.next().unwrap().parse().unwrap();
    assert_eq!((tok.next(), tok.next()), (Some("Frame"), Some("Time:")));
    let dt: f64 = tok.next().unwrap().parse().unwrap();
    let per: usize = joints.iter().map(|j| j.channels.len()).sum();
    let values: Vec<f64> = tok.map(|v| v.parse().unwrap()).collect();
    assert_eq!(values.len(), frames * per);
    (joints, values.chunks(per).map(|c| c.to_vec()).collect(), dt)
}

/// BVH: read back by the parser above, its forward kinematics matches the model's posed joints
/// (Y-up) to 1e-5 m.
#[test]
fn bvh_forward_kinematics_matches_the_joints() {
    use nalgebra::Rotation3;
    let model = synth::model(0);
    let mut motion = common::random_motion(6, 9, 0.8);
    // One shape, as a fit has (a BVH skeleton has one set of offsets).
    motion.betas = motion.betas.slice(ndarray::s![0..1, ..]).to_owned();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.bvh");
    ehm_gpu::io::bvh::write(&path, &model, &motion, 1..6, 25.0).unwrap();
    let (joints, rows, dt) = parse_bvh(&std::fs::read_to_string(&path).unwrap());
    assert!((dt - 0.04).abs() < 1e-9);
    assert_eq!(rows.len(), 5);
    assert_eq!(joints.len(), NUM_JOINTS);
    let index: Vec<usize> = joints
        .iter()
        .map(|j| JOINT_NAMES.iter().position(|n| *n == j.name).unwrap())
        .collect();
    let want = ehm_gpu::model::lbs::skin(&model, &motion, false).joints;
    for (f, row) in rows.iter().enumerate() {
        let mut k = 0;
        let mut global: Vec<(Rotation3<f64>, Vector3<f64>)> = vec![];
        for j in &joints {
            let mut pos = j.offset;
            let mut rot = Rotation3::identity();
            for c in &j.channels {
                let v = row[k];
                k += 1;
                match c.as_str() {
                    "Xposition" => pos.x = v,
                    "Yposition" => pos.y = v,
                    "Zposition" => pos.z = v,
                    "Xrotation" => {
                        rot *= Rotation3::from_axis_angle(&Vector3::x_axis(), v.to_radians())
                    }
                    "Yrotation" => {
                        rot *= Rotation3::from_axis_angle(&Vector3::y_axis(), v.to_radians())
                    }
                    "Zrotation" => {
                        rot *= Rotation3::from_axis_angle(&Vector3::z_axis(), v.to_radians())
                    }
                    other => panic!("channel {other}"),
                }
            }
            global.push(match j.parent {
                Some(p) => (global[p].0 * rot, global[p].1 + global[p].0 * pos),
                None => (rot, pos),
            });
        }
        for (b, (_, p)) in global.iter().enumerate() {
            let m = index[b];
            let x = want.slice(ndarray::s![1 + f, m, ..]);
            let expect = Vector3::new(x[0], x[2], -x[1]);
            assert!(
                (p - expect).norm() < 1e-5,
                "frame {f} joint {}: {:?} vs {:?}",
                JOINT_NAMES[m],
                p.as_slice(),
                expect.as_slice()
            );
        }
    }
}
