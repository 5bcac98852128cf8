//! Ego-Exo4D body and hand pose annotations (`ego_pose/<split>/{body,hand}/{annotation,automatic}/
//! <take_uid>.json`, spec/egoexo4d.md section 5), and the ground truth built from them.
//!
//! Layout: frame-number string -> list -> item 0 -> `annotation3D` {joint: {x, y, z,
//! num_views_for_3d?}} and `annotation2D` {camera: {joint: {x, y, placement?}}}. Frame keys are
//! sparse; a missing joint is an absent key (a `null` joint is treated the same); `metadata` (at
//! the top level or in the item) is ignored; an empty list is a frame without annotation. Joint
//! names are matched to the 17 COCO body names or the 42 hand names ignoring case and `-`/`_`;
//! unknown names are counted, not rejected.

use crate::error::Result;
use crate::io::json::{frame_key, parse_frame_key, parse_json, write_json, At};
use crate::model::skeleton::{hand42, COCO17};
use serde_json::{json, Map, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Number of annotated body joints (COCO order).
pub const BODY_JOINTS: usize = 17;
/// Number of annotated hand joints (right 21, then left 21).
pub const HAND_JOINTS: usize = 42;

/// Which annotation file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// 17 COCO body joints.
    Body,
    /// 42 hand joints.
    Hand,
}

impl Part {
    /// Number of joints.
    pub fn joints(self) -> usize {
        match self {
            Part::Body => BODY_JOINTS,
            Part::Hand => HAND_JOINTS,
        }
    }

    /// Joint names in index order, as the files spell them.
    pub fn joint_names(self) -> Vec<String> {
        match self {
            Part::Body => COCO17.iter().map(|(n, _)| n.to_string()).collect(),
            Part::Hand => hand42().into_iter().map(|(n, _)| n).collect(),
        }
    }

    /// For each joint, its index in the 67-point OpenPose layout.
    pub fn keypoint_indices(self) -> Vec<usize> {
        match self {
            Part::Body => COCO17.iter().map(|(_, k)| *k).collect(),
            Part::Hand => hand42().into_iter().map(|(_, k)| k).collect(),
        }
    }
}

/// Joint-name lookup that ignores case and `-` vs `_`.
struct Names(BTreeMap<String, usize>);

fn norm_name(n: &str) -> String {
    n.trim().to_ascii_lowercase().replace(['-', ' '], "_")
}

impl Names {
    fn new(part: Part) -> Self {
        Names(
            part.joint_names()
                .iter()
                .enumerate()
                .map(|(i, n)| (norm_name(n), i))
                .collect(),
        )
    }

    fn get(&self, name: &str) -> Option<usize> {
        // The canonical spelling needs no normalising copy.
        if let Some(&i) = self.0.get(name) {
            return Some(i);
        }
        self.0.get(&norm_name(name)).copied()
    }
}

/// A 3D joint in world coordinates (metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Joint3d {
    /// x, y, z in world.
    pub position: [f64; 3],
    /// Number of views it was triangulated from, when given.
    pub num_views: Option<u32>,
}

/// A 2D joint in one camera's (undistorted) image.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint2d {
    /// Pixel x, y.
    pub xy: [f64; 2],
    /// `manual` or `auto`, when given.
    pub placement: Option<String>,
}

/// The annotation of one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameAnnotation {
    /// Per joint (17 or 42), `None` where not annotated.
    pub joints3d: Vec<Option<Joint3d>>,
    /// Per camera, per joint.
    pub joints2d: BTreeMap<String, Vec<Option<Joint2d>>>,
}

/// A whole body or hand annotation file.
#[derive(Clone, Debug, PartialEq)]
pub struct Annotation {
    /// Body or hand.
    pub part: Part,
    /// Annotated frames by frame number.
    pub frames: BTreeMap<usize, FrameAnnotation>,
    /// How many joint entries had names that are not ours (ignored).
    pub unknown_joints: usize,
}

impl Annotation {
    /// An empty annotation.
    pub fn new(part: Part) -> Self {
        Annotation {
            part,
            frames: BTreeMap::new(),
            unknown_joints: 0,
        }
    }

    /// Reads a body or hand annotation file.
    pub fn read(path: impl AsRef<Path>, part: Part) -> Result<Self> {
        Self::read_with(path, part, true)
    }

    /// Reads the 3D annotation of a body or hand file only (`joints2d` left empty; the 2D
    /// annotation, most of the file, is skipped unread), as a take's ground truth needs.
    pub fn read_3d(path: impl AsRef<Path>, part: Part) -> Result<Self> {
        Self::read_with(path, part, false)
    }

    fn read_with(path: impl AsRef<Path>, part: Part, with_2d: bool) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| crate::Error::io(path, e))?;
        let fast = if with_2d {
            fast::read::<fast::Item>(&text, part)
        } else {
            fast::read::<fast::Item3d>(&text, part)
        };
        if let Some(a) = fast {
            return Ok(a);
        }
        let file = path.display().to_string();
        let v = parse_json(&text, &file)?;
        let names = Names::new(part);
        let mut out = Annotation::new(part);
        At::root(&file, &v).each_entry(|key, list| {
            if key == "metadata" {
                return Ok(());
            }
            let frame = parse_frame_key(key, &list)?;
            if list.arr()?.is_empty() {
                return Ok(());
            }
            let fa = list.item(0, |item| {
                read_frame(item, part, &names, with_2d, &mut out.unknown_joints)
            })?;
            out.frames.insert(frame, fa);
            Ok(())
        })?;
        Ok(out)
    }

    /// Writes the file in the Ego-Exo4D layout (canonical joint names).
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let names = self.part.joint_names();
        let mut root = Map::new();
        for (f, fa) in &self.frames {
            let mut a3 = Map::new();
            for (j, n) in fa.joints3d.iter().zip(&names) {
                if let Some(j) = j {
                    let mut o = Map::new();
                    o.insert("x".into(), json!(j.position[0]));
                    o.insert("y".into(), json!(j.position[1]));
                    o.insert("z".into(), json!(j.position[2]));
                    if let Some(nv) = j.num_views {
                        o.insert("num_views_for_3d".into(), json!(nv));
                    }
                    a3.insert(n.clone(), Value::Object(o));
                }
            }
            let mut a2 = Map::new();
            for (cam, joints) in &fa.joints2d {
                let mut c = Map::new();
                for (j, n) in joints.iter().zip(&names) {
                    if let Some(j) = j {
                        let mut o = Map::new();
                        o.insert("x".into(), json!(j.xy[0]));
                        o.insert("y".into(), json!(j.xy[1]));
                        if let Some(p) = &j.placement {
                            o.insert("placement".into(), json!(p));
                        }
                        c.insert(n.clone(), Value::Object(o));
                    }
                }
                a2.insert(cam.clone(), Value::Object(c));
            }
            root.insert(
                frame_key(*f),
                json!([{ "annotation3D": Value::Object(a3), "annotation2D": Value::Object(a2) }]),
            );
        }
        write_json(path, &Value::Object(root), false)
    }
}

/// The fast path of [`Annotation::read`]: the file deserialised straight into typed frames (no
/// JSON tree). `None` when anything is off, so that the JSON-tree path names the problem.
mod fast {
    use super::{Annotation, FrameAnnotation, Joint2d, Joint3d, Names, Part};
    use serde::de::{Deserializer, IgnoredAny, MapAccess, Visitor};
    use serde::Deserialize;
    use std::borrow::Cow;
    use std::collections::{BTreeMap, HashMap};

    #[derive(Deserialize)]
    pub(super) struct J3 {
        x: f64,
        y: f64,
        z: f64,
        #[serde(default)]
        num_views_for_3d: Option<f64>,
    }

    #[derive(Deserialize)]
    pub(super) struct J2 {
        x: f64,
        y: f64,
        #[serde(default)]
        placement: Option<String>,
    }

    /// Joint names as the text spells them (borrowed unless escaped).
    pub(super) type Joints<'a, J> = HashMap<Cow<'a, str>, Option<J>>;

    /// A frame's item, with the 2D annotation.
    #[derive(Deserialize)]
    pub(super) struct Item<'a> {
        #[serde(rename = "annotation3D", default, borrow)]
        a3: Option<Joints<'a, J3>>,
        #[serde(rename = "annotation2D", default, borrow)]
        a2: Option<BTreeMap<String, Joints<'a, J2>>>,
    }

    /// A frame's item, 3D only (the 2D annotation skipped unread).
    #[derive(Deserialize)]
    pub(super) struct Item3d<'a> {
        #[serde(rename = "annotation3D", default, borrow)]
        a3: Option<Joints<'a, J3>>,
    }

    /// An item's 3D joints and per-camera 2D joints.
    pub(super) type ItemParts<'a> = (
        Option<Joints<'a, J3>>,
        Option<BTreeMap<String, Joints<'a, J2>>>,
    );

    /// What [`read`] takes from an item.
    pub(super) trait Parts<'a> {
        fn parts(self) -> ItemParts<'a>;
    }

    impl<'a> Parts<'a> for Item<'a> {
        fn parts(self) -> ItemParts<'a> {
            (self.a3, self.a2)
        }
    }

    impl<'a> Parts<'a> for Item3d<'a> {
        fn parts(self) -> ItemParts<'a> {
            (self.a3, None)
        }
    }

    /// Frame key -> items, `metadata` skipped.
    struct Frames<T>(Vec<(String, Vec<T>)>);

    impl<'de, T: Deserialize<'de>> Deserialize<'de> for Frames<T> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            struct V<T>(std::marker::PhantomData<T>);
            impl<'de, T: Deserialize<'de>> Visitor<'de> for V<T> {
                type Value = Frames<T>;
                fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                    f.write_str("an annotation object")
                }
                fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Frames<T>, A::Error> {
                    let mut out = Vec::new();
                    while let Some(k) = m.next_key::<String>()? {
                        if k == "metadata" {
                            m.next_value::<IgnoredAny>()?;
                        } else {
                            out.push((k, m.next_value::<Vec<T>>()?));
                        }
                    }
                    Ok(Frames(out))
                }
            }
            d.deserialize_map(V(std::marker::PhantomData))
        }
    }

    pub(super) fn read<'a, T: Deserialize<'a> + Parts<'a>>(
        text: &'a str,
        part: Part,
    ) -> Option<Annotation> {
        let frames: Frames<T> = serde_json::from_str(text).ok()?;
        let names = Names::new(part);
        let mut out = Annotation::new(part);
        for (key, items) in frames.0 {
            if key.is_empty() || !key.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            let frame: usize = key.parse().ok()?;
            let Some(item) = items.into_iter().next() else {
                continue;
            };
            let (a3, a2) = item.parts();
            let mut fa = FrameAnnotation {
                joints3d: vec![None; part.joints()],
                joints2d: BTreeMap::new(),
            };
            for (name, j) in a3.into_iter().flatten() {
                let Some(i) = names.get(&name) else {
                    out.unknown_joints += 1;
                    continue;
                };
                let Some(j) = j else { continue };
                let num_views = match j.num_views_for_3d {
                    Some(n) if n >= 0.0 && n.fract() == 0.0 && n < 1e15 => {
                        Some(u32::try_from(n as u64).unwrap_or(u32::MAX))
                    }
                    Some(_) => return None,
                    None => None,
                };
                fa.joints3d[i] = Some(Joint3d {
                    position: [j.x, j.y, j.z],
                    num_views,
                });
            }
            for (cam, joints) in a2.into_iter().flatten() {
                let mut v = vec![None; part.joints()];
                for (name, j) in joints {
                    let Some(i) = names.get(&name) else {
                        out.unknown_joints += 1;
                        continue;
                    };
                    if let Some(j) = j {
                        v[i] = Some(Joint2d {
                            xy: [j.x, j.y],
                            placement: j.placement,
                        });
                    }
                }
                fa.joints2d.insert(cam, v);
            }
            out.frames.insert(frame, fa);
        }
        Some(out)
    }
}

fn read_frame(
    item: At,
    part: Part,
    names: &Names,
    with_2d: bool,
    unknown: &mut usize,
) -> Result<FrameAnnotation> {
    let mut fa = FrameAnnotation {
        joints3d: vec![None; part.joints()],
        joints2d: BTreeMap::new(),
    };
    item.opt("annotation3D", |a3| {
        a3.each_entry(|name, j| {
            let Some(i) = names.get(name) else {
                *unknown += 1;
                return Ok(());
            };
            if j.value().is_null() {
                return Ok(());
            }
            let p = [
                j.key("x", |v| v.f64())?,
                j.key("y", |v| v.f64())?,
                j.key("z", |v| v.f64())?,
            ];
            let nv = j.opt("num_views_for_3d", |v| {
                v.usize().map(|n| u32::try_from(n).unwrap_or(u32::MAX))
            })?;
            fa.joints3d[i] = Some(Joint3d {
                position: p,
                num_views: nv,
            });
            Ok(())
        })
    })?;
    if !with_2d {
        return Ok(fa);
    }
    item.opt("annotation2D", |a2| {
        a2.each_entry(|cam, c| {
            let mut joints = vec![None; part.joints()];
            c.each_entry(|name, j| {
                let Some(i) = names.get(name) else {
                    *unknown += 1;
                    return Ok(());
                };
                if j.value().is_null() {
                    return Ok(());
                }
                joints[i] = Some(Joint2d {
                    xy: [j.key("x", |v| v.f64())?, j.key("y", |v| v.f64())?],
                    placement: j.opt("placement", |v| v.str().map(str::to_string))?,
                });
                Ok(())
            })?;
            fa.joints2d.insert(cam.to_string(), joints);
            Ok(())
        })
    })?;
    Ok(fa)
}

/// 3D ground truth of a take: body (17 joints) and hands (42 joints) per annotated frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GroundTruth {
    /// The body annotation, when present.
    pub body: Option<Annotation>,
    /// The hand annotation, when present.
    pub hand: Option<Annotation>,
}

impl GroundTruth {
    /// Frames annotated in either part, ascending.
    pub fn frames(&self) -> Vec<usize> {
        let mut s = BTreeSet::new();
        for a in [&self.body, &self.hand].into_iter().flatten() {
            s.extend(a.frames.keys().copied());
        }
        s.into_iter().collect()
    }

    /// The 17 body joints at `frame`, if annotated.
    pub fn body_at(&self, frame: usize) -> Option<&[Option<Joint3d>]> {
        self.body
            .as_ref()?
            .frames
            .get(&frame)
            .map(|f| &f.joints3d[..])
    }

    /// The 42 hand joints at `frame`, if annotated.
    pub fn hand_at(&self, frame: usize) -> Option<&[Option<Joint3d>]> {
        self.hand
            .as_ref()?
            .frames
            .get(&frame)
            .map(|f| &f.joints3d[..])
    }

    /// Number of annotated frames and of annotated 3D joints, per part (body, hand).
    pub fn counts(&self) -> [(usize, usize); 2] {
        [&self.body, &self.hand].map(|a| {
            a.as_ref().map_or((0, 0), |a| {
                let joints = a
                    .frames
                    .values()
                    .map(|f| f.joints3d.iter().flatten().count())
                    .sum();
                (a.frames.len(), joints)
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The typed fast path, the JSON-tree path (a file with a NaN token takes it) and the 3D-only
    /// read agree.
    #[test]
    fn fast_tree_and_3d_reads_agree() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = Annotation::new(Part::Body);
        for f in [0usize, 3, 10] {
            let mut fa = FrameAnnotation {
                joints3d: vec![None; BODY_JOINTS],
                joints2d: BTreeMap::new(),
            };
            for j in 0..BODY_JOINTS {
                if (j + f) % 5 != 0 {
                    fa.joints3d[j] = Some(Joint3d {
                        position: [j as f64, f as f64, 0.5],
                        num_views: Some(3),
                    });
                }
            }
            fa.joints2d.insert(
                "cam01".into(),
                (0..BODY_JOINTS)
                    .map(|j| {
                        Some(Joint2d {
                            xy: [j as f64, 1.0],
                            placement: Some("auto".into()),
                        })
                    })
                    .collect(),
            );
            a.frames.insert(f, fa);
        }
        let p = dir.path().join("body.json");
        a.write(&p).unwrap();
        let fast = Annotation::read(&p, Part::Body).unwrap();
        assert_eq!(fast, a);
        let three = Annotation::read_3d(&p, Part::Body).unwrap();
        for (f, fa) in &three.frames {
            assert_eq!(fa.joints3d, a.frames[f].joints3d);
            assert!(fa.joints2d.is_empty());
        }
        // A NaN token (as some exporters write) sends the file down the tree path: same 3D.
        let text = std::fs::read_to_string(&p).unwrap();
        let nan = text.replacen(
            "\"placement\":\"auto\",\"x\":0.0",
            "\"placement\":\"auto\",\"x\":NaN",
            1,
        );
        assert_ne!(nan, text);
        std::fs::write(&p, nan).unwrap();
        let e = Annotation::read(&p, Part::Body).unwrap_err().to_string();
        assert!(e.contains("finite"), "{e}");
        let three_tree = Annotation::read_3d(&p, Part::Body).unwrap();
        assert_eq!(three_tree, three);
    }
}
