//! The wearer's Aria head track: the device pose per video frame, resampled to the 1 kHz closed-loop
//! trajectory rate, with the frame timestamps a timesync table needs.
//!
//! The synthetic device frame is the central pupil frame (CPF: +X left, +Y up, +Z forward), i.e.
//! the head joint's axes (the rest frame's), with T_device_cpf = identity. Its origin is the
//! midpoint of the model's eye keypoints (joints 53, 54) moved `forward_m` along +Z.

use crate::error::{Error, Result};
use crate::geometry::rotation::log_so3;
use crate::model::lbs::FramePose;
use crate::model::{joint, Motion, SmplhModel};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use ndarray::Array3;

/// Options of the head track.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadOptions {
    /// Device time of the first video frame, ns (default 61_234_567_891, not on a µs grid).
    pub start_ns: i64,
    /// Trajectory sample rate, Hz (default 1000).
    pub rate_hz: f64,
    /// Offset of the device origin in front of the eyes, metres (default 0.02).
    pub forward_m: f64,
    /// How far the trajectory extends before the first and after the last frame, ms (default
    /// 50); the pose is held there.
    pub pad_ms: f64,
}

impl Default for HeadOptions {
    fn default() -> Self {
        HeadOptions {
            start_ns: 61_234_567_891,
            rate_hz: 1000.0,
            forward_m: 0.02,
            pad_ms: 50.0,
        }
    }
}

impl HeadOptions {
    /// Checks that every option is usable.
    pub fn validate(&self) -> Result<()> {
        let ok = self.start_ns >= 0
            && self.rate_hz.is_finite()
            && (1.0..=1e6).contains(&self.rate_hz)
            && self.forward_m.is_finite()
            && self.pad_ms.is_finite()
            && (0.0..=1e6).contains(&self.pad_ms);
        if ok {
            Ok(())
        } else {
            Err(Error::usage(format!(
                "head options: need start_ns >= 0, 1 <= rate_hz <= 1e6 and finite offsets; got \
                 {self:?}"
            )))
        }
    }
}

/// A device pose: T_world_device as a unit quaternion (x, y, z, w) and a translation (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DevicePose {
    /// Device-to-world rotation, (x, y, z, w).
    pub q_world_device: [f64; 4],
    /// Device origin in the world, metres.
    pub t_world_device: [f64; 3],
}

/// One trajectory sample, as in `closed_loop_trajectory.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadSample {
    /// Device time, µs.
    pub tracking_timestamp_us: i64,
    /// The pose.
    pub pose: DevicePose,
    /// Linear velocity in the device frame, m/s.
    pub linear_velocity_device: [f64; 3],
    /// Angular velocity in the device frame, rad/s.
    pub angular_velocity_device: [f64; 3],
}

/// Device time of each video frame, ns: `start_ns + round(k * 1e9 / fps)`.
pub fn frame_timestamps_ns(frames: usize, fps: f64, start_ns: i64) -> Vec<i64> {
    (0..frames)
        .map(|k| start_ns + (k as f64 * 1e9 / fps).round() as i64)
        .collect()
}

/// The device pose of every frame of `motion`, from its skinned model joints `joints`
/// (T, 73, 3).
pub fn device_poses(
    model: &SmplhModel,
    motion: &Motion,
    joints: &Array3<f64>,
    forward_m: f64,
) -> Vec<(UnitQuaternion<f64>, Vector3<f64>)> {
    let mut prev: Option<UnitQuaternion<f64>> = None;
    (0..motion.frames())
        .map(|t| {
            let fp = FramePose::new(
                &model.rest_joints(&motion.betas_at(t)),
                &motion.full_pose(t),
            );
            let r = fp.global_r[joint::HEAD];
            let mut q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
            // Keep consecutive quaternions in one hemisphere.
            if prev.is_some_and(|p| p.coords.dot(&q.coords) < 0.0) {
                q = UnitQuaternion::new_unchecked(-q.into_inner());
            }
            prev = Some(q);
            let eye =
                |j: usize| Vector3::new(joints[[t, j, 0]], joints[[t, j, 1]], joints[[t, j, 2]]);
            let mid = (eye(53) + eye(54)) * 0.5;
            (q, mid + r * Vector3::z() * forward_m)
        })
        .collect()
}

/// A pose as the CSV stores it.
pub fn to_device_pose(q: &UnitQuaternion<f64>, t: &Vector3<f64>) -> DevicePose {
    DevicePose {
        q_world_device: [q.i, q.j, q.k, q.w],
        t_world_device: [t.x, t.y, t.z],
    }
}

/// Resamples per-frame poses (at `frame_ns`) to `opts.rate_hz`: linear positions, slerped
/// rotations, velocities of each inter-frame segment; held constant in the padding.
pub fn track(
    poses: &[(UnitQuaternion<f64>, Vector3<f64>)],
    frame_ns: &[i64],
    opts: &HeadOptions,
) -> Result<Vec<HeadSample>> {
    opts.validate()?;
    if poses.len() != frame_ns.len() || frame_ns.windows(2).any(|w| w[1] <= w[0]) {
        return Err(Error::usage(
            "head track: one increasing timestamp per pose is needed",
        ));
    }
    let (Some(&first), Some(&last)) = (frame_ns.first(), frame_ns.last()) else {
        return Ok(Vec::new());
    };
    let pad = (opts.pad_ms * 1e6).round() as i64;
    let step_us = ((1e6 / opts.rate_hz).round() as i64).max(1);
    let us0 = (first - pad).div_euclid(1000) + 1;
    let us1 = (last + pad).div_euclid(1000);
    let mut out = Vec::with_capacity(((us1 - us0) / step_us + 1).max(0) as usize);
    let mut k = 0;
    let mut us = us0;
    while us <= us1 {
        let ns = us * 1000;
        while k + 2 < frame_ns.len() && frame_ns[k + 1] <= ns {
            k += 1;
        }
        let sample = if frame_ns.len() < 2 || ns <= first || ns >= last {
            let (q, t) = if ns >= last {
                poses[poses.len() - 1]
            } else {
                poses[0]
            };
            HeadSample {
                tracking_timestamp_us: us,
                pose: to_device_pose(&q, &t),
                linear_velocity_device: [0.0; 3],
                angular_velocity_device: [0.0; 3],
            }
        } else {
            let (q0, p0) = poses[k];
            let (q1, p1) = poses[k + 1];
            let dt = (frame_ns[k + 1] - frame_ns[k]) as f64 * 1e-9;
            let u = (ns - frame_ns[k]) as f64 / (frame_ns[k + 1] - frame_ns[k]) as f64;
            let q = q0.slerp(&q1, u);
            let r: Matrix3<f64> = q.to_rotation_matrix().into_inner();
            let v = r.transpose() * (p1 - p0) / dt;
            let rel = q0.to_rotation_matrix().into_inner().transpose()
                * q1.to_rotation_matrix().into_inner();
            let w = log_so3(&rel) / dt;
            HeadSample {
                tracking_timestamp_us: us,
                pose: to_device_pose(&q, &(p0 + (p1 - p0) * u)),
                linear_velocity_device: [v.x, v.y, v.z],
                angular_velocity_device: [w.x, w.y, w.z],
            }
        };
        out.push(sample);
        us += step_us;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_and_resampling() {
        let ns = frame_timestamps_ns(4, 30.0, 1_000_000_123);
        assert_eq!(
            ns,
            [1_000_000_123, 1_033_333_456, 1_066_666_790, 1_100_000_123]
        );
        let poses: Vec<_> = (0..4)
            .map(|k| {
                (
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3 * k as f64),
                    Vector3::new(k as f64 * 0.05, 0.0, 1.6),
                )
            })
            .collect();
        let o = HeadOptions::default();
        let s = track(&poses, &ns, &o).expect("track");
        // 1 kHz: consecutive integer µs stamps covering the frames plus 50 ms on each side.
        assert!(s
            .windows(2)
            .all(|w| w[1].tracking_timestamp_us - w[0].tracking_timestamp_us == 1000));
        assert!(s[0].tracking_timestamp_us * 1000 <= ns[0] - 49_000_000);
        assert!(s[s.len() - 1].tracking_timestamp_us * 1000 >= ns[3] + 49_000_000);
        // The sample nearest a frame is within 0.5 ms of it and matches its pose closely.
        for (k, &f) in ns.iter().enumerate() {
            let near = s
                .iter()
                .min_by_key(|x| (x.tracking_timestamp_us * 1000 - f).abs())
                .expect("samples");
            assert!((near.tracking_timestamp_us * 1000 - f).abs() <= 500_000);
            let p = near.pose.t_world_device;
            assert!((p[0] - poses[k].1.x).abs() < 0.05 * 0.5e-3 / 0.0333 + 1e-9);
        }
        // Midway between frames 1 and 2: half the rotation, the segment's velocities.
        let mid = (ns[1] + ns[2]) / 2;
        let m = s
            .iter()
            .find(|x| (x.tracking_timestamp_us * 1000 - mid).abs() <= 500_000)
            .expect("mid sample");
        let q = m.pose.q_world_device;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
        assert!((q.euler_angles().2 - 0.45).abs() < 0.01);
        assert!((m.angular_velocity_device[2] - 0.3 * 30.0).abs() < 0.01);
        let v = q.to_rotation_matrix() * Vector3::from(m.linear_velocity_device);
        assert!((v.x - 0.05 * 30.0).abs() < 1e-6);
        assert!(track(&poses[..2], &ns, &o).is_err());
    }
}
