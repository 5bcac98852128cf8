//! BVH export of a motion's skeleton, for tools that read only BVH: the 52 SMPL-H joints (names
//! as in spec/smplh.md) with offsets from the motion's rest joints (the betas of its first
//! exported frame: a fit has one shape per take), in metres, Y-up: the offsets are the model's
//! rest frame (Y-up, an upright T-pose at zero rotations) and the root's channels carry the
//! Ego-Exo4D world's Z-up turned to Y-up (W = -90 degrees about X, (x, y, z) -> (x, z, -y)): root
//! rotation W R_root, position W (J_root + trans), as in the glTF export. The root has 6 channels `Xposition Yposition Zposition Zrotation
//! Yrotation Xrotation`, every other joint 3 rotation channels `Zrotation Yrotation Xrotation`:
//! each local rotation is R = Rz(z) Ry(y) Rx(x) (intrinsic Z, then Y, then X), in degrees. Leaf
//! joints end in a zero-length `End Site`.

use crate::error::{Error, Result};
use crate::geometry::rotation::exp_so3_slice;
use crate::model::skeleton::JOINT_NAMES;
use crate::model::{Motion, SmplhModel, NUM_JOINTS, PARENTS};
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write as _;
use std::ops::Range;

use crate::io::gltf::z_up_to_y_up;

/// Z, Y, X angles (radians) of R = Rz(z) Ry(y) Rx(x).
pub fn euler_zyx(r: &Matrix3<f64>) -> [f64; 3] {
    let y = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    if r[(2, 0)].abs() < 1.0 - 1e-12 {
        [r[(1, 0)].atan2(r[(0, 0)]), y, r[(2, 1)].atan2(r[(2, 2)])]
    } else {
        // Gimbal lock: z and x share one axis; put it all in z.
        [(-r[(0, 1)]).atan2(r[(1, 1)]), y, 0.0]
    }
}

/// The BVH text of frames `range` of `motion` on `model` at `fps`.
pub fn to_bvh(
    model: &SmplhModel,
    motion: &Motion,
    range: Range<usize>,
    fps: f64,
) -> Result<String> {
    let t_n = motion.frames();
    if range.start >= range.end || range.end > t_n {
        return Err(Error::usage(format!(
            "export: frames {}..{} outside the motion's {t_n} frames",
            range.start, range.end
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::usage(format!(
            "export: fps must be positive, got {fps}"
        )));
    }
    let w = z_up_to_y_up();
    let rest = model.rest_joints(&motion.betas_at(range.start));
    let children = |j: usize| (1..NUM_JOINTS).filter(move |&c| PARENTS[c] as usize == j);
    let mut out = String::from("HIERARCHY\n");
    // Depth-first, children in index order; the motion's channels follow the same order.
    let mut order = Vec::with_capacity(NUM_JOINTS);
    fn emit(
        j: usize,
        depth: usize,
        out: &mut String,
        order: &mut Vec<usize>,
        rest: &[[f64; 3]; NUM_JOINTS],
        children: &dyn Fn(usize) -> Vec<usize>,
    ) {
        let pad = "  ".repeat(depth);
        let off = if j == 0 {
            Vector3::zeros()
        } else {
            let p = rest[PARENTS[j] as usize];
            Vector3::new(rest[j][0] - p[0], rest[j][1] - p[1], rest[j][2] - p[2])
        };
        let kind = if j == 0 { "ROOT" } else { "JOINT" };
        let _ = writeln!(out, "{pad}{kind} {}\n{pad}{{", JOINT_NAMES[j]);
        let _ = writeln!(out, "{pad}  OFFSET {:.6} {:.6} {:.6}", off.x, off.y, off.z);
        if j == 0 {
            let _ = writeln!(
                out,
                "{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
            );
        } else {
            let _ = writeln!(out, "{pad}  CHANNELS 3 Zrotation Yrotation Xrotation");
        }
        order.push(j);
        let kids = children(j);
        if kids.is_empty() {
            let _ = writeln!(
                out,
                "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET 0.000000 0.000000 0.000000\n{pad}  }}"
            );
        }
        for c in kids {
            emit(c, depth + 1, out, order, rest, children);
        }
        let _ = writeln!(out, "{pad}}}");
    }
    let kids = |j: usize| children(j).collect::<Vec<_>>();
    emit(0, 0, &mut out, &mut order, &rest, &kids);
    let _ = writeln!(
        out,
        "MOTION\nFrames: {}\nFrame Time: {:.8}",
        range.len(),
        1.0 / fps
    );
    for t in range {
        let pose = motion.full_pose(t);
        let tr = motion.trans_at(t);
        let mut line = String::new();
        for &j in &order {
            if j == 0 {
                let p =
                    w * Vector3::new(rest[0][0] + tr[0], rest[0][1] + tr[1], rest[0][2] + tr[2]);
                let _ = write!(line, "{:.6} {:.6} {:.6} ", p.x, p.y, p.z);
            }
            let local = exp_so3_slice(&pose[3 * j..3 * j + 3]);
            let r = if j == 0 { w * local } else { local };
            let [z, y, x] = euler_zyx(&r).map(f64::to_degrees);
            let _ = write!(line, "{z:.6} {y:.6} {x:.6} ");
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    Ok(out)
}

/// Writes the BVH of frames `range` of `motion` to `path`, atomically.
pub fn write(
    path: impl AsRef<std::path::Path>,
    model: &SmplhModel,
    motion: &Motion,
    range: Range<usize>,
    fps: f64,
) -> Result<()> {
    crate::io::atomic::write_string(path, &to_bvh(model, motion, range, fps)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_zyx_round_trips() {
        for (z, y, x) in [
            (0.3, -0.7, 1.2),
            (-2.5, 0.2, -0.4),
            (0.0, 0.0, 0.0),
            (1.0, 1.4, -3.0),
        ] {
            let r = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), z)
                * nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), y)
                * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), x);
            let [a, b, c] = euler_zyx(r.matrix());
            let back = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), a)
                * nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), b)
                * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), c);
            assert!((back.matrix() - r.matrix()).norm() < 1e-12);
        }
    }
}
