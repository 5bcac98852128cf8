//! OpenPose-style keypoint JSON, one file per frame and view, into the 67-point layout.
//!
//! Two layouts are read (`version`, face and 3D keys are ignored):
//! - standard OpenPose: `pose_keypoints_2d` with 25 x 3 = 75 values (BODY_25),
//!   `hand_left_keypoints_2d` and `hand_right_keypoints_2d` with 21 x 3 = 63 values each;
//!   missing or empty arrays are missing keypoints;
//! - Ego-Exo4D-HM: `pose_keypoints_2d` with all 67 x 3 = 201 values (hand arrays then ignored);
//! - OpenPose's COCO model: `pose_keypoints_2d` with 18 x 3 = 54 values (no MidHip, no feet),
//!   mapped into BODY_25, with the hand arrays as in the standard layout;
//! - a declared layout ([`BodyLayout`], take.json `keypoint_layout`): BODY_25B, HALPE_26,
//!   COCO-17 or COCO-WholeBody's 133 points in `pose_keypoints_2d`, mapped into the 67 by name
//!   ([`crate::io::keypoint_layout`]); the hand arrays as in the standard layout, except for
//!   COCO-WholeBody, whose pose array holds the hands.
//!
//! Confidence policy: a confidence that is NaN, null or infinite becomes 0; one outside [0, 1] is
//! clamped into it; both are counted (see [`read_people`]). A point whose final
//! confidence is 0 is stored as (0, 0, 0). Coordinates must be finite where the confidence is
//! positive (an error otherwise); negative coordinates are legal.

use crate::error::{Error, Result};
use crate::io::json::{parse_json, write_json, At};
pub use crate::io::keypoint_layout::BodyLayout;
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
    /// Without a head track: per view and frame the person the other views' picks agree with
    /// (triangulated across views), tracked from frame to frame ([`crate::select`]).
    Consensus,
}

/// The layout to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// BODY_25 plus two hand arrays.
    Standard,
    /// All 67 points in `pose_keypoints_2d`.
    Hm67,
    /// A declared body layout's pose array ([`BodyLayout::to_67`]) with only the points that
    /// layout has, as its detector writes them: COCO-WholeBody's hands in the pose array, no
    /// hand arrays for the others (BODY_25 is [`Layout::Standard`]).
    Declared(BodyLayout),
}

/// Why a block of values cannot be used.
enum BlockError {
    /// Not one of the expected lengths.
    Length(usize),
    /// A non-finite coordinate at a point with positive confidence: (point, x, y).
    Coordinate(usize, f64, f64),
}

impl BlockError {
    /// The message for the block under `key`, which should have one of `lens` values.
    fn message(&self, key: &str, lens: &[usize]) -> String {
        match self {
            BlockError::Length(n) => {
                let want: Vec<String> = lens.iter().map(|n| n.to_string()).collect();
                let hint = match BodyLayout::undeclared_for(*n) {
                    Some(l) if key == BLOCK_KEYS[0] && lens == BodyLayout::Body25.pose_lens() => {
                        format!(
                            " ({n} is {}'s count: declare take.json \"keypoint_layout\": \"{}\")",
                            l.name(),
                            l.key()
                        )
                    }
                    _ => String::new(),
                };
                format!(
                    "{} values (x, y, confidence per point), found {n}{hint}",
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

/// One person in the 67-point layout from its arrays in `layout` (the module docs).
fn person_from(
    b: &Blocks,
    layout: BodyLayout,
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
    let pose_lens = layout.pose_lens();
    if let Some(map) = layout.to_67() {
        let mut src = vec![[0.0; 3]; map.len()];
        block(BLOCK_KEYS[0], &b.pose, pose_lens, &mut src, sanitized)?;
        for (p, to) in src.iter().zip(map) {
            if let Some(i) = to {
                k[*i] = *p;
            }
        }
    } else if b.pose.len() == 3 * COCO18_TO_BODY25.len() {
        let mut coco = [[0.0; 3]; 18];
        block(BLOCK_KEYS[0], &b.pose, pose_lens, &mut coco, sanitized)?;
        for (c, &i) in coco.iter().zip(&COCO18_TO_BODY25) {
            k[i] = *c;
        }
    } else {
        let n = if b.pose.len() == 3 * NUM_KEYPOINTS {
            NUM_KEYPOINTS
        } else {
            25
        };
        block(BLOCK_KEYS[0], &b.pose, pose_lens, &mut k[..n], sanitized)?;
    }
    if layout.pose_has_hands(b.pose.len()) {
        return Ok(k);
    }
    block(
        BLOCK_KEYS[1],
        &b.left,
        &[63],
        &mut k[kp::LEFT_HAND..kp::LEFT_HAND + 21],
        sanitized,
    )?;
    block(
        BLOCK_KEYS[2],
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

/// A person read through the JSON tree in `layout`, with errors naming the JSON path.
fn read_person(p: At, layout: BodyLayout, sanitized: &mut usize) -> Result<Keypoints67> {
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
    // With the hands in the pose array the hand arrays are ignored.
    if !layout.pose_has_hands(b.pose.len()) {
        read(BLOCK_KEYS[1], &mut b.left)?;
        read(BLOCK_KEYS[2], &mut b.right)?;
    }
    person_from(&b, layout, sanitized).map_err(|(key, lens, e)| {
        let msg = e.message(key, lens);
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

/// The fast path of [`parse_people_as`]: `None` when the text is not a well-formed file in
/// `layout`, so that the JSON-tree path names the problem.
fn parse_fast(text: &str, layout: BodyLayout) -> Option<(Vec<Keypoints67>, usize)> {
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
        people.push(person_from(&b, layout, &mut sanitized).ok()?);
    }
    Some((people, sanitized))
}

/// Parses every person of an OpenPose JSON text in the default layout (BODY_25); `file` names it
/// in errors.
pub fn parse_people(text: &str, file: &str) -> Result<(Vec<Keypoints67>, usize)> {
    parse_people_as(text, file, BodyLayout::default())
}

/// [`parse_people`] with the body layout of the pose arrays declared.
pub fn parse_people_as(
    text: &str,
    file: &str,
    layout: BodyLayout,
) -> Result<(Vec<Keypoints67>, usize)> {
    match parse_fast(text, layout) {
        Some(r) => Ok(r),
        None => parse_tree(text, file, layout),
    }
}

/// The JSON-tree path of [`parse_people_as`], whose errors name the JSON path.
fn parse_tree(text: &str, file: &str, layout: BodyLayout) -> Result<(Vec<Keypoints67>, usize)> {
    let v = parse_json(text, file)?;
    let root = At::root(file, &v);
    let mut people = vec![];
    let mut sanitized = 0;
    root.key("people", |l| {
        l.each_item(|_, p| {
            people.push(read_person(p, layout, &mut sanitized)?);
            Ok(())
        })
    })?;
    Ok((people, sanitized))
}

/// Reads every person of one frame file, and the number of confidences fixed.
pub fn read_people(path: impl AsRef<Path>) -> Result<(Vec<Keypoints67>, usize)> {
    read_people_as(path, BodyLayout::default())
}

/// [`read_people`] with the body layout of the pose arrays declared.
pub fn read_people_as(
    path: impl AsRef<Path>,
    layout: BodyLayout,
) -> Result<(Vec<Keypoints67>, usize)> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_people_as(&text, &path.display().to_string(), layout)
}

/// The file name of frame `frame` (0-based): `%06d_keypoints.json`.
pub fn frame_file_name(frame: usize) -> String {
    format!("{frame:06}_keypoints.json")
}

/// The frame index of a frame file name: `<digits>_keypoints.json` (ehm-gpu, Ego-Exo4D-HM),
/// `<video>_<digits>_keypoints.json` (OpenPose's own naming) or `<prefix>.<digits>.json`
/// (Pose2Sim's, e.g. `Static_cam_01.00005.json`); the digits are the 0-based frame.
pub fn parse_frame_file_name(name: &str) -> Option<usize> {
    let stem = name.strip_suffix(".json")?;
    let stem = stem.strip_suffix("_keypoints").unwrap_or(stem);
    let start = stem
        .bytes()
        .rposition(|b| !b.is_ascii_digit())
        .map_or(0, |i| i + 1);
    let digits = &stem[start..];
    let ok_before = start == 0 || matches!(stem.as_bytes()[start - 1], b'_' | b'.');
    // Plain `<digits>.json` is no frame file (it could be anything).
    let named = name.ends_with("_keypoints.json") || start > 0;
    if digits.is_empty() || digits.len() > 18 || !ok_before || !named {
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

/// The frame indices of the frame files in `dir` ([`parse_frame_file_name`]), ascending.
pub fn list_frames(dir: impl AsRef<Path>) -> Result<Vec<usize>> {
    Ok(frame_files(dir)?.into_iter().map(|(i, _)| i).collect())
}

/// The frame files in `dir` with their frame indices, ascending; two files of one frame (two
/// naming schemes in one folder) are an error naming both.
pub fn frame_files(dir: impl AsRef<Path>) -> Result<Vec<(usize, std::path::PathBuf)>> {
    let dir = dir.as_ref();
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = vec![];
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, e))?;
        if let Some(i) = e.file_name().to_str().and_then(parse_frame_file_name) {
            out.push((i, e.path()));
        }
    }
    out.sort_unstable();
    if let Some(w) = out.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::invalid(
            dir.display(),
            "frame files",
            format!(
                "one file per frame, found {} and {} for frame {}",
                w[0].1.display(),
                w[1].1.display(),
                w[0].0
            ),
        ));
    }
    Ok(out)
}

/// Every person of every frame file of `dir`, frames `0..frames` (default: up to the largest
/// file index); a missing file is a frame with nobody.
pub fn read_dir(
    dir: impl AsRef<Path>,
    frames: Option<usize>,
    layout: BodyLayout,
) -> Result<KeypointSequence> {
    let dir = dir.as_ref();
    let files = frame_files(dir)?;
    let n = frames.unwrap_or_else(|| files.last().map_or(0, |&(i, _)| i + 1));
    let mut seq = KeypointSequence {
        people: vec![Vec::new(); n],
        missing: n,
        multi_person: 0,
        sanitized: 0,
        beyond: 0,
    };
    use rayon::prelude::*;
    let (inside, beyond): (Vec<_>, Vec<_>) = files.into_iter().partition(|(i, _)| *i < n);
    seq.beyond = beyond.len();
    // Files in parallel; the first error in frame order is the one reported.
    let read: Vec<Result<(Vec<Keypoints67>, usize)>> = inside
        .par_iter()
        .map(|(_, p)| read_people_as(p, layout))
        .collect();
    for ((i, _), r) in inside.into_iter().zip(read) {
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
            Layout::Standard | Layout::Declared(BodyLayout::Body25) => json!({
                "person_id": [-1],
                "pose_keypoints_2d": flat(&k[..25]),
                "face_keypoints_2d": [],
                "hand_left_keypoints_2d": flat(&k[kp::LEFT_HAND..kp::LEFT_HAND + 21]),
                "hand_right_keypoints_2d": flat(&k[kp::RIGHT_HAND..kp::RIGHT_HAND + 21]),
            }),
            Layout::Declared(l) => {
                let pose: Vec<[f64; 3]> = l
                    .to_67()
                    .expect("a remapped layout")
                    .iter()
                    .map(|to| to.map_or([0.0; 3], |i| k[i]))
                    .collect();
                // MediaPipe Holistic gives BlazePose's hands; the other detectors none.
                let hand = |first: usize| match l {
                    BodyLayout::Blazepose33 => flat(&k[first..first + 21]),
                    _ => vec![],
                };
                json!({
                    "person_id": [-1],
                    "pose_keypoints_2d": flat(&pose),
                    "face_keypoints_2d": [],
                    "hand_left_keypoints_2d": hand(kp::LEFT_HAND),
                    "hand_right_keypoints_2d": hand(kp::RIGHT_HAND),
                })
            }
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

    #[test]
    fn frame_file_names_of_every_naming() {
        for (name, want) in [
            ("000012_keypoints.json", Some(12)),
            ("video_000000000012_keypoints.json", Some(12)),
            ("Static_cam_01.00005.json", Some(5)),
            ("cam01.json", None),
            ("12.json", None),
            ("take.json", None),
            ("x_keypoints.json", None),
            ("000012_keypoints.json.tmp", None),
            ("Static_cam_01.000050000000000000000000.json", None),
        ] {
            assert_eq!(parse_frame_file_name(name), want, "{name}");
        }
    }

    #[test]
    fn two_namings_of_one_frame_are_an_error() {
        let dir = std::env::temp_dir().join(format!("ehm-gpu-op-names-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for n in ["000003_keypoints.json", "x.00003.json", "x.00004.json"] {
            std::fs::write(dir.join(n), "{\"people\": []}").unwrap();
        }
        let e = frame_files(&dir).unwrap_err().to_string();
        std::fs::remove_file(dir.join("000003_keypoints.json")).unwrap();
        let ok = list_frames(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(e.contains("frame 3"), "{e}");
        assert_eq!(ok, vec![3, 4]);
    }

    /// A file in `layout` whose pose array holds point i at (i, 100 + i), confidence 0.9.
    fn numbered(layout: BodyLayout) -> Keypoints67 {
        let n = layout.pose_lens()[0] / 3;
        let vals: Vec<f64> = (0..n)
            .flat_map(|i| [i as f64, 100.0 + i as f64, 0.9])
            .collect();
        let text = json!({ "people": [{ "pose_keypoints_2d": vals }] }).to_string();
        let (fast, _) = parse_fast(&text, layout).expect("well formed");
        let (tree, _) = parse_tree(&text, "f", layout).unwrap();
        assert_eq!(fast, tree);
        fast[0]
    }

    /// BODY_25B's points land on their BODY_25 names; UpperNeck and HeadTop are dropped and
    /// BODY_25's Neck and MidHip stay missing.
    #[test]
    fn body25b_reorders_into_body25() {
        let k = numbered(BodyLayout::Body25b);
        let x = |i: usize| k[i][0] as usize;
        // BODY_25: 2 RShoulder <- B 6, 5 LShoulder <- B 5, 9 RHip <- B 12, 12 LHip <- B 11,
        // 15 REye <- B 2, 16 LEye <- B 1, 11 RAnkle <- B 16, 24 RHeel <- B 24.
        assert_eq!(
            (x(2), x(5), x(9), x(12), x(15), x(16), x(11), x(24)),
            (6, 5, 12, 11, 2, 1, 16, 24)
        );
        assert_eq!(k[1][2], 0.0, "no neck");
        assert_eq!(k[8][2], 0.0, "no mid-hip");
        let kept: Vec<usize> = (0..25).filter(|&i| k[i][2] > 0.0).map(x).collect();
        assert!(
            !kept.contains(&17) && !kept.contains(&18),
            "UpperNeck and HeadTop dropped"
        );
        assert_eq!(kept.len(), 23);
    }

    /// HALPE_26, COCO-17 and COCO-WholeBody land on the 67 by name, through both parse paths.
    #[test]
    fn halpe_coco_and_wholebody_land_on_their_names() {
        let h = numbered(BodyLayout::Halpe26);
        let x = |k: &Keypoints67, i: usize| (k[i][2] > 0.0).then_some(k[i][0] as usize);
        // Neck <- 18, MidHip <- 19 (HALPE's Hip), LBigToe <- 20, RBigToe <- 21, RHeel <- 25.
        assert_eq!(
            (
                x(&h, kp::NECK),
                x(&h, kp::MID_HIP),
                x(&h, kp::FEET),
                x(&h, kp::FEET + 3)
            ),
            (Some(18), Some(19), Some(20), Some(21))
        );
        assert_eq!(x(&h, kp::FEET + 5), Some(25));
        assert_eq!(x(&h, kp::R_SHOULDER), Some(6));
        assert!(
            (0..25).all(|i| h[i][2] > 0.0),
            "HALPE_26 has all of BODY_25"
        );
        assert!(h[25..].iter().all(|p| p[2] == 0.0));
        let c = numbered(BodyLayout::Coco17);
        assert_eq!(
            (x(&c, kp::L_WRIST), x(&c, kp::R_ANKLE)),
            (Some(9), Some(16))
        );
        assert_eq!(
            (x(&c, kp::NECK), x(&c, kp::MID_HIP), x(&c, kp::FEET)),
            (None, None, None)
        );
        let w = numbered(BodyLayout::Coco133);
        assert_eq!(
            (
                x(&w, kp::FEET + 1),
                x(&w, kp::FEET + 3),
                x(&w, kp::LEFT_HAND),
                x(&w, kp::RIGHT_HAND + 20)
            ),
            (Some(18), Some(20), Some(91), Some(132))
        );
        assert_eq!(w.iter().filter(|p| p[2] > 0.0).count(), NUM_KEYPOINTS - 2);
        // Hand arrays beside a whole-body array are ignored; beside HALPE_26 they are read.
        let hand: Vec<f64> = (0..21)
            .flat_map(|i| [1000.0 + i as f64, 5.0, 0.7])
            .collect();
        let with_hands = |n: usize| {
            let pose: Vec<f64> = (0..n).flat_map(|i| [i as f64, 1.0, 0.9]).collect();
            json!({ "people": [{ "pose_keypoints_2d": pose, "hand_left_keypoints_2d": hand,
                                 "hand_right_keypoints_2d": [] }] })
            .to_string()
        };
        let (p, _) = parse_people_as(&with_hands(133), "f", BodyLayout::Coco133).unwrap();
        assert_eq!(p[0][kp::LEFT_HAND][0], 91.0);
        let (p, _) = parse_people_as(&with_hands(26), "f", BodyLayout::Halpe26).unwrap();
        assert_eq!(p[0][kp::LEFT_HAND][0], 1000.0);
    }

    /// BlazePose-33 lands on the 67 by name: eyes' centres, ears, limbs, heels, foot tips as big
    /// toes; its other points dropped, no Neck or MidHip; hands from the hand arrays.
    #[test]
    fn blazepose_lands_on_its_names() {
        let b = numbered(BodyLayout::Blazepose33);
        let x = |i: usize| (b[i][2] > 0.0).then_some(b[i][0] as usize);
        assert_eq!(
            (
                x(kp::NOSE),
                x(kp::L_EYE),
                x(kp::R_EYE),
                x(kp::L_EAR),
                x(kp::R_EAR)
            ),
            (Some(0), Some(2), Some(5), Some(7), Some(8))
        );
        assert_eq!(
            (
                x(kp::R_SHOULDER),
                x(kp::L_ELBOW),
                x(kp::R_WRIST),
                x(kp::L_HIP),
                x(kp::R_ANKLE)
            ),
            (Some(12), Some(13), Some(16), Some(23), Some(28))
        );
        // BODY_25's feet: LBigToe 31, LSmallToe none, LHeel 29, RBigToe 32, RSmallToe none,
        // RHeel 30.
        let feet: Vec<Option<usize>> = (kp::FEET..kp::FEET + 6).map(x).collect();
        assert_eq!(feet, [Some(31), None, Some(29), Some(32), None, Some(30)]);
        assert_eq!((x(kp::NECK), x(kp::MID_HIP)), (None, None));
        assert_eq!(b.iter().filter(|p| p[2] > 0.0).count(), 21);
    }

    /// Each declared layout's writer and reader round-trip the points it has; the others read
    /// back missing.
    #[test]
    fn declared_layouts_round_trip() {
        let mut k = EMPTY;
        for (i, p) in k.iter_mut().enumerate() {
            *p = [3.0 * i as f64, 1000.0 - i as f64, 0.5 + 0.005 * i as f64];
        }
        for l in crate::io::keypoint_layout::REMAPPED {
            let text = to_json(&[k], Layout::Declared(l)).to_string();
            let (back, _) = parse_people_as(&text, "f", l).unwrap();
            let mut has: Vec<usize> = l.to_67().unwrap().iter().flatten().copied().collect();
            if l == BodyLayout::Blazepose33 {
                // MediaPipe Holistic's hands, in the hand arrays.
                has.extend(kp::LEFT_HAND..kp::RIGHT_HAND + 21);
            }
            for (i, p) in back[0].iter().enumerate() {
                let want = if has.contains(&i) { k[i] } else { [0.0; 3] };
                assert_eq!(*p, want, "{} point {i}", l.name());
            }
        }
    }

    /// An undeclared layout's count is refused with the declaration to make; a declared layout's
    /// wrong count is refused too.
    #[test]
    fn layouts_are_declared_not_guessed() {
        let file = |n: usize| {
            let pose: Vec<f64> = (0..n).flat_map(|i| [i as f64, 1.0, 0.9]).collect();
            json!({ "people": [{ "pose_keypoints_2d": pose }] }).to_string()
        };
        let e = parse_people(&file(26), "a.json").unwrap_err().to_string();
        assert!(
            e.contains("a.json") && e.contains("pose_keypoints_2d") && e.contains("\"halpe26\""),
            "{e}"
        );
        let e = parse_people(&file(133), "a.json").unwrap_err().to_string();
        assert!(e.contains("COCO_133") && e.contains("\"coco133\""), "{e}");
        let e = parse_people_as(&file(25), "b.json", BodyLayout::Halpe26)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("b.json") && e.contains("78 values") && e.contains("found 75"),
            "{e}"
        );
        assert!(!e.contains("declare"), "{e}");
        assert!(parse_people_as(&file(67), "c.json", BodyLayout::Body25b).is_err());
    }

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
            let fast = parse_fast(&text, BodyLayout::Body25)
                .expect("the fast path reads a well-formed file");
            let tree = parse_tree(&text, "f", BodyLayout::Body25).unwrap();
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
        let fast = parse_fast(&text, BodyLayout::Body25).unwrap();
        let with_nan = text.replacen("null", "NaN", 1);
        assert!(parse_fast(&with_nan, BodyLayout::Body25).is_none());
        assert_eq!(parse_people(&with_nan, "f").unwrap(), fast);
        assert_eq!(fast.1, 2);
        // A bad length goes to the tree path, which names the array.
        let bad = r#"{"people": [{"pose_keypoints_2d": [1, 2]}]}"#;
        assert!(parse_fast(bad, BodyLayout::Body25).is_none());
        let e = parse_people(bad, "f").unwrap_err().to_string();
        assert!(
            e.contains("pose_keypoints_2d") && e.contains("75 or 54 or 201"),
            "{e}"
        );
    }
}
