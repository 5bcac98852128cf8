//! Which person the views agree on, where several people are in sight: each view follows one
//! person, and in a room with more than one a view may follow another person than the rest (two
//! people side by side, one hiding the other for a moment). The person most views see is the one
//! whose keypoints, triangulated from a pair of views, reproject onto the keypoints of the most
//! other views; [`find`] returns those views and the person's 3D points, and `detect` searches
//! the other views again from that person's projection ([`super::detect_take`]).

use crate::geometry::camera::Camera;
use crate::triangulate::cpu::{point, prepare, Obs, Prepared};
use crate::triangulate::{Status, TriOptions};
use nalgebra::Vector3;

/// A view sees the consensus person where the median distance between its keypoints and the
/// person's projections is below this (pixels at a 1920 px long side). On Pose2Sim's two-person
/// demo, three views on one person agree within 14-18 px and a view on the other person lies
/// 80 px or more off.
pub const AGREE_PX: f64 = 60.0;
/// Keypoints a view must share with the person's points to be compared.
const MIN_SHARED: usize = 4;
/// Keypoints below this confidence are not used.
const MIN_CONF: f64 = 0.5;
/// Only the first points of a body output are used (the 33 BlazePose landmarks; every body
/// layout's points come first).
const MAX_POINTS: usize = 33;

/// One view's person: its camera, the camera image's long side, its keypoints (frame pixels,
/// confidence).
pub struct View<'a> {
    /// The view's camera, at its frames' size.
    pub cam: &'a Camera,
    /// Its frames' long side, pixels.
    pub long_side: f64,
    /// The person's keypoints in frame pixels: x, y, confidence.
    pub points: &'a [[f64; 3]],
}

/// The person most views agree on.
#[derive(Clone, Debug, PartialEq)]
pub struct Consensus {
    /// The views that see it, ascending.
    pub members: Vec<usize>,
    /// Its keypoints triangulated from those views (world), per keypoint where at least two of
    /// them have it; where only one view follows it, the previous frame's points.
    pub points: Vec<Option<Vector3<f64>>>,
    /// Frames since the points were triangulated (0: in this frame).
    pub age: usize,
}

/// The previous frame's person is followed by a single view for at most this many frames (its
/// points get no fresher meanwhile).
pub const MAX_AGE: usize = 5;

/// Keypoint `k` triangulated from the views `members` (a plain DLT then Gauss-Newton over the
/// confident ones; `None` with fewer than two).
fn triangulate(views: &[Option<View>], members: &[usize], k: usize) -> Option<Vector3<f64>> {
    let opts = TriOptions::default();
    let obs: Vec<Obs> = members
        .iter()
        .filter_map(|&v| {
            let w = views[v].as_ref()?;
            let p = w.points.get(k)?;
            // A NaN confidence is no observation either.
            if p[2].is_nan() || p[2] < MIN_CONF {
                return None;
            }
            match prepare(v, w.cam, [p[0] as f32, p[1] as f32, 1.0], &opts) {
                Prepared::Ok(o) => Some(o),
                _ => None,
            }
        })
        .collect();
    if obs.len() < 2 {
        return None;
    }
    let r = point(&obs, false, &[], &opts);
    (r.status == Status::Valid).then_some(r.x)
}

/// The person's keypoints triangulated from the views `members`.
pub fn points3d(views: &[Option<View>], members: &[usize]) -> Vec<Option<Vector3<f64>>> {
    let n = members
        .iter()
        .filter_map(|&v| views[v].as_ref().map(|w| w.points.len()))
        .max()
        .unwrap_or(0)
        .min(MAX_POINTS);
    (0..n).map(|k| triangulate(views, members, k)).collect()
}

/// The median distance between a view's confident keypoints and the projections of `points`
/// (pixels at a 1920 px long side); `None` where they share fewer than [`MIN_SHARED`].
pub fn disagreement(view: &View, points: &[Option<Vector3<f64>>]) -> Option<f64> {
    let scale = 1920.0 / view.long_side.max(1.0);
    let mut d: Vec<f64> = points
        .iter()
        .zip(view.points)
        .filter(|(_, p)| p[2] >= MIN_CONF)
        .filter_map(|(x, p)| {
            let q = view.cam.project(x.as_ref()?)?;
            let e = ((q.x - p[0]).powi(2) + (q.y - p[1]).powi(2)).sqrt() * scale;
            e.is_finite().then_some(e)
        })
        .collect();
    if d.len() < MIN_SHARED {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

/// The views that see the person (disagreement below [`AGREE_PX`]) and their summed
/// disagreement.
fn agreeing(views: &[Option<View>], points: &[Option<Vector3<f64>>]) -> (Vec<usize>, f64) {
    let mut members = vec![];
    let mut sum = 0.0;
    for (v, w) in views.iter().enumerate() {
        if let Some(d) = w.as_ref().and_then(|w| disagreement(w, points)) {
            if d < AGREE_PX {
                members.push(v);
                sum += d;
            }
        }
    }
    (members, sum)
}

/// The person most views see: of the people triangulated from each pair of views, the one the
/// most views agree with (the pair included; ties to the smaller summed disagreement), then
/// triangulated from all of those views and checked again. It must be seen by at least three
/// views and by more than half of the views with a person (two views always meet somewhere).
/// Without such a majority (two people, two views each; or fewer than three views with a
/// person), the person of the previous frame (`previous`) is followed by the views that still
/// agree with it: triangulated again where two or more do, kept as it was (for up to [`MAX_AGE`]
/// frames) where one does.
pub fn find(views: &[Option<View>], previous: Option<&Consensus>) -> Option<Consensus> {
    let with: Vec<usize> = (0..views.len()).filter(|&v| views[v].is_some()).collect();
    let mut best: Option<(Vec<usize>, f64)> = None;
    for (i, &a) in with.iter().enumerate() {
        for &b in &with[i + 1..] {
            let pts = points3d(views, &[a, b]);
            let (members, sum) = agreeing(views, &pts);
            if !(members.contains(&a) && members.contains(&b)) {
                continue;
            }
            let better = best.as_ref().is_none_or(|(m, s)| {
                members.len() > m.len() || (members.len() == m.len() && sum < *s)
            });
            if better {
                best = Some((members, sum));
            }
        }
    }
    let majority = |m: &[usize]| m.len() >= 3 && 2 * m.len() > with.len();
    let settle = |m: &[usize], need: &dyn Fn(&[usize]) -> bool| {
        let points = points3d(views, m);
        let (members, _) = agreeing(views, &points);
        need(&members).then(|| Consensus {
            points: if members == m {
                points
            } else {
                points3d(views, &members)
            },
            members,
            age: 0,
        })
    };
    if let Some(c) = best
        .filter(|(m, _)| majority(m))
        .and_then(|(m, _)| settle(&m, &majority))
    {
        return Some(c);
    }
    let previous = previous?;
    let (followed, _) = agreeing(views, &previous.points);
    match followed.len() {
        0 => None,
        1 => (previous.age < MAX_AGE).then(|| Consensus {
            members: followed,
            points: previous.points.clone(),
            age: previous.age + 1,
        }),
        _ => settle(&followed, &|m: &[usize]| m.len() >= 2),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::{Distortion, Intrinsics, Pose};

    /// Four cameras 3 m from the origin, looking at it from unevenly spread directions (a rig
    /// whose opposite cameras and people all line up through one point is ambiguous: a person
    /// seen by one view on such a line and another person seen by a second view triangulate to a
    /// point the opposite view sees in line with its own person).
    fn cameras() -> Vec<Camera> {
        [0.3, 1.75, 3.7, 5.0]
            .iter()
            .map(|&a: &f64| {
                let eye = Vector3::new(3.0 * a.cos(), 3.0 * a.sin(), 1.2);
                Camera {
                    intrinsics: Intrinsics {
                        width: 1080,
                        height: 1920,
                        fx: 1600.0,
                        fy: 1600.0,
                        cx: 540.0,
                        cy: 960.0,
                        distortion: Distortion::None,
                    },
                    pose: Pose::look_at(&eye, &Vector3::new(0.0, 0.0, 1.0), &Vector3::z()),
                }
            })
            .collect()
    }

    /// A standing person's 12 body points around `at` (world, metres).
    fn person(at: Vector3<f64>) -> Vec<Vector3<f64>> {
        (0..12)
            .map(|k| {
                at + Vector3::new(
                    0.1 * (k % 3) as f64 - 0.1,
                    0.05 * (k % 2) as f64,
                    0.15 * k as f64,
                )
            })
            .collect()
    }

    fn seen(cam: &Camera, p: &[Vector3<f64>], noise: f64) -> Vec<[f64; 3]> {
        p.iter()
            .enumerate()
            .map(|(k, x)| {
                let q = cam.project(x).unwrap();
                let e = noise * ((k as f64 * 1.7).sin());
                [q.x + e, q.y - e, 0.9]
            })
            .collect()
    }

    fn run(people: &[usize]) -> Option<Consensus> {
        run_after(people, None)
    }

    /// `people`, per view: 0 sees person a, 1 person b, 2 nobody.
    fn run_after(people: &[usize], previous: Option<&Consensus>) -> Option<Consensus> {
        let cams = cameras();
        let a = person(Vector3::new(0.3, 0.2, 0.0));
        let b = person(Vector3::new(-0.5, -0.6, 0.0));
        let pts: Vec<Vec<[f64; 3]>> = cams
            .iter()
            .zip(people)
            .map(|(c, &who)| seen(c, if who == 0 { &a } else { &b }, 3.0))
            .collect();
        let views: Vec<Option<View>> = cams
            .iter()
            .zip(&pts)
            .zip(people)
            .map(|((c, p), &who)| {
                (who < 2).then_some(View {
                    cam: c,
                    long_side: 1920.0,
                    points: p,
                })
            })
            .collect();
        find(&views, previous)
    }

    #[test]
    fn the_view_on_another_person_is_left_out() {
        let c = run(&[0, 1, 0, 0]).unwrap();
        assert_eq!(c.members, vec![0, 2, 3]);
        let a = person(Vector3::new(0.3, 0.2, 0.0));
        for (x, y) in c.points.iter().zip(&a) {
            assert!((x.unwrap() - y).norm() < 0.01, "{x:?} {y}");
        }
        assert_eq!(run(&[0, 0, 0, 0]).unwrap().members, vec![0, 1, 2, 3]);
    }

    #[test]
    fn two_views_follow_the_previous_person() {
        let cams = cameras();
        let a = person(Vector3::new(0.3, 0.2, 0.0));
        let pts: Vec<Vec<[f64; 3]>> = cams.iter().map(|c| seen(c, &a, 3.0)).collect();
        let views: Vec<Option<View>> = (0..4)
            .map(|v| {
                (v % 2 == 0).then(|| View {
                    cam: &cams[v],
                    long_side: 1920.0,
                    points: &pts[v],
                })
            })
            .collect();
        assert_eq!(find(&views, None), None);
        let first = run(&[0, 0, 0, 0]).unwrap();
        assert_eq!(find(&views, Some(&first)).unwrap().members, vec![0, 2]);
    }

    #[test]
    fn without_a_majority_the_previous_person_is_followed() {
        assert_eq!(run(&[0, 1, 0, 1]), None);
        assert_eq!(run(&[0, 1, 1, 0]), None);
        let first = run(&[0, 0, 0, 1]).unwrap();
        assert_eq!(
            (first.members.as_slice(), first.age),
            ([0, 1, 2].as_slice(), 0)
        );
        let then = run_after(&[0, 1, 1, 0], Some(&first)).unwrap();
        assert_eq!((then.members.as_slice(), then.age), ([0, 3].as_slice(), 0));
        let b = run(&[1, 1, 1, 0]).unwrap();
        assert_eq!(
            run_after(&[0, 1, 1, 0], Some(&b)).unwrap().members,
            vec![1, 2]
        );
        // A majority outvotes the previous frame's person.
        assert_eq!(
            run_after(&[1, 1, 1, 0], Some(&first)).unwrap().members,
            vec![0, 1, 2]
        );
        // One view alone keeps the previous person, for MAX_AGE frames.
        let mut c = run_after(&[2, 2, 0, 1], Some(&first)).unwrap();
        assert_eq!((c.members.as_slice(), c.age), ([2].as_slice(), 1));
        assert_eq!(c.points, first.points);
        for age in 2..=MAX_AGE {
            c = run_after(&[2, 2, 0, 1], Some(&c)).unwrap();
            assert_eq!(c.age, age);
        }
        assert_eq!(run_after(&[2, 2, 0, 1], Some(&c)), None);
        // With nobody agreeing, nothing is followed.
        assert_eq!(run_after(&[2, 2, 1, 1], Some(&first)), None);
        assert_eq!(
            run_after(&[1, 1, 1, 1], Some(&first)).unwrap().members,
            vec![0, 1, 2, 3]
        );
    }
}
