#!/usr/bin/env python3
"""How much of a training step the networks alone take: forward + backward of the GroCo depth network
(ResNet-18, on the target frame and its ground prior) and of the pose network (two frame pairs), with
synthetic inputs and a trivial loss (the sum of the outputs), no warps, no photometric losses, no Adam.

Usage (by hand; CI never runs Python):
    .venv/bin/python tools/ref/nets_time_ref.py --batch 4 --height 96 --width 320 --threads 1 2
Prints the median milliseconds of each network per thread count; compare with train_step_ref.py's
full step to see the share of the losses and of the networks.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as train_step_ref.py, before importing torch

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_step_ref import DepthNet, PoseNet, flat_ground_m  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--iters", type=int, default=4)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    a = p.parse_args()
    b, h, w = a.batch, a.height, a.width
    for th in a.threads:
        torch.set_num_threads(th)
        torch.manual_seed(0)
        depth_net, pose_net = DepthNet(18, 1.0, True).train(), PoseNet().train()
        frames = [torch.rand(b, 3, h, w) for _ in range(3)]
        ground = flat_ground_m(b, h, w)

        def depth():
            d, attn = depth_net(frames[0], ground)
            (sum(x.mean() for x in d) + attn.mean()).backward()

        def pose():
            a1, t1 = pose_net(frames[1], frames[0])
            a2, t2 = pose_net(frames[0], frames[2])
            (a1.sum() + t1.sum() + a2.sum() + t2.sum()).backward()

        for name, f in (("depth network", depth), ("pose network (2 pairs)", pose)):
            f()  # warm-up
            ts = []
            for _ in range(a.iters):
                t0 = time.perf_counter()
                f()
                ts.append((time.perf_counter() - t0) * 1e3)
            print(f"threads={th} {name}: forward+backward median {statistics.median(ts):.1f} ms")


if __name__ == "__main__":
    sys.exit(main())
