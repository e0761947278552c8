#!/usr/bin/env python3
"""PyTorch reference of one groco training step, timed: the counterpart of `groco bench train-step`.

Mirrors groco-train's ``Model::step_loss`` + ``loss.backward()`` + ``Adam::step()`` with the default
``LossConfig`` (4 scales, SSIM weight 0.85, automasking with 1e-5 identity noise, edge-aware smoothness
1e-3 on 1/D_s of the fused full-resolution depth, L_const per scale x0.1, L_reg x0.1, warp depth
clamped to [0.1, 100] m, no ground-warp loss) and the default ``ModelConfig`` (pose net: ResNet-18
on frame pairs, output scales 0.01). Frames 0, -1, +1; synthetic tensors as the Rust benchmark
builds them (random frames in [0, 1], the flat-ground prior of a level camera 1.65 m above the road,
KITTI-like intrinsics, tau 0.25). The optimiser is ``torch.optim.Adam`` (PyTorch's default
implementation for CPU tensors).

Usage (by hand; CI never runs Python):
    .venv/bin/python tools/ref/train_step_ref.py --encoder resnet18 --batch 4 --height 96 --width 320 \\
        --iters 10 --warmup 3 --threads 2 [--model groco|monodepth2] [--width-mult 1.0] [--breakdown] \\
        [--channels-last]
Prints per-iteration ms and, as its last line, ``median_ms=<value>``.
"""

import os

# As the groco binary does for its network commands (crates/groco-cli/src/main.rs) and infer_ref.py:
# libgomp's default busy waiting between parallel regions slows a step badly when other threads (the
# data loader) share the cores; libgomp reads this only when torch loads it, so before the import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from losses_ref import (  # noqa: E402
    edge_aware_smoothness,
    loss_const,
    loss_reg,
    min_reprojection,
    photometric_error,
    transformation_from_parameters,
    upsample_to,
    warp_image,
)
from nets_ref import DepthDecoder, PoseDecoder, ResnetEncoder  # noqa: E402

GROUND_NORM_M = 100.0
CAMERA_HEIGHT_M = 1.65
SCALES = 4
SSIM_WEIGHT = 0.85
SMOOTHNESS = 1e-3
LAMBDA_CONST = 0.1
LAMBDA_REG = 0.1
WARP_MIN_M, WARP_MAX_M = 0.1, 100.0
FRAME_OFFSETS = [0, -1, 1]


class DepthNet(torch.nn.Module):
    """groco-nn DepthNet: encoder on (x - 0.45)/0.225 of [rgb, G/100] (GroCo) or rgb (baseline)."""

    def __init__(self, layers, width_mult, groco):
        super().__init__()
        self.groco = groco
        self.encoder = ResnetEncoder(layers, 4 if groco else 3, width_mult)
        kind = "softplus_exp" if groco else "sigmoid"
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, kind, attention=groco, theta_init=3.5)

    def forward(self, rgb, ground_m):
        x = torch.cat([rgb, ground_m / GROUND_NORM_M], 1) if self.groco else rgb
        raw, _, attn = self.decoder(self.encoder((x - 0.45) / 0.225))
        if self.groco:
            scale = torch.exp(self.decoder.scale_param)
            return [F.softplus(r) * scale for r in raw], attn
        lo, hi = 1.0 / 100.0, 1.0 / 0.1
        return [1.0 / (torch.sigmoid(r) * (hi - lo) + lo) for r in raw], None


class PoseNet(torch.nn.Module):
    """monodepth2 separate-ResNet-18 pose net on two frames concatenated on channels."""

    def __init__(self):
        super().__init__()
        self.encoder = ResnetEncoder(18, 6, 1.0)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc, 0.01, 0.01)

    def forward(self, a, b):
        return self.decoder(self.encoder((torch.cat([a, b], 1) - 0.45) / 0.225)[-1])


def kitti_like_k(b, h, w):
    """Monodepth2's normalised KITTI intrinsics at w x h (fx = 0.58 W, fy = 1.92 H, centre), B x 3 x 3."""
    k = torch.tensor([[0.58 * w, 0.0, 0.5 * w], [0.0, 1.92 * h, 0.5 * h], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return k.float().expand(b, 3, 3).contiguous(), torch.linalg.inv(k).float().expand(b, 3, 3).contiguous()


def flat_ground_m(b, h, w):
    """Ground prior of a level camera CAMERA_HEIGHT_M above a flat road: G = h_c / ((v - cy)/fy), 0 above
    the horizon and beyond 100 m (as groco_core::ground::plane_ground_form + zero_beyond)."""
    fy, cy = 1.92 * h, 0.5 * h
    v = torch.arange(h, dtype=torch.float64)
    den = (v - cy) / fy
    g = torch.where(den > 0, CAMERA_HEIGHT_M / den.clamp_min(1e-12), torch.zeros_like(den))
    g = torch.where(g <= 100.0, g, torch.zeros_like(g)).float()
    return g.view(1, 1, h, 1).expand(b, 1, h, w).contiguous()


def step_loss(depth_net, pose_net, batch, groco):
    """groco-train Model::step_loss with the default LossConfig; returns (total, terms dict)."""
    images, images_aug, ground_m, K, inv_K, tau = batch
    t0 = FRAME_OFFSETS.index(0)
    target = images[t0]
    depth, attn = depth_net(images_aug[t0], ground_m)
    h, w = ground_m.shape[2:]

    poses, t_norms = [], []
    for i, f in enumerate(FRAME_OFFSETS):
        if f == 0:
            continue
        a, b = (i, t0) if f < 0 else (t0, i)
        axisangle, translation = pose_net(images_aug[a], images_aug[b])
        t_norms.append(translation.norm(2, 1).mean())
        poses.append((i, transformation_from_parameters(axisangle, translation, invert=f < 0)))
    t_mean = torch.stack(t_norms).mean()

    identity = [photometric_error(images[i], target, SSIM_WEIGHT) for i, _ in poses]
    noise = torch.randn(target.shape[0], len(identity), h, w)

    photo_sum = smooth_sum = const_sum = torch.zeros(())
    alpha0 = None
    automasked = 0.0
    for s in range(SCALES):
        up = upsample_to(depth[s], h, w)  # groco upsamples at every scale, scale 0 included
        if groco:
            alpha_m = attn * (ground_m > 0).float()
            d_s = (1 - alpha_m) * up + alpha_m * ground_m
        else:
            alpha_m, d_s = None, up
        d_warp = d_s.clamp(WARP_MIN_M, WARP_MAX_M)
        reproj = [photometric_error(warp_image(images[i], d_warp, inv_K, K, m)[0], target, SSIM_WEIGHT)
                  for i, m in poses]
        loss_pp, ident_sel, _ = min_reprojection(reproj, identity, noise)
        photo_sum = photo_sum + loss_pp.mean()
        if s == 0:
            automasked = ident_sel.float().mean().item()
        smooth_sum = smooth_sum + edge_aware_smoothness(1.0 / d_s, target) / (2 ** s)
        if alpha_m is not None:
            const_sum = const_sum + loss_const(alpha_m, depth[s], ground_m)
        if s == 0:
            alpha0 = alpha_m
    photo, smooth = photo_sum / SCALES, smooth_sum / SCALES
    total = photo + smooth * SMOOTHNESS
    terms = {}
    if groco:
        constv = const_sum / SCALES
        reg = loss_reg(alpha0, tau)
        total = total + constv * LAMBDA_CONST + reg * LAMBDA_REG
        terms.update(loss_const=constv.item(), loss_reg=reg.item(), mean_attention=alpha0.mean().item(),
                     theta=depth_net.decoder.scale_param.item())
    terms.update(total=total.item(), photometric=photo.item(), smoothness=smooth.item(),
                 pose_translation_m=t_mean.item(), automasked=automasked)
    return total, terms


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--encoder", default="resnet18", choices=["resnet18", "resnet34", "resnet50"])
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--width-mult", type=float, default=1.0)
    p.add_argument("--model", default="groco", choices=["groco", "monodepth2"])
    p.add_argument("--breakdown", action="store_true", help="also time forward+losses / backward / adam")
    p.add_argument("--channels-last", action="store_true",
                   help="networks and their input frames in torch.channels_last (as groco trains on the CPU)")
    a = p.parse_args()
    if a.height % 32 or a.width % 32 or a.height <= 0 or a.width <= 0:
        p.error(f"--height {a.height} / --width {a.width}: both must be positive multiples of 32")
    if a.batch < 1 or a.iters < 1:
        p.error("--batch and --iters must be at least 1")

    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    groco = a.model == "groco"
    depth_net = DepthNet(int(a.encoder[len("resnet"):]), a.width_mult, groco).train()
    pose_net = PoseNet().train()
    if a.channels_last:
        depth_net = depth_net.to(memory_format=torch.channels_last)
        pose_net = pose_net.to(memory_format=torch.channels_last)
    params = list(depth_net.parameters()) + list(pose_net.parameters())
    opt = torch.optim.Adam(params, lr=1e-4, betas=(0.9, 0.999), eps=1e-8)

    b, h, w = a.batch, a.height, a.width
    images = [torch.rand(b, 3, h, w) for _ in FRAME_OFFSETS]
    images_aug = [(t * 1.05).clamp(0, 1) for t in images]
    if a.channels_last:  # the network inputs (the warps and losses read `images`, as in groco)
        images_aug = [t.contiguous(memory_format=torch.channels_last) for t in images_aug]
    K, inv_K = kitti_like_k(b, h, w)
    batch = (images, images_aug, flat_ground_m(b, h, w), K, inv_K, torch.full((b,), 0.25))

    def step():
        t0 = time.perf_counter()
        opt.zero_grad()
        loss, terms = step_loss(depth_net, pose_net, batch, groco)
        if not all(v == v and abs(v) != float("inf") for v in terms.values()):
            raise SystemExit(f"non-finite loss terms: {terms}")
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        t3 = time.perf_counter()
        return [(t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3]

    for _ in range(a.warmup):
        step()
    total, phases = [], [[], [], []]
    for i in range(a.iters):
        ph = step()
        t = sum(ph)
        if a.breakdown:
            print(f"iter {i}: {t:.2f} ms (forward+losses {ph[0]:.2f}, backward {ph[1]:.2f}, adam {ph[2]:.2f})")
        else:
            print(f"iter {i}: {t:.2f} ms")
        total.append(t)
        for v, x in zip(phases, ph):
            v.append(x)
    print(f"train step (pytorch {torch.__version__}) {a.model} {a.encoder} width_mult {a.width_mult} batch {b} "
          f"{h}x{w}, threads={torch.get_num_threads()}, {len(params)} parameter tensors, "
          f"{'channels-last' if a.channels_last else 'NCHW'}")
    if a.breakdown:
        m = [statistics.median(v) for v in phases]
        print(f"median phases: forward+losses {m[0]:.2f} ms, backward {m[1]:.2f} ms, adam {m[2]:.2f} ms")
    print(f"median_ms={statistics.median(total):.3f}")


if __name__ == "__main__":
    sys.exit(main())
