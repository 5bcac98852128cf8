#!/usr/bin/env python3
"""Would keypoint offsets that depend on the viewing direction predict a held-out view better?
(README, Real captures: what was tried.)

A detector places a keypoint where its annotators clicked in each image, which may depend on the
side the body is seen from (a hip seen from the front or from the side). ehm-gpu's keypoint
calibration estimates one 3D offset per keypoint in its joint's frame, the same for every view.
This script asks whether the rest of the fit's residuals follow the viewing direction in a way
that carries over to a view the fit has not seen. For each held-out view h it takes the fit made
without h and, per keypoint k, fits by ridge least squares an offset A_k d in the body's frame
(A_k 3 x 3, d the unit direction from the point to the camera in the body's frame: x from the
right hip to the left, z up the trunk), linearised through each remaining view's pinhole
projection, to those views' residuals under 60 px; then it projects the fit's keypoints into h
with and without the offset for h's direction and prints the medians over h's detections above
MIN_CONF, as `eval --leave-one-out` scores the fit (its fit column, when the fits are made as
below). `--smooth SIGMA` instead smooths the fit's keypoints over time (a Gaussian of SIGMA
frames) before projecting them.

usage: view_dependent_offsets.py TAKE FIT_1 ... FIT_V [--lambda L] [--min-conf C]
                                 [--time-offset VIEW=FRAMES ...] [--smooth SIGMA]
  TAKE: a take folder with a Pose2Sim Calib*.toml and keypoints2d/<view>/ (67-point OpenPose
    JSON, one file per frame, as `ehm-gpu detect` writes them); distortion is ignored.
  FIT_i: fit.npz of the same take with view i (in sorted folder order) left out, e.g. a copy of
    TAKE whose take.json lists the other views ("views") and its fps.
  --time-offset: a view's clock as the full take's fit.json `time_offsets` gives it (frame t of
    that view then takes its detections at t + FRAMES, linear between frames).
"""
import argparse
import glob
import json
import os
import re
import sys
import tomllib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from view_consistency import key, rodrigues  # noqa: E402

NECK, MID_HIP, R_HIP, L_HIP = 1, 8, 9, 12
POINTS = 67


def load_detections(take, views):
    files = {v: sorted(glob.glob(os.path.join(take, "keypoints2d", v, "*.json"))) for v in views}
    frames = max(len(f) for f in files.values())
    det = np.zeros((frames, len(views), POINTS, 3))
    for vi, v in enumerate(views):
        for f in files[v]:
            t = int(re.findall(r"(\d+)", os.path.basename(f))[-1])
            people = json.load(open(f))["people"]
            if people and t < frames:
                pts = np.asarray(people[0]["pose_keypoints_2d"], float)
                if pts.size != POINTS * 3:
                    sys.exit(f"{f}: pose_keypoints_2d has {pts.size} numbers, expected {POINTS * 3}")
                det[t, vi] = pts.reshape(POINTS, 3)
    return det


def resample(det, vi, offset):
    """Frame t of view vi takes its detections at t + offset (missing outside the take)."""
    out = np.zeros_like(det[:, vi])
    frames = det.shape[0]
    for t in range(frames):
        a = int(np.floor(t + offset))
        w = t + offset - a
        if 0 <= a and a + 1 < frames:
            out[t, :, :2] = (1 - w) * det[a, vi, :, :2] + w * det[a + 1, vi, :, :2]
            out[t, :, 2] = np.minimum(det[a, vi, :, 2], det[a + 1, vi, :, 2])
    det[:, vi] = out


class Camera:
    def __init__(self, c):
        self.k = np.asarray(c["matrix"], float)
        self.r = rodrigues(c["rotation"])
        self.t = np.asarray(c["translation"], float)
        self.centre = -self.r.T @ self.t

    def project(self, p):
        q = (p @ self.r.T + self.t) @ self.k.T
        return q[..., :2] / q[..., 2:3]

    def jacobian(self, p):
        """d pixels / d world point, (..., 2, 3)."""
        c = p @ self.r.T + self.t
        x, y, z = c[..., 0], c[..., 1], c[..., 2]
        j = np.zeros(p.shape[:-1] + (2, 3))
        j[..., 0, 0] = self.k[0, 0] / z
        j[..., 0, 2] = -self.k[0, 0] * x / z**2
        j[..., 1, 1] = self.k[1, 1] / z
        j[..., 1, 2] = -self.k[1, 1] * y / z**2
        return j @ self.r


def body_frames(p):
    """Per frame the body's axes as columns: x right hip -> left hip, z up the trunk."""
    x = p[:, L_HIP] - p[:, R_HIP]
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    z = p[:, NECK] - p[:, MID_HIP]
    z -= (z * x).sum(-1, keepdims=True) * x
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], -1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("take")
    ap.add_argument("fits", nargs="+")
    ap.add_argument("--lambda", dest="lam", type=float, default=1e8)
    ap.add_argument("--min-conf", type=float, default=0.6)
    ap.add_argument("--time-offset", action="append", default=[])
    ap.add_argument("--smooth", type=float, default=0.0)
    a = ap.parse_args()
    folder = os.path.join(a.take, "keypoints2d")
    if not os.path.isdir(folder):
        sys.exit(f"{folder}: no such folder (one subfolder of OpenPose JSON per view)")
    views = sorted(os.listdir(folder))
    if len(a.fits) != len(views):
        sys.exit(f"{len(views)} views ({', '.join(views)}) but {len(a.fits)} fits")
    tomls = glob.glob(os.path.join(a.take, "Calib*.toml"))
    if not tomls:
        sys.exit(f"{a.take}: no Calib*.toml")
    calib = tomllib.load(open(tomls[0], "rb"))
    by_key = {key(k): v for k, v in calib.items() if isinstance(v, dict) and "matrix" in v}
    missing = [v for v in views if key(v) not in by_key]
    if missing:
        sys.exit(f"{tomls[0]}: no camera for view(s) {', '.join(missing)}")
    cams = [Camera(by_key[key(v)]) for v in views]
    det = load_detections(a.take, views)
    for spec in a.time_offset:
        name, _, frames = spec.partition("=")
        if name not in views:
            sys.exit(f"--time-offset {spec}: expected VIEW=FRAMES with VIEW one of {', '.join(views)}")
        try:
            resample(det, views.index(name), float(frames))
        except ValueError:
            sys.exit(f"--time-offset {spec}: FRAMES is not a number")
    frames = det.shape[0]
    plain, moved = [], []
    for h, fit in enumerate(a.fits):
        try:
            p = np.load(fit)["joints3d"][0][:frames]
        except (OSError, KeyError, ValueError) as e:
            sys.exit(f"{fit}: not a fit.npz with joints3d ({e})")
        if p.shape[0] < frames:
            sys.exit(f"{fit}: {p.shape[0]} frames, the take has {frames}")
        seen = det[:, h, :, 2] > a.min_conf
        base = np.linalg.norm(det[:, h, :, :2] - cams[h].project(p), axis=-1)
        if a.smooth > 0:
            t = np.arange(frames)
            w = np.exp(-0.5 * ((t[:, None] - t[None]) / a.smooth) ** 2)
            q = np.einsum("ts,skc->tkc", w / w.sum(1, keepdims=True), p)
            alt = np.linalg.norm(det[:, h, :, :2] - cams[h].project(q), axis=-1)
            label = f"smoothed over {a.smooth:g} frames"
        else:
            rb = body_frames(p)

            def direction(v):
                d = cams[v].centre - p
                d /= np.linalg.norm(d, axis=-1, keepdims=True)
                return np.einsum("tij,tki->tkj", rb, d)

            coef = np.zeros((POINTS, 3, 3))
            for k in range(POINTS):
                m, b = np.zeros((9, 9)), np.zeros(9)
                for v in range(len(views)):
                    ok = (det[:, v, k, 2] > a.min_conf) & (v != h)
                    if not ok.any():
                        continue
                    r = det[ok, v, k, :2] - cams[v].project(p[ok, k])
                    keep = np.linalg.norm(r, axis=-1) < 60
                    g = cams[v].jacobian(p[ok, k]) @ rb[ok]
                    d = np.einsum("nij,nk->nijk", g, direction(v)[ok, k]).reshape(-1, 2, 9)[keep]
                    m += np.einsum("nia,nib->ab", d, d)
                    b += np.einsum("nia,ni->a", d, r[keep])
                coef[k] = np.linalg.solve(m + a.lam * np.eye(9), b).reshape(3, 3)
            shift = np.einsum("tij,tkj->tki", rb, np.einsum("kij,tkj->tki", coef, direction(h)))
            alt = np.linalg.norm(det[:, h, :, :2] - cams[h].project(p + shift), axis=-1)
            label = f"with view-dependent offsets (largest {1000 * np.abs(coef).max():.0f} mm)"
        plain.append(base[seen])
        moved.append(alt[seen])
        print(f"{views[h]:<10} held out {np.median(base[seen]):6.2f} px, {label} {np.median(alt[seen]):6.2f} px")
    print(f"{'pooled':<10} held out {np.median(np.concatenate(plain)):6.2f} px, "
          f"{np.median(np.concatenate(moved)):6.2f} px")


if __name__ == "__main__":
    main()
