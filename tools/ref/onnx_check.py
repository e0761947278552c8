#!/usr/bin/env python3
"""ONNX Runtime check of `groco export --format onnx` (issue #18; run by hand, not in CI).

Exports a trained model twice (plain, `--camera-inputs`), runs both with ONNX Runtime on two
network-size images (the shared KITTI frame, downsampled here, and a seeded random image) and
compares the depth with `groco infer --save npy` on the same PNG files and the same camera, which
runs groco's own forward (libtorch). Prints the largest relative difference of the depth, and of the
camera variant's in-graph ground prior against a float64 NumPy port of groco's plane prior.

    .venv/bin/python tools/ref/onnx_check.py --weights RUN_DIR [--groco target/release/groco]

The images are written at the network size, so `groco infer` neither resizes them nor the depth
(both are identities at equal sizes), and the camera.toml holds the network-size intrinsics:
groco and ONNX Runtime see bit-identical inputs. Needs numpy, onnx, onnxruntime (PyPI).
Exit status 1 when a difference exceeds --tol (default 1e-4).
"""

import argparse
import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
CAMERA_INPUTS = ["fx", "fy", "cx", "cy", "height_m", "pitch_deg", "roll_deg"]


def read_png_rgb(path):
    """8-bit RGB/RGBA non-interlaced PNG -> H x W x 3 uint8 (enough for the shared samples)."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        sys.exit(f"{path}: not a PNG file")
    pos, idat, hdr = 8, b"", None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            break
    w, h, depth, ctype, _, _, interlace = hdr
    if depth != 8 or ctype not in (2, 6) or interlace:
        sys.exit(f"{path}: only 8-bit RGB/RGBA non-interlaced PNGs are read here")
    bpp = 3 if ctype == 2 else 4
    raw = zlib.decompress(idat)
    stride = w * bpp
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    for y in range(h):
        f = raw[y * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:
            cur = line.copy()
            for x in range(stride):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) // 2
                else:
                    c = prev[x - bpp] if x >= bpp else 0
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[x] = (cur[x] + p) & 255
        out[y] = cur
        prev = cur
    return out.reshape(h, w, bpp)[:, :, :3]


def write_png_rgb(path, img):
    """H x W x 3 uint8 -> an 8-bit RGB PNG (filter 0)."""
    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    Path(path).write_bytes(png)


def downsample(img, w, h):
    """Bilinear downsampling to w x h (any resize will do: both runtimes get the result)."""
    H, W, _ = img.shape
    ys = np.clip((np.arange(h) + 0.5) * H / h - 0.5, 0, H - 1)
    xs = np.clip((np.arange(w) + 0.5) * W / w - 0.5, 0, W - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, H - 1), np.minimum(x0 + 1, W - 1)
    fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    f = img.astype(np.float64)
    top = f[y0][:, x0] * (1 - fx) + f[y0][:, x1] * fx
    bot = f[y1][:, x0] * (1 - fx) + f[y1][:, x1] * fx
    return np.clip(np.round(top * (1 - fy) + bot * fy), 0, 255).astype(np.uint8)


def kitti_p2(path):
    """fx, fy, cx, cy of P2 (object format) or P_rect_02 (raw calib_cam_to_cam.txt)."""
    for line in Path(path).read_text().splitlines():
        key, _, vals = line.partition(":")
        if key.strip() in ("P2", "P_rect_02"):
            p = [float(v) for v in vals.split()]
            return p[0], p[5], p[2], p[6]
    sys.exit(f"{path}: no P2 / P_rect_02 line")


def plane_prior(cam, w, h, max_m):
    """groco_core's camera-mode prior (plane_ground_form) in float64, zeroed beyond max_m."""
    fx, fy, cx, cy, height, pitch, roll = cam
    p, r = np.radians(pitch), np.radians(roll)
    n = np.array([np.sin(r), np.cos(r) * np.cos(p), -np.cos(r) * np.sin(p)])
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    den = n[0] / fx * u + n[1] / fy * v + (n[2] - n[0] * cx / fx - n[1] * cy / fy)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = height / den
    g[~np.isfinite(g) | (g <= 0) | (g > max_m)] = 0.0
    return g.astype(np.float32)


def rel_diff(a, b):
    """max |a − b| / |b| over the pixels where b ≠ 0, and where exactly one of them is 0."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    nz = b != 0
    worst = float(np.max(np.abs(a[nz] - b[nz]) / np.abs(b[nz]))) if nz.any() else 0.0
    return worst, int(np.sum((a == 0) != (b == 0)))


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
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
    # The mount of KITTI 2011_09_26 camera 2: groco_core's GroCo-mode ground plane of the shared
    # calibration as height, pitch and roll (crates/groco-cli/tests/export_onnx.rs prints it).
    ap.add_argument("--height-m", type=float, default=1.578)
    ap.add_argument("--pitch-deg", type=float, default=0.5989)
    ap.add_argument("--roll-deg", type=float, default=0.6053)
    ap.add_argument("--work", help="working directory (default: a temporary one)")
    ap.add_argument("--threads", type=int, default=0, help="ONNX Runtime intra-op threads (0 = its default)")
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args()

    try:
        import onnx
        import onnxruntime as ort
    except ImportError as e:
        sys.exit(f"{e}: install them with .venv/bin/pip install numpy onnx onnxruntime")

    if not Path(args.groco).is_file():
        sys.exit(f"--groco {args.groco}: no such file (build it: cargo build --release -p groco-cli)")
    work = Path(args.work or tempfile.mkdtemp(prefix="onnx_check_"))
    work.mkdir(parents=True, exist_ok=True)
    plain, camera = work / "model.onnx", work / "model_camera.onnx"
    run([args.groco, "export", "--weights", args.weights, "--format", "onnx", "--out", plain, "--force"])
    meta = {p.key: p.value for p in onnx.load(str(plain)).metadata_props}
    h, w = int(meta["input_height"]), int(meta["input_width"])
    groco = meta["architecture"] == "groco"
    max_m = float(meta.get("max_ground_depth_m", "100"))
    if groco:
        run([args.groco, "export", "--weights", args.weights, "--format", "onnx", "--out", camera,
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
    inside = float(np.mean((ref > 0.1001) & (ref < 99.99)))

    so = ort.SessionOptions()
    if args.threads:
        so.intra_op_num_threads = args.threads
    x = np.stack([img.transpose(2, 0, 1) for img in images.values()]).astype(np.float32) / np.float32(255)
    n = x.shape[0]
    prior = np.stack([plane_prior(cam, w, h, max_m)] * n)[:, None]
    print(f"{args.weights}: {meta['architecture']} {meta['encoder']} x{meta['width_mult']}, {w}x{h}, batch {n}, "
          f"onnxruntime {ort.__version__}, onnx opset "
          f"{max(o.version for o in onnx.load(str(plain)).opset_import if o.domain in ('', 'ai.onnx'))}")
    print(f"  groco's depth: median {np.median(ref):.2f} m, {100 * inside:.1f} % of the pixels inside the clip range")
    worst = 0.0
    sess = ort.InferenceSession(str(plain), so, providers=["CPUExecutionProvider"])
    feeds = {"image": x, "ground_prior": prior} if groco else {"image": x}
    depth = sess.run(["depth"], feeds)[0]
    d, flips = rel_diff(depth, ref)
    worst = max(worst, d)
    print(f"  plain:          depth max rel diff {d:.3g} ({depth.size} px, {flips} zero mismatches)")
    if groco:
        sess = ort.InferenceSession(str(camera), so, providers=["CPUExecutionProvider"])
        feeds = {"image": x}
        feeds.update({k: np.full(n, v, np.float32) for k, v in zip(CAMERA_INPUTS, cam)})
        depth_c, prior_c = sess.run(["depth", "ground_prior"], feeds)
        d, _ = rel_diff(depth_c, ref)
        p, pflips = rel_diff(prior_c, prior)
        worst = max(worst, d, p)
        print(f"  camera-inputs:  depth max rel diff {d:.3g}; in-graph prior vs NumPy float64 {p:.3g} "
              f"({pflips} pixels valid in one only)")
        if pflips:
            worst = float("inf")
    verdict = "OK" if worst <= args.tol else "FAIL"
    print(f"  {verdict}: worst {worst:.3g} (tolerance {args.tol:g}); files in {work}")
    return 0 if verdict == "OK" else 1


if __name__ == "__main__":
    sys.exit(main())
