#!/usr/bin/env python3
"""A vectorised numpy exhaustive-pair RANSAC triangulation: the baseline `ehm-gpu triangulate`
is compared with on many-view takes (README, Performance).

It synthesises a take of the given size (VIEWS cameras on a ring, FRAMES x 67 points, 4 px noise,
10% outliers) and times the RANSAC alone. Numpy gets every advantage: pinhole cameras (no
undistortion), all points of a pair in one batched solve, no refinement after the vote.

usage: numpy_ransac.py VIEWS FRAMES
"""
import sys
import time

import numpy as np


def main():
    views, frames = int(sys.argv[1]), int(sys.argv[2])
    rng = np.random.default_rng(0)
    n = frames * 67
    # Cameras on a ring looking at the origin, pinhole 3840x2160.
    ang = 2 * np.pi * np.arange(views) / views
    centers = np.stack([3 * np.cos(ang), 3 * np.sin(ang), 1.2 + 0.3 * (np.arange(views) % 3)], 1)
    P = []
    for c in centers:
        f = -c / np.linalg.norm(c)
        r = np.cross(f, [0, 0, 1.0]); r /= np.linalg.norm(r)
        u = np.cross(r, f)
        R = np.stack([r, -u, f])
        K = np.array([[1800.0, 0, 1920], [0, 1800, 1080], [0, 0, 1]])
        P.append(K @ np.hstack([R, (-R @ c)[:, None]]))
    P = np.array(P)  # (V, 3, 4)
    X = np.concatenate([rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(0.1, 1.9, (n, 1))], 1)
    Xh = np.concatenate([X, np.ones((n, 1))], 1)
    uvw = np.einsum("vij,nj->vni", P, Xh)
    uv = uvw[..., :2] / uvw[..., 2:]
    uv += rng.normal(0, 4, uv.shape)
    out = rng.random((views, n)) < 0.1
    uv[out] = rng.uniform(0, 3840, (out.sum(), 2))
    conf = np.where(out, 0.5, 0.9)

    t0 = time.time()
    thr2 = 35.0 ** 2
    best_count = np.full(n, -1)
    best_cost = np.full(n, np.inf)
    best_X = np.zeros((n, 4))
    for i in range(views):
        for j in range(i + 1, views):
            # Batched homogeneous DLT of the pair for every point.
            A = np.empty((n, 4, 4))
            for r, (v, k) in enumerate([(i, 0), (i, 1), (j, 0), (j, 1)]):
                A[:, r] = (uv[v, :, k][:, None] * P[v, 2][None] - P[v, k][None]) * conf[v][:, None]
            _, _, vt = np.linalg.svd(A)
            Xp = vt[:, -1]
            proj = np.einsum("vij,nj->vni", P, Xp)
            e2 = ((proj[..., :2] / proj[..., 2:] - uv) ** 2).sum(-1)
            inl = e2 < thr2
            count = inl.sum(0)
            cost = np.minimum(e2, thr2).sum(0)
            better = (count > best_count) | ((count == best_count) & (cost < best_cost))
            best_count = np.where(better, count, best_count)
            best_cost = np.where(better, cost, best_cost)
            best_X[better] = Xp[better]
    dt = time.time() - t0
    Xb = best_X[:, :3] / best_X[:, 3:]
    err = np.linalg.norm(Xb - X, axis=1)
    print(f"numpy exhaustive RANSAC: {views} views, {frames} frames, {views * (views - 1) // 2} pairs, "
          f"{n} points in {dt:.2f} s; median error {1e3 * np.median(err):.1f} mm")


if __name__ == "__main__":
    main()
