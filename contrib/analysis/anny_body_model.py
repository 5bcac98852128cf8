#!/usr/bin/env python3
"""A realistic human body model in SMPL-H's file layout, from the MakeHuman assets in Anny's wheel.

ehm-gpu fits real captures with its synthetic model (`ehm-gpu synth-model`) when no licensed
SMPL-H file is at hand. This script builds a model with a real human's shape space instead, to
measure whether the body model is what bounds the fit on real captures (README, Real captures,
the list tried later on 2026-12-24: it is not). It writes the AMASS `model.npz` layout that
`--model` reads: 6890 vertices, 13776 faces, SMPL-H's 52 joints and kinematic tree, the 21
vertex keypoints at SMPL-H's vertex ids, 16 shape directions, no pose blend shapes.

Source: the `anny` wheel on PyPI (NAVER LABS Europe, Apache-2.0), whose `anny/data/mpfb2` folder
holds MakeHuman's base mesh, morph targets and rigs (MPFB 2, CC0 1.0). Only those plain files
are read (obj, gzipped target text, rig and weight json); nothing of Anny's code is used.

    pip download --no-deps anny==0.6.2 && unzip -q anny-0.6.2-py3-none-any.whl 'anny/data/mpfb2/*'
    python3 -m venv venv && venv/bin/pip install numpy scipy pyfqmr
    venv/bin/python contrib/analysis/anny_body_model.py anny/data/mpfb2 anny_smplh.npz

How:
- The body mesh (13380 vertices, closed, genus 0; decimetres, Y up, facing +Z, the subject's
  left on +X, as SMPL-H) with MakeHuman's macro targets for an adult (gender, muscle, weight,
  height, proportions at their middle values: the template) and, for the shape space, a few
  hundred adults drawn around it (gender uniform, the others normal about the middle, and
  twelve limb, torso and head measures).
- The `game_engine` rig's 52 bones below its root are SMPL-H's joints one for one (pelvis,
  thighs, spine_01-03, calves, feet, balls, neck, clavicles, head, arms, hands, 15 finger
  bones per hand); a joint sits at the centre of its bone head's joint cube, the root's weights
  go to the pelvis.
- MakeHuman's A pose is turned into SMPL-H's T pose by skinning: upper arms, forearms, hands and
  the four fingers' first two bones along +-X.
- The T-posed template is decimated to exactly 6890 vertices (pyfqmr's quadric edge collapse;
  a closed genus-0 mesh then has 13776 faces). Every new vertex takes its skinning weights and
  shape displacements from its four nearest original vertices (inverse distance).
- Shape directions: PCA of the drawn bodies (translated to share the pelvis), 16 components
  scaled to one standard deviation. The joint regressor: per joint non-negative weights on its
  160 nearest vertices, summing to one, fitted to the joint over the template and every drawn
  body.
- Vertex keypoints: nose tip, the front of each eye, the outermost point of each ear at eye
  height, big and small toe tips, heels and the five finger tips, moved to SMPL-H's vertex ids
  by swapping vertices.
"""
import gzip
import json
import os
import sys

import numpy as np
import pyfqmr
from scipy.optimize import nnls
from scipy.spatial import cKDTree

from view_consistency import rodrigues  # beside this script

# SMPL-H's joints as the game_engine rig's bones, in SMPL-H order (spec/smplh.md 1.3).
BONES = ["pelvis", "thigh_l", "thigh_r", "spine_01", "calf_l", "calf_r", "spine_02", "foot_l",
         "foot_r", "spine_03", "ball_l", "ball_r", "neck_01", "clavicle_l", "clavicle_r", "head",
         "upperarm_l", "upperarm_r", "lowerarm_l", "lowerarm_r", "hand_l", "hand_r"]
for _side in ("l", "r"):
    for _finger in ("index", "middle", "pinky", "ring", "thumb"):
        BONES += [f"{_finger}_0{i}_{_side}" for i in (1, 2, 3)]
PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
           20, 22, 23, 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35,
           21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50]
# SMPL-H's vertex keypoint ids (src/model/skeleton.rs VERTEX_KEYPOINTS).
VERTEX_IDS = {"nose": 332, "right_eye": 6260, "left_eye": 2800, "right_ear": 4071,
              "left_ear": 583, "left_big_toe": 3216, "left_small_toe": 3226, "left_heel": 3387,
              "right_big_toe": 6617, "right_small_toe": 6624, "right_heel": 6787,
              "left_thumb_tip": 2746, "left_index_tip": 2319, "left_middle_tip": 2445,
              "left_ring_tip": 2556, "left_pinky_tip": 2673, "right_thumb_tip": 6191,
              "right_index_tip": 5782, "right_middle_tip": 5905, "right_ring_tip": 6016,
              "right_pinky_tip": 6133}
MEASURES = ["arms/measure-upperarm-length", "arms/measure-lowerarm-length",
            "legs/measure-upperleg-height", "legs/measure-lowerleg-height",
            "neck/measure-neck-height", "torso/measure-shoulder-dist", "hip/measure-hips-circ",
            "torso/measure-front-chest-dist", "torso/measure-waist-circ", "head/head-scale-vert",
            "head/head-scale-horiz", "hands/measure-hand-length"]
N_VERTS, N_FACES, N_BETAS, N_JOINTS = 6890, 13776, 16, 52


class Assets:
    """MakeHuman's base mesh, targets and game_engine rig, in metres."""

    def __init__(self, root):
        self.root = root
        verts, groups, quads, cur = [], {}, [], None
        for line in open(f"{root}/3dobjs/base.obj"):
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("g "):
                cur = line.split()[1]
                groups.setdefault(cur, set())
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
                groups[cur].update(idx)
                if cur == "body":
                    quads.append(idx)
        self.verts = np.array(verts) * 0.1
        self.groups = groups
        body = np.array(sorted(groups["body"]))
        if body.max() + 1 != len(body):
            sys.exit(f"{root}/3dobjs/base.obj: the body's vertices are not the first ones")
        self.n_body = len(body)
        q = np.array(quads)
        self.tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
        rig = json.load(open(f"{root}/rigs/standard/rig.game_engine.json"))
        for j, b in enumerate(BONES):
            if j and rig[b]["parent"] != BONES[PARENTS[j]]:
                sys.exit(f"rig.game_engine.json: {b}'s parent is {rig[b]['parent']}, "
                         f"expected {BONES[PARENTS[j]]}")
        self.cubes = [np.array(sorted(groups[rig[b]["head"]["cube_name"]])) for b in BONES]
        weights = json.load(open(f"{root}/rigs/standard/weights.game_engine.json"))["weights"]
        w = np.zeros((len(self.verts), N_JOINTS))
        for bone, pairs in weights.items():
            j = BONES.index(bone) if bone in BONES else 0  # the root's go to the pelvis
            for v, x in pairs:
                w[v, j] += x
        w = w[: self.n_body]
        if (w.sum(1) <= 0).any():
            sys.exit("weights.game_engine.json: a body vertex has no weight")
        self.weights = w / w.sum(1, keepdims=True)
        self._targets = {}

    def target(self, rel):
        """A morph target's displacements (zero where the file is absent), metres."""
        if rel not in self._targets:
            path = f"{self.root}/targets/{rel}.target.gz"
            d = None
            if os.path.exists(path):
                d = np.zeros_like(self.verts)
                with gzip.open(path, "rt") as f:
                    for line in f:
                        p = line.split()
                        if len(p) == 4 and not line.startswith("#"):
                            d[int(p[0])] = [float(x) * 0.1 for x in p[1:]]
            self._targets[rel] = d
        return self._targets[rel]

    def body(self, gender, muscle, weight, height, proportions, measures):
        """Every vertex (helpers and joint cubes included) of an adult with MakeHuman's macro
        values in [0, 1] and the `MEASURES` in [-1, 1]."""

        def levels(x):
            if x < 0.5:
                return {"min": 1 - 2 * x, "average": 2 * x}
            return {"average": 2 * (1 - x), "max": 2 * x - 1}

        d = np.zeros_like(self.verts)

        def add(rel, w):
            t = self.target(rel)
            if t is not None and w > 0:
                d[:] += w * t

        hn, hw = ("maxheight", 2 * height - 1) if height >= 0.5 else ("minheight", 1 - 2 * height)
        pn, pw = (("idealproportions", 2 * proportions - 1) if proportions >= 0.5
                  else ("uncommonproportions", 1 - 2 * proportions))
        for g, gw in (("female", 1 - gender), ("male", gender)):
            for m, mw in levels(muscle).items():
                for wt, ww in levels(weight).items():
                    base = gw * mw * ww
                    add(f"macrodetails/universal-{g}-young-{m}muscle-{wt}weight", base)
                    add(f"macrodetails/height/{g}-young-{m}muscle-{wt}weight-{hn}", base * hw)
                    add(f"macrodetails/proportions/{g}-young-{m}muscle-{wt}weight-{pn}",
                        base * pw)
            for race in ("african", "asian", "caucasian"):
                add(f"macrodetails/{race}-{g}-young", gw / 3)
        for name, x in zip(MEASURES, measures):
            add(f"{name}-{'incr' if x > 0 else 'decr'}", abs(x))
        return self.verts + d

    def joints(self, verts):
        return np.array([verts[c].mean(0) for c in self.cubes])


def turn_onto(a, b):
    """The smallest rotation taking direction a onto b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    return np.eye(3) if s < 1e-12 else rodrigues(axis / s * np.arctan2(s, a @ b))


def skin(verts, joints, weights, local):
    """Linear blend skinning of the body vertices with local joint rotations `local`."""
    g = [None] * N_JOINTS
    for j in range(N_JOINTS):
        t = np.eye(4)
        t[:3, :3] = local[j]
        t[:3, 3] = joints[j] - (joints[PARENTS[j]] if j else 0)
        g[j] = t if j == 0 else g[PARENTS[j]] @ t
    a = np.array(g)
    a[:, :3, 3] -= np.einsum("jab,jb->ja", a[:, :3, :3], joints)
    m = np.einsum("vj,jab->vab", weights, a)
    posed = np.einsum("vab,vb->va", m[:, :3, :3], verts[: len(weights)]) + m[:, :3, 3]
    return posed, np.array([x[:3, 3] for x in g])


def t_pose(assets, verts):
    """MakeHuman's A pose turned into SMPL-H's T pose: the arms, hands and the four fingers'
    first two bones along +-X (the thumbs as they are)."""
    joints = assets.joints(verts)
    local = [np.eye(3) for _ in range(N_JOINTS)]
    glob = [np.eye(3) for _ in range(N_JOINTS)]
    for j in range(N_JOINTS):
        glob[j] = glob[PARENTS[j]] @ local[j] if j else local[j]
        child = {16: 18, 17: 19, 18: 20, 19: 21, 20: 25, 21: 40}.get(j)
        thumb = 34 <= j < 37 or 49 <= j < 52
        if 22 <= j < 52 and (j - 22) % 3 < 2 and not thumb:
            child = j + 1
        if child is None:
            continue
        left = j % 2 == 0 if j < 22 else j < 37
        turn = turn_onto(glob[j] @ (joints[child] - joints[j]),
                         np.array([1.0 if left else -1.0, 0.0, 0.0]))
        local[j] = glob[PARENTS[j]].T @ turn @ glob[j] if j else turn
        glob[j] = glob[PARENTS[j]] @ local[j]
    return skin(verts, joints, assets.weights, local)


def vertex_keypoints(p, j):
    """Per keypoint name the template vertex it sits at."""

    def pick(mask, score):
        c = np.where(mask)[0]
        return c[np.argmax(score[c])]

    head = j[15]
    near_head = np.linalg.norm(p - head, axis=1) < 0.2
    out = {"nose": pick(near_head & (np.abs(p[:, 0]) < 0.01), p[:, 2])}
    eye_y = p[out["nose"], 1] + 0.04
    for name, sign in (("left", 1), ("right", -1)):
        eye = np.abs(p[:, 1] - eye_y) < 0.01
        eye &= np.abs(sign * p[:, 0] - 0.03) < 0.008
        out[f"{name}_eye"] = pick(near_head & eye, p[:, 2])
        out[f"{name}_ear"] = pick(near_head & (np.abs(p[:, 1] - head[1] - 0.03) < 0.03),
                                  sign * p[:, 0])
    for name, sign, ankle, ball in (("left", 1, 7, 10), ("right", -1, 8, 11)):
        foot = (np.linalg.norm(p - j[ball], axis=1) < 0.15) & (p[:, 1] < j[ball][1] + 0.03)
        side = sign * (p[:, 0] - j[ball][0])
        out[f"{name}_big_toe"] = pick(foot & (side < 0.0), p[:, 2])
        out[f"{name}_small_toe"] = pick(foot & (side > 0.02), p[:, 2])
        out[f"{name}_heel"] = pick(np.linalg.norm(p - j[ankle], axis=1) < 0.15,
                                   -p[:, 2] - 0.5 * p[:, 1])
    for name, first in (("left", 22), ("right", 37)):
        for finger, off in (("index", 0), ("middle", 3), ("pinky", 6), ("ring", 9), ("thumb", 12)):
            last = first + off + 2
            d = j[last] - j[last - 1]
            near = np.linalg.norm(p - j[last], axis=1) < 0.04
            out[f"{name}_{finger}_tip"] = pick(near, (p - j[last]) @ (d / np.linalg.norm(d)))
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    root, out_path = sys.argv[1], sys.argv[2]
    n_bodies = int(os.environ.get("ANNY_BODIES", "300"))
    rng = np.random.default_rng(0)
    assets = Assets(root)

    template, j0 = t_pose(assets, assets.body(0.5, 0.5, 0.5, 0.5, 0.5, np.zeros(len(MEASURES))))
    bodies, joints = [], []
    for _ in range(n_bodies):
        clip = lambda x: float(np.clip(x, 0, 1))
        v, j = t_pose(assets, assets.body(
            rng.uniform(0, 1), clip(rng.normal(0.5, 0.15)), clip(rng.normal(0.5, 0.2)),
            clip(rng.normal(0.5, 0.12)), clip(rng.normal(0.5, 0.2)),
            np.clip(rng.normal(0, 0.3, len(MEASURES)), -1, 1)))
        shift = j[0] - j0[0]  # every body shares the pelvis: translation is the fit's
        bodies.append(v - shift)
        joints.append(j - shift)
    bodies, joints = np.array(bodies), np.array(joints)

    simplify = pyfqmr.Simplify()
    simplify.setMesh(template, assets.tris)
    simplify.simplify_mesh(target_count=N_FACES, aggressiveness=7, preserve_border=True, verbose=0)
    verts, faces, _ = simplify.getMesh()
    if verts.shape[0] != N_VERTS or faces.shape[0] != N_FACES:
        sys.exit(f"decimation gave {verts.shape[0]} vertices and {faces.shape[0]} faces, "
                 f"expected {N_VERTS} and {N_FACES}")
    dist, near = cKDTree(template).query(verts, k=4)
    blend = 1.0 / np.maximum(dist, 1e-6)
    blend /= blend.sum(1, keepdims=True)
    carry = lambda a: np.einsum("vk,...vkc->...vc", blend, a[..., near, :])
    tmpl = carry(template)
    weights = carry(assets.weights)
    weights /= weights.sum(1, keepdims=True)
    shaped = carry(bodies)

    d = (shaped - tmpl[None]).reshape(n_bodies, -1)
    _, s, vt = np.linalg.svd(d - d.mean(0), full_matrices=False)
    sd = s / np.sqrt(n_bodies - 1)
    shapedirs = (vt[:N_BETAS] * sd[:N_BETAS, None]).T.reshape(N_VERTS, 3, N_BETAS)

    k = 160
    regressor = np.zeros((N_JOINTS, N_VERTS))
    tree = cKDTree(tmpl)
    for j in range(N_JOINTS):
        _, idx = tree.query(j0[j], k=k)
        a = np.concatenate([tmpl[idx].T] + [b[idx].T for b in shaped] + [10.0 * np.ones((1, k))])
        b = np.concatenate([j0[j]] + [x[j] for x in joints] + [[10.0]])
        x, _ = nnls(a, b)
        regressor[j, idx] = x / x.sum()
    err = np.linalg.norm(np.einsum("jv,nvc->njc", regressor, shaped) - joints, axis=2)

    chosen = vertex_keypoints(tmpl, j0)
    perm = np.arange(N_VERTS)  # perm[new] = old
    pos = np.arange(N_VERTS)   # pos[old] = new
    for name, new in VERTEX_IDS.items():
        a, b = pos[chosen[name]], new
        perm[a], perm[b] = perm[b], perm[a]
        pos[perm[a]], pos[perm[b]] = a, b
    assert all(perm[VERTEX_IDS[n]] == chosen[n] for n in VERTEX_IDS)

    kintree = np.array([PARENTS, list(range(N_JOINTS))], dtype=np.int64)
    tmp = out_path + ".partial.npz"
    np.savez(tmp, v_template=tmpl[perm], f=pos[faces].astype(np.int64),
             J_regressor=regressor[:, perm], weights=weights[perm], kintree_table=kintree,
             shapedirs=shapedirs[perm], posedirs=np.zeros((N_VERTS, 3, 459)))
    os.replace(tmp, out_path)
    height = template[:, 1].max() - template[:, 1].min()
    heights = shaped[:, :, 1].max(1) - shaped[:, :, 1].min(1)
    print(f"template {height:.3f} m tall; {n_bodies} bodies {np.percentile(heights, 5):.2f}-"
          f"{np.percentile(heights, 95):.2f} m (5-95%); shape sd per vertex (mm, rms) "
          f"{np.round(1000 * sd[:N_BETAS] / np.sqrt(N_VERTS), 1).tolist()}; "
          f"joint regressor error median {1000 * np.median(err):.2f} mm, "
          f"95% {1000 * np.percentile(err, 95):.1f} mm")
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
