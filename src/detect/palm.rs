//! MediaPipe's palm detector: its SSD anchors, the decoding of its regressions into palms
//! (box and 7 keypoints), weighted non-maximum suppression, and the hand crop a palm gives
//! (MediaPipe's palm-to-hand rectangle: rotated so that the wrist-to-middle-knuckle direction
//! points up, 2.6 x the box's longer side, shifted half the box height towards the fingers).
//!
//! Anchors (MediaPipe's `SsdAnchorsCalculator` with a fixed anchor size): the strides are grouped
//! into runs of equal strides; each run is a grid of ceil(input / stride) cells with two anchors
//! per stride of the run at each cell, centred at (cell + 0.5) / cells, rows outer, columns
//! inner, anchors innermost. A regression is relative to its anchor's centre in input pixels
//! (the anchor size is 1, the scale the input size).

use nalgebra::Vector2;

use super::crop::Roi;
use super::decode::sigmoid;
use super::track::iou;
use crate::error::{Error, Result};

/// Keypoints a palm carries.
pub const PALM_POINTS: usize = 7;
/// The wrist centre's keypoint.
pub const WRIST: usize = 0;
/// The middle finger's knuckle (the hand crop's up direction from the wrist).
pub const MIDDLE_KNUCKLE: usize = 2;
/// Palms overlapping a better one by more than this IoU are merged into it.
pub const NMS_IOU: f64 = 0.3;
/// The hand crop's side over the palm box's longer side.
pub const HAND_SCALE: f64 = 2.6;
/// The hand crop's centre shift towards the fingers, over the palm box's height.
pub const HAND_SHIFT: f64 = 0.5;

/// One palm: box `[x1, y1, x2, y2]`, score and keypoints, in input pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct Palm {
    /// Axis-aligned box.
    pub bbox: [f64; 4],
    /// Score in 0..1.
    pub score: f64,
    /// Keypoints (wrist centre, knuckles, thumb).
    pub points: [[f64; 2]; PALM_POINTS],
}

/// The number of anchors of a `iw` x `ih` input with layer strides `strides` (computed without
/// making them, to check a model's output against it first).
pub fn anchor_count(iw: u32, ih: u32, strides: &[u32]) -> u64 {
    strides
        .iter()
        .map(|&s| 2 * iw.div_ceil(s) as u64 * ih.div_ceil(s) as u64)
        .sum()
}

/// The anchor centres (input pixels) of a `iw` x `ih` input with layer strides `strides`.
pub fn anchors(iw: u32, ih: u32, strides: &[u32]) -> Vec<[f64; 2]> {
    let mut out = vec![];
    let mut i = 0;
    while i < strides.len() {
        let s = strides[i];
        let run = strides[i..].iter().take_while(|&&t| t == s).count();
        let (cw, ch) = (iw.div_ceil(s), ih.div_ceil(s));
        for y in 0..ch {
            for x in 0..cw {
                let c = [
                    (x as f64 + 0.5) / cw as f64 * iw as f64,
                    (y as f64 + 0.5) / ch as f64 * ih as f64,
                ];
                out.extend(std::iter::repeat_n(c, 2 * run));
            }
        }
        i += run;
    }
    out
}

/// The palms of one crop: `reg` the regressions (anchors x (4 + 2 x 7)), `scores` the logits
/// (anchors), `anchors` their centres; palms scoring under `min_score` are dropped, the rest
/// merged by weighted non-maximum suppression, best first. `model` names the file in errors.
#[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(score >= ..)` also rejects NaN
pub fn decode(
    reg: &[f32],
    scores: &[f32],
    anchors: &[[f64; 2]],
    min_score: f64,
    model: &str,
) -> Result<Vec<Palm>> {
    let per = 4 + 2 * PALM_POINTS;
    if scores.len() != anchors.len() || reg.len() != anchors.len() * per {
        return Err(Error::invalid(
            model,
            "palm outputs",
            format!(
                "{} anchors (the config's strides) x {per} regressions and x 1 score, found {} and {} values",
                anchors.len(),
                reg.len(),
                scores.len()
            ),
        ));
    }
    let mut found: Vec<Palm> = vec![];
    for ((r, &s), a) in reg.chunks_exact(per).zip(scores).zip(anchors) {
        let score = sigmoid(s as f64);
        if !(score >= min_score) || !r.iter().all(|v| v.is_finite()) {
            continue;
        }
        let (cx, cy) = (a[0] + r[0] as f64, a[1] + r[1] as f64);
        let (w, h) = (r[2] as f64, r[3] as f64);
        if !(w > 0.0 && h > 0.0) {
            continue;
        }
        let points =
            std::array::from_fn(|k| [a[0] + r[4 + 2 * k] as f64, a[1] + r[5 + 2 * k] as f64]);
        found.push(Palm {
            bbox: [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
            score,
            points,
        });
    }
    Ok(weighted_nms(found))
}

/// MediaPipe's weighted non-maximum suppression: the best remaining palm and every palm
/// overlapping it by more than [`NMS_IOU`] become one, their boxes and keypoints averaged with
/// the scores as weights, with the best one's score.
fn weighted_nms(mut palms: Vec<Palm>) -> Vec<Palm> {
    palms.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out = vec![];
    while let Some(best) = palms.first().cloned() {
        let (group, rest): (Vec<Palm>, Vec<Palm>) = palms
            .into_iter()
            .partition(|p| iou(&p.bbox, &best.bbox) > NMS_IOU || *p == best);
        let total: f64 = group.iter().map(|p| p.score).sum();
        let mut merged = Palm {
            bbox: [0.0; 4],
            score: best.score,
            points: [[0.0; 2]; PALM_POINTS],
        };
        for p in &group {
            let w = p.score / total;
            for (m, v) in merged.bbox.iter_mut().zip(&p.bbox) {
                *m += w * v;
            }
            for (m, v) in merged.points.iter_mut().zip(&p.points) {
                m[0] += w * v[0];
                m[1] += w * v[1];
            }
        }
        out.push(merged);
        palms = rest;
    }
    out
}

/// A palm found in the upright crop `search` of a `iw` x `ih` input, in the working space: the
/// wrist centre, the middle knuckle, the box's centre and its width and height.
pub struct WorkPalm {
    /// Wrist centre.
    pub wrist: Vector2<f64>,
    /// Middle-finger knuckle.
    pub knuckle: Vector2<f64>,
    /// Box centre.
    pub center: Vector2<f64>,
    /// Box width and height.
    pub size: Vector2<f64>,
    /// Score.
    pub score: f64,
}

impl WorkPalm {
    /// `p` (input pixels of the crop `search`) in the working space.
    pub fn new(p: &Palm, search: &Roi, iw: u32, ih: u32) -> WorkPalm {
        let at = |q: [f64; 2]| search.to_work(q[0], q[1], iw, ih);
        let c = [(p.bbox[0] + p.bbox[2]) / 2.0, (p.bbox[1] + p.bbox[3]) / 2.0];
        WorkPalm {
            wrist: at(p.points[WRIST]),
            knuckle: at(p.points[MIDDLE_KNUCKLE]),
            center: at(c),
            size: Vector2::new(
                (p.bbox[2] - p.bbox[0]) * search.size.x / iw as f64,
                (p.bbox[3] - p.bbox[1]) * search.size.y / ih as f64,
            ),
            score: p.score,
        }
    }

    /// The hand crop of this palm (module docs), at least `min_side` wide (a palm box cut
    /// short, at a frame's edge or half hidden, would crop the hand too tightly for the hand
    /// model).
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(norm > ..)` also rejects NaN
    pub fn hand_roi(&self, min_side: f64) -> Option<Roi> {
        let up = self.knuckle - self.wrist;
        if !(up.norm() > 0.5) {
            return None;
        }
        let center = self.center + up.normalize() * (HAND_SHIFT * self.size.y);
        let r = Roi::square_up(center, (HAND_SCALE * self.size.max()).max(min_side), up);
        r.is_valid().then_some(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn palm_detection_full_has_2016_anchors() {
        let a = anchors(192, 192, &[8, 16, 16, 16]);
        assert_eq!(a.len(), 2016);
        assert_eq!(anchor_count(192, 192, &[8, 16, 16, 16]), 2016);
        assert_eq!(anchor_count(100, 60, &[16, 32]), 2 * (7 * 4 + 4 * 2));
        assert_eq!(anchors(100, 60, &[16, 32]).len(), 2 * (7 * 4 + 4 * 2));
        // The first two share the first 8-pixel cell; the stride-16 grid starts at 1152, with
        // six anchors per cell.
        assert_eq!(a[0], [4.0, 4.0]);
        assert_eq!(a[1], [4.0, 4.0]);
        assert_eq!(a[2], [12.0, 4.0]);
        assert_eq!(a[2 * 24], [4.0, 12.0]);
        assert_eq!(a[1152], [8.0, 8.0]);
        assert_eq!(a[1157], [8.0, 8.0]);
        assert_eq!(a[1158], [24.0, 8.0]);
        assert_eq!(a[2015], [184.0, 184.0]);
    }

    #[test]
    fn regressions_are_relative_to_the_anchor_and_overlaps_merge() {
        let anchors = vec![[100.0, 50.0], [102.0, 50.0], [10.0, 10.0]];
        let per = 4 + 2 * PALM_POINTS;
        let mut reg = vec![0.0f32; 3 * per];
        // Anchor 0: a 40 x 20 box at (105, 45), wrist 10 px below the anchor, knuckle 10 above.
        reg[..4].copy_from_slice(&[5.0, -5.0, 40.0, 20.0]);
        reg[4..6].copy_from_slice(&[0.0, 10.0]);
        reg[8..10].copy_from_slice(&[0.0, -10.0]);
        // Anchor 1: the same box, 2 px to the right (one palm, seen twice).
        reg[per..per + 4].copy_from_slice(&[5.0, -5.0, 40.0, 20.0]);
        reg[per + 4..per + 6].copy_from_slice(&[0.0, 10.0]);
        // Anchor 2: below the threshold.
        reg[2 * per..2 * per + 4].copy_from_slice(&[0.0, 0.0, 8.0, 8.0]);
        let logit = |p: f64| (p / (1.0 - p)).ln() as f32;
        let scores = [logit(0.9), logit(0.6), logit(0.3)];
        let palms = decode(&reg, &scores, &anchors, 0.5, "palm.onnx").unwrap();
        assert_eq!(palms.len(), 1);
        let p = &palms[0];
        assert!((p.score - 0.9).abs() < 1e-6);
        // Weighted 0.9 : 0.6, the second box 2 px to the right.
        let dx = 2.0 * 0.6 / 1.5;
        let want = [85.0 + dx, 35.0, 125.0 + dx, 55.0];
        for (a, b) in p.bbox.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{:?}", p.bbox);
        }
        assert!((p.points[WRIST][1] - 60.0).abs() < 1e-9);
        // The hand crop: fingers up (knuckle above the wrist), 2.6 x 40 wide, shifted 10 px
        // up from the box centre.
        let search = Roi::square_up(Vector2::new(96.0, 96.0), 192.0, Vector2::new(0.0, -1.0));
        let wp = WorkPalm::new(&palms[0], &search, 192, 192);
        let r = wp.hand_roi(0.0).unwrap();
        assert_eq!(wp.hand_roi(150.0).unwrap().size.x, 150.0);
        assert!((r.size.x - 104.0).abs() < 1e-9);
        assert!(
            (r.center.y - 35.0).abs() < 1e-9 && r.rotation.abs() < 1e-9,
            "{r:?}"
        );
        let e = decode(&reg[..per], &scores, &anchors, 0.5, "palm.onnx").unwrap_err();
        assert!(e.to_string().contains("palm.onnx"), "{e}");
    }
}
