//! Realistic synthetic takes, in memory: seeded human motion of the camera wearer (and of a
//! bystander), a GoPro-like exo rig, detector-like 2D keypoints, and the Aria head track, with the
//! ground truth kept alongside for tests; [`write_take`] writes one as a take folder in the
//! Ego-Exo4D formats.
//!
//! Every component draws from its own ChaCha8 stream (the take seed mixed with a per-component
//! tag), so the same seed gives bit-identical takes and changing one component's options leaves
//! the others' random draws alone.

mod actions;
mod activity;
pub mod detect;
pub mod head;
pub mod inputs;
mod locomotion;
pub mod motion;
pub mod offsets;
pub(crate) mod pose;
pub mod rig;
pub mod write;

pub use detect::{DetectOptions, Detections, Person};
pub use head::{DevicePose, HeadOptions, HeadSample};
pub use motion::{ActivityKind, ActivitySpan, ActivityWeights, MotionOptions};
pub use rig::RigOptions;
pub use write::{write_take, WriteOptions, WrittenTake};

use crate::error::{Error, Result};
use crate::geometry::camera::Camera;
use crate::model::lbs::{openpose_keypoints, skin};
use crate::model::{Motion, SmplhModel, NUM_KEYPOINTS};
use detect::sub_seed;
use ndarray::Array3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Stream tags of the components.
const TAG_MOTION: u64 = 1;
const TAG_RIG: u64 = 2;
const TAG_DETECT: u64 = 3;
const TAG_BYSTANDER: u64 = 4;

/// Options of [`generate`].
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    /// Number of frames (default 300).
    pub frames: usize,
    /// Number of exo cameras (default 4).
    pub views: usize,
    /// The take's seed (default 0).
    pub seed: u64,
    /// Frame rate (default 30).
    pub fps: f64,
    /// The rate the motions are generated at, an integer multiple of `fps` (default: `fps`):
    /// every k-th frame of that motion is a frame of the take, so one seed gives the same motion
    /// at 60 and at 30 fps.
    pub motion_fps: Option<f64>,
    /// Whether a bystander stands nearby (default true).
    pub bystander: bool,
    /// The wearer's motion.
    pub motion: MotionOptions,
    /// The exo rig.
    pub rig: RigOptions,
    /// The 2D detector.
    pub detect: DetectOptions,
    /// The Aria head track.
    pub head: HeadOptions,
    /// Detector-like offsets of the wearer's keypoints, in the detections and the ground truth.
    pub keypoint_offsets: offsets::OffsetProfile,
    /// Per view a clock offset in frames (default none): the view's frame t + offset shows the
    /// moment the ground truth has at frame t. Rounded to the motion's rate (`motion_fps`), so a
    /// sub-frame offset needs a motion generated faster than the take.
    pub time_offsets: Vec<f64>,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            frames: 300,
            views: 4,
            seed: 0,
            fps: 30.0,
            motion_fps: None,
            bystander: true,
            motion: MotionOptions::default(),
            rig: RigOptions::default(),
            detect: DetectOptions::default(),
            head: HeadOptions::default(),
            keypoint_offsets: Default::default(),
            time_offsets: Vec::new(),
        }
    }
}

/// A synthetic take: inputs (cameras, detections, head track, timestamps) and ground truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthTake {
    /// The wearer's ground-truth motion (world frame, Z up).
    pub motion: Motion,
    /// What the wearer did when.
    pub activities: Vec<ActivitySpan>,
    /// The exo cameras, named `cam01`...
    pub cameras: Vec<(String, Camera)>,
    /// 2D detections per view and frame, with the wearer's clean projections and masks.
    pub detections: Detections,
    /// Ground-truth world OpenPose keypoints of the wearer (T, 67, 3).
    pub keypoints3d: Array3<f64>,
    /// Ground-truth world model joints of the wearer (T, 73, 3).
    pub joints3d: Array3<f64>,
    /// Device time of each video frame, ns (for the timesync table).
    pub frame_timestamps_ns: Vec<i64>,
    /// The Aria device pose at each video frame.
    pub device_poses: Vec<DevicePose>,
    /// The Aria closed-loop trajectory samples (1 kHz).
    pub head: Vec<HeadSample>,
    /// Frame rate.
    pub fps: f64,
    /// The seed it was made from.
    pub seed: u64,
    /// The bystander's motion, if there is one.
    pub bystander: Option<Motion>,
    /// The bystander's world OpenPose keypoints (T, 67, 3), if there is one.
    pub bystander_keypoints3d: Option<Array3<f64>>,
}

/// Generates a take on `model` (for example `model::synth::model(seed)`).
pub fn generate(model: &SmplhModel, opts: &SynthOptions) -> Result<SynthTake> {
    if opts.views == 0 {
        return Err(Error::usage("synthetic take: at least one view is needed"));
    }
    let (t, fps, seed) = (opts.frames, opts.fps, opts.seed);
    let step = opts.motion_step()?;
    let fine = motion::generate_logged(
        model,
        t * step,
        fps * step as f64,
        sub_seed(seed, TAG_MOTION),
        &opts.motion,
    )?;
    let shifted = shifted_keypoints(model, opts, &fine.motion, step)?;
    let gen = fine.every(step);
    let cameras = rig::gopro_rig(opts.views, sub_seed(seed, TAG_RIG), &opts.rig)?;
    let joints3d = skin(model, &gen.motion, false).joints;
    let mut keypoints3d = openpose_keypoints(&joints3d);
    offsets::apply(model, &gen.motion, &mut keypoints3d, opts.keypoint_offsets);

    let bystander = if opts.bystander {
        let m = bystander_motion(model, opts, &cameras)?;
        let k = openpose_keypoints(&skin(model, &m, false).joints);
        Some((m, k))
    } else {
        None
    };
    let wearer: Vec<&Array3<f64>> = match &shifted {
        Some(s) => s.iter().collect(),
        None => vec![&keypoints3d],
    };
    let detections = detect::detect(
        &cameras,
        &wearer,
        bystander.as_ref().map(|b| &b.1),
        &opts.detect,
        sub_seed(seed, TAG_DETECT),
    )?;

    opts.head.validate()?;
    let frame_timestamps_ns = head::frame_timestamps_ns(t, fps, opts.head.start_ns);
    let poses = head::device_poses(model, &gen.motion, &joints3d, opts.head.forward_m);
    let head = head::track(&poses, &frame_timestamps_ns, &opts.head)?;
    let (bystander, bystander_keypoints3d) = bystander.unzip();
    Ok(SynthTake {
        motion: gen.motion,
        activities: gen.activities,
        cameras,
        detections,
        keypoints3d,
        joints3d,
        frame_timestamps_ns,
        device_poses: poses
            .iter()
            .map(|(q, p)| head::to_device_pose(q, p))
            .collect(),
        head,
        fps,
        seed,
        bystander,
        bystander_keypoints3d,
    })
}

/// Per view the wearer's world keypoints as a view with a clock offset sees them (`None` without
/// offsets): view frame t shows motion time t - offset, rounded to the motion's frames and held
/// at the take's ends.
fn shifted_keypoints(
    model: &SmplhModel,
    opts: &SynthOptions,
    fine: &Motion,
    step: usize,
) -> Result<Option<Vec<Array3<f64>>>> {
    if opts.time_offsets.iter().all(|&o| o == 0.0) {
        return Ok(None);
    }
    let t = opts.frames;
    if opts.time_offsets.len() > opts.views
        || opts
            .time_offsets
            .iter()
            .any(|o| !o.is_finite() || o.abs() >= t as f64)
    {
        return Err(Error::usage(format!(
            "synthetic take: time offsets must be finite, fewer than the {t} frames, one per view at most"
        )));
    }
    let mut all = openpose_keypoints(&skin(model, fine, false).joints);
    offsets::apply(model, fine, &mut all, opts.keypoint_offsets);
    let last = (t * step - 1) as f64;
    Ok(Some(
        (0..opts.views)
            .map(|v| {
                let o = opts.time_offsets.get(v).copied().unwrap_or(0.0);
                let mut a = Array3::zeros((t, NUM_KEYPOINTS, 3));
                for f in 0..t {
                    let src = ((f as f64 - o) * step as f64).round().clamp(0.0, last) as usize;
                    a.index_axis_mut(ndarray::Axis(0), f)
                        .assign(&all.index_axis(ndarray::Axis(0), src));
                }
                a
            })
            .collect(),
    ))
}

/// A second person with its own seed and shape, mostly standing and gesturing in a small area
/// beyond the wearer's, between two cameras.
fn bystander_motion(
    model: &SmplhModel,
    opts: &SynthOptions,
    cameras: &[(String, Camera)],
) -> Result<Motion> {
    let seed = sub_seed(opts.seed, TAG_BYSTANDER);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = opts.motion.center;
    let mut az: Vec<f64> = cameras
        .iter()
        .map(|(_, cam)| {
            let p = cam.center();
            (p.y - c[1]).atan2(p.x - c[0])
        })
        .collect();
    az.sort_by(f64::total_cmp);
    // The widest gap between camera azimuths, and its middle.
    let (mut best, mut at) = (-1.0, 0.0);
    for (k, a) in az.iter().enumerate() {
        let b = if k + 1 < az.len() {
            az[k + 1]
        } else {
            az[0] + 2.0 * PI
        };
        if b - a > best {
            best = b - a;
            at = 0.5 * (a + b);
        }
    }
    let r = opts.motion.area_radius + rng.random_range(0.6..1.0);
    let center = [c[0] + r * at.cos(), c[1] + r * at.sin()];
    let mo = MotionOptions {
        center,
        area_radius: 0.4,
        weights: ActivityWeights {
            idle: 2.0,
            walk: 0.5,
            turn: 1.0,
            squat: 0.3,
            reach: 1.0,
            gesture: 2.0,
        },
        start_heading: Some(rng.random_range(-PI..PI)),
        ..opts.motion.clone()
    };
    let step = opts.motion_step()?;
    Ok(motion::generate(
        model,
        opts.frames * step,
        opts.fps * step as f64,
        sub_seed(seed, 1),
        &mo,
    )?
    .every(step))
}

impl SynthOptions {
    /// Generated motion frames per take frame: `motion_fps / fps`, checked to be a whole number
    /// from 1 to 16.
    pub fn motion_step(&self) -> Result<usize> {
        let Some(m) = self.motion_fps else {
            return Ok(1);
        };
        let r = m / self.fps;
        let k = r.round();
        if !(m.is_finite() && self.fps > 0.0 && (1.0..=16.0).contains(&k) && (r - k).abs() < 1e-9) {
            return Err(Error::usage(format!(
                "synthetic take: motion fps {m} must be 1 to 16 times the take's fps {}",
                self.fps
            )));
        }
        Ok(k as usize)
    }
}

/// The synthetic model the tests share.
#[cfg(test)]
pub(crate) fn test_model() -> &'static SmplhModel {
    static MODEL: std::sync::OnceLock<SmplhModel> = std::sync::OnceLock::new();
    MODEL.get_or_init(|| crate::model::synth::model(3))
}

/// A 4-view synthetic take of `frames` frames on [`test_model`], without a bystander, and its
/// fixed cameras, for the fit's unit tests.
#[cfg(test)]
pub(crate) fn test_take(
    frames: usize,
) -> (
    SynthTake,
    Vec<crate::geometry::camera::Camera>,
    crate::geometry::camera::CameraTable,
) {
    let so = SynthOptions {
        frames,
        views: 4,
        bystander: false,
        ..SynthOptions::default()
    };
    let take = generate(test_model(), &so).unwrap();
    let cams: Vec<_> = take.cameras.iter().map(|(_, c)| *c).collect();
    let table = crate::geometry::camera::CameraTable::fixed(cams.clone(), frames);
    (take, cams, table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::NUM_KEYPOINTS;
    use nalgebra::{Quaternion, UnitQuaternion, Vector3};

    #[test]
    fn one_motion_at_two_frame_rates() {
        let model = test_model();
        let o60 = SynthOptions {
            frames: 80,
            fps: 60.0,
            ..SynthOptions::default()
        };
        let o30 = SynthOptions {
            frames: 40,
            fps: 30.0,
            motion_fps: Some(60.0),
            ..o60.clone()
        };
        let (a, b) = (
            generate(model, &o60).unwrap(),
            generate(model, &o30).unwrap(),
        );
        assert_eq!(b.motion, a.motion.every(2));
        assert_eq!(b.motion.frames(), 40);
        for t in 0..40 {
            let ax = ndarray::Axis(0);
            assert_eq!(
                b.keypoints3d.index_axis(ax, t),
                a.keypoints3d.index_axis(ax, 2 * t)
            );
        }
        let by = (b.bystander.unwrap(), a.bystander.unwrap());
        assert_eq!(by.0, by.1.every(2));
        // Without --motion-fps the 30 fps motion is generated at 30 fps: another motion.
        let c = generate(
            model,
            &SynthOptions {
                motion_fps: None,
                ..o30.clone()
            },
        )
        .unwrap();
        assert_ne!(c.motion, b.motion);
        for bad in [45.0, 20.0, 0.0, f64::NAN, 30.0 * 17.0] {
            let e = generate(
                model,
                &SynthOptions {
                    motion_fps: Some(bad),
                    ..o30.clone()
                },
            );
            assert!(e.unwrap_err().to_string().contains("motion fps"), "{bad}");
        }
    }

    #[test]
    fn same_seed_same_take() {
        let model = test_model();
        let o = SynthOptions {
            frames: 90,
            ..SynthOptions::default()
        };
        let a = generate(model, &o).expect("take");
        assert_eq!(generate(model, &o).expect("take"), a);
        let b = generate(
            model,
            &SynthOptions {
                seed: 1,
                ..o.clone()
            },
        )
        .expect("take");
        assert_ne!(b.motion, a.motion);
        assert_ne!(b.cameras, a.cameras);
        assert_ne!(b.detections, a.detections);
        // Streams are independent: other detector settings leave motion and rig alone.
        let mut o2 = o.clone();
        o2.detect.outliers = 0.2;
        o2.bystander = false;
        let c = generate(model, &o2).expect("take");
        assert_eq!(
            (&c.motion, &c.cameras, &c.head),
            (&a.motion, &a.cameras, &a.head)
        );
        assert_ne!(c.detections, a.detections);
        assert!(c.bystander.is_none() && a.bystander.is_some());
        // Shapes.
        let d = &a.detections;
        assert_eq!(d.clean.shape(), [4, 90, NUM_KEYPOINTS, 2]);
        assert_eq!(a.keypoints3d.shape(), [90, NUM_KEYPOINTS, 3]);
        assert_eq!(a.joints3d.shape(), [90, 73, 3]);
        assert_eq!((d.people.len(), d.people[0].len()), (4, 90));
        assert!(generate(model, &SynthOptions { views: 0, ..o }).is_err());
    }

    #[test]
    fn body_in_frame_and_head_track() {
        let model = test_model();
        for seed in 0..3 {
            let take = generate(
                model,
                &SynthOptions {
                    seed,
                    ..SynthOptions::default()
                },
            )
            .expect("take");
            let d = &take.detections;
            for v in 0..take.cameras.len() {
                let whole = (0..300)
                    .filter(|&t| (0..NUM_KEYPOINTS).all(|k| d.visible[[v, t, k]]))
                    .count();
                assert!(
                    whole > 240,
                    "seed {seed} view {v}: whole body in {whole} of 300 frames"
                );
            }
            // The bystander is somewhere else.
            let b = take.bystander_keypoints3d.as_ref().expect("bystander");
            for t in 0..300 {
                let dx = b[[t, 8, 0]] - take.keypoints3d[[t, 8, 0]];
                let dy = b[[t, 8, 1]] - take.keypoints3d[[t, 8, 1]];
                assert!(dx.hypot(dy) > 0.8);
            }
            // The device sits just in front of the eyes, looking where the head faces.
            assert_eq!(take.frame_timestamps_ns.len(), 300);
            for (t, p) in take.device_poses.iter().enumerate() {
                let eye = |j: usize| {
                    Vector3::new(
                        take.joints3d[[t, j, 0]],
                        take.joints3d[[t, j, 1]],
                        take.joints3d[[t, j, 2]],
                    )
                };
                let mid = (eye(53) + eye(54)) * 0.5;
                let pos = Vector3::from(p.t_world_device);
                assert!(((pos - mid).norm() - 0.02).abs() < 1e-9);
                let [x, y, z, w] = p.q_world_device;
                let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
                let fwd = q * Vector3::z();
                let nose = Vector3::new(
                    take.joints3d[[t, 52, 0]],
                    take.joints3d[[t, 52, 1]],
                    take.joints3d[[t, 52, 2]],
                );
                let ears = (eye(55) + eye(56)) * 0.5;
                assert!(fwd.dot(&(nose - ears).normalize()) > 0.9, "faces forward");
                assert!((q * Vector3::y()).z > 0.5, "head up");
            }
            // 1 kHz samples covering every frame; the nearest one is within 0.5 ms.
            let h = &take.head;
            assert!(h
                .windows(2)
                .all(|w| w[1].tracking_timestamp_us - w[0].tracking_timestamp_us == 1000));
            for &ns in &take.frame_timestamps_ns {
                let i = h.partition_point(|s| s.tracking_timestamp_us * 1000 < ns);
                let near = (i.saturating_sub(1)..(i + 1).min(h.len()))
                    .map(|j| (h[j].tracking_timestamp_us * 1000 - ns).abs())
                    .min()
                    .expect("samples");
                assert!(near <= 500_000);
            }
        }
    }
}
