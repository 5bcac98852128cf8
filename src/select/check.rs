//! The wearer selection checked across views. The 2D head test ([`crate::select::head`]) ranks, in
//! each view and frame, the people near the projected Aria head; it can take a bystander for the
//! wearer when the wearer's head is occluded in that view or the wearer is not detected at all,
//! and the bystander stands near the line of sight. Here each view's pick is tested against the
//! other views: their picks are triangulated keypoint by keypoint (RANSAC, as stage 2), and a
//! candidate agrees when most of its confident keypoints lie within the inlier threshold of that
//! consensus projected into its view. A pick that disagrees is replaced by a candidate that agrees,
//! or dropped when none does. Only a consensus that is the wearer decides: the other views must
//! agree among themselves, and nearly all the points must lie within reach of the Aria head, an
//! upper-body one among them; frames without a head position keep the 2D test's pick.

use crate::geometry::camera::Camera;
use crate::io::openpose::Keypoints67;
use crate::model::skeleton::{is_hand_keypoint, kp};
use crate::model::NUM_KEYPOINTS;
use crate::triangulate::cpu::{self, Prepared};
use crate::triangulate::{Status, TriOptions};
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

/// The candidates of one view and frame, best first by the 2D head test.
pub type Ranked = Vec<Keypoints67>;

/// A candidate's keypoints are tested from this confidence up.
const TEST_CONF: f64 = 0.3;
/// A candidate is judged on at least this many tested keypoints.
const MIN_TESTED: usize = 5;
/// A candidate agrees with the other views when this share of its tested keypoints does.
const AGREE: f64 = 0.6;
/// A pick is dropped (when no candidate agrees, and at least three other views make the
/// consensus) where less than this share of its tested keypoints lie within [`identity_px`] of
/// the consensus: nowhere near it, so another person.
const DISAGREE: f64 = 0.2;
/// Whether a pick is the consensus' person at all is judged at this share of the pick's size in
/// the image (its confident body keypoints' larger extent), never below the inlier threshold:
/// another person stands a body width or more away, while a real rig's calibration and clock
/// errors put the same person's keypoints tens of pixels off (Pose2Sim's walking trial with its
/// OpenPose detections: a median 29-35 px in two of its four 1920 px views, so a fifth or less
/// within the 17.5 px inlier threshold, and 89-93% within 10% of the person's size).
const IDENTITY_SIZE_SHARE: f64 = 0.1;
/// A consensus is the wearer if this share of its points lies within [`reach`] of the Aria head
/// ...
const REACH_SHARE: f64 = 0.9;
/// ... and one of them is an upper-body point (head, neck, shoulders, elbows) within reach.
const UPPER_REACH_M: f64 = 0.75;
/// A consensus can drop a pick only where at least this share of its points rests on three or
/// more views (RANSAC inliers). Two views of different people can triangulate consistently
/// (offsets along the epipolar lines), and where three other views disagree beyond the inlier
/// threshold among themselves, every point rests on whichever pair RANSAC drew, which can lie far
/// from the person every view sees (Pose2Sim 0.8.4's two-participant trial with its OpenPose
/// files: its pairs predict the fourth view 8 to 31 px off, so a pick 31 px off was dropped in
/// all 100 frames).
const CORROBORATED: f64 = 0.5;
/// Rounds of decisions per frame (a corrected view helps the others in the next round).
const ROUNDS: usize = 2;
/// Above this many views one consensus of every view's pick (RANSAC rejects a wrong pick among
/// that many) stands for each view's consensus of the others, and RANSAC draws from at most
/// [`MANY_VIEW_PAIRS`] pairs, so that the check grows linearly with the views.
const SHARED_CONSENSUS_VIEWS: usize = 16;
/// RANSAC's pair cap in the many-view check.
const MANY_VIEW_PAIRS: usize = 64;

/// The head keypoints: nose, eyes, ears.
const HEAD: [usize; 5] = [kp::NOSE, kp::R_EYE, kp::L_EYE, kp::R_EAR, kp::L_EAR];

/// How far keypoint `k` of the wearer can be from the Aria head (the device sits a few
/// centimetres from the eyes), metres: generous bounds for a tall person in any posture.
fn reach(k: usize) -> f64 {
    match k {
        _ if HEAD.contains(&k) => 0.3,
        kp::NECK => 0.4,
        kp::R_SHOULDER | kp::L_SHOULDER => 0.45,
        kp::R_ELBOW | kp::L_ELBOW => 0.75,
        kp::MID_HIP | kp::R_HIP | kp::L_HIP => 1.0,
        kp::R_KNEE | kp::L_KNEE => 1.45,
        kp::R_WRIST | kp::L_WRIST => 1.15,
        _ if is_hand_keypoint(k) => 1.15,
        // Ankles, toes and heels.
        _ => 2.0,
    }
}

/// What a frame's check is anchored to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Anchor {
    /// The Aria head: a consensus decides only if it is the wearer (within reach of the head).
    Head([f64; 3]),
    /// No head position at this frame: the frame keeps its first picks.
    Unknown,
    /// No head track (`person: "consensus"`): the views' agreement alone decides.
    Agreement,
}

impl Anchor {
    /// `None` where the frame is not checked, else the head the consensus must reach (if any).
    fn needed(self) -> Option<Option<[f64; 3]>> {
        match self {
            Anchor::Head(h) => Some(Some(h)),
            Anchor::Unknown => None,
            Anchor::Agreement => Some(None),
        }
    }
}

/// What [`check`] changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CheckReport {
    /// Frames checked.
    pub frames: usize,
    /// View-frames whose pick was replaced by another candidate.
    pub switched: usize,
    /// View-frames whose pick was dropped.
    pub dropped: usize,
}

/// The picks after the check, per view and frame: an index into that view-frame's candidates,
/// or `None`. `cands[v][t]` are the ranked candidates; `camera(v, t)` the observation camera;
/// `anchors[t]` what frame t is checked against (past the end: unknown); `frames` the frames
/// to check (the others keep their first candidate).
pub fn check(
    cands: &[Vec<Ranked>],
    camera: &(dyn Fn(usize, usize) -> Camera + Sync),
    anchors: &[Anchor],
    frames: &[bool],
    opts: &TriOptions,
) -> (Vec<Vec<Option<usize>>>, CheckReport) {
    let views = cands.len();
    let n = cands.first().map_or(0, Vec::len);
    let per_frame: Vec<(Vec<Option<usize>>, usize, usize)> = (0..n)
        .into_par_iter()
        .map(|t| {
            let ranked: Vec<&Ranked> = (0..views).map(|v| &cands[v][t]).collect();
            let first = ranked
                .iter()
                .map(|c| (!c.is_empty()).then_some(0))
                .collect();
            if !frames.get(t).copied().unwrap_or(false) {
                return (first, 0, 0);
            }
            let cams: Vec<Camera> = (0..views).map(|v| camera(v, t)).collect();
            let anchor = anchors.get(t).copied().unwrap_or(Anchor::Unknown);
            check_frame(&ranked, &cams, anchor, first, opts)
        })
        .collect();
    let mut picks = vec![vec![None; n]; views];
    let mut report = CheckReport {
        frames: frames.iter().take(n).filter(|f| **f).count(),
        ..CheckReport::default()
    };
    for (t, (p, s, d)) in per_frame.into_iter().enumerate() {
        for (v, pv) in p.into_iter().enumerate() {
            picks[v][t] = pv;
        }
        report.switched += s;
        report.dropped += d;
    }
    (picks, report)
}

/// One frame of the consensus mode (no head track): `ranked[v]` the candidates of view v (the
/// one tracked from the previous frame first), `cams[v]` the cameras; the picks and how many
/// views were switched and dropped against the first candidates.
pub fn check_frame_agreement(
    ranked: &[&Ranked],
    cams: &[Camera],
    opts: &TriOptions,
) -> (Vec<Option<usize>>, usize, usize) {
    let first = ranked
        .iter()
        .map(|c| (!c.is_empty()).then_some(0))
        .collect();
    check_frame(ranked, cams, Anchor::Agreement, first, opts)
}

/// One frame: the picks, and how many views were switched and dropped (against the first
/// candidates).
fn check_frame(
    ranked: &[&Ranked],
    cams: &[Camera],
    head: Anchor,
    first: Vec<Option<usize>>,
    opts: &TriOptions,
) -> (Vec<Option<usize>>, usize, usize) {
    let mut pick = if head == Anchor::Agreement {
        support_picks(ranked, cams, opts)
    } else {
        first.clone()
    };
    // Every candidate's observations, prepared (undistorted) once for every consensus below.
    let prepared: Vec<Vec<Vec<Option<cpu::Obs>>>> = ranked
        .iter()
        .enumerate()
        .map(|(w, cands)| {
            cands
                .iter()
                .map(|c| prepare_all(w, &cams[w], c, opts))
                .collect()
        })
        .collect();
    let many = ranked.len() > SHARED_CONSENSUS_VIEWS;
    let pairs = if many {
        let table = crate::geometry::camera::CameraTable::fixed(cams.to_vec(), 1);
        crate::triangulate::ransac_pairs(&table, MANY_VIEW_PAIRS)
    } else {
        crate::triangulate::all_pairs(ranked.len())
    };
    for _ in 0..ROUNDS {
        let shared: Option<Option<Agreed>> = many.then(|| {
            let all: Vec<&[Option<cpu::Obs>]> = (0..ranked.len())
                .filter_map(|w| pick[w].map(|i| &prepared[w][i][..]))
                .collect();
            head.needed()
                .and_then(|h| match consensus(&all, h, opts, &pairs, None) {
                    Consensus::Points(p) => p,
                    Consensus::Kept => unreachable!("no early exit asked for"),
                })
        });
        let next: Vec<Option<usize>> = (0..ranked.len())
            .map(|v| {
                decide(
                    v,
                    ranked,
                    &prepared,
                    cams,
                    &pick,
                    head,
                    opts,
                    &pairs,
                    shared.as_ref(),
                )
            })
            .collect();
        if next == pick {
            break;
        }
        pick = next;
    }
    let switched = pick
        .iter()
        .zip(&first)
        .filter(|(p, f)| p.is_some() && p != f)
        .count();
    let dropped = pick
        .iter()
        .zip(&first)
        .filter(|(p, f)| p.is_none() && f.is_some())
        .count();
    (pick, switched, dropped)
}

/// View `v`'s pick given the other views' current picks (their consensus, or `shared`, the
/// many-view check's consensus of every view, when given).
#[allow(clippy::too_many_arguments)]
fn decide(
    v: usize,
    ranked: &[&Ranked],
    prepared: &[Vec<Vec<Option<cpu::Obs>>>],
    cams: &[Camera],
    pick: &[Option<usize>],
    head: Anchor,
    opts: &TriOptions,
    pairs: &[(usize, usize)],
    shared: Option<&Option<Agreed>>,
) -> Option<usize> {
    let current = pick[v];
    if ranked[v].is_empty() {
        return None;
    }
    let others: Vec<&[Option<cpu::Obs>]> = (0..ranked.len())
        .filter(|&w| w != v)
        .filter_map(|w| pick[w].map(|i| &prepared[w][i][..]))
        .collect();
    if others.len() < 2 {
        return current;
    }
    let cam = &cams[v];
    let thr = opts.threshold_for(cam.intrinsics.long_side());
    let own;
    let points = match shared {
        Some(s) => s.as_ref(),
        None => {
            let keep = match current {
                // A lone candidate is only ever dropped, and only by three or more views.
                Some(_) if ranked[v].len() == 1 && others.len() < 3 => return current,
                Some(p) if ranked[v].len() == 1 => Some(Keep {
                    candidate: &ranked[v][p],
                    cam,
                    thr: identity_px(&ranked[v][p], thr),
                    share: DISAGREE,
                }),
                Some(p) => Some(Keep {
                    candidate: &ranked[v][p],
                    cam,
                    thr,
                    share: AGREE,
                }),
                None => None,
            };
            match head.needed() {
                None => None,
                Some(h) => match consensus(&others, h, opts, pairs, keep.as_ref()) {
                    Consensus::Kept => return current,
                    Consensus::Points(p) => {
                        own = p;
                        own.as_ref()
                    }
                },
            }
        }
    };
    let Some(Agreed {
        points,
        corroborated,
    }) = points
    else {
        return current;
    };
    let scores: Vec<Option<f64>> = ranked[v]
        .iter()
        .map(|c| agreement(c, points, cam, thr))
        .collect();
    let best = best_agreeing(scores.iter().copied().enumerate());
    let cur_score = current.and_then(|i| scores[i]);
    // The share of a candidate's keypoints anywhere near the consensus (another person's are not).
    let near = |i: usize| agreement(&ranked[v][i], points, cam, identity_px(&ranked[v][i], thr));
    match (current, best) {
        // Only a pick shown to disagree is replaced: one with too few keypoints to judge may
        // be the wearer, mostly occluded, with a bystander behind it that agrees in part.
        (Some(p), Some((b, _))) if b != p => match cur_score {
            Some(s) if s < AGREE => Some(b),
            _ => Some(p),
        },
        (None, Some((b, _))) => Some(b),
        // Two views of different people can triangulate consistently (offsets along the
        // epipolar lines), so only a consensus that three or more views make ([`CORROBORATED`])
        // is trusted to drop a pick; one that is another person gives way to the candidate that
        // is the consensus' person, if one is.
        (Some(p), None) if *corroborated && near(p).is_some_and(|s| s < DISAGREE) => best_agreeing(
            (0..ranked[v].len())
                .filter(|&i| i != p)
                .map(|i| (i, near(i))),
        )
        .map(|(i, _)| i),
        _ => current,
    }
}

/// A pick that keeps its place whatever the rest of the consensus says: `candidate` (seen by
/// `cam`, inlier threshold `thr`) agreeing on at least `share` of its tested keypoints.
struct Keep<'a> {
    candidate: &'a Keypoints67,
    cam: &'a Camera,
    thr: f64,
    share: f64,
}

/// The other views' consensus.
struct Agreed {
    /// Per keypoint, the triangulated point.
    points: Vec<Option<Vector3<f64>>>,
    /// Whether at least [`CORROBORATED`] of the points rest on three or more inlier views, so
    /// that the consensus may drop a pick.
    corroborated: bool,
}

/// What [`consensus`] found.
enum Consensus {
    /// The consensus (`None`: the other views do not agree, or it is not the wearer).
    Points(Option<Agreed>),
    /// The [`Keep`] pick agrees with the points triangulated so far on at least its share of
    /// every keypoint it could be tested on, so the decision is made: it stays.
    Kept,
}

/// The other views' picks triangulated per keypoint, if they agree among themselves (most
/// keypoints seen twice triangulate) and the result is the wearer: nearly every point within
/// [`reach`] of the Aria head, an upper-body one among them.
///
/// With `keep`, the triangulation stops as soon as the pick's decision cannot change: its
/// agreement ([`agreement`]) is at least `agree / tested >= agree / bound` where `bound` counts
/// the keypoints it could still be tested on (confident in it, seen by two other views), so
/// once `agree / bound` reaches the share the rest of the points cannot bring it below (the
/// quotients are correctly rounded, hence monotonic), and whether the consensus would have been
/// the wearer does not matter either: the pick stays in both cases ([`decide`]).
fn consensus(
    others: &[&[Option<cpu::Obs>]],
    head: Option<[f64; 3]>,
    opts: &TriOptions,
    pairs: &[(usize, usize)],
    keep: Option<&Keep>,
) -> Consensus {
    let mut points = vec![None; NUM_KEYPOINTS];
    let (mut attempted, mut valid, mut three) = (0usize, 0usize, 0usize);
    let mut obs: Vec<cpu::Obs> = Vec::with_capacity(others.len());
    let seen_twice = |k: usize| others.iter().filter(|o| o[k].is_some()).count() >= 2;
    let bound = keep.map_or(0, |c| {
        (0..NUM_KEYPOINTS)
            .filter(|&k| is_tested(&c.candidate[k]) && seen_twice(k))
            .count()
    });
    let mut agreeing = 0usize;
    for (k, p) in points.iter_mut().enumerate() {
        obs.clear();
        obs.extend(others.iter().filter_map(|o| o[k]));
        if obs.len() < 2 {
            continue;
        }
        attempted += 1;
        let r = cpu::point(&obs, true, pairs, opts);
        if r.status == Status::Valid {
            *p = Some(r.x);
            valid += 1;
            three += usize::from(r.views.count_ones() >= 3);
            if let Some(c) = keep {
                if agrees(&c.candidate[k], &r.x, c.cam, c.thr) == Some(true) {
                    agreeing += 1;
                    if bound >= MIN_TESTED && agreeing as f64 / bound as f64 >= c.share {
                        return Consensus::Kept;
                    }
                }
            }
        }
    }
    // The other views must agree among themselves: picks of different people rarely do.
    if attempted < MIN_TESTED || (valid as f64) < AGREE * attempted as f64 {
        return Consensus::Points(None);
    }
    let agreed = Agreed {
        points,
        corroborated: three as f64 >= CORROBORATED * valid as f64,
    };
    // Without a head (the consensus mode), agreement is all.
    let Some(head) = head else {
        return Consensus::Points(Some(agreed));
    };
    // The wearer's keypoints lie within reach of its head, and an upper-body one must be seen.
    let head = Vector3::from(head);
    let (mut within, mut upper) = (0usize, false);
    for (k, p) in agreed.points.iter().enumerate() {
        if let Some(p) = p {
            let r = reach(k);
            within += usize::from((p - head).norm() <= r);
            upper |= r <= UPPER_REACH_M && (p - head).norm() <= r;
        }
    }
    Consensus::Points((upper && within as f64 >= REACH_SHARE * valid as f64).then_some(agreed))
}

/// A candidate's 67 keypoints in view `w` prepared for triangulation (`None` where unusable).
fn prepare_all<'a>(
    w: usize,
    cam: &'a Camera,
    c: &Keypoints67,
    opts: &TriOptions,
) -> Vec<Option<cpu::Obs<'a>>> {
    c.iter()
        .map(
            |q| match cpu::prepare(w, cam, [q[0] as f32, q[1] as f32, q[2] as f32], opts) {
                Prepared::Ok(o) => Some(o),
                _ => None,
            },
        )
        .collect()
}

/// Whether candidate `a` of view `va` and `b` of view `vb` are one person: most of the body
/// keypoints both see confidently triangulate from the two views within the inlier threshold.
fn same_person(
    (va, a): (usize, &Keypoints67),
    (vb, b): (usize, &Keypoints67),
    cams: &[Camera],
    opts: &TriOptions,
) -> bool {
    let (mut tested, mut agree) = (0usize, 0usize);
    for k in 0..kp::LEFT_HAND {
        if a[k][2] < TEST_CONF || b[k][2] < TEST_CONF {
            continue;
        }
        let prep = |v: usize, q: &[f64; 3]| match cpu::prepare(
            v,
            &cams[v],
            [q[0] as f32, q[1] as f32, q[2] as f32],
            opts,
        ) {
            Prepared::Ok(o) => Some(o),
            _ => None,
        };
        let (Some(oa), Some(ob)) = (prep(va, &a[k]), prep(vb, &b[k])) else {
            continue;
        };
        tested += 1;
        let r = cpu::point(&[oa, ob], false, &[], opts);
        let thr = opts.threshold_for(
            cams[va]
                .intrinsics
                .long_side()
                .max(cams[vb].intrinsics.long_side()),
        );
        agree += usize::from(r.status == Status::Valid && r.err <= thr);
    }
    tested >= MIN_TESTED && agree as f64 >= AGREE * tested as f64
}

/// The consensus mode's starting picks: per view the candidate that the most other views see
/// too (one of their candidates is the same person), so that the person every camera sees wins
/// over one that only some do; ties go to the earlier candidate of the ranking.
fn support_picks(ranked: &[&Ranked], cams: &[Camera], opts: &TriOptions) -> Vec<Option<usize>> {
    (0..ranked.len())
        .map(|v| {
            let support = |c: &Keypoints67| {
                (0..ranked.len())
                    .filter(|&w| w != v)
                    .filter(|&w| {
                        ranked[w]
                            .iter()
                            .any(|d| same_person((v, c), (w, d), cams, opts))
                    })
                    .count()
            };
            let mut best: Option<(usize, usize)> = None;
            for (i, c) in ranked[v].iter().enumerate() {
                let s = support(c);
                if best.is_none_or(|(_, b)| s > b) {
                    best = Some((i, s));
                }
            }
            best.map(|(i, _)| i)
        })
        .collect()
}

/// The candidate with the highest agreement of at least [`AGREE`] among `(index, agreement)`
/// pairs (the first of equals), with its agreement.
fn best_agreeing(scores: impl Iterator<Item = (usize, Option<f64>)>) -> Option<(usize, f64)> {
    scores
        .filter_map(|(i, s)| s.filter(|s| *s >= AGREE).map(|s| (i, s)))
        .fold(None, |b, (i, s)| match b {
            Some((_, bs)) if bs >= s => b,
            _ => Some((i, s)),
        })
}

/// The distance within which candidate `c`'s keypoints count as near the consensus for the
/// identity test: [`IDENTITY_SIZE_SHARE`] of the larger side of its confident body keypoints'
/// box, at least the inlier threshold `thr`.
fn identity_px(c: &Keypoints67, thr: f64) -> f64 {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for q in c[..kp::LEFT_HAND].iter().filter(|q| is_tested(q)) {
        for a in 0..2 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    if size.is_finite() {
        thr.max(IDENTITY_SIZE_SHARE * size)
    } else {
        thr
    }
}

/// Whether a candidate's keypoint `q` is tested against the consensus (confident and finite).
fn is_tested(q: &[f64; 3]) -> bool {
    q[2] > TEST_CONF && q[2] <= 1.0 && q[0].is_finite() && q[1].is_finite()
}

/// Whether keypoint `q` lies within `thr` pixels of the consensus point `x` projected by `cam`
/// (`None`: not tested).
fn agrees(q: &[f64; 3], x: &Vector3<f64>, cam: &Camera, thr: f64) -> Option<bool> {
    is_tested(q).then(|| {
        cam.project(x)
            .is_some_and(|uv| (uv - Vector2::new(q[0], q[1])).norm() < thr)
    })
}

/// The share of a candidate's confident keypoints within `thr` pixels of the consensus points
/// projected by `cam`; `None` on fewer than [`MIN_TESTED`] such keypoints.
fn agreement(
    c: &Keypoints67,
    points: &[Option<Vector3<f64>>],
    cam: &Camera,
    thr: f64,
) -> Option<f64> {
    let (mut tested, mut agree) = (0usize, 0usize);
    for (q, x) in c.iter().zip(points) {
        let Some(x) = x else { continue };
        if let Some(a) = agrees(q, x, cam, thr) {
            tested += 1;
            agree += usize::from(a);
        }
    }
    (tested >= MIN_TESTED).then(|| agree as f64 / tested as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{self, SynthOptions};

    /// A wearer seen by `views` cameras, and a bystander standing `behind` metres beyond the
    /// wearer on camera 0's line of sight and `side` metres to its side.
    struct Scene {
        cams: Vec<Camera>,
        wearer: Vec<Vector3<f64>>,
        bystander: Vec<Vector3<f64>>,
    }

    fn scene(views: usize, behind: f64, side: f64) -> Scene {
        let opts = SynthOptions {
            frames: 1,
            views,
            bystander: false,
            ..SynthOptions::default()
        };
        let take = synth::generate(synth::test_model(), &opts).expect("take");
        let cams: Vec<Camera> = take.cameras.iter().map(|(_, c)| *c).collect();
        let wearer: Vec<Vector3<f64>> = (0..NUM_KEYPOINTS)
            .map(|k| Vector3::from_fn(|c, _| take.keypoints3d[[0, k, c]]))
            .collect();
        let pelvis = wearer[kp::MID_HIP];
        let ray = (pelvis - cams[0].center()).normalize();
        let across = ray.cross(&Vector3::z()).normalize();
        let shift = ray * behind + across * side;
        let bystander = wearer.iter().map(|p| p + shift).collect();
        Scene {
            cams,
            wearer,
            bystander,
        }
    }

    /// The detections of `points` by `cam`, with the head keypoints left out if `no_head`.
    fn seen(cam: &Camera, points: &[Vector3<f64>], no_head: bool) -> Keypoints67 {
        std::array::from_fn(|k| match cam.project(&points[k]) {
            Some(uv) if !(no_head && HEAD.contains(&k)) => [uv.x, uv.y, 0.9],
            _ => [0.0; 3],
        })
    }

    /// The check of one frame with view 0's candidates `first` and the wearer alone in the other
    /// views, with the Aria head at the wearer's eyes moved by `head_offset`.
    fn run(s: &Scene, first: Ranked, head_offset: Vector3<f64>) -> (Option<usize>, CheckReport) {
        let mut cands = vec![vec![first]];
        for v in 1..s.cams.len() {
            cands.push(vec![vec![seen(&s.cams[v], &s.wearer, false)]]);
        }
        let eyes = (s.wearer[kp::L_EYE] + s.wearer[kp::R_EYE]) / 2.0 + head_offset;
        let cams = s.cams.clone();
        let camera = move |v: usize, _t: usize| cams[v];
        let (picks, report) = check(
            &cands,
            &camera,
            &[Anchor::Head(eyes.into())],
            &[true],
            &TriOptions::default(),
        );
        for p in &picks[1..] {
            assert_eq!(p[0], Some(0));
        }
        (picks[0][0], report)
    }

    #[test]
    fn a_bystander_behind_an_occluded_head_is_replaced_by_the_wearer() {
        let s = scene(3, 1.0, 0.1);
        let by = seen(&s.cams[0], &s.bystander, false);
        let wearer = seen(&s.cams[0], &s.wearer, true);
        let (pick, report) = run(&s, vec![by, wearer], Vector3::zeros());
        assert_eq!(pick, Some(1));
        assert_eq!(
            report,
            CheckReport {
                frames: 1,
                switched: 1,
                dropped: 0
            }
        );
        // The wearer picked first stays.
        let (pick, report) = run(&s, vec![wearer, by], Vector3::zeros());
        assert_eq!((pick, report.switched, report.dropped), (Some(0), 0, 0));
        // A consensus whose head is far from the Aria head decides nothing.
        let (pick, report) = run(&s, vec![by, wearer], Vector3::new(0.8, 0.0, 0.0));
        assert_eq!((pick, report.switched), (Some(0), 0));
    }

    #[test]
    fn a_lone_bystander_where_the_wearer_is_not_detected_is_dropped() {
        let s = scene(4, 1.0, 0.4);
        let by = seen(&s.cams[0], &s.bystander, false);
        let (pick, report) = run(&s, vec![by], Vector3::zeros());
        assert_eq!(pick, None);
        assert_eq!(report.dropped, 1);
        // Two other views are not trusted to drop it.
        let s3 = scene(3, 1.0, 0.4);
        let (pick, report) = run(
            &s3,
            vec![seen(&s3.cams[0], &s3.bystander, false)],
            Vector3::zeros(),
        );
        assert_eq!((pick, report.dropped), (Some(0), 0));
        // Too few keypoints to judge: kept.
        let mut few = by;
        for q in few.iter_mut().skip(3) {
            *q = [0.0; 3];
        }
        let (pick, report) = run(&s, vec![few], Vector3::zeros());
        assert_eq!((pick, report.dropped), (Some(0), 0));
    }

    /// A real rig's calibration or clock puts the wearer a uniform offset off in one view, beyond
    /// the inlier threshold but well within a tenth of its size: the lone pick stays, and a
    /// bystander picked first gives way to it (with the inlier threshold as the only test, both
    /// were dropped).
    #[test]
    fn a_wearer_seen_off_as_a_miscalibrated_view_sees_it_is_kept() {
        let s = scene(4, 1.0, 0.4);
        let thr = TriOptions::default().threshold_for(s.cams[0].intrinsics.long_side());
        let mut off = seen(&s.cams[0], &s.wearer, false);
        let shift = 0.7 * identity_px(&off, thr);
        assert!(
            shift > 1.4 * thr,
            "{shift} px against the threshold's {thr}"
        );
        for q in off.iter_mut().filter(|q| q[2] > 0.0) {
            q[0] += shift;
        }
        let (pick, report) = run(&s, vec![off], Vector3::zeros());
        assert_eq!((pick, report.switched, report.dropped), (Some(0), 0, 0));
        let by = seen(&s.cams[0], &s.bystander, false);
        let (pick, report) = run(&s, vec![by, off], Vector3::zeros());
        assert_eq!((pick, report.switched, report.dropped), (Some(1), 1, 0));
        // The bystander alone is still another person.
        let (pick, report) = run(&s, vec![by], Vector3::zeros());
        assert_eq!((pick, report.dropped), (None, 1));
    }

    /// The early exit of [`consensus`] decides only where the whole consensus decides the same:
    /// a view-0 pick that is the wearer at some keypoints and the bystander at the others, for
    /// every share of the two, against both thresholds (a lone pick's and a contested one's).
    #[test]
    fn an_early_kept_pick_is_one_the_whole_consensus_keeps() {
        let s = scene(4, 1.0, 0.4);
        let opts = TriOptions::default();
        let others: Vec<Keypoints67> = (1..4).map(|v| seen(&s.cams[v], &s.wearer, false)).collect();
        let prepared: Vec<Vec<Option<cpu::Obs>>> = others
            .iter()
            .enumerate()
            .map(|(i, c)| prepare_all(i + 1, &s.cams[i + 1], c, &opts))
            .collect();
        let refs: Vec<&[Option<cpu::Obs>]> = prepared.iter().map(|p| &p[..]).collect();
        let eyes: [f64; 3] = ((s.wearer[kp::L_EYE] + s.wearer[kp::R_EYE]) / 2.0).into();
        let pairs = crate::triangulate::all_pairs(4);
        let Consensus::Points(Some(Agreed {
            points: full,
            corroborated: true,
        })) = consensus(&refs, Some(eyes), &opts, &pairs, None)
        else {
            panic!("the other views see the wearer");
        };
        let (wearer, by) = (
            seen(&s.cams[0], &s.wearer, false),
            seen(&s.cams[0], &s.bystander, false),
        );
        let thr = opts.threshold_for(s.cams[0].intrinsics.long_side());
        for share in [DISAGREE, AGREE] {
            let (mut kept, mut decided_late) = (0, 0);
            for wrong in 0..=NUM_KEYPOINTS {
                // The first `wrong` keypoints from the bystander.
                let cand: Keypoints67 =
                    std::array::from_fn(|k| if k < wrong { by[k] } else { wearer[k] });
                let score = agreement(&cand, &full, &s.cams[0], thr).expect("tested");
                let keep = Keep {
                    candidate: &cand,
                    cam: &s.cams[0],
                    thr,
                    share,
                };
                match consensus(&refs, Some(eyes), &opts, &pairs, Some(&keep)) {
                    Consensus::Kept => {
                        assert!(
                            score >= share,
                            "kept at {wrong} wrong with {score} < {share}"
                        );
                        kept += 1;
                    }
                    Consensus::Points(p) => {
                        assert_eq!(p.map(|a| a.points).as_ref(), Some(&full));
                        decided_late += 1;
                    }
                }
            }
            assert!(
                kept > 0 && decided_late > 0,
                "{share}: {kept} / {decided_late}"
            );
        }
    }

    /// Where the three other views disagree among themselves beyond the inlier threshold (each
    /// sees the wearer shifted its own way by one to three times the identity test's distance,
    /// so no pair of them predicts the third), the consensus of any three rests on whichever
    /// pair RANSAC drew, and nothing is dropped. When three other views with a pick sufficed
    /// (before 2026-12-23's evening), 6 of these 9 frames dropped one to all four views.
    #[test]
    fn a_consensus_that_rests_on_pairs_drops_nothing() {
        let s = scene(4, 1.0, 0.4);
        let opts = TriOptions::default();
        let wearer = seen(&s.cams[0], &s.wearer, false);
        let reach = identity_px(
            &wearer,
            opts.threshold_for(s.cams[0].intrinsics.long_side()),
        );
        for shift in [1.0, 2.0, 3.0] {
            for turn in [0.0, 1.0, 2.0] {
                let shifted = |v: usize| {
                    let angle = turn + 2.1 * (v - 1) as f64;
                    let mut k = seen(&s.cams[v], &s.wearer, false);
                    for q in k.iter_mut().filter(|q| q[2] > 0.0) {
                        q[0] += shift * reach * angle.cos();
                        q[1] += shift * reach * angle.sin();
                    }
                    k
                };
                let cands: Vec<Ranked> = vec![
                    vec![wearer],
                    vec![shifted(1)],
                    vec![shifted(2)],
                    vec![shifted(3)],
                ];
                let refs: Vec<&Ranked> = cands.iter().collect();
                assert_eq!(
                    check_frame_agreement(&refs, &s.cams, &opts),
                    (vec![Some(0); 4], 0, 0),
                    "shift {shift}, turn {turn}"
                );
            }
        }
    }

    #[test]
    fn frames_not_asked_for_keep_their_first_candidate() {
        let s = scene(3, 1.0, 0.4);
        let by = seen(&s.cams[0], &s.bystander, false);
        let cands = vec![
            vec![vec![by]],
            vec![vec![seen(&s.cams[1], &s.wearer, false)]],
            vec![vec![seen(&s.cams[2], &s.wearer, false)]],
        ];
        let cams = s.cams.clone();
        let camera = move |v: usize, _t: usize| cams[v];
        let (picks, report) = check(
            &cands,
            &camera,
            &[Anchor::Unknown],
            &[false],
            &TriOptions::default(),
        );
        assert_eq!(picks, vec![vec![Some(0)]; 3]);
        assert_eq!(report, CheckReport::default());
    }
}
