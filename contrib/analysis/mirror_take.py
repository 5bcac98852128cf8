#!/usr/bin/env python3
"""The mirror image of a take: the world's x axis negated, the cameras and detections with it,
the person's left and right swapped (README, Real captures).

Fitting a take and its mirror image tells whether a left-right difference in the fit comes from
the body model (it then stays with the label: the mirrored take's "left" hand is still the worse
one) or from the detections (it follows the person's physical side to the other label). A plain
DLT gives the same numbers on both, which checks the mirroring.

The world point X becomes M X with M = diag(-1, 1, 1). A camera with world-to-camera rotation R
and translation t becomes R' = M R M, t' = M t (a proper rotation: det M^2 = 1); its
camera-frame points are then mirrored in x, so every pixel x becomes 2 cx - x about the
principal point, and the tangential distortion p2 changes sign (k1, k2, k3 and p1 keep theirs).
Rodrigues vectors w become (w0, -w1, -w2).

Pose2Sim layouts only: a Calib*.toml (pinhole cameras) and keypoints2d/<view>/ with one OpenPose
JSON per frame whose `pose_keypoints_2d` holds BODY_25 (25 points) or ehm-gpu's 67 (BODY_25 and
both hands); `hand_left_keypoints_2d` and `hand_right_keypoints_2d` are swapped when present.
Views are matched to cameras by the digits in their names (cam01 and cam_01 alike).

usage: mirror_take.py TAKE_DIR OUT_DIR
"""
import glob
import json
import os
import re
import shutil
import sys
import tomllib

# BODY_25's left-right pairs (0 nose, 1 neck and 8 mid-hip stay).
BODY_PAIRS = [(2, 5), (3, 6), (4, 7), (9, 12), (10, 13), (11, 14), (15, 16), (17, 18),
              (19, 22), (20, 23), (21, 24)]
HAND = 21


def permutation(n):
    """Index map of a mirrored pose array of n points (25 or 67)."""
    if n not in (25, 67):
        raise SystemExit(f"pose_keypoints_2d has {n} points; expected 25 (BODY_25) or 67")
    perm = list(range(n))
    for a, b in BODY_PAIRS:
        perm[a], perm[b] = b, a
    if n == 67:
        for i in range(HAND):
            perm[25 + i], perm[25 + HAND + i] = 25 + HAND + i, 25 + i
    return perm


def mirror_points(flat, cx, perm=None):
    """x -> 2 cx - x for detected points (OpenPose writes (0, 0, 0) for none), reordered."""
    n = len(flat) // 3
    perm = perm or list(range(n))
    out = []
    for i in range(n):
        x, y, c = flat[3 * perm[i]:3 * perm[i] + 3]
        if (x, y, c) != (0, 0, 0):
            x = 2.0 * cx - x
        out += [x, y, c]
    return out


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[ " + ", ".join(toml_value(x) for x in v) + "]"


def main():
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    src, dst = sys.argv[1:]
    calibs = sorted(glob.glob(os.path.join(src, "Calib*.toml")))
    if not calibs:
        raise SystemExit(f"{src}: no Calib*.toml")
    with open(calibs[0], "rb") as f:
        calib = tomllib.load(f)
    if os.path.exists(dst):
        raise SystemExit(f"{dst} exists; give a new folder")
    os.makedirs(dst)
    for name in os.listdir(src):
        if name == "take.json":
            shutil.copy(os.path.join(src, name), dst)
    cx = {}
    lines = []
    for section, cam in calib.items():
        if not isinstance(cam, dict) or "matrix" not in cam:
            lines += [f"[{section}]"] + [f"{k} = {toml_value(v)}" for k, v in cam.items()] + [""]
            continue
        cam = dict(cam)
        w, t, d = cam["rotation"], cam["translation"], list(cam["distortions"])
        cam["rotation"] = [w[0], -w[1], -w[2]]
        cam["translation"] = [-t[0], t[1], t[2]]
        if len(d) > 3:
            d[3] = -d[3]
        cam["distortions"] = d
        digits = re.sub(r"\D", "", section)
        cx[digits] = cam["matrix"][0][2]
        lines += [f"[{section}]"] + [f"{k} = {toml_value(v)}" for k, v in cam.items()] + [""]
    with open(os.path.join(dst, os.path.basename(calibs[0])), "w") as f:
        f.write("\n".join(lines))
    views = sorted(os.listdir(os.path.join(src, "keypoints2d")))
    for view in views:
        digits = re.sub(r"\D", "", view)
        if digits not in cx:
            raise SystemExit(f"view {view}: no camera with the number {digits} in {calibs[0]}")
        os.makedirs(os.path.join(dst, "keypoints2d", view))
        for path in sorted(glob.glob(os.path.join(src, "keypoints2d", view, "*.json"))):
            with open(path) as f:
                frame = json.load(f)
            for person in frame.get("people", []):
                pose = person["pose_keypoints_2d"]
                person["pose_keypoints_2d"] = mirror_points(pose, cx[digits], permutation(len(pose) // 3))
                left = person.get("hand_left_keypoints_2d")
                right = person.get("hand_right_keypoints_2d")
                if left is not None and right is not None:
                    person["hand_left_keypoints_2d"] = mirror_points(right, cx[digits])
                    person["hand_right_keypoints_2d"] = mirror_points(left, cx[digits])
            with open(os.path.join(dst, "keypoints2d", view, os.path.basename(path)), "w") as f:
                json.dump(frame, f)
    print(f"wrote {dst}: {len(views)} views, {len(cx)} cameras mirrored")


if __name__ == "__main__":
    main()
