//! `ehm-gpu mesh`: skin a motion file.

use super::args::HandPcaArgs;
use super::BackendArgs;
use ehm_gpu::backend::SkinOutput;
use ehm_gpu::io::{mesh, npz::NpzOut};
use ehm_gpu::model::{SmplhModel, NUM_KEYPOINTS, OPENPOSE_MAP};
use ehm_gpu::{Error, Result};
use ndarray::Array3;
use std::path::PathBuf;

/// Arguments of `mesh`.
#[derive(clap::Args)]
pub struct MeshArgs {
    /// SMPL-H model.npz (AMASS layout).
    #[arg(long)]
    model: PathBuf,
    /// Motion npz: AMASS (`poses`, `trans`, `betas`) or ehm-gpu (`root_orient`, `pose_body`,
    /// `pose_hand`, `trans`, `betas`) layout.
    #[arg(long)]
    motion: PathBuf,
    /// OUT.npz (vertices, joints, keypoints of every frame) or OUT.obj / OUT.ply (one frame).
    #[arg(long)]
    out: PathBuf,
    /// Frame for OBJ/PLY output.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    #[command(flatten)]
    hands: HandPcaArgs,
    #[command(flatten)]
    backend: BackendArgs,
}

/// The 67 OpenPose keypoints from the 73 model joints.
pub fn keypoints(joints: &Array3<f32>) -> Array3<f32> {
    let t = joints.shape()[0];
    Array3::from_shape_fn((t, NUM_KEYPOINTS, 3), |(i, k, c)| {
        joints[[i, OPENPOSE_MAP[k], c]]
    })
}

pub fn run(a: &MeshArgs) -> Result<()> {
    let model = SmplhModel::load(&a.model)?;
    let motion = a.hands.load_motion(&a.motion)?;
    let backend = a.backend.open()?;
    let ext = a
        .out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("npz") => {
            let out = backend.skin(&model, &motion, SkinOutput::Vertices)?;
            let mut f = NpzOut::create(&a.out)?;
            f.add(
                "vertices",
                out.vertices.as_ref().expect("asked for vertices"),
            )?;
            f.add("joints", &out.joints)?;
            f.add("keypoints", &keypoints(&out.joints))?;
            f.finish()?;
            println!(
                "skinned {} frames on {}: wrote vertices {:?}, joints {:?}, keypoints (T, 67, 3) to {}",
                motion.frames(),
                backend.name(),
                out.vertices.as_ref().map(|v| v.shape().to_vec()).unwrap_or_default(),
                out.joints.shape(),
                a.out.display()
            );
        }
        Some("obj") | Some("ply") => {
            if a.frame >= motion.frames() {
                return Err(Error::usage(format!(
                    "--frame {} is out of range: {} has {} frames",
                    a.frame,
                    a.motion.display(),
                    motion.frames()
                )));
            }
            let one = motion.slice(a.frame..a.frame + 1);
            let out = backend.skin(&model, &one, SkinOutput::Vertices)?;
            let v = out.vertices.expect("asked for vertices");
            let verts: Vec<[f32; 3]> = v
                .outer_iter()
                .next()
                .expect("one frame")
                .outer_iter()
                .map(|p| [p[0], p[1], p[2]])
                .collect();
            mesh::write_mesh(&a.out, &verts, &model.faces)?;
            println!(
                "wrote frame {} ({} vertices) to {}",
                a.frame,
                verts.len(),
                a.out.display()
            );
        }
        _ => {
            return Err(Error::usage(format!(
                "--out {}: expected a .npz, .obj or .ply path",
                a.out.display()
            )))
        }
    }
    Ok(())
}
