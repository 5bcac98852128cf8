//! Refining a rig's camera poses from a take's own keypoints (a bundle adjustment of the
//! extrinsics; `ehm-gpu refine-cameras`).
//!
//! A calibration that is a few millimetres or a fraction of a degree off puts every view's
//! keypoints off the others' rays, and no triangulation or fit can take that out: Pose2Sim's
//! demo rig (its Qualisys export) leaves 7-15 px between the views of its own static trial.
//! The detections of a take with motion tell the cameras' relative poses again, so the poses are
//! re-estimated from them and written as a calibration that later takes on the same rig use.
//!
//! The method alternates two steps, `rounds` times or until no camera moves by more than
//! `tol_deg` and `tol_mm` in a round (about 100 rounds, a second, on a 100-frame take):
//! - each take (one, or several of the same rig pooled: [`Source`]) is triangulated with the
//!   current cameras ([`crate::triangulate::cpu`], RANSAC over views and all), and
//! - each camera's pose (a rotation increment on the left and a translation increment, 6 numbers)
//!   is moved by Gauss-Newton to the points, over that view's observations in every take above
//!   the confidence threshold of every point triangulated (RANSAC's inliers or not: an
//!   observation the old pose put outside the inlier threshold may be one the new pose
//!   explains), weighted by confidence squared and Huber at `huber_px` (at a 1920 px long side,
//!   scaled to the view's), with steps halved until the robust cost falls.
//!
//! Intrinsics and distortion stay as calibrated. The poses are only determined up to a
//! similarity of the world (seven numbers no keypoint can tell), so the first view stays where
//! it was during the rounds, the other centres keep their mean distance from it, and at the end
//! the refined rig is moved back onto the calibration by the similarity that best aligns the
//! camera centres (Umeyama; with fewer than three views, or centres on a line, the first view's
//! pose and the centres' spread are kept): the world's axes, origin and metric scale stay the
//! calibration's.
//!
//! The refined poses absorb what the views' detections disagree on that a camera pose can
//! explain, biases of the detector and the person included (pooling takes averages those), so
//! they are judged on other takes of the same rig (`eval --leave-one-out` with the refined
//! calibration: the README's Real captures). Takes whose keypoints barely move are refused
//! (`min_motion_m`): a held pose lets the poses and the points trade places.

use crate::error::{Error, Result};
use crate::geometry::camera::{Camera, CameraTable, Intrinsics, Pose};
use crate::progress::Progress;
use crate::take::Take;
use crate::triangulate::{self, Status, TriInput, TriOptions, TriOutput};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector2, Vector3, Vector6};
use rayon::prelude::*;

/// Image long side `huber_px` is expressed at, pixels.
pub const REFERENCE_SIDE: f64 = 1920.0;

/// How the poses are refined.
#[derive(Clone, Debug, PartialEq)]
pub struct RigOptions {
    /// Most alternations of triangulation and pose steps.
    pub rounds: usize,
    /// The keypoints' median distance from their mean positions (over the take, metres) below
    /// which a take is refused: a held pose does not tell the poses apart from the points.
    pub min_motion_m: f64,
    /// Gauss-Newton iterations of each pose step.
    pub pose_iters: usize,
    /// Huber scale of the pose step, pixels at a 1920 px long side.
    pub huber_px: f64,
    /// The rounds stop when no camera turns by more than this in one (degrees) ...
    pub tol_deg: f64,
    /// ... and no centre moves by more than this (millimetres).
    pub tol_mm: f64,
}

impl Default for RigOptions {
    fn default() -> Self {
        RigOptions {
            rounds: 300,
            min_motion_m: 0.1,
            pose_iters: 5,
            huber_px: 10.0,
            tol_deg: 1e-3,
            tol_mm: 0.01,
        }
    }
}

impl RigOptions {
    /// Checks the options' ranges.
    pub fn validate(&self) -> Result<()> {
        if !(1..=1000).contains(&self.rounds) {
            return Err(Error::usage(format!(
                "refine-cameras: rounds must be 1..=1000, got {}",
                self.rounds
            )));
        }
        if !(self.min_motion_m >= 0.0 && self.min_motion_m.is_finite()) {
            return Err(Error::usage(format!(
                "refine-cameras: the least motion must be a non-negative number of metres, got {}",
                self.min_motion_m
            )));
        }
        if !(1..=100).contains(&self.pose_iters) {
            return Err(Error::usage(format!(
                "refine-cameras: pose iterations must be 1..=100, got {}",
                self.pose_iters
            )));
        }
        if !(self.huber_px > 0.0 && self.huber_px.is_finite()) {
            return Err(Error::usage(format!(
                "refine-cameras: --pose-huber-px must be a positive number of pixels, got {}",
                self.huber_px
            )));
        }
        if !(self.tol_deg >= 0.0
            && self.tol_deg.is_finite()
            && self.tol_mm >= 0.0
            && self.tol_mm.is_finite())
        {
            return Err(Error::usage(format!(
                "refine-cameras: the tolerances must be non-negative numbers, got {} deg and {} mm",
                self.tol_deg, self.tol_mm
            )));
        }
        Ok(())
    }
}

/// What refining did to one view.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ViewChange {
    /// The view's name.
    pub view: String,
    /// Observations of the view above the confidence threshold whose point the last
    /// triangulation has.
    pub observations: usize,
    /// Median reprojection error of those observations with the calibration's poses, pixels.
    pub before_px: f64,
    /// The same with the refined poses (the last triangulation), pixels.
    pub after_px: f64,
    /// The angle between the calibration's and the refined rotation, degrees.
    pub rotation_deg: f64,
    /// How far the camera centre moved, millimetres.
    pub center_mm: f64,
}

/// The refined rig.
#[derive(Clone, Debug)]
pub struct RefinedRig {
    /// Per view its calibrated camera (intrinsics and distortion as calibrated) with the refined
    /// pose, named as the take's views.
    pub cameras: Vec<(String, Camera)>,
    /// Per view what changed.
    pub views: Vec<ViewChange>,
    /// Rounds run.
    pub rounds: usize,
    /// Median over every view's observations, before and after, pixels.
    pub overall_before_px: f64,
    /// See `overall_before_px`.
    pub overall_after_px: f64,
}

/// One take a rig is refined from, with its triangulation options (its detector's thresholds).
pub struct Source<'a> {
    /// The take (its views selected and synchronised, as stage 2 reads it).
    pub take: &'a Take,
    /// Stage 2's options for it.
    pub tri: TriOptions,
}

/// A source with, per view of the rig (the first source's views), the index of that view in
/// its take.
struct Matched<'a> {
    take: &'a Take,
    tri: &'a TriOptions,
    view: Vec<usize>,
}

/// One camera's observations from one take: that take's observation intrinsics, and per
/// observation (world point, pixel, confidence).
struct Group {
    intrinsics: Intrinsics,
    obs: Vec<(Vector3<f64>, Vector2<f64>, f64)>,
}

/// Refines the poses of the cameras of `sources` (one take, or several takes of the same rig,
/// whose observations are pooled) from their keypoints (see the module docs).
pub fn refine(sources: &[Source], opts: &RigOptions) -> Result<RefinedRig> {
    opts.validate()?;
    let first = sources
        .first()
        .ok_or_else(|| Error::usage("refine-cameras: no take given"))?
        .take;
    let v_n = first.views.len();
    if v_n < 2 {
        return Err(Error::usage(format!(
            "refine-cameras: take {} has {v_n} view(s); refining needs 2 or more",
            first.name
        )));
    }
    let matched = sources
        .iter()
        .map(|s| match_views(first, s))
        .collect::<Result<Vec<_>>>()?;
    let start: Vec<Pose> = first.views.iter().map(|v| v.calib.pose).collect();
    let mut poses = start.clone();
    let mut tri_out: Vec<TriOutput> = matched
        .iter()
        .map(|m| triangulate_with(m, &poses))
        .collect();
    let before = residuals(&matched, &poses, &tri_out);
    if before.iter().all(Vec::is_empty) {
        return Err(Error::usage(format!(
            "refine-cameras: {} has no keypoint triangulated from 2 or more views at these thresholds",
            names(&matched)
        )));
    }
    let motion = tri_out.iter().map(motion_m).fold(f64::NAN, f64::max);
    if motion.is_nan() || motion < opts.min_motion_m {
        return Err(Error::usage(format!(
            "refine-cameras: {} barely moves (its keypoints lie {:.3} m from their mean positions, median over keypoints; {} m or more is needed): a held pose leaves the cameras' poses and the points trading places, so refine from a take that moves through the capture volume (a walk) and use its calibration for the static takes",
            names(&matched),
            motion,
            opts.min_motion_m
        )));
    }
    let spread0 = mean_distance(&start);
    let mut rounds = 0;
    for _ in 0..opts.rounds {
        rounds += 1;
        let stepped: Vec<Pose> = (0..v_n)
            .into_par_iter()
            .map(|v| {
                if v == 0 {
                    poses[0]
                } else {
                    pose_step(&groups(&matched, &tri_out, v), &poses[v], opts)
                }
            })
            .collect();
        let stepped = keep_spread(&stepped, spread0);
        let (deg, mm) = largest_change(&poses, &stepped);
        poses = stepped;
        tri_out = matched
            .iter()
            .map(|m| triangulate_with(m, &poses))
            .collect();
        if deg <= opts.tol_deg && mm <= opts.tol_mm {
            break;
        }
    }
    // The last round's triangulation is the refined rig's: a similarity of the world leaves
    // every reprojection as it is.
    let after = residuals(&matched, &poses, &tri_out);
    let poses = align_to(&poses, &start);
    let views = first
        .views
        .iter()
        .enumerate()
        .map(|(v, view)| ViewChange {
            view: view.name.clone(),
            observations: after[v].len(),
            before_px: median(&before[v]),
            after_px: median(&after[v]),
            rotation_deg: rotation_deg(&start[v].r, &poses[v].r),
            center_mm: 1000.0 * (center(&poses[v]) - center(&start[v])).norm(),
        })
        .collect();
    let cameras = first
        .views
        .iter()
        .zip(&poses)
        .map(|(v, p)| {
            (
                v.name.clone(),
                Camera {
                    intrinsics: v.calib.intrinsics,
                    pose: *p,
                },
            )
        })
        .collect();
    Ok(RefinedRig {
        cameras,
        views,
        rounds,
        overall_before_px: median(&before.concat()),
        overall_after_px: median(&after.concat()),
    })
}

/// The takes' names, for messages.
fn names(m: &[Matched]) -> String {
    let n: Vec<&str> = m.iter().map(|m| m.take.name.as_str()).collect();
    format!("take {}", n.join(", "))
}

/// Largest rotation (degrees) and centre distance (millimetres) by which two takes'
/// calibrations of one camera may differ and still be one rig.
const SAME_RIG: (f64, f64) = (0.01, 1.0);

/// `source`'s views matched to `first`'s by name ([`crate::take::view_key`]), checked to be the
/// same fixed cameras.
fn match_views<'a>(first: &Take, source: &'a Source) -> Result<Matched<'a>> {
    let take = source.take;
    source.tri.validate()?;
    if let Some(v) = take.views.iter().find(|v| v.per_frame.is_some()) {
        return Err(Error::usage(format!(
            "refine-cameras: view {} of take {} has per-frame poses (a moving camera); only fixed cameras are refined",
            v.name, take.name
        )));
    }
    let list = |t: &Take| {
        t.views
            .iter()
            .map(|v| v.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let key = |n: &str| crate::take::view_key(n);
    let view = first
        .views
        .iter()
        .map(|fv| {
            let mut m = (0..take.views.len()).filter(|&i| key(&take.views[i].name) == key(&fv.name));
            match (m.next(), m.next(), take.views.len() == first.views.len()) {
                (Some(i), None, true) => Ok(i),
                _ => Err(Error::usage(format!(
                    "refine-cameras: take {} has the views [{}], take {} [{}]: the takes must be of one rig, with the same views",
                    take.name,
                    list(take),
                    first.name,
                    list(first)
                ))),
            }
        })
        .collect::<Result<Vec<_>>>()?;
    for (fv, &i) in first.views.iter().zip(&view) {
        let (a, b) = (fv.calib.pose, take.views[i].calib.pose);
        let (deg, mm) = (
            rotation_deg(&a.r, &b.r),
            1000.0 * (center(&a) - center(&b)).norm(),
        );
        if deg > SAME_RIG.0 || mm > SAME_RIG.1 {
            return Err(Error::usage(format!(
                "refine-cameras: view {} of take {} is calibrated elsewhere than in take {} ({deg:.3} degrees, {mm:.1} mm apart): refine from takes that share one calibration",
                fv.name, take.name, first.name
            )));
        }
    }
    Ok(Matched {
        take,
        tri: &source.tri,
        view,
    })
}

/// How much the take moves: per keypoint the root-mean-square distance of its triangulated
/// points from their mean (keypoints with 5 or more points), the median over keypoints, metres.
fn motion_m(tri: &TriOutput) -> f64 {
    let spreads: Vec<f64> = (0..crate::model::NUM_KEYPOINTS)
        .filter_map(|k| {
            let pts: Vec<Vector3<f64>> = (0..tri.status.nrows())
                .filter(|&t| tri.status[[t, k]] == Status::Valid as u8)
                .map(|t| {
                    Vector3::new(
                        tri.points[[t, k, 0]] as f64,
                        tri.points[[t, k, 1]] as f64,
                        tri.points[[t, k, 2]] as f64,
                    )
                })
                .collect();
            (pts.len() >= 5).then(|| {
                let m = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
                (pts.iter().map(|p| (p - m).norm_squared()).sum::<f64>() / pts.len() as f64).sqrt()
            })
        })
        .collect();
    median(&spreads)
}

/// A source's take triangulated with the rig's `poses` (in the first take's view order).
fn triangulate_with(m: &Matched, poses: &[Pose]) -> TriOutput {
    let mut cams: Vec<Camera> = m
        .take
        .views
        .iter()
        .map(|v| Camera {
            intrinsics: v.observation_intrinsics(),
            pose: v.calib.pose,
        })
        .collect();
    for (v, &i) in m.view.iter().enumerate() {
        cams[i].pose = poses[v];
    }
    let table = CameraTable::fixed(cams, m.take.frames);
    let input = TriInput {
        cameras: &table,
        keypoints: m.take.keypoints.view(),
    };
    triangulate::cpu::run(&input, m.tri, &Progress::hidden())
}

/// Rig view `v`'s observations in one source above its confidence threshold, of the points
/// triangulated (inliers or not: the Huber weights bound the others).
fn group(m: &Matched, tri: &TriOutput, v: usize) -> Group {
    let i = m.view[v];
    let take = m.take;
    let mut obs = Vec::new();
    for t in 0..take.frames {
        for k in 0..crate::model::NUM_KEYPOINTS {
            let o = take.keypoints.slice(ndarray::s![i, t, k, ..]);
            if tri.status[[t, k]] != Status::Valid as u8 || (o[2] as f64) <= m.tri.min_conf {
                continue;
            }
            let x = Vector3::new(
                tri.points[[t, k, 0]] as f64,
                tri.points[[t, k, 1]] as f64,
                tri.points[[t, k, 2]] as f64,
            );
            obs.push((x, Vector2::new(o[0] as f64, o[1] as f64), o[2] as f64));
        }
    }
    Group {
        intrinsics: take.views[i].observation_intrinsics(),
        obs,
    }
}

/// Rig view `v`'s observations in every source.
fn groups(matched: &[Matched], tri: &[TriOutput], v: usize) -> Vec<Group> {
    matched
        .iter()
        .zip(tri)
        .map(|(m, t)| group(m, t, v))
        .collect()
}

/// Per rig view the reprojection errors of its observations in every source, pixels.
fn residuals(matched: &[Matched], poses: &[Pose], tri: &[TriOutput]) -> Vec<Vec<f64>> {
    (0..poses.len())
        .map(|v| {
            groups(matched, tri, v)
                .iter()
                .flat_map(|g| {
                    g.obs.iter().filter_map(move |(x, uv, _)| {
                        g.intrinsics
                            .project(&poses[v].apply(x))
                            .map(|p| (p - uv).norm())
                    })
                })
                .collect()
        })
        .collect()
}

/// The Huber scale of a view, pixels.
fn delta(intr: &Intrinsics, opts: &RigOptions) -> f64 {
    opts.huber_px * intr.long_side() as f64 / REFERENCE_SIDE
}

/// The robust cost of `pose` over `groups` (a point behind the camera costs ten Huber scales).
fn robust_cost(groups: &[Group], pose: &Pose, opts: &RigOptions) -> f64 {
    groups
        .iter()
        .map(|g| {
            let d = delta(&g.intrinsics, opts);
            g.obs
                .iter()
                .map(|(x, uv, c)| {
                    let e = match g.intrinsics.project(&pose.apply(x)) {
                        Some(p) => (p - uv).norm(),
                        None => 10.0 * d,
                    };
                    c * c * huber(e, d)
                })
                .sum::<f64>()
        })
        .sum()
}

fn huber(e: f64, delta: f64) -> f64 {
    if e <= delta {
        0.5 * e * e
    } else {
        delta * (e - 0.5 * delta)
    }
}

/// Gauss-Newton on one view's pose with the points held (see the module docs).
fn pose_step(groups: &[Group], pose: &Pose, opts: &RigOptions) -> Pose {
    if groups.iter().map(|g| g.obs.len()).sum::<usize>() < 6 {
        return *pose;
    }
    let mut pose = *pose;
    let mut cost = robust_cost(groups, &pose, opts);
    for _ in 0..opts.pose_iters {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for grp in groups {
            let d = delta(&grp.intrinsics, opts);
            for (x, uv, c) in &grp.obs {
                let q = pose.r * x;
                let Some((p, jc)) = grp.intrinsics.project_with_jacobian(&(q + pose.t)) else {
                    continue;
                };
                let e = p - uv;
                let n = e.norm();
                let w = c * c * if n <= d { 1.0 } else { d / n };
                // d(R x + t) / d(rotation increment) = -[R x]x, / d(translation increment) = I.
                let skew = Matrix3::new(0.0, q.z, -q.y, -q.z, 0.0, q.x, q.y, -q.x, 0.0);
                let mut j = nalgebra::Matrix2x6::<f64>::zeros();
                j.fixed_view_mut::<2, 3>(0, 0).copy_from(&(jc * skew));
                j.fixed_view_mut::<2, 3>(0, 3).copy_from(&jc);
                h += w * j.transpose() * j;
                g += w * j.transpose() * e;
            }
        }
        h += Matrix6::identity() * (1e-9 * h.trace().max(1e-12));
        let Some(step) = h.lu().solve(&(-g)) else {
            break;
        };
        let mut scale = 1.0;
        let mut improved = false;
        for _ in 0..8 {
            let s = step * scale;
            let rot = Rotation3::new(Vector3::new(s[0], s[1], s[2])).into_inner();
            let trial = Pose {
                r: rot * pose.r,
                t: pose.t + Vector3::new(s[3], s[4], s[5]),
            };
            let c = robust_cost(groups, &trial, opts);
            if c < cost {
                pose = trial;
                cost = c;
                improved = true;
                break;
            }
            scale *= 0.5;
        }
        if !improved {
            break;
        }
    }
    pose
}

/// The largest rotation (degrees) and centre move (millimetres) from `a` to `b`.
fn largest_change(a: &[Pose], b: &[Pose]) -> (f64, f64) {
    a.iter().zip(b).fold((0.0, 0.0), |(deg, mm), (p, q)| {
        (
            f64::max(deg, rotation_deg(&p.r, &q.r)),
            f64::max(mm, 1000.0 * (center(p) - center(q)).norm()),
        )
    })
}

/// The angle between two rotations, degrees.
fn rotation_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let cos = (((b * a.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees()
}

/// A camera's centre in world coordinates.
fn center(p: &Pose) -> Vector3<f64> {
    -(p.r.transpose() * p.t)
}

/// The mean distance of the centres from the first one's.
fn mean_distance(poses: &[Pose]) -> f64 {
    let c0 = center(&poses[0]);
    poses[1..]
        .iter()
        .map(|p| (center(p) - c0).norm())
        .sum::<f64>()
        / (poses.len() - 1) as f64
}

/// The poses with their centres scaled about the first one's so that their mean distance from
/// it is `spread` (the scale is the one thing the rounds leave free with the first view fixed).
fn keep_spread(poses: &[Pose], spread: f64) -> Vec<Pose> {
    let now = mean_distance(poses);
    if !(now > 0.0 && spread > 0.0) {
        return poses.to_vec();
    }
    let s = spread / now;
    let c0 = center(&poses[0]);
    poses
        .iter()
        .map(|p| {
            let c = c0 + (center(p) - c0) * s;
            Pose {
                r: p.r,
                t: -(p.r * c),
            }
        })
        .collect()
}

/// The poses moved by the similarity of the world that best maps their centres onto `target`'s
/// (Umeyama), where three or more centres span a plane; else as they are.
fn align_to(poses: &[Pose], target: &[Pose]) -> Vec<Pose> {
    let n = poses.len();
    if n < 3 {
        return poses.to_vec();
    }
    let a: Vec<Vector3<f64>> = poses.iter().map(center).collect();
    let b: Vec<Vector3<f64>> = target.iter().map(center).collect();
    let ma = a.iter().sum::<Vector3<f64>>() / n as f64;
    let mb = b.iter().sum::<Vector3<f64>>() / n as f64;
    let mut cov = Matrix3::<f64>::zeros();
    let mut var_a = 0.0;
    for (x, y) in a.iter().zip(&b) {
        cov += (y - mb) * (x - ma).transpose();
        var_a += (x - ma).norm_squared();
    }
    cov /= n as f64;
    var_a /= n as f64;
    let svd = cov.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return poses.to_vec();
    };
    let sv = svd.singular_values;
    // Centres on a line (or one point) leave a rotation about it free.
    if var_a <= 0.0 || sv[1] <= 1e-9 * sv[0].max(1e-300) {
        return poses.to_vec();
    }
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let rs = u * d * vt;
    let s = (sv[0] * d[(0, 0)] + sv[1] * d[(1, 1)] + sv[2] * d[(2, 2)]) / var_a;
    let ts = mb - s * rs * ma;
    // World' = s Rs X + ts; a camera's x_c = R X + t becomes (scaled by s, which projects the
    // same) x_c = R Rs^T X' + s t - R Rs^T ts.
    poses
        .iter()
        .map(|p| {
            let r = p.r * rs.transpose();
            Pose {
                r,
                t: s * p.t - r * ts,
            }
        })
        .collect()
}

/// The median of `v` (residuals are finite), NaN when empty.
fn median(v: &[f64]) -> f64 {
    crate::eval::median(v).unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rig() -> Vec<Pose> {
        let target = Vector3::new(0.0, 0.0, 1.0);
        [(3.0, 0.0), (0.0, 3.5), (-3.2, 0.2), (0.1, -2.9)]
            .iter()
            .map(|&(x, y)| Pose::look_at(&Vector3::new(x, y, 2.0), &target, &Vector3::z()))
            .collect()
    }

    #[test]
    fn alignment_undoes_a_similarity_of_the_world() {
        let start = rig();
        // X' = s Rs X + ts applied to the rig (cameras then see the same image).
        let rs = Rotation3::from_euler_angles(0.1, -0.2, 0.3).into_inner();
        let (s, ts) = (1.3, Vector3::new(0.5, -1.0, 0.2));
        let moved: Vec<Pose> = start
            .iter()
            .map(|p| {
                let r = p.r * rs.transpose();
                Pose {
                    r,
                    t: s * p.t - r * ts,
                }
            })
            .collect();
        for (a, b) in align_to(&moved, &start).iter().zip(&start) {
            assert!(
                (a.r - b.r).norm() < 1e-9 && (a.t - b.t).norm() < 1e-9,
                "{a:?} {b:?}"
            );
        }
        // Two cameras (centres on a line): left as they are.
        assert_eq!(align_to(&moved[..2], &start[..2]), moved[..2].to_vec());
    }

    #[test]
    fn the_spread_is_kept_about_the_first_camera() {
        let start = rig();
        let grown: Vec<Pose> = start
            .iter()
            .map(|p| {
                let c = center(&start[0]) + (center(p) - center(&start[0])) * 1.1;
                Pose {
                    r: p.r,
                    t: -(p.r * c),
                }
            })
            .collect();
        for (a, b) in keep_spread(&grown, mean_distance(&start))
            .iter()
            .zip(&start)
        {
            assert!((a.t - b.t).norm() < 1e-12 && a.r == b.r);
        }
        let (deg, mm) = largest_change(&start, &grown);
        assert!(deg < 1e-5 && mm > 100.0, "{deg} {mm}");
    }
}
