#!/usr/bin/env python3
"""PyTorch check of `groco export --format pytorch` (issue #18; run by hand, not in CI).

Exports a trained model to GroCo's `encoder.pth` / `depth.pth`, loads both with
`torch.load(path, weights_only=True)` into the reference networks of nets_ref.py (ResnetEncoder,
DepthDecoder with GroCo's ground-attention head `ground_attn` and θ `scale_param`; the keys of
GroCo's / monodepth2's released networks), checks that every tensor equals the run's
weights.safetensors bit for bit and that the keys fit the networks exactly (nets_ref's ResNet has
no torchvision `fc`, the only keys left over), then runs them on two network-size images and
compares the depth with `groco infer --save npy` (groco's own forward) on the same PNG files and
camera, as torchscript_check.py does.

    .venv/bin/python tools/ref/pth_check.py --weights RUN_DIR [--groco target/release/groco]

Needs torch (the .venv's), numpy and safetensors. Exit status 1 when a check fails or the depth
differs by more than --tol (default 1e-4, relative: nets_ref's forward is PyTorch's, not groco's
fused inference kernels).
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
from onnx_check import downsample, kitti_p2, plane_prior, read_png_rgb, rel_diff, write_png_rgb  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


def run(cmd):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{r.stderr}")
    return r.stdout


def add_args(ap):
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
    ap.add_argument("--tol", type=float, default=1e-4)


def weights_file(path):
    p = Path(path)
    return p / "weights.safetensors" if p.is_dir() else p


def groco_reference(args, work, meta):
    """Two network-size images, their camera, and `groco infer`'s depth of them (N x 1 x H x W)."""
    h, w = int(meta["input_height"]), int(meta["input_width"])
    native = read_png_rgb(args.image)
    H0, W0, _ = native.shape
    imgs_dir = work / "images"
    imgs_dir.mkdir(parents=True, exist_ok=True)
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
    out = work / "infer"
    if out.exists():
        for f in out.iterdir():
            f.unlink()
    run([args.groco, "infer", "--weights", args.weights, "--input", imgs_dir, "--camera", work / "camera.toml",
         "--out", out, "--save", "npy", "--batch", "2"])
    ref = np.stack([np.load(out / f"{stem}.depth.npy") for stem in images])[:, None]
    x = np.stack([img.transpose(2, 0, 1) for img in images.values()]).astype(np.float32) / np.float32(255)
    prior = np.stack([plane_prior(cam, w, h, float(meta["max_ground_depth_m"]))] * len(images))[:, None]
    return x, prior, ref


def predict(enc, dec, meta, x, prior):
    """What groco's Model::predict computes, with nets_ref's networks (eval mode, no grad)."""
    import torch
    from nets_ref import depth_net_forward, fuse_with_ground

    groco = meta["architecture"] == "groco"
    with torch.no_grad():
        rgb = torch.from_numpy(x)
        g = torch.from_numpy(prior) if groco else None
        kw = {} if groco else {"min_depth": float(meta["min_depth_m"]), "max_depth": float(meta["max_depth_m"])}
        # The ground channel is G/100 whatever max_ground_depth_m (groco-nn's GROUND_NORM_M); the prior
        # is already zeroed beyond max_ground_depth_m.
        depth, _, attn = depth_net_forward(enc, dec, rgb, g, 100.0, **kw)
        d = fuse_with_ground(depth[0], attn, g)[0] if groco else depth[0]
        return torch.clamp(d, 0.1, 100.0).numpy()


def compare(name, depth, ref, tol):
    d, flips = rel_diff(depth, ref)
    print(f"  {name}: depth vs groco infer, max rel diff {d:.3g} ({depth.size} px, {flips} zero mismatches)")
    return d <= tol and flips == 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_args(ap)
    args = ap.parse_args()

    import torch
    from safetensors.torch import load_file
    from nets_ref import DepthDecoder, ResnetEncoder

    torch.set_num_threads(args.threads)
    work = Path(args.work or tempfile.mkdtemp(prefix="pth_check_"))
    work.mkdir(parents=True, exist_ok=True)
    out = work / "weights"
    run([args.groco, "export", "--weights", args.weights, "--format", "pytorch", "--out", out, "--force"])
    meta = json.loads((out / "metadata.json").read_text())
    groco = meta["architecture"] == "groco"
    ok = True

    enc_sd = torch.load(out / "encoder.pth", weights_only=True)
    dep_sd = torch.load(out / "depth.pth", weights_only=True)
    extras = {k: enc_sd.pop(k) for k in ("height", "width", "use_stereo")}
    print(f"{args.weights}: {meta['architecture']} {meta['encoder']} x{meta['width_mult']}, torch {torch.__version__}; "
          f"encoder.pth {len(enc_sd)} tensors + {extras}, depth.pth {len(dep_sd)} tensors")
    if extras != {"height": int(meta["input_height"]), "width": int(meta["input_width"]), "use_stereo": False}:
        print(f"  FAIL: encoder.pth extras {extras}")
        ok = False

    # Bit for bit the run's weights (safetensors has no num_batches_tracked and no fc).
    st = {k: v for k, v in load_file(str(weights_file(args.weights))).items() if not k.startswith("pose")}
    exported = {**enc_sd, **dep_sd}
    diff = [k for k, v in st.items() if k not in exported or not torch.equal(exported[k], v) or exported[k].dtype != v.dtype]
    left = sorted(set(exported) - set(st))
    if diff or any(not (k.endswith("num_batches_tracked") or k.startswith("encoder.fc.")) for k in left):
        print(f"  FAIL: tensors differing from weights.safetensors: {diff[:5]}; extra keys {left[:5]}")
        ok = False
    else:
        print(f"  all {len(st)} tensors of weights.safetensors equal bit for bit; extra keys: "
              f"{sum(k.endswith('num_batches_tracked') for k in left)} num_batches_tracked, "
              f"{[k for k in left if k.startswith('encoder.fc.')]}")

    layers = int(meta["encoder"].removeprefix("resnet"))
    enc = ResnetEncoder(layers, meta["files"]["encoder.pth"]["in_channels"], float(meta["width_mult"])).eval()
    dec = DepthDecoder(enc.num_ch_enc, "softplus_exp" if groco else "sigmoid", attention=groco).eval()
    r = enc.load_state_dict(enc_sd, strict=False)
    if r.missing_keys or sorted(r.unexpected_keys) != ["encoder.fc.bias", "encoder.fc.weight"]:
        print(f"  FAIL: encoder keys: missing {r.missing_keys[:5]}, unexpected {r.unexpected_keys[:5]}")
        ok = False
    dec.load_state_dict(dep_sd, strict=True)
    print(f"  loaded into nets_ref.ResnetEncoder (strict but for the fc nets_ref lacks) and DepthDecoder "
          f"(strict; ground_attn: {dec.ground_attn is not None}, scale_param: {hasattr(dec, 'scale_param')})")

    x, prior, ref = groco_reference(args, work, meta)
    ok &= compare("nets_ref + .pth", predict(enc, dec, meta, x, prior), ref, args.tol)
    verdict = "OK" if ok else "FAIL"
    print(f"  {verdict} (tolerance {args.tol:g}); files in {work}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
