#!/usr/bin/env python3
"""PyTorch reference of end-to-end training speed: the counterpart of `groco bench train`.

A Monodepth2-style pipeline on a KITTI-raw-layout tree (real KITTI or `groco synth` output):
a ``torch.utils.data.Dataset`` that, per sample, opens the three frames (0, -1, +1) of a split line
with PIL, resizes them to the network size (PIL bilinear with antialiasing, as GroCo's torchvision
resize of a PIL image), draws one ``ColorJitter`` parameter set (brightness/contrast/saturation 0.2,
hue 0.1, applied with probability 0.5, the same to every frame), flips with probability 0.5 (ground
mirrored, c_x flipped) and converts to tensors; the ground prior of each drive (from its
``camera.toml`` ground plane, else a level camera 1.65 m above the road) is computed once per drive.
A ``DataLoader`` with ``--workers`` processes (shuffle, drop_last, persistent workers) feeds the
training step of ``train_step_ref.py`` (same networks, losses and Adam). Each step is timed from
asking the loader for its batch to the end of ``opt.step()``; the first ``--warmup`` are not timed.
This is a speed reference only (its ground prior and jitter are not groco's numerics fixtures).

Usage (by hand; CI never runs Python; needs pillow and torchvision: scripts/setup.sh --python-ref):
    .venv/bin/python tools/ref/train_e2e_ref.py --data ROOT [--split ROOT/splits/train_files.txt] \\
        --batch 4 --height 96 --width 320 --steps 45 --warmup 5 --threads 2 --workers 2 [--channels-last]
Prints the timing and, as its last line, ``median_ms=<value>``.
"""

import os

# As the groco binary does for its network commands (crates/groco-cli/src/main.rs) and infer_ref.py:
# libgomp's default busy waiting between parallel regions slows a step badly when other threads (the
# data loader) share the cores; libgomp reads this only when torch loads it, so before the import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import random  # noqa: E402
import re  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402
from torchvision import transforms  # noqa: E402
import torchvision.transforms.functional as TF  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_step_ref import FRAME_OFFSETS, DepthNet, PoseNet, step_loss  # noqa: E402

MAX_GROUND_M = 100.0
DEFAULT_HEIGHT_M = 1.65


def read_p_rect_02(calib_path):
    """K (3x3) of camera 2 from KITTI's calib_cam_to_cam.txt."""
    with open(calib_path) as f:
        for line in f:
            if line.startswith("P_rect_02:"):
                p = np.array([float(x) for x in line.split()[1:]]).reshape(3, 4)
                return p[:, :3].copy()
    raise SystemExit(f"{calib_path}: no P_rect_02 line")


def read_ground_plane(camera_toml):
    """(unit normal, height) of the [mount] ground plane of a groco camera.toml, or a level camera."""
    if not os.path.isfile(camera_toml):
        return np.array([0.0, 1.0, 0.0]), DEFAULT_HEIGHT_M
    text = open(camera_toml).read()
    n = re.search(r"^ground_normal\s*=\s*\[([^\]]*)\]", text, re.M)
    h = re.search(r"^height_m\s*=\s*([-+0-9.eE]+)", text, re.M)
    if not (n and h):
        return np.array([0.0, 1.0, 0.0]), DEFAULT_HEIGHT_M
    normal = np.array([float(x) for x in n.group(1).split(",")])
    return normal / np.linalg.norm(normal), float(h.group(1))


def plane_prior(k, normal, height_m, h, w):
    """G(u, v) = h / (n . K^-1 [u, v, 1]) where the ray meets the ground in front, 0 elsewhere and beyond 100 m."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.linalg.inv(k) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    den = normal @ rays
    with np.errstate(divide="ignore"):
        t = np.where(den > 1e-12, height_m / den, 0.0)
    z = t * rays[2]
    z = np.where((z > 0) & (z <= MAX_GROUND_M), z, 0.0)
    return z.reshape(h, w).astype(np.float32)


class KittiTriplets(torch.utils.data.Dataset):
    """Monodepth2's KITTIRAWDataset, trimmed to what the groco step consumes."""

    def __init__(self, root, split, height, width):
        self.root, self.h, self.w = root, height, width
        self.lines = [ln.split() for ln in open(split) if ln.strip()]
        self.cams = {}
        for folder, _, _ in self.lines:
            if folder in self.cams:
                continue
            date = folder.split("/")[0]
            k = read_p_rect_02(os.path.join(root, date, "calib_cam_to_cam.txt"))
            first = sorted(os.listdir(os.path.join(root, folder, "image_02", "data")))[0]
            with Image.open(os.path.join(root, folder, "image_02", "data", first)) as im:
                wn, hn = im.size
            ks = k.copy()
            ks[0] *= width / wn
            ks[1] *= height / hn
            normal, hm = read_ground_plane(os.path.join(root, folder, "camera.toml"))
            self.cams[folder] = (ks, plane_prior(ks, normal, hm, height, width))
        self.to_tensor = transforms.ToTensor()

    def __len__(self):
        return len(self.lines)

    def load(self, folder, frame):
        path = os.path.join(self.root, folder, "image_02", "data", f"{frame:010d}.png")
        with open(path, "rb") as f:
            with Image.open(f) as img:
                return img.convert("RGB").resize((self.w, self.h), Image.BILINEAR)

    def __getitem__(self, index):
        folder, frame, _side = self.lines[index]
        frame = int(frame)
        flip = random.random() < 0.5
        jitter = random.random() < 0.5
        frames = [self.load(folder, frame + f) for f in FRAME_OFFSETS]
        if flip:
            frames = [im.transpose(Image.FLIP_LEFT_RIGHT) for im in frames]
        if jitter:
            order, b, c, s, hue = transforms.ColorJitter.get_params((0.8, 1.2), (0.8, 1.2), (0.8, 1.2), (-0.1, 0.1))

            def aug(im):
                for i in order:
                    im = [TF.adjust_brightness, TF.adjust_contrast, TF.adjust_saturation, TF.adjust_hue][i](
                        im, [b, c, s, hue][i])
                return im
            augmented = [aug(im) for im in frames]
        else:
            augmented = frames
        k, g = self.cams[folder]
        k = k.copy()
        if flip:
            k[0, 2] = self.w - 1 - k[0, 2]
            g = g[:, ::-1].copy()
        return {
            "images": torch.stack([self.to_tensor(im) for im in frames]),
            "images_aug": torch.stack([self.to_tensor(im) for im in augmented]),
            "ground": torch.from_numpy(g)[None],
            "K": torch.from_numpy(k.astype(np.float32)),
            "inv_K": torch.from_numpy(np.linalg.inv(k).astype(np.float32)),
        }


def add_args(p, batch_help=None):
    """The options of this benchmark (train_ddp_ref.py takes the same ones)."""
    p.add_argument("--data", required=True)
    p.add_argument("--split", default=None, help="default: DATA/splits/train_files.txt")
    p.add_argument("--encoder", default="resnet18", choices=["resnet18", "resnet34", "resnet50"])
    p.add_argument("--width-mult", type=float, default=1.0)
    p.add_argument("--model", default="groco", choices=["groco", "monodepth2"])
    p.add_argument("--batch", type=int, default=4, help=batch_help)
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--steps", type=int, default=45)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--channels-last", action="store_true",
                   help="networks and their input frames in torch.channels_last (as groco trains on the CPU)")


def build_nets(a):
    """The depth and pose networks of --model / --encoder / --width-mult, in training mode."""
    depth_net = DepthNet(int(a.encoder[len("resnet"):]), a.width_mult, a.model == "groco").train()
    pose_net = PoseNet().train()
    if a.channels_last:
        depth_net = depth_net.to(memory_format=torch.channels_last)
        pose_net = pose_net.to(memory_format=torch.channels_last)
    return depth_net, pose_net


def to_step_batch(b, tau, channels_last):
    """A loader batch as step_loss's inputs (the augmented frames channels-last when asked)."""
    images = list(b["images"].unbind(1))
    images_aug = list(b["images_aug"].unbind(1))
    if channels_last:
        images_aug = [t.contiguous(memory_format=torch.channels_last) for t in images_aug]
    return images, images_aug, b["ground"], b["K"], b["inv_K"], tau


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_args(p)
    a = p.parse_args()
    if a.steps <= a.warmup:
        p.error("--steps must exceed --warmup")
    split = a.split or os.path.join(a.data, "splits", "train_files.txt")
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    random.seed(0)
    ds = KittiTriplets(a.data, split, a.height, a.width)
    loader = torch.utils.data.DataLoader(ds, batch_size=a.batch, shuffle=True, num_workers=a.workers,
                                         drop_last=True, persistent_workers=a.workers > 0)
    groco = a.model == "groco"
    depth_net, pose_net = build_nets(a)
    opt = torch.optim.Adam(list(depth_net.parameters()) + list(pose_net.parameters()), lr=1e-4)
    tau = torch.full((a.batch,), 0.25)

    times, waits = [], []
    it = iter(loader)
    for i in range(a.steps):
        t0 = time.perf_counter()
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            b = next(it)
        t1 = time.perf_counter()
        opt.zero_grad()
        loss, terms = step_loss(depth_net, pose_net, to_step_batch(b, tau, a.channels_last), groco)
        if not all(v == v and abs(v) != float("inf") for v in terms.values()):
            raise SystemExit(f"non-finite loss terms at step {i}: {terms}")
        loss.backward()
        opt.step()
        t2 = time.perf_counter()
        if i >= a.warmup:
            times.append((t2 - t0) * 1e3)
            waits.append((t1 - t0) * 1e3)
    total = sum(times)
    print(f"train end to end (pytorch {torch.__version__}) {a.model} {a.encoder} width_mult {a.width_mult} "
          f"batch {a.batch} {a.height}x{a.width}: {len(times)} timed steps, threads={torch.get_num_threads()}, "
          f"workers={a.workers}")
    print(f"mean {total / len(times):.1f} ms/step, {len(times) * a.batch / (total / 1e3):.2f} examples/s, "
          f"median data wait {statistics.median(waits):.1f} ms")
    print(f"median_ms={statistics.median(times):.3f}")


if __name__ == "__main__":
    sys.exit(main())
