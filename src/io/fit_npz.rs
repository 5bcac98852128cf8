//! `fit.npz`, the fit output, in the Ego-Exo4D-HM release layout (spec/method.md "Released
//! output") plus what ehm-gpu adds.
//!
//! Release keys (float32 unless noted): `trans`, `root_orient` (1,T,3), `pose_body` (1,T,63),
//! `betas_per_frame` (1,T,16), `cam_R` (V,T,3,3) and `cam_t` (V,T,3) world-to-camera, `intrins`
//! (V,T,3,3), `cam_dist` (V,T,5), `joints3d` (1,T,67,3), `joints2d` (V,T,67,2) (NaN where a point is
//! behind the camera), `valid` (1,T) int8. Added: `pose_hand` (1,T,90) full axis-angle (flat mean),
//! `betas` (16,), `cam_model` (V,) int8 (0 pinhole, 1 OpenCV fisheye KB4 with k1..k4 in
//! `cam_dist[..4]`, 2 OpenCV radial-tangential k1, k2, p1, p2, k3), `tri_points3d` (T,67,3) and
//! `tri_valid` (T,67), the quality filter: `quality_reproj_share`, `quality_coverage`,
//! `quality_passed` (0-d), and the keypoint calibration: `joints3d` carries the offsets,
//! `joints3d_model` (1,T,67,3) is the model's own points and `keypoint_offsets` (67,3) the
//! offsets in their joints' frames (fit::calibrate).

use crate::error::Result;
use crate::fit::FitRun;
use crate::geometry::camera::{CameraTable, Distortion};
use crate::io::npz::NpzOut;
use crate::triangulate::TriOutput;
use ndarray::{arr0, Array1, Array2, Array3, Array4, Axis};
use std::path::Path;

/// Writes a fit.
pub fn write(
    path: impl AsRef<Path>,
    run: &FitRun,
    cams: &CameraTable,
    tri: &TriOutput,
) -> Result<()> {
    let m = &run.motion;
    let (t_n, v_n) = (m.frames(), cams.views);
    let lead = |a: &Array2<f64>| a.mapv(|x| x as f32).insert_axis(Axis(0));
    let mut out = NpzOut::create(path)?;
    out.add("trans", &lead(&m.trans))?;
    out.add("root_orient", &lead(&m.root_orient))?;
    out.add("pose_body", &lead(&m.pose_body))?;
    out.add("pose_hand", &lead(&m.pose_hand))?;
    let betas = Array2::from_shape_fn((t_n, 16), |(t, l)| m.betas_at(t)[l]);
    out.add("betas_per_frame", &lead(&betas))?;
    out.add(
        "betas",
        &Array1::from_iter(m.betas_at(0).iter().map(|&b| b as f32)),
    )?;
    let mut cam_r = Array4::<f32>::zeros((v_n, t_n, 3, 3));
    let mut cam_t = Array3::<f32>::zeros((v_n, t_n, 3));
    let mut intr = Array4::<f32>::zeros((v_n, t_n, 3, 3));
    let mut dist = Array3::<f32>::zeros((v_n, t_n, 5));
    let mut model = Array1::<i8>::zeros(v_n);
    let mut j2d = Array4::<f32>::from_elem((v_n, t_n, 67, 2), f32::NAN);
    for v in 0..v_n {
        for t in 0..t_n {
            let c = cams.get(v, t);
            let k = c.intrinsics.k_matrix();
            for i in 0..3 {
                for j in 0..3 {
                    cam_r[[v, t, i, j]] = c.pose.r[(i, j)] as f32;
                    intr[[v, t, i, j]] = k[(i, j)] as f32;
                }
                cam_t[[v, t, i]] = c.pose.t[i] as f32;
            }
            let (code, d): (i8, Vec<f64>) = match c.intrinsics.distortion {
                Distortion::None => (0, vec![]),
                Distortion::Fisheye(k) => (1, k.to_vec()),
                Distortion::RadTan(k) => (2, k.to_vec()),
            };
            model[v] = code;
            for (i, x) in d.iter().enumerate() {
                dist[[v, t, i]] = *x as f32;
            }
            for kk in 0..67 {
                let p = nalgebra::Vector3::new(
                    run.keypoints[[t, kk, 0]],
                    run.keypoints[[t, kk, 1]],
                    run.keypoints[[t, kk, 2]],
                );
                if let Some(uv) = c.project(&p) {
                    j2d[[v, t, kk, 0]] = uv.x as f32;
                    j2d[[v, t, kk, 1]] = uv.y as f32;
                }
            }
        }
    }
    out.add("cam_R", &cam_r)?;
    out.add("cam_t", &cam_t)?;
    out.add("intrins", &intr)?;
    out.add("cam_dist", &dist)?;
    out.add("cam_model", &model)?;
    out.add(
        "joints3d",
        &run.keypoints.mapv(|x| x as f32).insert_axis(Axis(0)),
    )?;
    out.add(
        "joints3d_model",
        &run.keypoints_model.mapv(|x| x as f32).insert_axis(Axis(0)),
    )?;
    out.add(
        "keypoint_offsets",
        &Array2::from_shape_fn((run.keypoint_offsets.len(), 3), |(k, c)| {
            run.keypoint_offsets[k][c] as f32
        }),
    )?;
    out.add("joints2d", &j2d)?;
    out.add(
        "valid",
        &Array2::from_shape_fn((1, t_n), |(_, t)| i8::from(run.valid[t])),
    )?;
    out.add("tri_points3d", &tri.points)?;
    out.add("tri_valid", &tri.valid())?;
    out.add(
        "quality_reproj_share",
        &arr0(run.quality.failure_share.unwrap_or(f64::NAN)),
    )?;
    out.add("quality_coverage", &arr0(run.quality.coverage))?;
    out.add("quality_passed", &arr0(run.quality.passed as u8))?;
    out.finish()
}
