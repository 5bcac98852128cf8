//! The wearer test of the paper, made robust: in each view, the detected person whose head is
//! nearest the Aria head projected into the image.
//!
//! Distances are in metres at the head's depth (pixels over the image scale there). A person
//! whose head keypoints are seen is scored by the distance of its head estimate; one whose head
//! is occluded, by the distance to the region just above its box (where its head must be), and
//! comes after those whose head is seen (a head-occluded person behind the wearer would
//! otherwise tie); people farther than [`MAX_HEAD_OFFSET_M`] are not the wearer.
//!
//! Limitation: a bystander seen within about 6 degrees of the wearer's line of sight, with both
//! fully detected (which real occlusion prevents), can be taken for a wearer whose head is
//! occluded in that frame; [`crate::select::check`] checks the picks across views.
//!
//! Detections carry gross outliers (a keypoint far from its person, with a fair confidence), so
//! the box and the head estimate come from a person's inlier keypoints: the BODY_25 keypoints
//! with confidence > [`HEAD_CONF`] (all 67 if fewer than 3 of those) that lie within
//! [`STRAY_FACTOR`] times the median distance from their coordinate-wise median; of the head
//! keypoints among them, only the largest group lying within a head's span counts.

use crate::geometry::camera::Camera;
use crate::io::openpose::{Keypoints67, PersonSelect};
use crate::model::skeleton::{kp, NUM_KEYPOINTS};
use nalgebra::Vector3;

/// Where the wearer's head is in one view's image, for [`PersonSelect::Head`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeadHint {
    /// No head position at this frame: fall back to the highest confidence.
    Unknown,
    /// The head is behind the camera, so the wearer is not in view: nobody is selected.
    NotInView,
    /// The projected head.
    At {
        /// Pixels.
        uv: [f64; 2],
        /// Image scale at the head, pixels per metre (across the optical axis).
        px_per_m: f64,
    },
}

impl HeadHint {
    /// The hint for a world head position `head` (if known) seen by `cam`.
    pub fn project(cam: &Camera, head: Option<[f64; 3]>) -> HeadHint {
        let Some(p) = head.map(Vector3::from) else {
            return HeadHint::Unknown;
        };
        let Some(uv) = cam.project(&p) else {
            return HeadHint::NotInView;
        };
        // The image of a 10 cm step along the camera's x axis.
        let side = cam.pose.r.row(0).transpose() * 0.1;
        let px_per_m = cam
            .project(&(p + side))
            .map(|q| (q - uv).norm() / 0.1)
            .filter(|s| *s > 0.0)
            .unwrap_or_else(|| cam.intrinsics.fx / cam.to_camera(&p).z);
        HeadHint::At {
            uv: [uv.x, uv.y],
            px_per_m,
        }
    }
}

/// Confidence above which a keypoint counts.
pub const HEAD_CONF: f64 = 0.1;

/// Keypoints farther than this many median distances from a person's median are strays.
pub const STRAY_FACTOR: f64 = 3.0;

/// The largest distance of a person's head from the projected Aria head, metres.
pub const MAX_HEAD_OFFSET_M: f64 = 0.3;

/// Where an occluded head may be: from this far above the top of the visible body ...
const ABOVE_M: f64 = 1.0;
/// ... to this far below it (raised arms), metres.
const BELOW_M: f64 = 0.5;

/// The head keypoints: nose, eyes, ears.
const HEAD: [usize; 5] = [kp::NOSE, kp::R_EYE, kp::L_EYE, kp::R_EAR, kp::L_EAR];

/// The median of `v` (mean of the middle two for an even count); `v` must not be empty.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    0.5 * (v[(n - 1) / 2] + v[n / 2])
}

/// A person's inlier keypoint indices (see the module docs).
fn inliers(k: &Keypoints67) -> Vec<usize> {
    let confident =
        |r: std::ops::Range<usize>| -> Vec<usize> { r.filter(|&i| k[i][2] > HEAD_CONF).collect() };
    let mut idx = confident(0..25);
    if idx.len() < 3 {
        idx = confident(0..NUM_KEYPOINTS);
    }
    if idx.is_empty() {
        return idx;
    }
    let m = [0, 1].map(|c| median(idx.iter().map(|&i| k[i][c]).collect()));
    let dist = |i: usize| (k[i][0] - m[0]).hypot(k[i][1] - m[1]);
    let limit = STRAY_FACTOR * median(idx.iter().map(|&i| dist(i)).collect());
    idx.retain(|&i| dist(i) <= limit + 1e-9);
    idx
}

/// The box (x0, y0, x1, y1) of keypoints `idx`.
fn bounds(k: &Keypoints67, idx: &[usize]) -> Option<[f64; 4]> {
    idx.iter().fold(None, |b: Option<[f64; 4]>, &i| {
        let p = k[i];
        Some(b.map_or([p[0], p[1], p[0], p[1]], |b| {
            [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ]
        }))
    })
}

/// A person's inlier box and, when head keypoints are among the inliers, the coordinate-wise
/// median of the largest group of them that lie together (see [`head_group`]).
fn head_and_box(k: &Keypoints67) -> Option<(Option<[f64; 2]>, [f64; 4])> {
    let idx = inliers(k);
    let b = bounds(k, &idx)?;
    let head: Vec<usize> = idx.iter().copied().filter(|i| HEAD.contains(i)).collect();
    let head = head_group(k, &head, b);
    let h =
        (!head.is_empty()).then(|| [0, 1].map(|c| median(head.iter().map(|&i| k[i][c]).collect())));
    Some((h, b))
}

/// A head is this fraction of the visible body's box height across, at least [`HEAD_MIN_PX`].
const HEAD_SPAN: f64 = 0.2;
/// The smallest head span, pixels.
const HEAD_MIN_PX: f64 = 20.0;

/// The head keypoints `head` that belong together: a stray keypoint that passed the body's stray
/// test (a gross outlier not far enough off, a point of another person) would otherwise drag the
/// head median away. Each keypoint gathers those within a head's span of it; the largest group
/// wins, and on a tie the one nearest the shoulders (the top of the box without them).
fn head_group(k: &Keypoints67, head: &[usize], b: [f64; 4]) -> Vec<usize> {
    let span = (HEAD_SPAN * (b[3] - b[1])).max(HEAD_MIN_PX);
    let dist = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]);
    let at = |i: usize| [k[i][0], k[i][1]];
    let shoulders: Vec<[f64; 2]> = [kp::R_SHOULDER, kp::L_SHOULDER]
        .iter()
        .filter(|&&i| k[i][2] > HEAD_CONF)
        .map(|&i| at(i))
        .collect();
    let anchor = if shoulders.is_empty() {
        [0.5 * (b[0] + b[2]), b[1]]
    } else {
        [0, 1].map(|c| shoulders.iter().map(|p| p[c]).sum::<f64>() / shoulders.len() as f64)
    };
    head.iter()
        .map(|&i| {
            let g: Vec<usize> = head
                .iter()
                .copied()
                .filter(|&j| dist(at(i), at(j)) <= span)
                .collect();
            (g, dist(at(i), anchor))
        })
        .min_by(|a, b| b.0.len().cmp(&a.0.len()).then(a.1.total_cmp(&b.1)))
        .map(|(g, _)| g)
        .unwrap_or_default()
}

/// A person's head in the image: the coordinate-wise median of the inlier nose, eye and ear
/// keypoints (for the two eyes alone, their midpoint, the paper's estimate), else the top centre
/// of the inlier box moved down by 6% of its height (the paper's fallback). `None` without
/// confident keypoints.
pub fn head_point(k: &Keypoints67) -> Option<[f64; 2]> {
    let (h, b) = head_and_box(k)?;
    Some(h.unwrap_or([0.5 * (b[0] + b[2]), b[1] + 0.06 * (b[3] - b[1])]))
}

/// A person near the head: its distance (metres at the head's depth), whether its head is
/// occluded, and its index.
struct Candidate {
    d: f64,
    occluded: bool,
    index: usize,
}

/// The people within [`MAX_HEAD_OFFSET_M`] of the projected head `uv`, scored from their head
/// keypoints, or, with the head occluded, by the distance to the region where the head must be
/// (over the box, [`ABOVE_M`] above its top to [`BELOW_M`] below).
fn candidates(people: &[Keypoints67], uv: [f64; 2], px_per_m: f64) -> Vec<Candidate> {
    let mut out = vec![];
    for (index, k) in people.iter().enumerate() {
        let Some((h, b)) = head_and_box(k) else {
            continue;
        };
        let d = match h {
            Some(h) => (h[0] - uv[0]).hypot(h[1] - uv[1]),
            None => {
                let dx = (b[0] - uv[0]).max(uv[0] - b[2]).max(0.0);
                let top = b[1] - ABOVE_M * px_per_m;
                let dy = (top - uv[1])
                    .max(uv[1] - b[1] - BELOW_M * px_per_m)
                    .max(0.0);
                dx.hypot(dy)
            }
        } / px_per_m;
        if d <= MAX_HEAD_OFFSET_M {
            out.push(Candidate {
                d,
                occluded: h.is_none(),
                index,
            });
        }
    }
    out
}

/// The indices of the people near the Aria head projected to `uv` with image scale `px_per_m`,
/// best first: those whose head is seen before those whose head is occluded, then the nearer
/// (the earlier on a tie). Empty if nobody is near.
pub fn rank_near_head(people: &[Keypoints67], uv: [f64; 2], px_per_m: f64) -> Vec<usize> {
    let mut c = candidates(people, uv, px_per_m);
    c.sort_by(|a, b| {
        (a.occluded.cmp(&b.occluded))
            .then(a.d.total_cmp(&b.d))
            .then(a.index.cmp(&b.index))
    });
    c.iter().map(|c| c.index).collect()
}

/// The wearer among `people`: the first of [`rank_near_head`], `None` if nobody is near.
pub fn select_near_head(
    people: &[Keypoints67],
    uv: [f64; 2],
    px_per_m: f64,
) -> Option<&Keypoints67> {
    rank_near_head(people, uv, px_per_m)
        .first()
        .map(|&i| &people[i])
}

/// [`rank_near_head`] for a frame's [`HeadHint`]: nobody when the head is behind the camera,
/// the person with the highest confidence alone when it is unknown.
pub fn rank_hint(people: &[Keypoints67], hint: HeadHint) -> Vec<usize> {
    match hint {
        HeadHint::At { uv, px_per_m } => rank_near_head(people, uv, px_per_m),
        HeadHint::NotInView => vec![],
        HeadHint::Unknown => super::pick(people, PersonSelect::HighestConfidence)
            .and_then(|k| people.iter().position(|p| std::ptr::eq(p, k)))
            .into_iter()
            .collect(),
    }
}

/// The first of [`rank_hint`].
pub fn select_hint(people: &[Keypoints67], hint: HeadHint) -> Option<&Keypoints67> {
    rank_hint(people, hint).first().map(|&i| &people[i])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::openpose::EMPTY;

    /// A standing person 400 px tall whose eyes are at (x, 100).
    fn person(x: f64) -> Keypoints67 {
        let mut k = EMPTY;
        for (j, p) in k.iter_mut().enumerate().take(25) {
            if j != kp::NECK && j != kp::MID_HIP {
                *p = [
                    x + (j % 5) as f64 * 10.0 - 20.0,
                    100.0 + j as f64 * 16.0,
                    0.9,
                ];
            }
        }
        for i in HEAD {
            k[i] = [x + (i % 3) as f64 - 1.0, 100.0, 0.9];
        }
        k
    }

    #[test]
    fn strays_and_occluded_heads() {
        let (a, b) = (person(1000.0), person(1400.0));
        // 400 px per metre: the people stand 1 m apart.
        let near = |people: &[Keypoints67], h| select_near_head(people, h, 400.0).copied();
        assert_eq!(near(&[a, b], [1390.0, 95.0]), Some(b));
        assert_eq!(near(&[a, b], [1010.0, 95.0]), Some(a));
        // Nobody is near a head far away.
        assert_eq!(near(&[a, b], [1200.0, 100.0]), None);
        // A stray eye does not move the head; an occluded head falls back to the box top.
        let mut c = a;
        c[kp::L_EYE] = [3500.0, 2000.0, 0.9];
        assert_eq!(head_point(&c), head_point(&a));
        // Nor does a nearer stray ear when only the nose is seen with it.
        let mut d = a;
        for i in [kp::R_EYE, kp::L_EYE, kp::R_EAR] {
            d[i] = [0.0; 3];
        }
        d[kp::L_EAR] = [1150.0, 250.0, 0.9];
        let h = head_point(&d).expect("head");
        assert!(
            (h[0] - a[kp::NOSE][0]).abs() < 1e-9 && (h[1] - 100.0).abs() < 1e-9,
            "{h:?}"
        );
        for i in HEAD {
            c[i] = [0.0; 3];
        }
        let h = head_point(&c).expect("head");
        assert!(
            (h[0] - 1000.0).abs() < 25.0 && h[1] > 100.0 && h[1] < 180.0,
            "{h:?}"
        );
        assert_eq!(head_point(&EMPTY), None);
        // Only the legs seen: the head is somewhere above them.
        for p in c.iter_mut().take(9) {
            *p = [0.0; 3];
        }
        assert_eq!(near(&[b, c], [1005.0, 100.0]), Some(c));
        assert_eq!(near(&[b, c], [1005.0, -400.0]), None);
        // A seen head comes before an occluded one that would contain the projected head.
        assert_eq!(near(&[c, a], [1010.0, 95.0]), Some(a));
    }
}
