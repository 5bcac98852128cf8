//! Decoding model outputs into keypoints (input pixels, confidence) and mapping each model's
//! keypoint order into the 67-point layout.

use super::config::{Order, OutputKind};
use super::runtime::Output;
use crate::error::{Error, Result};
use crate::io::keypoint_layout::BodyLayout;
use crate::model::skeleton::kp;
use crate::model::skeleton::NUM_KEYPOINTS;

/// One crop's decoded keypoints, in the model's order: (x, y) in input pixel coordinates
/// (centres at i + 0.5) and a confidence in 0..1.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded {
    /// Keypoints.
    pub points: Vec<[f64; 3]>,
    /// Whether the model sees its target at all (MediaPipe's presence; 1 for the others).
    pub presence: f64,
    /// A detector's boxes: x1, y1, x2, y2 (input pixels), score; best first.
    pub boxes: Vec<[f64; 5]>,
    /// A palm detector's palms, best first.
    pub palms: Vec<super::palm::Palm>,
}

/// Landmarks of MediaPipe's pose model (33 BlazePose points and 6 auxiliary ones).
pub const MEDIAPIPE_POSE_POINTS: usize = 39;

/// The logistic function.
pub(super) fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// A score that may be a logit: as it is when already in 0..1, else through the sigmoid.
fn probability(x: f64) -> f64 {
    if (0.0..=1.0).contains(&x) {
        x
    } else {
        sigmoid(x)
    }
}

/// Splits batch item `b` of `o` (batch first) as `per` values.
fn item<'a>(o: &'a Output, b: usize, per: usize, what: &str, model: &str) -> Result<&'a [f32]> {
    let n = o.shape.first().copied().unwrap_or(0);
    if b >= n || o.data.len() < n * per || o.data.len() % n.max(1) != 0 {
        return Err(Error::invalid(
            model,
            what,
            format!(
                "{per} values per batch item for {} items, found shape {:?}",
                b + 1,
                o.shape
            ),
        ));
    }
    let stride = o.data.len() / n;
    Ok(&o.data[b * stride..b * stride + per])
}

/// Decodes batch item `b` of `outputs` (in [`OutputKind::names`] order) of a model whose input
/// is `iw` x `ih`; `model` names the file in errors.
pub fn decode(
    kind: &OutputKind,
    outputs: &[Output],
    b: usize,
    iw: u32,
    ih: u32,
    model: &str,
) -> Result<Decoded> {
    match kind {
        OutputKind::MediapipePose { .. } => {
            let l = item(
                &outputs[0],
                b,
                MEDIAPIPE_POSE_POINTS * 5,
                "landmarks",
                model,
            )?;
            let presence = probability(item(&outputs[1], b, 1, "presence", model)?[0] as f64);
            let points = l
                .chunks_exact(5)
                .map(|v| [v[0] as f64, v[1] as f64, sigmoid(v[3] as f64)])
                .collect();
            Ok(Decoded {
                points,
                presence,
                boxes: vec![],
                palms: vec![],
            })
        }
        OutputKind::MediapipeHand { .. } => {
            let l = item(&outputs[0], b, 21 * 3, "landmarks", model)?;
            let presence = probability(item(&outputs[1], b, 1, "presence", model)?[0] as f64);
            let points = l
                .chunks_exact(3)
                .map(|v| [v[0] as f64, v[1] as f64, presence])
                .collect();
            Ok(Decoded {
                points,
                presence,
                boxes: vec![],
                palms: vec![],
            })
        }
        OutputKind::Heatmap { order, .. } => {
            let o = &outputs[0];
            let [_, k, h, w] = o.shape[..] else {
                return Err(Error::invalid(
                    model,
                    "heatmaps",
                    format!("shape (N, K, h, w), found {:?}", o.shape),
                ));
            };
            check_count(*order, k, model)?;
            let hm = item(o, b, k * h * w, "heatmaps", model)?;
            let (sx, sy) = (iw as f64 / w as f64, ih as f64 / h as f64);
            let points = hm
                .chunks_exact(h * w)
                .map(|m| {
                    let (x, y, v) = heatmap_peak(m, w, h);
                    // mmpose's heatmap codec: heatmap cell j is input pixel j * stride in
                    // integer-centre coordinates.
                    [x * sx + 0.5, y * sy + 0.5, (v as f64).clamp(0.0, 1.0)]
                })
                .collect();
            Ok(Decoded {
                points,
                presence: 1.0,
                boxes: vec![],
                palms: vec![],
            })
        }
        OutputKind::Boxes {
            min_score, class, ..
        } => {
            let o = &outputs[0];
            // (M, 5|6) for a batch of one, or (N, M, 5|6).
            let (n, m, w) = match o.shape[..] {
                [m, w] => (1, m, w),
                [n, m, w] => (n, m, w),
                _ => (0, 0, 0),
            };
            if !(w == 5 || w == 6) || b >= n || o.data.len() != n * m * w {
                return Err(Error::invalid(
                    model,
                    "boxes",
                    format!(
                        "(N, M, 5 or 6) or (M, 5 or 6) values for batch item {b}, found shape {:?}",
                        o.shape
                    ),
                ));
            }
            let mut boxes: Vec<[f64; 5]> = o.data[b * m * w..(b + 1) * m * w]
                .chunks_exact(w)
                .filter(|r| r.iter().all(|v| v.is_finite()))
                .filter(|r| (r[4] as f64) >= *min_score)
                .filter(|r| class.is_none_or(|c| w == 6 && r[5].round() as i64 == c as i64))
                .filter(|r| r[2] > r[0] && r[3] > r[1])
                .map(|r| {
                    [
                        r[0] as f64,
                        r[1] as f64,
                        r[2] as f64,
                        r[3] as f64,
                        r[4] as f64,
                    ]
                })
                .collect();
            boxes.sort_by(|a, b| b[4].total_cmp(&a[4]));
            Ok(Decoded {
                points: vec![],
                presence: boxes.first().map_or(0.0, |b| b[4]),
                boxes,
                palms: vec![],
            })
        }
        OutputKind::MediapipePalm {
            min_score, strides, ..
        } => {
            let count = super::palm::anchor_count(iw, ih, strides);
            let per = 4 + 2 * super::palm::PALM_POINTS;
            let (reg, sc) = (&outputs[0], &outputs[1]);
            if reg.shape.len() != 3 || reg.shape[1] as u64 != count || reg.shape[2] != per {
                return Err(Error::invalid(
                    model,
                    "palm regressions",
                    format!(
                        "(N, {count}, {per}) for a {iw} x {ih} input with strides {strides:?}, found {:?}",
                        reg.shape
                    ),
                ));
            }
            // Only now made: as many as the model's output holds.
            let anchors = super::palm::anchors(iw, ih, strides);
            let palms = super::palm::decode(
                item(reg, b, anchors.len() * per, "palm regressions", model)?,
                item(sc, b, anchors.len(), "palm scores", model)?,
                &anchors,
                *min_score,
                model,
            )?;
            Ok(Decoded {
                points: vec![],
                presence: palms.first().map_or(0.0, |p| p.score),
                boxes: vec![],
                palms,
            })
        }
        OutputKind::Simcc { split, order, .. } => {
            let (ox, oy) = (&outputs[0], &outputs[1]);
            let (Some(&kx), Some(&ky)) = (ox.shape.get(1), oy.shape.get(1)) else {
                return Err(Error::invalid(model, "simcc", "outputs (N, K, bins)"));
            };
            let (bx, by) = (
                ox.shape.get(2).copied().unwrap_or(0),
                oy.shape.get(2).copied().unwrap_or(0),
            );
            if kx != ky || bx == 0 || by == 0 || ox.shape.len() != 3 || oy.shape.len() != 3 {
                return Err(Error::invalid(
                    model,
                    "simcc",
                    format!(
                        "simcc_x (N, K, bins) and simcc_y (N, K, bins) with one K, found {:?} and {:?}",
                        ox.shape, oy.shape
                    ),
                ));
            }
            check_count(*order, kx, model)?;
            let (xs, ys) = (
                item(ox, b, kx * bx, "simcc_x", model)?,
                item(oy, b, ky * by, "simcc_y", model)?,
            );
            let points = xs
                .chunks_exact(bx)
                .zip(ys.chunks_exact(by))
                .map(|(vx, vy)| {
                    let (ix, mx) = argmax(vx);
                    let (iy, my) = argmax(vy);
                    // Integer-centre coordinates, as rtmlib decodes them.
                    [
                        ix as f64 / split + 0.5,
                        iy as f64 / split + 0.5,
                        (mx.min(my) as f64).clamp(0.0, 1.0),
                    ]
                })
                .collect();
            Ok(Decoded {
                points,
                presence: 1.0,
                boxes: vec![],
                palms: vec![],
            })
        }
    }
}

fn check_count(order: Order, k: usize, model: &str) -> Result<()> {
    let want = match order {
        Order::Coco17 => 17,
        Order::Wholebody133 => 133,
    };
    if k != want {
        return Err(Error::invalid(
            model,
            "keypoints",
            format!("{want} keypoints for order {order:?}, the output has {k}"),
        ));
    }
    Ok(())
}

fn argmax(v: &[f32]) -> (usize, f32) {
    v.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |(bi, bv), (i, &x)| {
            if x > bv {
                (i, x)
            } else {
                (bi, bv)
            }
        })
}

/// The peak of a `w` x `h` heatmap: the argmax refined to sub-cell accuracy by a parabola
/// through it and its neighbours along each axis; (x, y) in cell units, and the peak value.
pub fn heatmap_peak(m: &[f32], w: usize, h: usize) -> (f64, f64, f32) {
    let (i, v) = argmax(m);
    let (x, y) = (i % w, i / w);
    let at = |x: usize, y: usize| m[y * w + x] as f64;
    let offset = |l: f64, c: f64, r: f64| {
        let d = l - 2.0 * c + r;
        if d < -1e-12 {
            (0.5 * (l - r) / d).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let dx = if x > 0 && x + 1 < w {
        offset(at(x - 1, y), at(x, y), at(x + 1, y))
    } else {
        0.0
    };
    let dy = if y > 0 && y + 1 < h {
        offset(at(x, y - 1), at(x, y), at(x, y + 1))
    } else {
        0.0
    };
    (x as f64 + dx, y as f64 + dy, v)
}

/// BODY_25 slot of each COCO-17 keypoint (spec/method.md).
pub const COCO17_TO_BODY25: [usize; 17] =
    [0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11];

/// A midpoint keypoint: the mean position, the lower confidence.
fn midpoint(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0, a[2].min(b[2])]
}

/// The 67-point body of BlazePose-33 landmarks (frame pixels) as take.json's `blazepose33`
/// layout maps them ([`BodyLayout::Blazepose33`]: nose, eyes, ears, the limbs, heels, foot tips as
/// big toes), plus Neck and MidHip as the midpoints of the shoulders and of the hips; hands empty.
pub fn blazepose_to_67(p: &[[f64; 3]]) -> [[f64; 3]; NUM_KEYPOINTS] {
    let mut k = [[0.0; 3]; NUM_KEYPOINTS];
    let map = BodyLayout::Blazepose33.to_67().expect("a remapped layout");
    for (b, slot) in map.iter().enumerate() {
        if let Some(slot) = slot {
            k[*slot] = p[b];
        }
    }
    k[kp::NECK] = midpoint(p[11], p[12]);
    k[kp::MID_HIP] = midpoint(p[23], p[24]);
    k
}

/// The 67-point layout of COCO-17 or WholeBody-133 keypoints (frame pixels); Neck and MidHip
/// stay empty, as spec/method.md has them.
pub fn order_to_67(order: Order, p: &[[f64; 3]]) -> [[f64; 3]; NUM_KEYPOINTS] {
    let mut k = [[0.0; 3]; NUM_KEYPOINTS];
    for (i, &slot) in COCO17_TO_BODY25.iter().enumerate() {
        k[slot] = p[i];
    }
    if order == Order::Wholebody133 {
        // Feet 17..22 are BODY_25's 19..24 in the same order; hands 91.. and 112...
        k[19..25].copy_from_slice(&p[17..23]);
        k[kp::LEFT_HAND..kp::LEFT_HAND + 21].copy_from_slice(&p[91..112]);
        k[kp::RIGHT_HAND..kp::RIGHT_HAND + 21].copy_from_slice(&p[112..133]);
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_heatmap_peak_between_cells_is_found_to_a_fraction_of_a_cell() {
        let (w, h) = (48, 64);
        let (px, py) = (20.3, 31.7);
        let m: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                (-((x - px).powi(2) + (y - py).powi(2)) / (2.0 * 2.0f64.powi(2))).exp() as f32
            })
            .collect();
        let (x, y, v) = heatmap_peak(&m, w, h);
        assert!((x - px).abs() < 0.05 && (y - py).abs() < 0.05, "{x} {y}");
        assert!(v > 0.9);
    }

    #[test]
    fn simcc_decodes_argmax_over_the_split() {
        let mut x = vec![0.0f32; 17 * 384];
        let mut y = vec![0.0f32; 17 * 512];
        for k in 0..17 {
            x[k * 384 + 2 * k + 10] = 0.8;
            y[k * 512 + 3 * k + 20] = 0.6;
        }
        let outs = [
            Output {
                shape: vec![1, 17, 384],
                data: x,
            },
            Output {
                shape: vec![1, 17, 512],
                data: y,
            },
        ];
        let kind = OutputKind::Simcc {
            x: "simcc_x".into(),
            y: "simcc_y".into(),
            split: 2.0,
            order: Order::Coco17,
        };
        let d = decode(&kind, &outs, 0, 192, 256, "m.onnx").unwrap();
        let p = d.points[3];
        assert_eq!(
            [p[0], p[1]],
            [(6.0 + 10.0) / 2.0 + 0.5, (9.0 + 20.0) / 2.0 + 0.5]
        );
        assert!((p[2] - 0.6).abs() < 1e-6);
        // The wrong keypoint count for the order is an error naming the model.
        let bad = OutputKind::Simcc {
            x: "simcc_x".into(),
            y: "simcc_y".into(),
            split: 2.0,
            order: Order::Wholebody133,
        };
        let e = decode(&bad, &outs, 0, 192, 256, "m.onnx")
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.onnx") && e.contains("133"), "{e}");
    }

    #[test]
    fn boxes_are_filtered_by_score_and_class_best_first() {
        let kind = OutputKind::Boxes {
            output: "boxes".into(),
            min_score: 0.5,
            class: Some(0),
        };
        #[rustfmt::skip]
        let data = vec![
            0.0, 0.0, 10.0, 10.0, 0.625, 0.0, // kept
            5.0, 5.0, 20.0, 30.0, 0.875, 0.0, // kept, best
            1.0, 1.0, 2.0, 2.0, 0.95, 3.0,  // another class
            1.0, 1.0, 2.0, 2.0, 0.4, 0.0,   // below the score
            9.0, 9.0, 1.0, 1.0, 0.99, 0.0,  // empty box
        ];
        let two_d = [Output {
            shape: vec![5, 6],
            data: data.clone(),
        }];
        let d = decode(&kind, &two_d, 0, 320, 320, "det.onnx").unwrap();
        assert_eq!(
            d.boxes,
            vec![[5.0, 5.0, 20.0, 30.0, 0.875], [0.0, 0.0, 10.0, 10.0, 0.625]]
        );
        assert_eq!(d.presence, 0.875);
        let three_d = [Output {
            shape: vec![1, 5, 6],
            data,
        }];
        assert_eq!(
            decode(&kind, &three_d, 0, 320, 320, "det.onnx")
                .unwrap()
                .boxes,
            d.boxes
        );
        let e = decode(&kind, &three_d, 1, 320, 320, "det.onnx")
            .unwrap_err()
            .to_string();
        assert!(e.contains("det.onnx"), "{e}");
    }

    #[test]
    fn orders_fill_the_67_layout() {
        let p: Vec<[f64; 3]> = (0..133).map(|i| [i as f64, 0.0, 1.0]).collect();
        let k = order_to_67(Order::Wholebody133, &p);
        assert_eq!(k[kp::R_SHOULDER][0], 6.0);
        assert_eq!(k[kp::L_HIP][0], 11.0);
        assert_eq!(k[19][0], 17.0);
        assert_eq!(k[kp::LEFT_HAND][0], 91.0);
        assert_eq!(k[kp::RIGHT_HAND + 20][0], 132.0);
        assert_eq!(k[kp::NECK][2], 0.0);
        let b: Vec<[f64; 3]> = (0..39)
            .map(|i| [i as f64, 1.0, 0.5 + i as f64 / 100.0])
            .collect();
        let k = blazepose_to_67(&b);
        assert_eq!(k[kp::R_WRIST][0], 16.0);
        assert_eq!(k[kp::L_EAR][0], 7.0);
        assert_eq!(k[kp::NECK], [11.5, 1.0, 0.61]);
        assert_eq!(k[20], [0.0; 3]);
    }
}
