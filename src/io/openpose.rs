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

/// Why a block of values cannot be used.
enum BlockError {
    /// Not one of the expected lengths.
    Length(usize),
    /// A non-finite coordinate at a point with positive confidence: (point, x, y).
    Coordinate(usize, f64, f64),
}

impl BlockError {
    fn message(&self, lens: &[usize]) -> String {
        match self {
            BlockError::Length(n) => {
                let want: Vec<String> = lens.iter().map(|n| n.to_string()).collect();
                format!(
                    "{} values (x, y, confidence per point), found {n}",
                    want.join(" or ")
                )
            }
            BlockError::Coordinate(i, x, y) => format!(
                "finite x and y where the confidence is positive, found ({x}, {y}) at point {i}"
            ),
        }
    }
}

/// Stores `vals` ((x, y, confidence) triples; NaN for null) into `out` under the confidence
/// policy; an empty block leaves zeros.
fn fill_block(
    vals: &[f64],
    lens: &[usize],
    out: &mut [[f64; 3]],
    sanitized: &mut usize,
) -> std::result::Result<(), BlockError> {
    if vals.is_empty() {
        return Ok(());
    }
    if !lens.contains(&vals.len()) {
        return Err(BlockError::Length(vals.len()));
    }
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
            return Err(BlockError::Coordinate(i, v[0], v[1]));
        }
    }
    Ok(())
}

/// The three arrays of one person, as values (NaN for null); absent arrays are empty.
#[derive(Default)]
struct Blocks {
    pose: Vec<f64>,
    left: Vec<f64>,
    right: Vec<f64>,
}

/// One person in the 67-point layout from its arrays (the layouts of the module docs).
fn person_from(
    b: &Blocks,
    sanitized: &mut usize,
) -> std::result::Result<Keypoints67, (&'static str, &'static [usize], BlockError)> {
    let mut k = EMPTY;
    let block = |key: &'static str,
                 vals: &[f64],
                 lens: &'static [usize],
                 out: &mut [[f64; 3]],
                 sanitized: &mut usize| {
        fill_block(vals, lens, out, sanitized).map_err(|e| (key, lens, e))
    };
    if b.pose.len() == 3 * NUM_KEYPOINTS {
        block("pose_keypoints_2d", &b.pose, &[201], &mut k, sanitized)?;
        return Ok(k);
    }
    if b.pose.len() == 3 * COCO18_TO_BODY25.len() {
        let mut coco = [[0.0; 3]; 18];
        block("pose_keypoints_2d", &b.pose, &[54], &mut coco, sanitized)?;
        for (c, &i) in coco.iter().zip(&COCO18_TO_BODY25) {
            k[i] = *c;
        }
    } else {
        block(
            "pose_keypoints_2d",
            &b.pose,
            &[75, 54, 201],
            &mut k[..25],
            sanitized,
        )?;
    }
    block(
        "hand_left_keypoints_2d",
        &b.left,
        &[63],
        &mut k[kp::LEFT_HAND..kp::LEFT_HAND + 21],
        sanitized,
    )?;
    block(
        "hand_right_keypoints_2d",
        &b.right,
        &[63],
        &mut k[kp::RIGHT_HAND..kp::RIGHT_HAND + 21],
        sanitized,
    )?;
    Ok(k)
}

const BLOCK_KEYS: [&str; 3] = [
    "pose_keypoints_2d",
    "hand_left_keypoints_2d",
    "hand_right_keypoints_2d",
];

/// A person read through the JSON tree, with errors naming the JSON path.
fn read_person(p: At, sanitized: &mut usize) -> Result<Keypoints67> {
    let mut b = Blocks::default();
    let read = |key: &str, dst: &mut Vec<f64>| {
        p.opt(key, |a| {
            a.each_item(|_, v| {
                dst.push(v.f64_or_nan()?);
                Ok(())
            })
        })
    };
    read(BLOCK_KEYS[0], &mut b.pose)?;
    // With all 67 points in the pose array the hand arrays are ignored.
    if b.pose.len() != 3 * NUM_KEYPOINTS {
        read(BLOCK_KEYS[1], &mut b.left)?;
        read(BLOCK_KEYS[2], &mut b.right)?;
    }
    person_from(&b, sanitized).map_err(|(key, lens, e)| {
        let msg = e.message(lens);
        match p.key(key, |a| Err::<(), _>(a.err(&msg))) {
            Err(e) => e,
            Ok(()) => p.err(msg),
        }
    })
}

/// The typed form of a frame file, parsed directly (no JSON tree): the fast path.
#[derive(serde::Deserialize)]
struct FastFile {
    people: Vec<FastPerson>,
}

#[derive(serde::Deserialize)]
struct FastPerson {
    #[serde(default)]
    pose_keypoints_2d: Option<Vec<Option<f64>>>,
    #[serde(default)]
    hand_left_keypoints_2d: Option<Vec<Option<f64>>>,
    #[serde(default)]
    hand_right_keypoints_2d: Option<Vec<Option<f64>>>,
}

/// The fast path of [`parse_people`]: `None` when the text is not a well-formed file in one of
/// the layouts, so that the JSON-tree path names the problem.
fn parse_fast(text: &str) -> Option<(Vec<Keypoints67>, usize)> {
    let f: FastFile = serde_json::from_str(text).ok()?;
    let vals = |v: &Option<Vec<Option<f64>>>| -> Vec<f64> {
        v.as_deref()
            .unwrap_or(&[])
            .iter()
            .map(|x| x.unwrap_or(f64::NAN))
            .collect()
    };
    let mut sanitized = 0;
    let mut people = Vec::with_capacity(f.people.len());
    for p in &f.people {
        let b = Blocks {
            pose: vals(&p.pose_keypoints_2d),
            left: vals(&p.hand_left_keypoints_2d),
            right: vals(&p.hand_right_keypoints_2d),
        };
        people.push(person_from(&b, &mut sanitized).ok()?);
    }
    Some((people, sanitized))
}

/// Parses every person of an OpenPose JSON text; `file` names it in errors.
pub fn parse_people(text: &str, file: &str) -> Result<(Vec<Keypoints67>, usize)> {
    match parse_fast(text) {
        Some(r) => Ok(r),
        None => parse_tree(text, file),
    }
}

/// The JSON-tree path of [`parse_people`], whose errors name the JSON path.
fn parse_tree(text: &str, file: &str) -> Result<(Vec<Keypoints67>, usize)> {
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
    use rayon::prelude::*;
    let (inside, beyond): (Vec<usize>, Vec<usize>) = present.into_iter().partition(|&i| i < n);
    seq.beyond = beyond.len();
    // Files in parallel; the first error in frame order is the one reported.
    let read: Vec<Result<(Vec<Keypoints67>, usize)>> = inside
        .par_iter()
        .map(|&i| read_people(dir.join(frame_file_name(i))))
        .collect();
    for (i, r) in inside.into_iter().zip(read) {
        let (people, sanitized) = r?;
        seq.multi_person += usize::from(people.len() > 1);
        seq.sanitized += sanitized;
        seq.missing -= 1;
        seq.people[i] = people;
    }
    Ok(seq)
}

/// A sequence of `frames` frames from people given per frame (frames past the given ones, or
/// given empty, have nobody; given frames past `frames` are counted as beyond).
pub fn sequence(mut people: Vec<Vec<Keypoints67>>, frames: usize) -> KeypointSequence {
    let beyond = people.iter().skip(frames).filter(|p| !p.is_empty()).count();
    people.resize(frames, Vec::new());
    let missing = people.iter().filter(|p| p.is_empty()).count();
    let multi_person = people.iter().filter(|p| p.len() > 1).count();
    KeypointSequence {
        people,
        missing,
        multi_person,
        sanitized: 0,
        beyond,
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The typed fast path and the JSON-tree path read the same people (the tree path is what
    /// a file with NaN tokens or an error takes).
    #[test]
    fn fast_and_tree_paths_agree() {
        let mut k = EMPTY;
        for (i, p) in k.iter_mut().enumerate() {
            *p = [
                10.0 + i as f64,
                20.5 - i as f64,
                if i % 7 == 0 {
                    0.0
                } else {
                    0.5 + 0.001 * i as f64
                },
            ];
        }
        for layout in [Layout::Hm67, Layout::Standard] {
            let text = to_json(&[k, EMPTY], layout).to_string();
            let fast = parse_fast(&text).expect("the fast path reads a well-formed file");
            let tree = parse_tree(&text, "f").unwrap();
            assert_eq!(fast, tree);
        }
        // null and out-of-range confidences: sanitised alike on both paths.
        let text = r#"{"people": [{"pose_keypoints_2d": [1, 2, null, 3, 4, 1.5, 5, 6, 0.5]}]}"#
            .replace("[1, 2, null, 3, 4, 1.5, 5, 6, 0.5]", &{
                let mut v: Vec<String> = vec![
                    "1".into(),
                    "2".into(),
                    "null".into(),
                    "3".into(),
                    "4".into(),
                    "1.5".into(),
                ];
                v.extend((2..25).flat_map(|i| [format!("{i}"), format!("{i}"), "0.5".into()]));
                format!("[{}]", v.join(", "))
            });
        let fast = parse_fast(&text).unwrap();
        let with_nan = text.replacen("null", "NaN", 1);
        assert!(parse_fast(&with_nan).is_none());
        assert_eq!(parse_people(&with_nan, "f").unwrap(), fast);
        assert_eq!(fast.1, 2);
        // A bad length goes to the tree path, which names the array.
        let bad = r#"{"people": [{"pose_keypoints_2d": [1, 2]}]}"#;
        assert!(parse_fast(bad).is_none());
        let e = parse_people(bad, "f").unwrap_err().to_string();
        assert!(
            e.contains("pose_keypoints_2d") && e.contains("75 or 54 or 201"),
            "{e}"
        );
    }
}
