//! OpenPose-style keypoint JSON, one file per frame and view, into the 67-point layout.
//!
//! Two layouts are read (`version`, face and 3D keys are ignored):
//! - standard OpenPose: `pose_keypoints_2d` with 25 x 3 = 75 values (BODY_25),
//!   `hand_left_keypoints_2d` and `hand_right_keypoints_2d` with 21 x 3 = 63 values each;
//!   missing or empty arrays are missing keypoints;
//! - Ego-Exo4D-HM: `pose_keypoints_2d` with all 67 x 3 = 201 values (hand arrays then ignored);
//! - OpenPose's COCO model: `pose_keypoints_2d` with 18 x 3 = 54 values (no MidHip, no feet),
//!   mapped into BODY_25, with the hand arrays as in the standard layout.
//!
//! Confidence policy: a confidence that is NaN, null or infinite becomes 0; one outside [0, 1] is
//! clamped into it; both are counted (see [`read_people`]). A point whose final
//! confidence is 0 is stored as (0, 0, 0). Coordinates must be finite where the confidence is
//! positive (an error otherwise); negative coordinates are legal.

use crate::error::{Error, Result};
use crate::io::json::{parse_json, write_json, At};
use crate::model::skeleton::{kp, NUM_KEYPOINTS};
use serde_json::{json, Value};
use std::path::Path;

/// BODY_25 index of each keypoint of OpenPose's 18-point COCO model (nose, neck, right arm,
/// left arm, right leg, left leg, eyes, ears).
const COCO18_TO_BODY25: [usize; 18] = [
    0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18,
];

/// One person's (or one frame's) keypoints: (x, y, confidence) in the 67-point layout.
pub type Keypoints67 = [[f64; 3]; NUM_KEYPOINTS];

/// No keypoints: every confidence 0.
pub const EMPTY: Keypoints67 = [[0.0; 3]; NUM_KEYPOINTS];

/// Which person to keep when a file holds several.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PersonSelect {
    /// The person with the highest mean confidence over all 67 keypoints.
    #[default]
    HighestConfidence,
    /// The person at this index of `people` (missing if there are fewer).
    Index(usize),
    /// The person whose confidence-weighted body centroid (BODY_25 keypoints with conf > 0) is
    /// nearest this pixel; people without confident body keypoints come last.
    Nearest([f64; 2]),
    /// The camera wearer: per view and frame, the person whose head is nearest the Aria head
    /// projected into the view (the paper's wearer test, made robust: [`crate::select::head`]).
    /// Needs a head track; see [`crate::select::head::HeadHint`] for frames without one.
    Head,
}

/// The layout to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// BODY_25 plus two hand arrays.
    Standard,
    /// All 67 points in `pose_keypoints_2d`.
    Hm67,
}

/// Reads `len`/3 points from `key` of person `p` into `out`; empty or missing arrays leave zeros.
fn read_block(
    p: At,
    key: &str,
    lens: &[usize],
    out: &mut [[f64; 3]],
    sanitized: &mut usize,
) -> Result<()> {
    p.opt(key, |a| {
        let items = a.arr()?;
        if items.is_empty() {
            return Ok(());
        }
        if !lens.contains(&items.len()) {
            let want: Vec<String> = lens.iter().map(|n| n.to_string()).collect();
            return Err(a.err(format!(
                "{} values (x, y, confidence per point), found {}",
                want.join(" or "),
                items.len()
            )));
        }
        let mut vals = vec![0.0; items.len()];
        a.each_item(|i, v| {
            vals[i] = v.f64_or_nan()?;
            Ok(())
        })?;
        for (i, (pt, v)) in out.iter_mut().zip(vals.chunks_exact(3)).enumerate() {
            let mut c = v[2];
            if !c.is_finite() {
                c = 0.0;
                *sanitized += 1;
            } else if !(0.0..=1.0).contains(&c) {
                c = c.clamp(0.0, 1.0);
                *sanitized += 1;
            }
            if c == 0.0 {
                *pt = [0.0; 3];
            } else if v[0].is_finite() && v[1].is_finite() {
                *pt = [v[0], v[1], c];
            } else {
                return Err(a.err(format!(
                    "finite x and y where the confidence is positive, found ({}, {}) at point {i}",
                    v[0], v[1]
                )));
            }
        }
        Ok(())
    })?;
    Ok(())
}

fn read_person(p: At, sanitized: &mut usize) -> Result<Keypoints67> {
    let mut k = EMPTY;
    let pose_len = p
        .opt("pose_keypoints_2d", |a| Ok(a.arr()?.len()))?
        .unwrap_or(0);
    if pose_len == 3 * NUM_KEYPOINTS {
        read_block(p, "pose_keypoints_2d", &[201], &mut k, sanitized)?;
    } else {
        if pose_len == 3 * COCO18_TO_BODY25.len() {
            let mut coco = [[0.0; 3]; 18];
            read_block(p, "pose_keypoints_2d", &[54], &mut coco, sanitized)?;
            for (c, &b) in coco.iter().zip(&COCO18_TO_BODY25) {
                k[b] = *c;
            }
        } else {
            read_block(
                p,
                "pose_keypoints_2d",
                &[75, 54, 201],
                &mut k[..25],
                sanitized,
            )?;
        }
        read_block(
            p,
            "hand_left_keypoints_2d",
            &[63],
            &mut k[kp::LEFT_HAND..kp::LEFT_HAND + 21],
            sanitized,
        )?;
        read_block(
            p,
            "hand_right_keypoints_2d",
            &[63],
            &mut k[kp::RIGHT_HAND..kp::RIGHT_HAND + 21],
            sanitized,
        )?;
    }
    Ok(k)
}

/// Parses every person of an OpenPose JSON text; `file` names it in errors.
pub fn parse_people(text: &str, file: &str) -> Result<(Vec<Keypoints67>, usize)> {
    let v = parse_json(text, file)?;
    let root = At::root(file, &v);
    let mut people = vec![];
    let mut sanitized = 0;
    root.key("people", |l| {
        l.each_item(|_, p| {
            people.push(read_person(p, &mut sanitized)?);
            Ok(())
        })
    })?;
    Ok((people, sanitized))
}

/// Reads every person of one frame file, and the number of confidences fixed.
pub fn read_people(path: impl AsRef<Path>) -> Result<(Vec<Keypoints67>, usize)> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_people(&text, &path.display().to_string())
}

/// The file name of frame `frame` (0-based): `%06d_keypoints.json`.
pub fn frame_file_name(frame: usize) -> String {
    format!("{frame:06}_keypoints.json")
}

/// The frame index of a `<digits>_keypoints.json` name.
pub fn parse_frame_file_name(name: &str) -> Option<usize> {
    let digits = name.strip_suffix("_keypoints.json")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// A view's keypoint sequence read from a folder.
#[derive(Clone, Debug, PartialEq)]
pub struct KeypointSequence {
    /// Per frame, every person in its file (none for a missing file).
    pub people: Vec<Vec<Keypoints67>>,
    /// Frames without a file.
    pub missing: usize,
    /// Frames whose file had more than one person.
    pub multi_person: usize,
    /// Confidences fixed (NaN or outside [0, 1]), over all files.
    pub sanitized: usize,
    /// Files whose index is at or past `frames` (ignored).
    pub beyond: usize,
}

/// The frame indices of the `%06d_keypoints.json` files in `dir`, ascending.
pub fn list_frames(dir: impl AsRef<Path>) -> Result<Vec<usize>> {
    let dir = dir.as_ref();
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = vec![];
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, e))?;
        if let Some(i) = e.file_name().to_str().and_then(parse_frame_file_name) {
            out.push(i);
        }
    }
    out.sort_unstable();
    Ok(out)
}

/// Every person of every frame file of `dir`, frames `0..frames` (default: up to the largest
/// file index); a missing file is a frame with nobody.
pub fn read_dir(dir: impl AsRef<Path>, frames: Option<usize>) -> Result<KeypointSequence> {
    let dir = dir.as_ref();
    let present = list_frames(dir)?;
    let n = frames.unwrap_or_else(|| present.last().map_or(0, |&i| i + 1));
    let mut seq = KeypointSequence {
        people: vec![Vec::new(); n],
        missing: n,
        multi_person: 0,
        sanitized: 0,
        beyond: 0,
    };
    for i in present {
        if i >= n {
            seq.beyond += 1;
            continue;
        }
        let (people, sanitized) = read_people(dir.join(frame_file_name(i)))?;
        seq.multi_person += usize::from(people.len() > 1);
        seq.sanitized += sanitized;
        seq.missing -= 1;
        seq.people[i] = people;
    }
    Ok(seq)
}

fn flat(points: &[[f64; 3]]) -> Vec<f64> {
    points.iter().flatten().copied().collect()
}

/// The JSON of one frame with `people` in `layout`.
pub fn to_json(people: &[Keypoints67], layout: Layout) -> Value {
    let people: Vec<Value> = people
        .iter()
        .map(|k| match layout {
            Layout::Hm67 => json!({ "person_id": [-1], "pose_keypoints_2d": flat(k) }),
            Layout::Standard => json!({
                "person_id": [-1],
                "pose_keypoints_2d": flat(&k[..25]),
                "face_keypoints_2d": [],
                "hand_left_keypoints_2d": flat(&k[kp::LEFT_HAND..kp::LEFT_HAND + 21]),
                "hand_right_keypoints_2d": flat(&k[kp::RIGHT_HAND..kp::RIGHT_HAND + 21]),
            }),
        })
        .collect();
    json!({ "version": 1.3, "people": people })
}

/// Writes one frame file with `people` (an empty slice writes `"people": []`).
pub fn write_frame(path: impl AsRef<Path>, people: &[Keypoints67], layout: Layout) -> Result<()> {
    write_json(path, &to_json(people, layout), false)
}

/// Writes `dir/%06d_keypoints.json` for every frame: one person, or none where every
/// confidence is 0.
pub fn write_dir(dir: impl AsRef<Path>, frames: &[Keypoints67], layout: Layout) -> Result<()> {
    let dir = dir.as_ref();
    for (i, k) in frames.iter().enumerate() {
        let people: &[Keypoints67] = if k.iter().all(|p| p[2] == 0.0) {
            &[]
        } else {
            std::slice::from_ref(k)
        };
        write_frame(dir.join(frame_file_name(i)), people, layout)?;
    }
    Ok(())
}
