#!/usr/bin/env python3
"""NumPy reference of Monodepth2's velodyne -> depth map (`generate_depth_map`, spec §5.3) and a
timing harness for groco's `gt::velodyne_depth_map(.., GtMode::Monodepth2, ..)`.

Written from the spec (not copied from monodepth2). Only needs numpy. Run by hand:

    python tools/ref/md2_gt.py --calib ../shared/data/kitti_raw/2011_09_26 \
        --velo ../shared/data/kitti_object_000114/000114.bin --vel-depth \
        [--cam 2] [--out D.npy] [--compare REF.npy] [--iters N] [--impl loop|vectorized]
        [--compute-only]

`--impl loop` (default) resolves duplicates the way Monodepth2 does (a Counter over the buggy
linear index, then one `np.where` per duplicated index), so its time is Monodepth2's cost;
`--impl vectorized` gives the same map with np.unique (a fairer NumPy baseline). By default each
timed call also reads the calibration and the scan, as generate_depth_map does; `--compute-only`
times the projection alone. The last line printed is `median_ms=X`.
"""

import argparse
import os
import sys
import time
from collections import Counter

import numpy as np

NUMERIC_CHARS = set("0123456789.e+- ")


def read_kv(path):
    """`KEY: VALUES` lines; values made only of digits, '.', 'e', '+', '-' and spaces are numbers."""
    out = {}
    with open(path) as f:
        for line in f:
            if ":" not in line:
                continue
            key, value = line.split(":", 1)
            value = value.strip()
            if value and set(value) <= NUMERIC_CHARS:
                try:
                    out[key.strip()] = np.array([float(t) for t in value.split()])
                except ValueError:
                    pass
    return out


def velo_to_image(calib_dir, cam):
    """P_velo2im = P_rect_0cam (3x4) . R_rect_00 (4x4) . [R T; 0 0 0 1], and the (h, w) of S_rect_02."""
    c2c = read_kv(os.path.join(calib_dir, "calib_cam_to_cam.txt"))
    v2c = read_kv(os.path.join(calib_dir, "calib_velo_to_cam.txt"))
    tv = np.eye(4)
    tv[:3, :3] = v2c["R"].reshape(3, 3)
    tv[:3, 3] = v2c["T"]
    r0 = np.eye(4)
    r0[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    p = c2c["P_rect_0%d" % cam].reshape(3, 4)
    w, h = c2c["S_rect_02"].astype(np.int64)
    return p @ r0 @ tv, (int(h), int(w))


def load_velodyne(path):
    pts = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    pts[:, 3] = 1.0  # homogeneous
    return pts


def depth_map(p_velo2im, shape, velo, vel_depth, impl="loop"):
    h, w = shape
    velo = velo[velo[:, 0] >= 0]  # forward points only
    q = np.dot(p_velo2im, velo.T).T  # float64
    q[:, :2] /= q[:, 2:3]
    if vel_depth:
        q[:, 2] = velo[:, 0]  # LiDAR x as depth (Eigen export)
    # MATLAB devkit convention: 1-based pixel -> subtract 1; np.round is half-to-even.
    q[:, 0] = np.round(q[:, 0]) - 1
    q[:, 1] = np.round(q[:, 1]) - 1
    keep = (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] < w) & (q[:, 1] < h)
    q = q[keep]
    u = q[:, 0].astype(np.int64)
    v = q[:, 1].astype(np.int64)
    d = q[:, 2]
    depth = np.zeros((h, w))
    depth[v, u] = d  # later points overwrite earlier ones
    # Duplicates through the (buggy, monodepth2 #506) linear index v*(w-1) + u - 1: the pixel of
    # the first point of each repeated index gets the group's minimum depth.
    idx = v * (w - 1) + u - 1
    if impl == "loop":
        for key, count in Counter(idx.tolist()).items():
            if count > 1:
                members = np.nonzero(idx == key)[0]
                depth[v[members[0]], u[members[0]]] = d[members].min()
    else:
        order = np.argsort(idx, kind="stable")
        keys, start, counts = np.unique(idx[order], return_index=True, return_counts=True)
        mins = np.minimum.reduceat(d[order], start)
        dup = counts > 1
        first = order[start[dup]]
        depth[v[first], u[first]] = mins[dup]
    depth[depth < 0] = 0
    return depth


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calib", required=True, help="KITTI raw date directory (calib_cam_to_cam.txt, calib_velo_to_cam.txt)")
    ap.add_argument("--velo", required=True, help="velodyne .bin (float32 x y z r)")
    ap.add_argument("--cam", type=int, default=2)
    ap.add_argument("--vel-depth", action="store_true", help="store LiDAR x instead of camera z")
    ap.add_argument("--out", help="write the float32 (H, W) map as .npy")
    ap.add_argument("--compare", help="reference .npy: print mask equality and max |diff|")
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--impl", choices=["loop", "vectorized"], default="loop")
    ap.add_argument("--compute-only", action="store_true", help="time the projection only (files read once)")
    a = ap.parse_args()

    # Timed: what one call of Monodepth2's generate_depth_map does (read both calibration files
    # and the scan, project, resolve duplicates) plus the float32 cast; --compute-only reads the
    # files once and times the projection and duplicate pass alone (groco's `velodyne_depth_map`).
    m, shape = velo_to_image(a.calib, a.cam)
    velo = load_velodyne(a.velo)
    times = []
    depth = None
    for _ in range(max(1, a.iters)):
        t = time.perf_counter()
        if not a.compute_only:
            m, shape = velo_to_image(a.calib, a.cam)
            velo = load_velodyne(a.velo)
        depth = depth_map(m, shape, velo, a.vel_depth, a.impl).astype(np.float32)
        times.append((time.perf_counter() - t) * 1e3)
    print("shape=%s nonzero=%d" % (depth.shape, np.count_nonzero(depth)))
    if a.out:
        np.save(a.out, depth)
    if a.compare:
        ref = np.load(a.compare)
        same_mask = bool(np.array_equal(ref != 0, depth != 0))
        print("compare %s: same_mask=%s max_abs_diff=%g bit_identical=%s" % (
            a.compare, same_mask, float(np.abs(ref.astype(np.float64) - depth).max()), bool(np.array_equal(ref, depth))))
        if not same_mask:
            sys.exit(1)
    print("median_ms=%.3f" % float(np.median(times)))


if __name__ == "__main__":
    main()
