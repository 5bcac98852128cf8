//! A synthetic SMPL-H model in the AMASS layout, so tests and the demo need no licensed file.
//!
//! The body is a set of closed, tapered super-ellipsoid parts (torso, pelvis, head, neck, limbs,
//! palms, 30 finger segments) joined by small hidden bridges into one genus-0 surface of exactly
//! 6890 vertices and 13776 faces, in the real model's rest frame: T-pose, metres, Y up, facing +Z,
//! the subject's left on +X, about 1.7 m tall. The 21 vertex keypoints sit at the matching body
//! spots (vertex ids permuted into place); skinning weights blend 1-4 nearby joints; each regressor
//! row is a convex combination of nearby vertices. Shape and pose directions are smooth made-up
//! fields drawn from the seed.

use super::{Csr, SmplhModel, NUM_BETAS, NUM_FACES, NUM_JOINTS, NUM_POSE_DIRS, NUM_VERTICES};
use crate::error::Result;
use crate::io::npz::NpzOut;
use crate::model::skeleton::{joint, PARENTS, VERTEX_KEYPOINTS};
use nalgebra::Vector3;
use ndarray::{Array2, Array3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

type V3 = Vector3<f64>;

/// Designed rest positions of the left-side and central joints; the right side mirrors x.
fn design_joints() -> [V3; NUM_JOINTS] {
    let mut j = [V3::zeros(); NUM_JOINTS];
    let z = -0.01;
    j[joint::PELVIS] = V3::new(0.0, -0.23, z);
    j[joint::LEFT_HIP] = V3::new(0.085, -0.32, z);
    j[joint::SPINE1] = V3::new(0.0, -0.11, z);
    j[joint::LEFT_KNEE] = V3::new(0.10, -0.71, z);
    j[joint::SPINE2] = V3::new(0.0, 0.01, z);
    j[joint::LEFT_ANKLE] = V3::new(0.105, -1.10, -0.03);
    j[joint::SPINE3] = V3::new(0.0, 0.08, z);
    j[joint::LEFT_FOOT] = V3::new(0.115, -1.16, 0.10);
    j[joint::NECK] = V3::new(0.0, 0.29, z);
    j[joint::LEFT_COLLAR] = V3::new(0.075, 0.21, z);
    j[joint::HEAD] = V3::new(0.0, 0.37, 0.02);
    j[joint::LEFT_SHOULDER] = V3::new(0.185, 0.22, z);
    j[joint::LEFT_ELBOW] = V3::new(0.44, 0.22, -0.02);
    j[joint::LEFT_WRIST] = V3::new(0.69, 0.22, -0.015);
    // Fingers of the left hand, palm down, extending along +x; the thumb points forward (+z).
    let w = j[joint::LEFT_WRIST];
    let fingers = [
        // (first joint index, base offset from the wrist, direction, three segment lengths)
        (
            22,
            V3::new(0.090, 0.000, 0.028),
            V3::new(1.0, 0.0, 0.08),
            [0.040, 0.025, 0.020],
        ),
        (
            25,
            V3::new(0.094, 0.002, 0.006),
            V3::new(1.0, 0.0, 0.0),
            [0.044, 0.028, 0.021],
        ),
        (
            28,
            V3::new(0.078, -0.002, -0.036),
            V3::new(1.0, 0.0, -0.12),
            [0.032, 0.020, 0.018],
        ),
        (
            31,
            V3::new(0.087, 0.000, -0.015),
            V3::new(1.0, 0.0, -0.05),
            [0.041, 0.027, 0.020],
        ),
        (
            34,
            V3::new(0.028, -0.012, 0.030),
            V3::new(0.6, -0.15, 0.78),
            [0.035, 0.032, 0.027],
        ),
    ];
    for (first, base, dir, lens) in fingers {
        let d = dir.normalize();
        let mut p = w + base;
        for (s, len) in lens.iter().enumerate() {
            j[first + s] = p;
            p += d * *len;
        }
    }
    // Mirror to the right side.
    let mirror = |v: V3| V3::new(-v.x, v.y, v.z);
    for (l, r) in joint::BODY_PAIRS {
        j[r] = mirror(j[l]);
    }
    for k in 0..15 {
        j[joint::RIGHT_HAND_FIRST + k] = mirror(j[joint::LEFT_HAND_FIRST + k]);
    }
    j
}

/// End point of each finger chain beyond its third joint (the fingertip).
fn fingertip(j: &[V3; NUM_JOINTS], third: usize) -> V3 {
    let d = (j[third] - j[third - 1]).normalize();
    j[third] + d * 0.022
}

/// One closed body part: a tapered super-ellipsoid between `a` and `b`.
struct Part {
    a: V3,
    b: V3,
    /// Radii at a and at b, along the part's side axis (u) and its front axis (w).
    ra: [f64; 2],
    rb: [f64; 2],
    /// How far the rounded ends extend beyond a and b.
    cap: [f64; 2],
    /// Rings (latitude) and segments (longitude).
    rings: usize,
    segs: usize,
    /// Super-ellipsoid exponent along the axis (1 = ellipsoid, smaller = more cylindrical).
    squash: f64,
    /// Joint driving this part, and the part it hangs from (for bridges).
    joint: usize,
    parent: Option<usize>,
    /// Which skinning rule applies.
    kind: Kind,
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Kind {
    Torso,
    Pelvis,
    Head,
    Limb { child: Option<usize> },
    Foot,
    Palm,
}

/// The axis frame of a part: unit axis, side and front directions.
fn frame(a: V3, b: V3) -> (V3, V3, V3) {
    let ax = (b - a).normalize();
    let up = if ax.y.abs() > 0.9 {
        V3::new(0.0, 0.0, 1.0)
    } else {
        V3::new(0.0, 1.0, 0.0)
    };
    let side = up.cross(&ax).normalize();
    let front = ax.cross(&side).normalize();
    (ax, side, front)
}

/// Generated mesh of one part: vertices with their axial parameter (0 at a, 1 at b).
struct PartMesh {
    verts: Vec<V3>,
    axial: Vec<f64>,
    faces: Vec<[u32; 3]>,
}

fn build_part(p: &Part) -> PartMesh {
    let (ax, side, front) = frame(p.a, p.b);
    let len = (p.b - p.a).norm();
    let total = len + p.cap[0] + p.cap[1];
    let mid_offset = (p.cap[1] - p.cap[0]) * 0.5; // centre relative to the a-b midpoint
    let centre = (p.a + p.b) * 0.5 + ax * mid_offset;
    let half = total * 0.5;
    let mut verts = Vec::new();
    let mut axial = Vec::new();
    let spow = |x: f64, e: f64| x.signum() * x.abs().powf(e);
    let place = |s: f64, radial: f64, ang: f64| {
        // s in [-1, 1] along the axis, radial in [0, 1].
        let pos = centre + ax * (half * s);
        let t = ((pos - p.a).dot(&ax) / len.max(1e-9)).clamp(0.0, 1.0);
        let ru = p.ra[0] + (p.rb[0] - p.ra[0]) * t;
        let rw = p.ra[1] + (p.rb[1] - p.ra[1]) * t;
        let v = pos + side * (ru * radial * ang.cos()) + front * (rw * radial * ang.sin());
        (v, (pos - p.a).dot(&ax) / len.max(1e-9))
    };
    // Pole at a's end, rings, pole at b's end.
    let (v0, t0) = place(-1.0, 0.0, 0.0);
    verts.push(v0);
    axial.push(t0);
    for r in 1..=p.rings {
        let phi = std::f64::consts::PI * (1.0 - r as f64 / (p.rings + 1) as f64);
        let s = spow(phi.cos(), p.squash);
        let radial = spow(phi.sin(), p.squash);
        for k in 0..p.segs {
            let ang = 2.0 * std::f64::consts::PI * k as f64 / p.segs as f64;
            let (v, t) = place(s, radial, ang);
            verts.push(v);
            axial.push(t);
        }
    }
    let (v1, t1) = place(1.0, 0.0, 0.0);
    verts.push(v1);
    axial.push(t1);
    let s = p.segs as u32;
    let ring = |r: u32, k: u32| 1 + r * s + (k % s);
    let last = (verts.len() - 1) as u32;
    let mut faces = Vec::new();
    // Orientation: outward normals. The a-pole looks along -axis.
    for k in 0..s {
        faces.push([0, ring(0, k + 1), ring(0, k)]);
    }
    for r in 0..(p.rings as u32 - 1) {
        for k in 0..s {
            let (a, b, c, d) = (
                ring(r, k),
                ring(r, k + 1),
                ring(r + 1, k),
                ring(r + 1, k + 1),
            );
            faces.push([a, b, d]);
            faces.push([a, d, c]);
        }
    }
    let lr = p.rings as u32 - 1;
    for k in 0..s {
        faces.push([last, ring(lr, k), ring(lr, k + 1)]);
    }
    // Fix orientation if the frame is left-handed relative to the winding.
    if side.cross(&front).dot(&ax) < 0.0 {
        for f in &mut faces {
            f.swap(1, 2);
        }
    }
    PartMesh {
        verts,
        axial,
        faces,
    }
}

/// Builds the part list.
fn parts(j: &[V3; NUM_JOINTS]) -> Vec<Part> {
    let mut ps: Vec<Part> = Vec::new();
    let limb = |a: V3, b: V3, ra: f64, rb: f64, rings, segs, jn, parent, child| Part {
        a,
        b,
        ra: [ra, ra],
        rb: [rb, rb],
        cap: [ra * 0.8, rb * 0.8],
        rings,
        segs,
        squash: 0.55,
        joint: jn,
        parent: Some(parent),
        kind: Kind::Limb { child },
    };
    // 0: torso, pelvis to neck.
    ps.push(Part {
        a: j[joint::PELVIS] + V3::new(0.0, -0.02, 0.0),
        b: j[joint::NECK],
        ra: [0.150, 0.105],
        rb: [0.165, 0.095],
        cap: [0.03, 0.035],
        rings: 0, // set to fit the vertex budget
        segs: 0,
        squash: 0.45,
        joint: joint::SPINE1,
        parent: None,
        kind: Kind::Torso,
    });
    // 1: pelvis block.
    ps.push(Part {
        a: V3::new(-0.11, -0.28, j[0].z),
        b: V3::new(0.11, -0.28, j[0].z),
        ra: [0.11, 0.105],
        rb: [0.11, 0.105],
        cap: [0.06, 0.06],
        rings: 14,
        segs: 20,
        squash: 0.6,
        joint: joint::PELVIS,
        parent: Some(0),
        kind: Kind::Pelvis,
    });
    // 2: neck, 3: head.
    ps.push(limb(
        j[joint::NECK] + V3::new(0.0, -0.04, 0.0),
        j[joint::HEAD],
        0.055,
        0.052,
        8,
        16,
        joint::NECK,
        0,
        Some(joint::HEAD),
    ));
    ps.push(Part {
        a: j[joint::HEAD] + V3::new(0.0, -0.02, 0.0),
        b: j[joint::HEAD] + V3::new(0.0, 0.15, 0.0),
        ra: [0.078, 0.092],
        rb: [0.074, 0.088],
        cap: [0.02, 0.015],
        rings: 22,
        segs: 26,
        squash: 0.85,
        joint: joint::HEAD,
        parent: Some(2),
        kind: Kind::Head,
    });
    for side in 0..2 {
        let l = |left: usize, right: usize| if side == 0 { left } else { right };
        let hip = l(joint::LEFT_HIP, joint::RIGHT_HIP);
        let knee = l(joint::LEFT_KNEE, joint::RIGHT_KNEE);
        let ankle = l(joint::LEFT_ANKLE, joint::RIGHT_ANKLE);
        let foot = l(joint::LEFT_FOOT, joint::RIGHT_FOOT);
        let shoulder = l(joint::LEFT_SHOULDER, joint::RIGHT_SHOULDER);
        let elbow = l(joint::LEFT_ELBOW, joint::RIGHT_ELBOW);
        let wrist = l(joint::LEFT_WRIST, joint::RIGHT_WRIST);
        let collar = l(joint::LEFT_COLLAR, joint::RIGHT_COLLAR);
        let first = l(joint::LEFT_HAND_FIRST, joint::RIGHT_HAND_FIRST);
        let thigh = ps.len();
        ps.push(limb(
            j[hip],
            j[knee],
            0.085,
            0.056,
            16,
            18,
            hip,
            1,
            Some(knee),
        ));
        let shin = ps.len();
        ps.push(limb(
            j[knee],
            j[ankle],
            0.054,
            0.040,
            16,
            16,
            knee,
            thigh,
            Some(ankle),
        ));
        ps.push(Part {
            a: j[ankle] + V3::new(0.0, -0.045, -0.075),
            b: j[foot] + V3::new(0.0, -0.02, 0.075),
            ra: [0.040, 0.035],
            rb: [0.045, 0.022],
            cap: [0.02, 0.02],
            rings: 12,
            segs: 14,
            squash: 0.5,
            joint: ankle,
            parent: Some(shin),
            kind: Kind::Foot,
        });
        let upper = ps.len();
        let mut up = limb(
            j[collar],
            j[elbow],
            0.052,
            0.042,
            18,
            16,
            shoulder,
            0,
            Some(elbow),
        );
        up.cap = [0.02, 0.035];
        ps.push(up);
        let fore = ps.len();
        ps.push(limb(
            j[elbow],
            j[wrist],
            0.041,
            0.030,
            16,
            16,
            elbow,
            upper,
            Some(wrist),
        ));
        let palm = ps.len();
        let mid1 = first + 3; // middle1
        ps.push(Part {
            a: j[wrist],
            b: j[mid1],
            ra: [0.034, 0.014],
            rb: [0.046, 0.013],
            cap: [0.012, 0.004],
            rings: 8,
            segs: 14,
            squash: 0.6,
            joint: wrist,
            parent: Some(fore),
            kind: Kind::Palm,
        });
        for f in 0..5 {
            let base = first + 3 * f;
            for k in 0..3 {
                let a = j[base + k];
                let b = if k < 2 {
                    j[base + k + 1]
                } else {
                    fingertip(j, base + 2)
                };
                let r = if f == 4 {
                    0.0105 - 0.001 * k as f64
                } else {
                    0.0095 - 0.0009 * k as f64
                };
                let parent = if k == 0 { palm } else { ps.len() - 1 };
                let child = if k < 2 { Some(base + k + 1) } else { None };
                let mut seg = limb(a, b, r, r * 0.9, 4, 8, base + k, parent, child);
                seg.cap = [r * 0.5, r * 0.9];
                ps.push(seg);
            }
        }
    }
    ps
}

/// Sets the torso's rings and segments (and the head's, if needed) so that the total vertex count
/// is exactly 6890.
fn fit_budget(ps: &mut [Part]) {
    const HEAD: usize = 3;
    for dh in 0..40usize {
        let (hr, hs) = (ps[HEAD].rings + dh / 5, ps[HEAD].segs + dh % 5);
        let others: usize = ps
            .iter()
            .enumerate()
            .skip(1)
            .map(|(i, p)| {
                if i == HEAD {
                    hr * hs + 2
                } else {
                    p.rings * p.segs + 2
                }
            })
            .sum();
        let left = NUM_VERTICES - others - 2;
        if let Some(segs) = (40..=64).find(|s| left % s == 0) {
            ps[HEAD].rings = hr;
            ps[HEAD].segs = hs;
            ps[0].segs = segs;
            ps[0].rings = left / segs;
            return;
        }
    }
    unreachable!("no vertex budget split found");
}

/// Smooth weight ramp: 0 at x <= 0, 1 at x >= 1.
fn ramp(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Skinning weights of a vertex on part `p` at axial parameter `t` and position `v`.
fn vertex_weights(p: &Part, t: f64, v: &V3, j: &[V3; NUM_JOINTS]) -> Vec<(usize, f64)> {
    let mut w: Vec<(usize, f64)> = Vec::new();
    match p.kind {
        Kind::Torso => {
            // Along the spine by height, then the collars near the shoulders.
            let levels = [
                (joint::PELVIS, j[joint::PELVIS].y),
                (joint::SPINE1, j[joint::SPINE1].y),
                (joint::SPINE2, j[joint::SPINE2].y),
                (joint::SPINE3, j[joint::SPINE3].y),
                (joint::NECK, j[joint::NECK].y),
            ];
            let y = v.y;
            let mut placed = false;
            for k in 0..levels.len() - 1 {
                let (ja, ya) = levels[k];
                let (jb, yb) = levels[k + 1];
                if y <= yb || k == levels.len() - 2 {
                    let s = ramp((y - ya) / (yb - ya));
                    let (ja, jb) = if jb == joint::NECK {
                        (ja, joint::SPINE3)
                    } else {
                        (ja, jb)
                    };
                    w.push((ja, 1.0 - s));
                    w.push((jb, s));
                    placed = true;
                    break;
                }
            }
            if !placed {
                w.push((joint::SPINE3, 1.0));
            }
            let c = ramp((v.x.abs() - 0.06) / 0.08) * ramp((v.y - 0.10) / 0.1);
            if c > 0.0 {
                let collar = if v.x > 0.0 {
                    joint::LEFT_COLLAR
                } else {
                    joint::RIGHT_COLLAR
                };
                for e in &mut w {
                    e.1 *= 1.0 - c;
                }
                w.push((collar, c));
            }
        }
        Kind::Pelvis => {
            let hip = if v.x > 0.0 {
                joint::LEFT_HIP
            } else {
                joint::RIGHT_HIP
            };
            let h = ramp((v.x.abs() - 0.04) / 0.1) * ramp((-0.26 - v.y) / 0.1);
            w.push((joint::PELVIS, 1.0 - h * 0.7));
            w.push((hip, h * 0.7));
        }
        Kind::Head => w.push((joint::HEAD, 1.0)),
        Kind::Foot => {
            let toe_joint = if p.joint == joint::LEFT_ANKLE {
                joint::LEFT_FOOT
            } else {
                joint::RIGHT_FOOT
            };
            let s = ramp((v.z - j[toe_joint].z + 0.02) / 0.04);
            w.push((p.joint, 1.0 - s));
            w.push((toe_joint, s));
        }
        Kind::Palm => {
            let parent = PARENTS[p.joint] as usize;
            let s = ramp((0.15 - t) / 0.3);
            w.push((p.joint, 1.0 - 0.5 * s));
            w.push((parent, 0.5 * s));
        }
        Kind::Limb { child } => {
            let parent = PARENTS[p.joint] as usize;
            let near_a = ramp((0.2 - t) / 0.25) * 0.5;
            let near_b = match child {
                Some(_) => ramp((t - 0.8) / 0.25) * 0.5,
                None => 0.0,
            };
            w.push((p.joint, 1.0 - near_a - near_b));
            if near_a > 0.0 {
                w.push((parent, near_a));
            }
            if let (Some(c), true) = (child, near_b > 0.0) {
                w.push((c, near_b));
            }
        }
    }
    // Merge duplicates, drop tiny weights, normalise.
    let mut merged: Vec<(usize, f64)> = Vec::new();
    for (jn, x) in w {
        if x <= 1e-4 {
            continue;
        }
        match merged.iter_mut().find(|e| e.0 == jn) {
            Some(e) => e.1 += x,
            None => merged.push((jn, x)),
        }
    }
    let s: f64 = merged.iter().map(|e| e.1).sum();
    for e in &mut merged {
        e.1 /= s;
    }
    merged.sort_by_key(|e| e.0);
    merged
}

/// The synthetic model's arrays, before loading.
pub struct SynthModel {
    /// Template vertices (V, 3).
    pub v_template: Array2<f64>,
    /// Faces (F, 3).
    pub faces: Vec<[u32; 3]>,
    /// Dense regressor (52, V).
    pub j_regressor: Array2<f64>,
    /// Dense skinning weights (V, 52).
    pub weights: Array2<f64>,
    /// Shape directions (V, 3, 16).
    pub shapedirs: Array3<f64>,
    /// Pose directions (V, 3, 459).
    pub posedirs: Array3<f64>,
}

/// Generates the synthetic model for `seed`.
pub fn generate(seed: u64) -> SynthModel {
    let j = design_joints();
    let mut ps = parts(&j);
    fit_budget(&mut ps);

    // Build parts and concatenate.
    let mut verts: Vec<V3> = Vec::with_capacity(NUM_VERTICES);
    let mut faces: Vec<[u32; 3]> = Vec::with_capacity(NUM_FACES);
    let mut part_of: Vec<usize> = Vec::with_capacity(NUM_VERTICES);
    let mut axial: Vec<f64> = Vec::with_capacity(NUM_VERTICES);
    let mut face_part: Vec<usize> = Vec::new();
    let mut first_vertex = Vec::new();
    for (pi, p) in ps.iter().enumerate() {
        let m = build_part(p);
        let off = verts.len() as u32;
        first_vertex.push(off as usize);
        verts.extend(m.verts);
        part_of.extend(std::iter::repeat_n(pi, m.axial.len()));
        axial.extend(m.axial);
        for f in m.faces {
            faces.push([f[0] + off, f[1] + off, f[2] + off]);
            face_part.push(pi);
        }
    }
    assert_eq!(verts.len(), NUM_VERTICES);

    // Bridges: join each part to its parent through a hidden triangular tube.
    let mut removed = vec![false; faces.len()];
    let centroid = |f: &[u32; 3], verts: &[V3]| {
        (verts[f[0] as usize] + verts[f[1] as usize] + verts[f[2] as usize]) / 3.0
    };
    let mut new_faces = Vec::new();
    for (pi, p) in ps.iter().enumerate() {
        let Some(parent) = p.parent else { continue };
        // Child face: one touching the child's a-end pole (first vertex of the part).
        let pole = first_vertex[pi] as u32;
        let fc = (0..faces.len())
            .find(|&f| face_part[f] == pi && !removed[f] && faces[f].contains(&pole))
            .expect("pole face");
        let cc = centroid(&faces[fc], &verts);
        let fp = (0..faces.len())
            .filter(|&f| face_part[f] == parent && !removed[f])
            .min_by(|&a, &b| {
                let da = (centroid(&faces[a], &verts) - cc).norm_squared();
                let db = (centroid(&faces[b], &verts) - cc).norm_squared();
                da.total_cmp(&db)
            })
            .expect("parent face");
        removed[fc] = true;
        removed[fp] = true;
        let a = faces[fc];
        let b = faces[fp];
        // Pair a_i with b_{(k - i) mod 3}, choosing k for the shortest tube.
        let k = (0..3)
            .min_by(|&k1, &k2| {
                let cost = |k: usize| -> f64 {
                    (0..3)
                        .map(|i| (verts[a[i] as usize] - verts[b[(k + 3 - i) % 3] as usize]).norm())
                        .sum()
                };
                cost(k1).total_cmp(&cost(k2))
            })
            .expect("three");
        let sb = |i: usize| b[(k + 3 - (i % 3)) % 3];
        for i in 0..3 {
            let (ai, an) = (a[i], a[(i + 1) % 3]);
            let (bi, bn) = (sb(i), sb(i + 1));
            new_faces.push([ai, an, bn]);
            new_faces.push([bn, bi, ai]);
        }
    }
    let mut faces: Vec<[u32; 3]> = faces
        .into_iter()
        .zip(&removed)
        .filter(|(_, r)| !**r)
        .map(|(f, _)| f)
        .chain(new_faces)
        .collect();
    assert_eq!(faces.len(), NUM_FACES);

    // Skinning weights.
    let mut weights: Vec<Vec<(usize, f64)>> = (0..NUM_VERTICES)
        .map(|v| vertex_weights(&ps[part_of[v]], axial[v], &verts[v], &j))
        .collect();

    // Vertex keypoints: pick the vertex nearest each body spot, then permute ids into place.
    let head = &ps[3];
    let hc = (head.a + head.b) * 0.5;
    let tip = |third: usize| fingertip(&j, third);
    let foot_bottom = |ankle: usize, foot: usize| (j[ankle].y.min(j[foot].y)) - 0.06;
    let spots: Vec<(usize, V3, Vec<usize>)> = {
        let part_idx = |pred: &dyn Fn(&Part) -> bool| -> Vec<usize> {
            ps.iter()
                .enumerate()
                .filter(|(_, p)| pred(p))
                .map(|(i, _)| i)
                .collect()
        };
        let head_parts = vec![3];
        let lfoot = part_idx(&|p| p.kind == Kind::Foot && p.joint == joint::LEFT_ANKLE);
        let rfoot = part_idx(&|p| p.kind == Kind::Foot && p.joint == joint::RIGHT_ANKLE);
        let seg = |jn: usize| part_idx(&|p| p.joint == jn && matches!(p.kind, Kind::Limb { .. }));
        let lb = joint::LEFT_HAND_FIRST;
        let rb = joint::RIGHT_HAND_FIRST;
        // Finger blocks: index, middle, pinky, ring, thumb; thirds at base + 2.
        let fy = foot_bottom(joint::LEFT_ANKLE, joint::LEFT_FOOT);
        vec![
            (0, hc + V3::new(0.0, -0.02, 0.12), head_parts.clone()),
            (1, hc + V3::new(-0.035, 0.015, 0.10), head_parts.clone()),
            (2, hc + V3::new(0.035, 0.015, 0.10), head_parts.clone()),
            (3, hc + V3::new(-0.10, 0.0, 0.0), head_parts.clone()),
            (4, hc + V3::new(0.10, 0.0, 0.0), head_parts.clone()),
            (
                5,
                V3::new(
                    j[joint::LEFT_FOOT].x - 0.03,
                    fy,
                    j[joint::LEFT_FOOT].z + 0.12,
                ),
                lfoot.clone(),
            ),
            (
                6,
                V3::new(
                    j[joint::LEFT_FOOT].x + 0.04,
                    fy,
                    j[joint::LEFT_FOOT].z + 0.10,
                ),
                lfoot.clone(),
            ),
            (
                7,
                V3::new(j[joint::LEFT_ANKLE].x, fy, j[joint::LEFT_ANKLE].z - 0.11),
                lfoot,
            ),
            (
                8,
                V3::new(
                    -(j[joint::LEFT_FOOT].x - 0.03),
                    fy,
                    j[joint::LEFT_FOOT].z + 0.12,
                ),
                rfoot.clone(),
            ),
            (
                9,
                V3::new(
                    -(j[joint::LEFT_FOOT].x + 0.04),
                    fy,
                    j[joint::LEFT_FOOT].z + 0.10,
                ),
                rfoot.clone(),
            ),
            (
                10,
                V3::new(-j[joint::LEFT_ANKLE].x, fy, j[joint::LEFT_ANKLE].z - 0.11),
                rfoot,
            ),
            (11, tip(lb + 14), seg(lb + 14)),
            (12, tip(lb + 2), seg(lb + 2)),
            (13, tip(lb + 5), seg(lb + 5)),
            (14, tip(lb + 11), seg(lb + 11)),
            (15, tip(lb + 8), seg(lb + 8)),
            (16, tip(rb + 14), seg(rb + 14)),
            (17, tip(rb + 2), seg(rb + 2)),
            (18, tip(rb + 5), seg(rb + 5)),
            (19, tip(rb + 11), seg(rb + 11)),
            (20, tip(rb + 8), seg(rb + 8)),
        ]
    };
    let mut order: Vec<usize> = (0..NUM_VERTICES).collect(); // order[new] = old
    let mut pos: Vec<usize> = (0..NUM_VERTICES).collect(); // pos[old] = new
    for (k, spot, allowed) in &spots {
        let chosen = (0..NUM_VERTICES)
            .filter(|v| allowed.contains(&part_of[*v]))
            .min_by(|&a, &b| {
                (verts[a] - spot)
                    .norm()
                    .total_cmp(&(verts[b] - spot).norm())
            })
            .expect("part has vertices");
        let target = VERTEX_KEYPOINTS[*k].1;
        let (pc, occupant) = (pos[chosen], order[target]);
        order.swap(pc, target);
        pos[chosen] = target;
        pos[occupant] = pc;
    }
    let verts: Vec<V3> = order.iter().map(|&o| verts[o]).collect();
    weights = order
        .iter()
        .map(|&o| std::mem::take(&mut weights[o]))
        .collect();
    let part_of: Vec<usize> = order.iter().map(|&o| part_of[o]).collect();
    for f in &mut faces {
        for x in f.iter_mut() {
            *x = pos[*x as usize] as u32;
        }
    }

    // Regressor: a Gaussian-weighted mean of the vertices nearest each designed joint, adjusted
    // (when that keeps the weights positive) so that it lands on the joint exactly.
    let mut j_regressor = Array2::zeros((NUM_JOINTS, NUM_VERTICES));
    for (jn, target) in j.iter().enumerate() {
        let mut near: Vec<(usize, f64)> = (0..NUM_VERTICES)
            .map(|v| (v, (verts[v] - target).norm()))
            .collect();
        near.sort_by(|a, b| a.1.total_cmp(&b.1));
        // Grow the neighbourhood until its weights can reproduce the joint exactly.
        let sizes: &[usize] = if jn >= joint::LEFT_HAND_FIRST {
            &[12, 24, 48, 96]
        } else {
            &[40, 80, 160, 320, 640]
        };
        let mut chosen = None;
        for &k in sizes {
            let w = gaussian_weights(&near[..k]);
            if let Some(adj) = exact_mean(
                near[..k].iter().map(|(v, _)| verts[*v]).collect(),
                &w,
                target,
            ) {
                chosen = Some((k, adj));
                break;
            }
        }
        let (k, w) = chosen.unwrap_or_else(|| {
            let k = sizes[sizes.len() - 1];
            (k, gaussian_weights(&near[..k]))
        });
        let near = &near[..k];
        for ((v, _), x) in near.iter().zip(w) {
            j_regressor[[jn, *v]] = x;
        }
    }

    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let floor = verts.iter().map(|v| v.y).fold(f64::INFINITY, f64::min);
    let top = verts.iter().map(|v| v.y).fold(f64::NEG_INFINITY, f64::max);
    let height = top - floor;
    // Shape directions.
    let mut shapedirs = Array3::zeros((NUM_VERTICES, 3, NUM_BETAS));
    let axis_point = |v: usize| {
        let p = &ps[part_of[v]];
        let ax = (p.b - p.a).normalize();
        p.a + ax * (verts[v] - p.a).dot(&ax)
    };
    let bumps: Vec<Vec<(V3, f64, V3)>> = (4..NUM_BETAS)
        .map(|_| {
            (0..3)
                .map(|_| {
                    let c = verts[rng.random_range(0..NUM_VERTICES)];
                    let sigma = rng.random_range(0.25..0.5);
                    let amp = V3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    ) * 0.012;
                    (c, sigma, amp)
                })
                .collect()
        })
        .collect();
    for v in 0..NUM_VERTICES {
        let x = verts[v];
        let rel = (x.y - floor) / height;
        let d0 = V3::new(x.x * 0.03, rel * 0.07, x.z * 0.03); // taller
        let d1 = (x - axis_point(v)) * 0.12; // girth
        let d2 = V3::new(
            x.x.signum() * 0.02 * ramp((x.y + 0.05) / 0.2) * ramp((x.x.abs() - 0.05) / 0.1),
            0.0,
            0.0,
        ); // shoulders
        let d3 = V3::new(0.0, -0.04 * ramp((-0.3 - x.y) / 0.8), 0.0); // leg length
        let fixed = [d0, d1, d2, d3];
        for (l, d) in fixed.iter().enumerate() {
            for c in 0..3 {
                shapedirs[[v, c, l]] = d[c];
            }
        }
        for (l, bs) in bumps.iter().enumerate() {
            let mut d = V3::zeros();
            for (c, sigma, amp) in bs {
                // Mirror-symmetric bump pair.
                let cm = V3::new(-c.x, c.y, c.z);
                let am = V3::new(-amp.x, amp.y, amp.z);
                d += amp * (-(x - c).norm_squared() / (sigma * sigma)).exp();
                d += am * (-(x - cm).norm_squared() / (sigma * sigma)).exp();
            }
            for c in 0..3 {
                shapedirs[[v, c, 4 + l]] = d[c];
            }
        }
    }

    // Pose directions: per joint and feature entry, a smooth displacement near the joint.
    let mut posedirs = Array3::zeros((NUM_VERTICES, 3, NUM_POSE_DIRS));
    for jn in 1..NUM_JOINTS {
        let sigma = if jn >= joint::LEFT_HAND_FIRST {
            0.012
        } else {
            0.06
        };
        let amp = if jn >= joint::LEFT_HAND_FIRST {
            0.0015
        } else {
            0.008
        };
        let dirs: Vec<V3> = (0..9)
            .map(|_| {
                V3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ) * amp
            })
            .collect();
        for v in 0..NUM_VERTICES {
            let g = (-(verts[v] - j[jn]).norm_squared() / (sigma * sigma)).exp();
            if g < 1e-6 {
                continue;
            }
            for (e, d) in dirs.iter().enumerate() {
                for c in 0..3 {
                    posedirs[[v, c, 9 * (jn - 1) + e]] = g * d[c];
                }
            }
        }
    }

    let mut v_template = Array2::zeros((NUM_VERTICES, 3));
    for (v, p) in verts.iter().enumerate() {
        for c in 0..3 {
            v_template[[v, c]] = p[c];
        }
    }
    let mut wd = Array2::zeros((NUM_VERTICES, NUM_JOINTS));
    for (v, row) in weights.iter().enumerate() {
        for &(jn, x) in row {
            wd[[v, jn]] = x;
        }
    }
    SynthModel {
        v_template,
        faces,
        j_regressor,
        weights: wd,
        shapedirs,
        posedirs,
    }
}

/// Normalised Gaussian weights over a neighbourhood (sigma: its farthest distance).
fn gaussian_weights(near: &[(usize, f64)]) -> Vec<f64> {
    let sigma = near[near.len() - 1].1.max(1e-3);
    let w: Vec<f64> = near
        .iter()
        .map(|(_, d)| (-(d / sigma).powi(2)).exp())
        .collect();
    let s: f64 = w.iter().sum();
    w.into_iter().map(|x| x / s).collect()
}

/// Positive weights summing to 1 with weighted mean exactly `target`: `w` tilted by
/// exp(lambda . x), lambda found by Newton's method on the convex dual. None when `target` is not
/// inside the points' convex hull.
fn exact_mean(pts: Vec<V3>, w: &[f64], target: &V3) -> Option<Vec<f64>> {
    let rel: Vec<V3> = pts.iter().map(|p| p - target).collect();
    let scale = rel.iter().map(|r| r.norm()).fold(1e-9, f64::max);
    let rel: Vec<V3> = rel.iter().map(|r| r / scale).collect();
    let mut lam = V3::zeros();
    let tilt = |lam: &V3| -> Vec<f64> {
        let e: Vec<f64> = rel
            .iter()
            .zip(w)
            .map(|(r, wi)| wi.ln() + lam.dot(r))
            .collect();
        let m = e.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let x: Vec<f64> = e.iter().map(|v| (v - m).exp()).collect();
        let s: f64 = x.iter().sum();
        x.into_iter().map(|v| v / s).collect()
    };
    for _ in 0..200 {
        let x = tilt(&lam);
        let mean: V3 = rel.iter().zip(&x).map(|(r, xi)| r * *xi).sum();
        if mean.norm() < 1e-12 {
            return Some(x);
        }
        let mut cov = nalgebra::Matrix3::zeros();
        for (r, xi) in rel.iter().zip(&x) {
            let d = r - mean;
            cov += d * d.transpose() * *xi;
        }
        let step = cov.try_inverse()? * mean;
        // Damped Newton on f(lam) = log sum w exp(lam . r), whose gradient is the mean.
        let f = |l: &V3| {
            let e: Vec<f64> = rel
                .iter()
                .zip(w)
                .map(|(r, wi)| wi.ln() + l.dot(r))
                .collect();
            let m = e.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            m + e.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
        };
        let f0 = f(&lam);
        let mut t = 1.0;
        while t > 1e-8 && f(&(lam - step * t)) > f0 - 1e-4 * t * mean.dot(&step) {
            t *= 0.5;
        }
        lam -= step * t;
        if lam.norm() > 1e4 {
            return None;
        }
    }
    None
}

impl SynthModel {
    /// Writes the AMASS "extended SMPL+H" layout (f64 arrays, uint-sentinel int64 kintree).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let mut out = NpzOut::create(path)?;
        out.add("v_template", &self.v_template)?;
        let f = Array2::from_shape_fn((self.faces.len(), 3), |(i, k)| self.faces[i][k]);
        out.add("f", &f)?;
        out.add("J_regressor", &self.j_regressor)?;
        out.add("weights", &self.weights)?;
        let kt = Array2::from_shape_fn((2, NUM_JOINTS), |(r, jn)| {
            if r == 1 {
                jn as i64
            } else if jn == 0 {
                4294967295
            } else {
                PARENTS[jn] as i64
            }
        });
        out.add("kintree_table", &kt)?;
        out.add("shapedirs", &self.shapedirs)?;
        out.add("posedirs", &self.posedirs)?;
        // Leftovers of the SMPL file that the layout carries and no one uses.
        let jt = self.j_regressor.dot(&self.v_template);
        out.add("J", &jt.slice(ndarray::s![0..24, ..]).to_owned())?;
        out.add(
            "J_regressor_prior",
            &self.j_regressor.slice(ndarray::s![0..24, ..]).to_owned(),
        )?;
        let mut wp = Array2::<f64>::zeros((NUM_VERTICES, 24));
        for v in 0..NUM_VERTICES {
            for jn in 0..NUM_JOINTS {
                let target = if jn < 22 {
                    jn
                } else if jn < joint::RIGHT_HAND_FIRST {
                    22
                } else {
                    23
                };
                wp[[v, target]] += self.weights[[v, jn]];
            }
        }
        out.add("weights_prior", &wp)?;
        out.add_str("bs_style", "lbs")?;
        out.add_str("bs_type", "lrotmin")?;
        out.finish()
    }

    /// The model, as the loader would return it after a save and load.
    pub fn to_model(&self, source: &str) -> SmplhModel {
        let nv = NUM_VERTICES;
        let mut shapedirs = Array2::zeros((nv * 3, NUM_BETAS));
        let mut posedirs = Array2::zeros((nv * 3, NUM_POSE_DIRS));
        for v in 0..nv {
            for c in 0..3 {
                for l in 0..NUM_BETAS {
                    shapedirs[[3 * v + c, l]] = self.shapedirs[[v, c, l]];
                }
                for m in 0..NUM_POSE_DIRS {
                    posedirs[[3 * v + c, m]] = self.posedirs[[v, c, m]];
                }
            }
        }
        SmplhModel::from_parts(
            source.to_string(),
            self.v_template.clone(),
            self.faces.clone(),
            Csr::from_dense(
                NUM_JOINTS,
                nv,
                self.j_regressor.as_slice().expect("standard"),
            ),
            Csr::from_dense(nv, NUM_JOINTS, self.weights.as_slice().expect("standard")),
            shapedirs,
            posedirs,
            NUM_BETAS,
        )
    }
}

/// The synthetic model for `seed`, ready to use.
pub fn model(seed: u64) -> SmplhModel {
    generate(seed).to_model(&format!("synthetic (seed {seed})"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn layout_topology_and_body_spots() {
        let m = generate(0);
        assert_eq!(m.v_template.dim(), (NUM_VERTICES, 3));
        assert_eq!(m.faces.len(), NUM_FACES);
        // A closed, consistently oriented, genus-0 surface: every directed edge once, with its twin.
        let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
        for f in &m.faces {
            for k in 0..3 {
                *edges.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        assert!(edges.values().all(|&c| c == 1), "a directed edge repeats");
        assert!(
            edges.keys().all(|&(a, b)| edges.contains_key(&(b, a))),
            "an open edge"
        );
        assert_eq!(
            NUM_VERTICES as i64 - edges.len() as i64 / 2 + NUM_FACES as i64,
            2
        );

        let v = |i: usize| {
            V3::new(
                m.v_template[[i, 0]],
                m.v_template[[i, 1]],
                m.v_template[[i, 2]],
            )
        };
        let ys: Vec<f64> = (0..NUM_VERTICES).map(|i| v(i).y).collect();
        let height = ys.iter().copied().fold(f64::MIN, f64::max)
            - ys.iter().copied().fold(f64::MAX, f64::min);
        assert!((1.6..1.85).contains(&height), "height {height}");
        let kp = |name: &str| v(VERTEX_KEYPOINTS.iter().find(|k| k.0 == name).unwrap().1);
        // Face forward (+Z) and high; the subject's left on +X.
        assert!(kp("nose").z > 0.08 && kp("nose").y > 0.35);
        assert!(kp("left_eye").x > 0.01 && kp("right_eye").x < -0.01);
        assert!(kp("left_ear").x > 0.06 && kp("right_ear").x < -0.06);
        assert!(kp("left_big_toe").z > kp("left_heel").z + 0.15);
        assert!(kp("left_heel").y < -1.1 && kp("right_small_toe").x < -0.05);
        assert!(kp("left_middle_tip").x > 0.85 && kp("right_middle_tip").x < -0.85);
        assert!(kp("left_thumb_tip").z > kp("left_pinky_tip").z + 0.05);
        // Weights: 1-4 joints, summing to 1; regressor rows: non-negative, summing to 1, and the
        // regressed joint sits where designed.
        for r in m.weights.outer_iter() {
            let nz = r.iter().filter(|&&x| x > 0.0).count();
            assert!((1..=4).contains(&nz));
            assert!((r.sum() - 1.0).abs() < 1e-12);
        }
        let design = design_joints();
        for (j, r) in m.j_regressor.outer_iter().enumerate() {
            assert!(r.iter().all(|&x| x >= 0.0));
            assert!((r.sum() - 1.0).abs() < 1e-9);
            let p: V3 = (0..NUM_VERTICES).map(|i| v(i) * r[i]).sum();
            assert!((p - design[j]).norm() < 1e-6, "joint {j}");
        }
    }

    #[test]
    fn seeds_differ_only_in_blend_directions() {
        let (a, b) = (generate(1), generate(2));
        assert_eq!(a.v_template, b.v_template);
        assert_eq!(a.faces, b.faces);
        assert_ne!(a.posedirs, b.posedirs);
        assert_eq!(generate(1).posedirs, a.posedirs);
    }
}
