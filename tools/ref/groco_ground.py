#!/usr/bin/env python3
"""numpy reference of GroCo's KITTI ground prior (spec §1.2), written from the spec, and its timing.

    python tools/ref/groco_ground.py --calib ../shared/data/kitti_raw/2011_09_26 [--width 640 --height 192]
        [--iters N] [--out G.npy] [--check-png ../shared/data/groco_example/ground.png]

Prints `median_ms=X` as its last line (the time of one prior, including the per-sample matrix work).
Run by hand (needs numpy); CI never runs Python.
"""
import argparse
import os
import time

import numpy as np


def read_calib_file(path):
    data = {}
    float_chars = set("0123456789.e+- ")
    with open(path) as f:
        for line in f:
            if ":" not in line:
                continue
            key, value = line.split(":", 1)
            value = value.strip()
            if value and float_chars.issuperset(value):
                try:
                    data[key] = np.array([float(x) for x in value.split()])
                except ValueError:
                    pass
    return data


def cam_to_world(calib_dir):
    c2c = read_calib_file(os.path.join(calib_dir, "calib_cam_to_cam.txt"))
    v2c = read_calib_file(os.path.join(calib_dir, "calib_velo_to_cam.txt"))
    tv = np.eye(4)
    tv[:3, :3] = v2c["R"].reshape(3, 3)
    tv[:3, 3] = v2c["T"]
    r0 = np.eye(4)
    r0[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    p2 = np.eye(4)
    p2[:3, :] = c2c["P_rect_02"].reshape(3, 4)
    size = c2c["S_rect_02"].astype(int)  # width, height
    return p2, r0, tv, size


def ground_prior(p2, r0, tv, size, width, height, offset=1.65):
    a0 = np.linalg.inv(p2 @ r0 @ tv)
    k2 = p2[:3, :3]
    k2s = k2.copy()
    k2s[0] *= width / size[0]
    k2s[1] *= height / size[1]
    s = np.eye(4)
    s[:3, :3] = k2 @ np.linalg.inv(k2s)
    a = a0 @ s
    h_c = a[2, 3] + offset
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    den = a[2, 0] * u + a[2, 1] * v + a[2, 2]
    with np.errstate(divide="ignore"):
        g = -h_c / den
    g[~np.isfinite(g)] = 0
    g[g < 0] = 0
    return g.astype(np.float32)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calib", required=True)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--out")
    ap.add_argument("--check-png")
    args = ap.parse_args()
    p2, r0, tv, size = cam_to_world(args.calib)
    g = ground_prior(p2, r0, tv, size, args.width, args.height)
    if args.out:
        np.save(args.out, g)
    if args.check_png:
        import zlib, struct  # minimal 8-bit grey PNG decode, to avoid a PIL dependency
        raw = open(args.check_png, "rb").read()
        pos, idat, w, h = 8, b"", 0, 0
        while pos < len(raw):
            n, = struct.unpack(">I", raw[pos:pos + 4]); t = raw[pos + 4:pos + 8]
            if t == b"IHDR":
                w, h = struct.unpack(">II", raw[pos + 8:pos + 16])
            if t == b"IDAT":
                idat += raw[pos + 8:pos + 8 + n]
            pos += 12 + n
        rows = zlib.decompress(idat)
        img = np.zeros((h, w), np.uint8)
        prev = np.zeros(w, np.int32)
        for y in range(h):
            f, line = rows[y * (w + 1)], np.frombuffer(rows[y * (w + 1) + 1:(y + 1) * (w + 1)], np.uint8).astype(np.int32)
            cur = np.zeros(w, np.int32)
            for x in range(w):
                a = cur[x - 1] if x else 0; b = prev[x]; c = prev[x - 1] if x else 0
                pr = {0: 0, 1: a, 2: b, 3: (a + b) // 2}.get(f)
                if pr is None:
                    p = a + b - c; pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (line[x] + pr) & 255
            img[y] = cur; prev = cur
        gc = g.copy(); gc[gc > 100] = 0
        ours = np.floor(gc / 100 * 255).astype(np.uint8)
        print("pixels differing from", args.check_png, ":", int((ours != img).sum()))
    times = []
    for i in range(args.iters + args.iters // 10 + 1):
        t = time.perf_counter()
        ground_prior(p2, r0, tv, size, args.width, args.height)
        if i > args.iters // 10:
            times.append((time.perf_counter() - t) * 1e3)
    print(f"median_ms={np.median(times):.4f}")


if __name__ == "__main__":
    main()
