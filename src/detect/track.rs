//! Where the next crop goes: MediaPipe's pose region of interest from its auxiliary
//! landmarks, a hand's square from the body's wrist and hand points or from the hand's own
//! landmarks, and a person box from confident keypoints.

use nalgebra::Vector2;

use super::crop::Roi;

/// MediaPipe pose ROI side over |aux34 - aux33|.
pub const POSE_ROI_SCALE: f64 = 2.5;
/// Hand ROI side over the wrist-to-knuckles distance (BlazePose's wrist to the mean of its
/// index and pinky points), when placed from the body.
pub const HAND_FROM_BODY_SCALE: f64 = 3.2;
/// Hand ROI centre along wrist -> knuckles, in units of that distance.
pub const HAND_FROM_BODY_SHIFT: f64 = 0.9;
/// Hand ROI side over the hand landmarks' extent (MediaPipe's landmarks-to-ROI rule).
pub const HAND_FROM_LANDMARKS_SCALE: f64 = 2.0;
/// Hand ROI centre shift towards the fingers, over the side.
pub const HAND_FROM_LANDMARKS_SHIFT: f64 = 0.1;

/// The palm detector's search square: its centre this many forearms (elbow to wrist) beyond
/// the wrist ...
pub const PALM_SEARCH_SHIFT: f64 = 0.35;
/// ... and its side this many forearms (the hand, about 0.75 forearms from wrist to fingertip,
/// in any direction from the wrist, fills about a third of it, as the palm detector's training
/// images hold hands).
pub const PALM_SEARCH_SCALE: f64 = 2.2;
/// A hand crop from a palm is at least this many forearms wide (a hand is about 0.75 forearms
/// from wrist to fingertip).
pub const HAND_MIN_SIDE: f64 = 0.9;
/// A palm belongs to the arm when its wrist lies within this many forearms of the body's wrist.
pub const PALM_WRIST_REACH: f64 = 0.75;

fn v(p: &[f64; 3]) -> Vector2<f64> {
    Vector2::new(p[0], p[1])
}

/// The pose ROI of MediaPipe landmarks (working space; 39 points, aux 33 and 34).
pub fn pose_roi(l: &[[f64; 3]]) -> Option<Roi> {
    let (c, s) = (v(&l[33]), v(&l[34]));
    let d = s - c;
    let r = Roi::square_up(c, POSE_ROI_SCALE * d.norm(), d);
    (r.is_valid() && d.norm() > 1.0).then_some(r)
}

/// The ROI of one hand from BlazePose landmarks (working space): `left` the person's left.
pub fn hand_roi_from_body(l: &[[f64; 3]], left: bool) -> Option<Roi> {
    let (w, p, i) = if left { (15, 17, 19) } else { (16, 18, 20) };
    let wrist = v(&l[w]);
    let d = (v(&l[p]) + v(&l[i])) / 2.0 - wrist;
    let r = Roi::square_up(
        wrist + d * HAND_FROM_BODY_SHIFT,
        HAND_FROM_BODY_SCALE * d.norm(),
        d,
    );
    (r.is_valid() && d.norm() > 0.5).then_some(r)
}

/// The palm detector's upright search square about a wrist (working space) from the arm's
/// elbow and wrist.
pub fn palm_search_roi(elbow: &[f64; 3], wrist: &[f64; 3]) -> Option<Roi> {
    let f = v(wrist) - v(elbow);
    let r = Roi::square_up(
        v(wrist) + f * PALM_SEARCH_SHIFT,
        PALM_SEARCH_SCALE * f.norm(),
        Vector2::new(0.0, -1.0),
    );
    (r.is_valid() && f.norm() > 2.0).then_some(r)
}

/// The ROI of a hand from its 21 landmarks (working space): rotated so that the wrist (0) to
/// middle-finger knuckle (9) points up, the side twice the landmarks' extent in that frame,
/// shifted towards the fingers.
pub fn hand_roi_from_landmarks(l: &[[f64; 3]]) -> Option<Roi> {
    let up = v(&l[9]) - v(&l[0]);
    if up.norm() < 0.5 {
        return None;
    }
    let a = up.normalize();
    // Crop axes: x = (-a.y, a.x) rotated from up, y = -a (down).
    let (ax, ay) = (Vector2::new(-a.y, a.x), -a);
    let (mut lo, mut hi) = (
        Vector2::repeat(f64::INFINITY),
        Vector2::repeat(f64::NEG_INFINITY),
    );
    for p in l {
        let q = v(p);
        let c = Vector2::new(q.dot(&ax), q.dot(&ay));
        lo = lo.inf(&c);
        hi = hi.sup(&c);
    }
    let mid = (lo + hi) / 2.0;
    let side = HAND_FROM_LANDMARKS_SCALE * (hi - lo).max();
    let center = ax * mid.x + ay * mid.y + a * (HAND_FROM_LANDMARKS_SHIFT * side);
    let r = Roi::square_up(center, side, up);
    r.is_valid().then_some(r)
}

/// The box `[x0, y0, x1, y1]` of the keypoints with confidence above `min_conf`, when at
/// least three are.
pub fn keypoint_box(points: &[[f64; 3]], min_conf: f64) -> Option<[f64; 4]> {
    let good: Vec<&[f64; 3]> = points.iter().filter(|p| p[2] > min_conf).collect();
    if good.len() < 3 {
        return None;
    }
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in good {
        b = [
            b[0].min(p[0]),
            b[1].min(p[1]),
            b[2].max(p[0]),
            b[3].max(p[1]),
        ];
    }
    (b.iter().all(|x| x.is_finite()) && b[2] > b[0] && b[3] > b[1]).then_some(b)
}

/// Intersection over union of two boxes `[x0, y0, x1, y1]`.
pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pose_roi_puts_aux34_straight_above_aux33() {
        let mut l = vec![[0.0; 3]; 39];
        l[33] = [100.0, 200.0, 1.0];
        l[34] = [140.0, 170.0, 1.0]; // 50 px away, up and to the right
        let r = pose_roi(&l).unwrap();
        assert!((r.size.x - 125.0).abs() < 1e-9);
        let a = r.from_work(v(&l[34]), 256, 256);
        assert!((a.x - 128.0).abs() < 1e-9 && (a.y - (128.0 - 50.0 / 125.0 * 256.0)).abs() < 1e-9);
    }

    #[test]
    fn a_hand_roi_from_landmarks_holds_the_hand() {
        // A hand pointing right: wrist at (0, 0), knuckles at x = 40, fingertips at x = 80.
        let l: Vec<[f64; 3]> = (0..21)
            .map(|i| {
                let x = if i == 0 {
                    0.0
                } else {
                    40.0 + 40.0 * ((i - 1) % 4) as f64 / 3.0
                };
                [x, (i as f64 - 10.0) * 2.0, 1.0]
            })
            .collect();
        let r = hand_roi_from_landmarks(&l).unwrap();
        for p in &l {
            let q = r.from_work(v(p), 224, 224);
            assert!(
                q.x > 0.0 && q.x < 224.0 && q.y > 0.0 && q.y < 224.0,
                "{q:?}"
            );
        }
        // Fingers point up in the crop.
        let tip = r.from_work(Vector2::new(80.0, 0.0), 224, 224);
        let wrist = r.from_work(Vector2::new(0.0, 0.0), 224, 224);
        assert!(tip.y < wrist.y);
    }
}
