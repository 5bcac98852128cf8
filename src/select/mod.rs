//! Who is the wearer: in every view and frame of a take, the detected person whose keypoints the
//! later stages use. The take reader ([`crate::take`]) keeps every person it read; this stage
//! picks one per view and frame by the take's `person` mode (`take.json`):
//! - the highest mean confidence, an index, or the person nearest a point ([`pick`]);
//! - `"head"`: the paper's wearer test made robust ([`head`]): the person whose head is nearest
//!   the Aria head projected into the view, then checked across views ([`check`]): a pick the
//!   other views contradict is replaced by the person they see, or dropped.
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
        PersonSelect::HighestConfidence | PersonSelect::Head => people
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
        for (t, slot) in view_ranked.iter_mut().enumerate() {
            let people = &take.people[vi][t];
            let chosen = match person {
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
    if person == PersonSelect::Head && take.wearer_check && crowded {
        let head = take.head.clone().unwrap_or_default();
        let views = take.views.clone();
        let camera = |v: usize, t: usize| views[v].camera(t);
        let all = vec![true; frames];
        let (picks, report) = check::check(&ranked, &camera, &head, &all, &TriOptions::default());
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
            take.warnings.push(format!(
                "wearer check across views ({} frames): {} view-frames switched to the person \
                 the other views see, {} dropped as nobody there agrees",
                report.frames, report.switched, report.dropped
            ));
        }
    }
    debug_assert_eq!(take.keypoints.shape()[2], NUM_KEYPOINTS);
    Ok(())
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
