//! Who is the wearer: in every view and frame of a take, the detected person whose keypoints the
//! later stages use. The take reader ([`crate::take`]) keeps every person it read; this stage
//! picks one per view and frame by the take's `person` mode (`take.json`):
//! - the highest mean confidence, an index, or the person nearest a point ([`pick`]);
//! - `"head"`: the paper's wearer test made robust ([`head`]): the person whose head is nearest
//!   the Aria head projected into the view, then checked across views ([`check`]): a pick the
//!   other views contradict is replaced by the person they see, or dropped;
//! - `"consensus"`, for takes without a head track: in each view the person nearest (2D body
//!   centroid) the one picked there in the previous frame (the highest confidence to start, or
//!   after a gap), then the same cross-view check without the head: a pick the other views'
//!   triangulated picks contradict is replaced by the candidate that agrees with them. Where
//!   every view sees the same two people the views settle on one of them consistently (the
//!   most confident to start), not on a chosen one.
//!
//! The pipeline runs it right after reading a take ([`crate::pipeline::open_take`]).

pub mod check;
pub mod head;

use crate::error::Result;
use crate::io::openpose::{Keypoints67, PersonSelect, EMPTY};
use crate::model::NUM_KEYPOINTS;
use crate::take::{Take, View};
use crate::triangulate::TriOptions;
use head::HeadHint;

fn mean_conf(k: &Keypoints67) -> f64 {
    k.iter().map(|p| p[2]).sum::<f64>() / NUM_KEYPOINTS as f64
}

fn body_centroid(k: &Keypoints67) -> Option<[f64; 2]> {
    let w: f64 = k[..25].iter().map(|p| p[2]).sum();
    (w > 0.0).then(|| {
        let x = k[..25].iter().map(|p| p[0] * p[2]).sum::<f64>() / w;
        let y = k[..25].iter().map(|p| p[1] * p[2]).sum::<f64>() / w;
        [x, y]
    })
}

/// Picks one person; `None` if there is nobody (or no person at the index).
/// [`PersonSelect::Head`] needs the head track ([`head::select_hint`]); without it, here, it falls
/// back to the highest confidence.
pub fn pick(people: &[Keypoints67], how: PersonSelect) -> Option<&Keypoints67> {
    match how {
        PersonSelect::Index(i) => people.get(i),
        PersonSelect::HighestConfidence | PersonSelect::Head | PersonSelect::Consensus => people
            .iter()
            .enumerate()
            .max_by(|a, b| {
                mean_conf(a.1)
                    .total_cmp(&mean_conf(b.1))
                    .then(b.0.cmp(&a.0))
            })
            .map(|(_, p)| p),
        PersonSelect::Nearest(q) => {
            let dist = |p: &Keypoints67| {
                body_centroid(p).map_or(f64::INFINITY, |c| (c[0] - q[0]).hypot(c[1] - q[1]))
            };
            people
                .iter()
                .enumerate()
                .min_by(|a, b| dist(a.1).total_cmp(&dist(b.1)).then(a.0.cmp(&b.0)))
                .map(|(_, p)| p)
        }
    }
}

/// Picks the person of every view and frame of `take` into `take.keypoints` (module docs); the
/// take's warnings say where the head test had no head position and what the cross-view check
/// changed.
pub fn select_people(take: &mut Take) -> Result<()> {
    let frames = take.frames;
    let person = take.person;
    // With the head test: every view-frame's ranked candidates, and whether some view sees more
    // than one person somewhere, for the cross-view check.
    let mut ranked: Vec<Vec<check::Ranked>> = Vec::with_capacity(take.views.len());
    let mut crowded = false;
    for vi in 0..take.views.len() {
        let hints = match person {
            PersonSelect::Head => head_hints(&take.views[vi], take.head.as_deref(), frames),
            _ => vec![],
        };
        let mut view_ranked = vec![vec![]; frames];
        let mut previous: Option<[f64; 2]> = None;
        for (t, slot) in view_ranked.iter_mut().enumerate() {
            let people = &take.people[vi][t];
            let chosen = match person {
                PersonSelect::Consensus => {
                    crowded |= people.len() > 1;
                    let r = track_rank(people, previous);
                    previous = r.first().and_then(body_centroid);
                    let first = r.first().copied();
                    *slot = r;
                    first
                }
                PersonSelect::Head => {
                    crowded |= people.len() > 1;
                    let r: Vec<Keypoints67> = head::rank_hint(people, hints[t])
                        .into_iter()
                        .map(|i| people[i])
                        .collect();
                    let first = r.first().copied();
                    *slot = r;
                    first
                }
                _ => pick(people, person).copied(),
            };
            take.set_person(vi, t, &chosen.unwrap_or(EMPTY));
        }
        ranked.push(view_ranked);
        let unknown = hints.iter().filter(|h| **h == HeadHint::Unknown).count();
        if unknown > 0 {
            let name = take.views[vi].name.clone();
            take.warnings.push(format!(
                "{name}: no head position in {unknown} frames; the person with the highest confidence was kept there"
            ));
        }
    }
    // A take with other people in it is checked at every frame: a lone bystander in one view
    // (the wearer hidden behind it) is one person in that file.
    if person == PersonSelect::Consensus && crowded {
        consensus(take);
        debug_assert_eq!(take.keypoints.shape()[2], NUM_KEYPOINTS);
        return Ok(());
    }
    let checked = person == PersonSelect::Head && take.wearer_check;
    if checked && crowded {
        let anchors: Vec<check::Anchor> = match person {
            PersonSelect::Consensus => vec![check::Anchor::Agreement; frames],
            _ => {
                let head = take.head.clone().unwrap_or_default();
                (0..frames)
                    .map(|t| match head.get(t).copied().flatten() {
                        Some(h) => check::Anchor::Head(h),
                        None => check::Anchor::Unknown,
                    })
                    .collect()
            }
        };
        let views = take.views.clone();
        let camera = |v: usize, t: usize| views[v].camera(t);
        let all = vec![true; frames];
        let (picks, report) =
            check::check(&ranked, &camera, &anchors, &all, &TriOptions::default());
        for (v, view_picks) in picks.iter().enumerate() {
            for (t, p) in view_picks.iter().enumerate() {
                if *p == ranked[v][t].first().map(|_| 0) {
                    continue;
                }
                let k = p.map_or(EMPTY, |i| ranked[v][t][i]);
                take.set_person(v, t, &k);
            }
        }
        if report.switched + report.dropped > 0 {
            let what = match person {
                PersonSelect::Consensus => "person consensus",
                _ => "wearer check",
            };
            take.warnings.push(format!(
                "{what} across views ({} frames): {} view-frames switched to the person \
                 the other views see, {} dropped as nobody there agrees",
                report.frames, report.switched, report.dropped
            ));
        }
    }
    debug_assert_eq!(take.keypoints.shape()[2], NUM_KEYPOINTS);
    Ok(())
}

/// `person: "consensus"`: frame by frame, each view's people ranked by their distance to that
/// view's final pick of the previous frame, then the cross-view agreement check
/// ([`check::check_frame_agreement`]); the picks go into `take.keypoints`.
fn consensus(take: &mut Take) {
    let (frames, views) = (take.frames, take.views.len());
    let opts = TriOptions::default();
    let mut previous: Vec<Option<[f64; 2]>> = vec![None; views];
    let (mut switched, mut dropped) = (0, 0);
    for t in 0..frames {
        let ranked: Vec<check::Ranked> = (0..views)
            .map(|v| track_rank(&take.people[v][t], previous[v]))
            .collect();
        let refs: Vec<&check::Ranked> = ranked.iter().collect();
        let cams: Vec<crate::geometry::camera::Camera> =
            (0..views).map(|v| take.views[v].camera(t)).collect();
        let (picks, s, d) = check::check_frame_agreement(&refs, &cams, &opts);
        switched += s;
        dropped += d;
        for (v, p) in picks.iter().enumerate() {
            let k = p.map_or(EMPTY, |i| ranked[v][i]);
            previous[v] = p.and_then(|i| body_centroid(&ranked[v][i])).or(previous[v]);
            take.set_person(v, t, &k);
        }
    }
    if switched + dropped > 0 {
        take.warnings.push(format!(
            "person consensus across views ({frames} frames): {switched} view-frames switched to \
             the person the other views see, {dropped} dropped as nobody there agrees"
        ));
    }
}

/// The people of a view-frame, nearest (2D body centroid) the previous frame's pick first, or
/// by confidence without one.
fn track_rank(people: &[Keypoints67], previous: Option<[f64; 2]>) -> Vec<Keypoints67> {
    let mut order: Vec<usize> = (0..people.len()).collect();
    match previous {
        Some(q) => {
            let d = |i: usize| {
                body_centroid(&people[i])
                    .map_or(f64::INFINITY, |c| (c[0] - q[0]).hypot(c[1] - q[1]))
            };
            order.sort_by(|&a, &b| d(a).total_cmp(&d(b)).then(a.cmp(&b)));
        }
        None => order.sort_by(|&a, &b| {
            mean_conf(&people[b])
                .total_cmp(&mean_conf(&people[a]))
                .then(a.cmp(&b))
        }),
    }
    order.into_iter().map(|i| people[i]).collect()
}

/// Per frame, where the head appears in `view`'s keypoint image (all unknown without a track).
fn head_hints(view: &View, head: Option<&[Option<[f64; 3]>]>, frames: usize) -> Vec<HeadHint> {
    (0..frames)
        .map(|t| {
            HeadHint::project(
                &view.camera(t),
                head.and_then(|h| h.get(t).copied().flatten()),
            )
        })
        .collect()
}
