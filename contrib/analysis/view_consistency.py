#!/usr/bin/env python3
"""How well a take's views agree with each other, from their detections alone: the floor under
any leave-one-camera-out number (README, Real captures).

For every keypoint and frame that every view detects above MIN_CONF, a plain confidence-weighted
DLT (pinhole cameras from a Pose2Sim Calib*.toml, distortion ignored) is made from
- all views, and reprojected into each (in sample: what is left when the view itself is used),
- all views but one, and reprojected into the one left out (what `eval --leave-one-out` calls the
  plain DLT),
- each pair of views, and reprojected into each other view (which views agree with which).
Medians in pixels are printed. Keypoints are matched across views by their index in
`pose_keypoints_2d`, so any layout works; only the first 25 points are used, less those --skip
names (17,18 for BODY_25B's UpperNeck and HeadTop, which ehm-gpu drops).

usage: view_consistency.py TAKE_DIR [MIN_CONF] [--skip I,J,...]
   TAKE_DIR holds a Calib*.toml and keypoints2d/<view>/ with one OpenPose JSON per frame.
"""
import glob
import itertools
import json
import os
import re
import sys
import tomllib

import numpy as np


def rodrigues(r):
    r = np.asarray(r, float)
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def key(name):
    """Camera and folder names compared as ehm-gpu does: case, punctuation and `_json` ignored."""
    return re.sub(r"[^a-z0-9]", "", name.lower().removesuffix("_json"))


def main():
    args = sys.argv[1:]
    skip = set()
    if "--skip" in args:
        i = args.index("--skip")
        skip = {int(x) for x in args[i + 1].split(",")}
        del args[i : i + 2]
    take = args[0]
    min_conf = float(args[1]) if len(args) > 1 else 0.6
    calib = tomllib.load(open(glob.glob(os.path.join(take, "Calib*.toml"))[0], "rb"))
    cams = {key(k): v for k, v in calib.items() if isinstance(v, dict) and "matrix" in v}
    views = sorted(os.listdir(os.path.join(take, "keypoints2d")))
    proj = []
    for v in views:
        c = cams[key(v)]
        rt = np.hstack([rodrigues(c["rotation"]), np.asarray(c["translation"], float)[:, None]])
        proj.append(np.asarray(c["matrix"], float) @ rt)
    frames = {}
    for vi, v in enumerate(views):
        for f in glob.glob(os.path.join(take, "keypoints2d", v, "*.json")):
            digits = re.findall(r"(\d+)", os.path.basename(f))
            people = json.load(open(f))["people"]
            if not digits or not people:
                continue
            pts = np.asarray(people[0]["pose_keypoints_2d"][:75], float).reshape(-1, 3)
            frames.setdefault(int(digits[-1]), {})[vi] = pts
    n = len(views)

    def dlt(obs):
        rows = []
        for vi, (x, y, c) in obs:
            rows += [c * (x * proj[vi][2] - proj[vi][0]), c * (y * proj[vi][2] - proj[vi][1])]
        h = np.linalg.svd(np.asarray(rows))[2][-1]
        return h[:3] / h[3]

    def err(vi, p, uv):
        q = proj[vi] @ np.append(p, 1.0)
        return float(np.linalg.norm(q[:2] / q[2] - uv))

    inside, held, pairs = [[] for _ in views], [[] for _ in views], {}
    for per_view in frames.values():
        if len(per_view) < n:
            continue
        for k in range(min(len(p) for p in per_view.values())):
            if k in skip:
                continue
            obs = [(vi, per_view[vi][k]) for vi in range(n)]
            if any(o[2] < min_conf for _, o in obs):
                continue
            every = dlt(obs)
            for vi, o in obs:
                inside[vi].append(err(vi, every, o[:2]))
                held[vi].append(err(vi, dlt([x for x in obs if x[0] != vi]), o[:2]))
            for a, b in itertools.combinations(range(n), 2):
                p = dlt([obs[a], obs[b]])
                for c in range(n):
                    if c not in (a, b):
                        pairs.setdefault((a, b), {}).setdefault(c, []).append(err(c, p, obs[c][1][:2]))
    if not inside[0]:
        sys.exit(f"{take}: no keypoint seen by all {n} views above {min_conf}")
    print(f"{take}: {len(inside[0])} keypoints seen by all {n} views above {min_conf}; median px")
    for vi, v in enumerate(views):
        print(f"  {v:<12} in sample {np.median(inside[vi]):6.1f}   held out {np.median(held[vi]):6.1f}")
    for (a, b), into in pairs.items():
        cols = ", ".join(f"{views[c]} {np.median(e):.1f}" for c, e in into.items())
        print(f"  {views[a]} + {views[b]} predict {cols}")


if __name__ == "__main__":
    main()
