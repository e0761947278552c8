#!/usr/bin/env python3
"""PyTorch reference of groco's inference forward, timed: the counterpart of `groco bench infer`.

Mirrors groco-train's ``Model::predict`` (what ``groco eval`` / ``groco infer`` run): the depth network
in eval mode without gradients (GroCo: encoder on the normalised [RGB, G/100], softplus(out)*exp(theta)
at every decoder scale, ground-attention head; monodepth2 baseline: RGB, sigmoid disparity), the scale-0
depth upsampled to the input size (bilinear, align_corners=False, a copy at scale 0 as in Rust), fused
with the ground prior (alpha' = alpha*[G>0], D = (1 - alpha')*D0 + alpha'*G; GroCo only) and clipped to
[0.1, 100] m. The network is ``train_step_ref.DepthNet`` (``nets_ref`` encoder/decoder) and the inputs
are the Rust benchmark's synthetic tensors: random RGB in [0, 1] and the flat-ground prior of a level
camera 1.65 m above the road (``train_step_ref.flat_ground_m``).

Gradient mode: ``--grad-mode inference_mode`` (the default) or ``no_grad`` (what tch's ``no_grad`` on
the Rust side corresponds to). inference_mode is the default because it was the faster of the two:
groco resnet18, batch 1, 192x640, 2 threads, CPU: 562 / 556 ms against 619 / 583 ms for no_grad (two
alternating short runs each, on a machine shared with another job; it also skips autograd's version
counters and view tracking, which no_grad keeps).

OMP_WAIT_POLICY is set to PASSIVE (unless already set) before torch is imported, as the groco binary
does for its network commands, so that both sides run the same OpenMP runtime settings.

``--check-params`` exits with status 1 unless the depth network's parameter count (``parameters()``,
BN running statistics excluded) equals the count ``groco bench infer`` prints for the same
(model, encoder, width multiplier), hard-coded below in RUST_PARAMETERS.

Usage (by hand; CI never runs Python):
    .venv/bin/python tools/ref/infer_ref.py --encoder resnet18 --batch 1 --height 192 --width 640 \\
        --iters 20 --warmup 3 --threads 2 [--model groco|monodepth2] [--width-mult 1.0] \\
        [--grad-mode inference_mode|no_grad] [--json FILE] [--device cpu|cuda] [--check-params]
Prints per-iteration ms and, as its last line, ``median_ms=<value>``.
"""

import os

# As the groco binary does for its network commands (crates/groco-cli/src/main.rs): libgomp busy-waits
# between parallel regions by default, which costs many times the forward when another process shares
# the cores (measured here: 1706 vs 90 ms). libgomp reads this only when torch loads it, so before the import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from losses_ref import upsample_to  # noqa: E402
from nets_ref import fuse_with_ground  # noqa: E402
from train_step_ref import DepthNet, flat_ground_m  # noqa: E402

MIN_DEPTH_M, MAX_DEPTH_M = 0.1, 100.0

# Depth-network parameter counts printed by `groco bench infer --model M --encoder E --width-mult F`
# (groco-nn's DepthNet, trainable tensors of the VarStore without the pose network).
RUST_PARAMETERS = {
    ("groco", "resnet18", 1.0): 14404022,
    ("monodepth2", "resnet18", 1.0): 14329236,
    ("groco", "resnet34", 1.0): 24512182,
    ("monodepth2", "resnet34", 1.0): 24437396,
    ("groco", "resnet50", 1.0): 32596918,
    ("monodepth2", "resnet50", 1.0): 32522132,
    ("groco", "resnet18", 0.25): 2448086,
    ("monodepth2", "resnet18", 0.25): 2375652,
    ("groco", "resnet50", 0.25): 4692310,
}


def predict(net, rgb, ground_m, groco):
    """groco-train Model::predict: fused scale-0 depth clipped to [MIN_DEPTH_M, MAX_DEPTH_M], B x 1 x H x W."""
    depth, attn = net(rgb, ground_m)
    h, w = ground_m.shape[2:]
    d0 = upsample_to(depth[0], h, w)
    if groco:
        d0, _ = fuse_with_ground(d0, attn, ground_m)
    return d0.clamp(MIN_DEPTH_M, MAX_DEPTH_M)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--encoder", default="resnet18", choices=["resnet18", "resnet34", "resnet50"])
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--width-mult", type=float, default=1.0)
    p.add_argument("--model", default="groco", choices=["groco", "monodepth2"])
    p.add_argument("--json", help="write the timings and the configuration here (the Rust bench's fields)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--grad-mode", default="inference_mode", choices=["inference_mode", "no_grad"])
    p.add_argument("--check-params", action="store_true",
                   help="fail unless the parameter count equals the Rust one (RUST_PARAMETERS)")
    a = p.parse_args()
    if a.height % 32 or a.width % 32 or a.height <= 0 or a.width <= 0:
        p.error(f"--height {a.height} / --width {a.width}: both must be positive multiples of 32")
    if a.batch < 1 or a.iters < 1:
        p.error("--batch and --iters must be at least 1")
    if not (a.width_mult > 0 and a.width_mult != float("inf")):
        p.error(f"--width-mult must be positive and finite, got {a.width_mult}")

    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    device = torch.device(a.device)
    groco = a.model == "groco"
    net = DepthNet(int(a.encoder[len("resnet"):]), a.width_mult, groco).to(device).eval()
    parameters = sum(t.numel() for t in net.parameters())
    if a.check_params:
        key = (a.model, a.encoder, a.width_mult)
        want = RUST_PARAMETERS.get(key)
        if want is None:
            raise SystemExit(f"--check-params: no Rust count recorded for {key}; known: {sorted(RUST_PARAMETERS)}")
        if parameters != want:
            raise SystemExit(f"--check-params: {key} has {parameters} parameters here, {want} in Rust")
        print(f"parameter count {parameters} = Rust's for {a.model} {a.encoder} width_mult {a.width_mult}")

    b, h, w = a.batch, a.height, a.width
    rgb = torch.rand(b, 3, h, w).to(device)
    ground_m = flat_ground_m(b, h, w).to(device)
    grad_mode = torch.inference_mode if a.grad_mode == "inference_mode" else torch.no_grad

    def forward():
        t0 = time.perf_counter()
        with grad_mode():
            depth_m = predict(net, rgb, ground_m, groco)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        ms = (time.perf_counter() - t0) * 1e3
        if tuple(depth_m.shape) != (b, 1, h, w):
            raise SystemExit(f"predicted depth has shape {tuple(depth_m.shape)}, expected {(b, 1, h, w)}")
        return ms

    for _ in range(a.warmup):
        forward()
    total = []
    for i in range(a.iters):
        t = forward()
        print(f"iter {i}: {t:.2f} ms")
        total.append(t)
    median = statistics.median(total)
    images_per_s = b * 1e3 / median
    threads = torch.get_num_threads()
    print(f"infer (pytorch {torch.__version__}, {a.grad_mode}) {a.model} {a.encoder} width_mult {a.width_mult} "
          f"batch {b} {h}x{w} on {device}, threads={threads}, {parameters} depth-network parameters, "
          f"{images_per_s:.2f} images/s")
    if a.json:
        j = {"median_ms": median, "mean_ms": statistics.fmean(total), "min_ms": min(total),
             "images_per_s": images_per_s, "iters": a.iters, "warmup": a.warmup, "batch": b, "height": h,
             "width": w, "encoder": a.encoder, "model": a.model, "width_mult": a.width_mult, "threads": threads,
             "device": a.device, "parameters": parameters, "grad_mode": a.grad_mode}
        with open(a.json, "w") as f:
            f.write(json.dumps(j, indent=2, sort_keys=True) + "\n")
    print(f"median_ms={median:.3f}")


if __name__ == "__main__":
    sys.exit(main())
