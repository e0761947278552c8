#!/usr/bin/env python3
"""PyTorch check of `groco export --format torchscript` (issue #18; run by hand, not in CI).

Exports a trained model twice (plain, and `--camera-inputs` for GroCo models), loads both with
Python's `torch.jit.load` and runs them on two network-size images (the shared KITTI frame,
downsampled, and a seeded random image) at batch 2 and image by image (batch 1), and compares the
depth with `groco infer --save npy` on the same PNG files and the same camera (groco's own forward
through libtorch). Prints the largest relative difference of the depth, of the attention between
the two variants, and of the camera variant's in-graph ground prior against a float64 NumPy port
of groco's plane prior.

    .venv/bin/python tools/ref/torchscript_check.py --weights RUN_DIR [--groco target/release/groco]

The images are written at the network size, so `groco infer` neither resizes them nor the depth,
and camera.toml holds the network-size intrinsics: groco and PyTorch see the same inputs (the
plain variant gets the NumPy prior, which may differ from groco's by float rounding). Needs torch
(the .venv's) and numpy. The PNG, camera and prior helpers are onnx_check.py's, so both checks
feed their runtime the same data. Exit status 1 when a difference exceeds --tol (default 1e-5).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from onnx_check import CAMERA_INPUTS, downsample, kitti_p2, plane_prior, read_png_rgb, rel_diff, write_png_rgb  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def run(cmd):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{r.stderr}")
    return r.stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", required=True, help="a groco run directory or weights.safetensors")
    ap.add_argument("--groco", default=str(REPO / "target/release/groco"))
    ap.add_argument("--image", default=str(REPO / "data/kitti_object_000114/000114_image.png"))
    ap.add_argument("--calib", default=str(REPO / "data/kitti_object_000114/000114_calib.txt"),
                    help="KITTI calibration giving the intrinsics (P2) of --image")
    ap.add_argument("--height-m", type=float, default=1.578)
    ap.add_argument("--pitch-deg", type=float, default=0.0)
    ap.add_argument("--roll-deg", type=float, default=0.0)
    ap.add_argument("--work", help="working directory (default: a temporary one)")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    ap.add_argument("--tol", type=float, default=1e-5)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    work = Path(args.work or tempfile.mkdtemp(prefix="torchscript_check_"))
    work.mkdir(parents=True, exist_ok=True)
    plain, camera = work / "model.pt", work / "model_camera.pt"
    run([args.groco, "export", "--weights", args.weights, "--format", "torchscript", "--out", plain, "--force"])
    meta = json.loads(plain.with_suffix(".json").read_text())
    h, w = int(meta["input_height"]), int(meta["input_width"])
    groco = meta["architecture"] == "groco"
    max_m = float(meta["max_ground_depth_m"])
    if groco:
        run([args.groco, "export", "--weights", args.weights, "--format", "torchscript", "--out", camera,
             "--camera-inputs", "--force"])

    # Two network-size images and the network-size camera (pixel-area resize of the intrinsics).
    native = read_png_rgb(args.image)
    H0, W0, _ = native.shape
    imgs_dir = work / "images"
    imgs_dir.mkdir(exist_ok=True)
    images = {"a_kitti": downsample(native, w, h),
              "b_random": np.random.default_rng(18).integers(0, 256, (h, w, 3), dtype=np.uint8)}
    for stem, img in images.items():
        write_png_rgb(imgs_dir / f"{stem}.png", img)
    fx0, fy0, cx0, cy0 = kitti_p2(args.calib)
    sx, sy = w / W0, h / H0
    cam = [fx0 * sx, fy0 * sy, (cx0 + 0.5) * sx - 0.5, (cy0 + 0.5) * sy - 0.5,
           args.height_m, args.pitch_deg, args.roll_deg]
    (work / "camera.toml").write_text(
        "[intrinsics]\n"
        f"fx = {cam[0]!r}\nfy = {cam[1]!r}\ncx = {cam[2]!r}\ncy = {cam[3]!r}\nwidth = {w}\nheight = {h}\n"
        "[mount]\n"
        f"height_m = {cam[4]!r}\npitch_deg = {cam[5]!r}\nroll_deg = {cam[6]!r}\n")

    # groco's own forward.
    out = work / "infer"
    if out.exists():
        for f in out.iterdir():
            f.unlink()
    run([args.groco, "infer", "--weights", args.weights, "--input", imgs_dir, "--camera", work / "camera.toml",
         "--out", out, "--save", "npy", "--batch", "2"])
    ref = np.stack([np.load(out / f"{stem}.depth.npy") for stem in images])[:, None]

    x = np.stack([img.transpose(2, 0, 1) for img in images.values()]).astype(np.float32) / np.float32(255)
    n = x.shape[0]
    prior = np.stack([plane_prior(cam, w, h, max_m)] * n)[:, None]
    print(f"{args.weights}: {meta['architecture']} {meta['encoder']} x{meta['width_mult']}, {w}x{h}, "
          f"torch {torch.__version__} (module traced with libtorch {meta['libtorch_version']})")
    worst = 0.0
    m = torch.jit.load(str(plain))
    m.eval()
    with torch.no_grad():
        xt, gt = torch.from_numpy(x), torch.from_numpy(prior)
        outs = m(xt, gt) if groco else m(xt)
        depth = (outs[0] if groco else outs).numpy()
        singles = [m(xt[i:i + 1], gt[i:i + 1]) if groco else m(xt[i:i + 1]) for i in range(n)]
        single = np.concatenate([(s[0] if groco else s).numpy() for s in singles])
    d, flips = rel_diff(depth, ref)
    d1, _ = rel_diff(single, ref)
    worst = max(worst, d, d1)
    print(f"  plain:          depth vs groco infer, max rel diff {d:.3g} at batch {n}, {d1:.3g} at batch 1 "
          f"({depth.size} px, {flips} zero mismatches)")
    if groco:
        mc = torch.jit.load(str(camera))
        with torch.no_grad():
            cams = [torch.full((n,), v, dtype=torch.float32) for v in cam]
            depth_c, attn_c, prior_c = (t.numpy() for t in mc(xt, *cams))
            # Keyword arguments work too: the inputs carry their names.
            kw = mc(image=xt, **dict(zip(CAMERA_INPUTS, cams)))[0].numpy()
        attn = outs[1].numpy()
        d, _ = rel_diff(depth_c, ref)
        a = float(np.max(np.abs(attn_c - attn)))
        p, pflips = rel_diff(prior_c, prior)
        worst = max(worst, d, p)
        if not np.array_equal(kw, depth_c):
            print("  keyword call differs from the positional one")
            worst = float("inf")
        print(f"  camera-inputs:  depth vs groco infer, max rel diff {d:.3g}; attention vs plain max abs diff {a:.3g}; "
              f"in-graph prior vs NumPy float64 {p:.3g} ({pflips} pixels valid in one only)")
        if pflips:
            worst = float("inf")
    verdict = "OK" if worst <= args.tol else "FAIL"
    print(f"  {verdict}: worst {worst:.3g} (tolerance {args.tol:g}); files in {work}")
    return 0 if verdict == "OK" else 1


if __name__ == "__main__":
    sys.exit(main())
