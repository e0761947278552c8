#!/usr/bin/env python3
"""PyTorch DDP reference of end-to-end training speed: the counterpart of `groco bench train --nproc-per-node N`.

The pipeline of ``train_e2e_ref.py`` (its ``KittiTriplets`` dataset: PIL loading, resize, ColorJitter,
flip, per-drive ground prior; the networks, losses and Adam of ``train_step_ref.py``) run data-parallel
with ``torch.nn.parallel.DistributedDataParallel`` on the CPU over Gloo. Each rank takes ``--threads``
intra-op threads, ``--batch`` examples per step from a ``DistributedSampler`` (shuffle, seed 0,
``set_epoch`` every pass) and ``--workers`` loader processes. Both networks sit in one module whose
forward is ``step_loss``, wrapped by one DDP (default 25 MB buckets, buffers broadcast from rank 0 at
every forward), so one backward all-reduces (averages) every gradient of both. Each step is timed from
asking the loader for its batch to the end of ``opt.step()``; the first ``--warmup`` are not timed.
A communication hook wrapping DDP's default ``allreduce_hook`` records, per step, the sum over buckets
of the time from the hook call to its future's completion (the reported ``allreduce_ms``; Gloo may run
two buckets at once, so the time at least one is in flight, their union, is printed too) and the bytes
all-reduced; the buffer broadcast at the start of the forward is not in it. Rank 0 prints; MB are 1e6 bytes.
Without WORLD_SIZE in the environment it is one plain process (no process group, no DDP): the
1-process baseline of the same script. This is a speed reference only.

Usage (by hand; CI never runs Python; needs pillow and torchvision: scripts/setup.sh --python-ref):
    .venv/bin/torchrun --nproc-per-node 2 tools/ref/train_ddp_ref.py --data ROOT \\
        --batch 4 --height 96 --width 320 --steps 45 --warmup 5 --threads 1 --workers 1 [--channels-last]
    .venv/bin/python -m torch.distributed.run --nproc-per-node 2 tools/ref/train_ddp_ref.py ...  (the same)
    .venv/bin/python tools/ref/train_ddp_ref.py --data ROOT ... --threads 2   (world size 1, no DDP)
Prints the timing on rank 0 and, as its last line,
``median_ms=<value> examples_per_s=<value> allreduce_ms=<value> allreduce_mb=<value>``
(the all-reduce values are 0 for world size 1); ``--json PATH`` writes the same numbers.
"""

import os

# As the groco binary does for its network commands (crates/groco-cli/src/main.rs) and infer_ref.py:
# libgomp's default busy waiting between parallel regions slows a step badly when other threads (the
# data loader, the other ranks) share the cores; libgomp reads this only when torch loads it, so before
# the import.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import random  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
import torch.distributed as dist  # noqa: E402
from torch.distributed.algorithms.ddp_comm_hooks import default_hooks  # noqa: E402
from torch.nn.parallel import DistributedDataParallel  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_e2e_ref import KittiTriplets, add_args, build_nets, to_step_batch  # noqa: E402
from train_step_ref import step_loss  # noqa: E402


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_args(p, batch_help="examples per step per rank")  # train_e2e_ref.py's; --threads / --workers per rank
    # Not in train_e2e_ref.py:
    p.add_argument("--json", default=None, help="also write the numbers (rank 0) to this file")
    p.add_argument("--timeout-s", type=float, default=300.0,
                   help="Gloo collective timeout, so that a rank lost mid-run does not hang the others")
    a = p.parse_args()
    if a.steps <= a.warmup:
        p.error("--steps must exceed --warmup")
    if a.batch < 1:
        p.error("--batch must be at least 1")
    return a


def init_distributed(timeout_s):
    """(rank, world size) from torchrun's environment; a Gloo process group (env://) when world > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    dist.init_process_group("gloo", timeout=datetime.timedelta(seconds=timeout_s))
    return dist.get_rank(), dist.get_world_size()


class StepModule(torch.nn.Module):
    """Both networks under one module whose forward is step_loss (which takes the bare networks and
    reads depth_net.decoder.scale_param), so that one DDP wrapper (one reducer, buckets over both
    networks) all-reduces every gradient in one backward. Wrapping each network separately would not
    fit step_loss: it calls the pose net twice per step and needs the depth net's attributes."""

    def __init__(self, depth_net, pose_net, groco):
        super().__init__()
        self.depth_net, self.pose_net, self.groco = depth_net, pose_net, groco

    def forward(self, batch):
        return step_loss(self.depth_net, self.pose_net, batch, self.groco)


class AllreduceTimer:
    """DDP comm-hook state: (start, end) perf_counter seconds and bytes of each bucket of this step."""

    def __init__(self):
        self.spans, self.nbytes = [], []

    def take(self):
        """This step's (summed ms, in-flight ms, bytes, buckets); clears them for the next step."""
        spans, nbytes = self.spans, self.nbytes
        self.spans, self.nbytes = [], []
        if not spans:
            return 0.0, 0.0, 0, 0
        summed = sum(t1 - t0 for t0, t1 in spans) * 1e3
        return summed, union_s(spans) * 1e3, sum(nbytes), len(spans)


def union_s(spans):
    """Length of the union of (start, end) intervals: the time at least one all-reduce was in flight."""
    total, end = 0.0, float("-inf")
    for t0, t1 in sorted(spans):
        if t1 > end:
            total += t1 - max(t0, end)
            end = t1
    return total


def timed_allreduce_hook(state, bucket):
    """DDP's default allreduce_hook (average over the default group), timed to its future's completion."""
    buf = bucket.buffer()
    state.nbytes.append(buf.numel() * buf.element_size())
    t0 = time.perf_counter()

    def done(fut):
        # Runs on a Gloo thread; list.append is atomic under the GIL. The reducer waits for this future.
        state.spans.append((t0, time.perf_counter()))
        return fut.value()

    return default_hooks.allreduce_hook(None, bucket).then(done)


def build_model(a, world):
    """(module to call, its parameters for Adam, comm-hook timer or None)."""
    groco = a.model == "groco"
    depth_net, pose_net = build_nets(a)
    # Same parameter order as train_e2e_ref.py's list(depth) + list(pose).
    module = StepModule(depth_net, pose_net, groco)
    params = list(module.parameters())
    if world == 1:
        return module, params, None
    ddp = DistributedDataParallel(module)  # CPU: no device_ids; bucket_cap_mb=25, broadcast_buffers=True
    timer = AllreduceTimer()
    ddp.register_comm_hook(timer, timed_allreduce_hook)
    return ddp, params, timer


def build_loader(a, rank, world):
    """A DistributedSampler (also at world size 1, so the baseline samples alike) and a DataLoader."""
    split = a.split or os.path.join(a.data, "splits", "train_files.txt")
    ds = KittiTriplets(a.data, split, a.height, a.width)
    sampler = torch.utils.data.DistributedSampler(ds, num_replicas=world, rank=rank, shuffle=True,
                                                  seed=0, drop_last=False)
    loader = torch.utils.data.DataLoader(ds, batch_size=a.batch, sampler=sampler, num_workers=a.workers,
                                         drop_last=True, persistent_workers=a.workers > 0)
    if len(loader) == 0:
        raise SystemExit(f"{split}: {len(sampler)} examples per rank, fewer than --batch {a.batch}")
    return loader, sampler


def batches(loader, sampler):
    """The loader's batches forever, one pass per epoch (set_epoch before each)."""
    epoch = 0
    while True:
        sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def run_steps(a, model, params, timer, loader, sampler):
    """Per timed step: (step ms, data-wait ms, all-reduce summed ms, in-flight ms, bytes, buckets)."""
    opt = torch.optim.Adam(params, lr=1e-4)
    tau = torch.full((a.batch,), 0.25)
    it = batches(loader, sampler)
    rows = []
    for i in range(a.steps):
        t0 = time.perf_counter()
        b = next(it)
        t1 = time.perf_counter()
        opt.zero_grad()
        loss, terms = model(to_step_batch(b, tau, a.channels_last))
        if not all(v == v and abs(v) != float("inf") for v in terms.values()):
            raise SystemExit(f"non-finite loss terms at step {i}: {terms}")
        loss.backward()
        opt.step()
        t2 = time.perf_counter()
        comm = timer.take() if timer else (0.0, 0.0, 0, 0)
        if i >= a.warmup:
            rows.append(((t2 - t0) * 1e3, (t1 - t0) * 1e3) + comm)
    return rows


def report(a, world, rows):
    """The readable lines, the --json file and the machine-readable last line (rank 0)."""
    steps = [r[0] for r in rows]
    total_s = sum(steps) / 1e3
    r = {
        "world_size": world, "threads_per_rank": torch.get_num_threads(), "batch_per_rank": a.batch,
        "workers_per_rank": a.workers, "timed_steps": len(rows), "warmup": a.warmup,
        "median_ms": statistics.median(steps), "mean_ms": statistics.mean(steps),
        "examples_per_s": world * a.batch * len(rows) / total_s,
        "median_data_wait_ms": statistics.median(x[1] for x in rows),
        "allreduce_ms": statistics.median(x[2] for x in rows),
        "allreduce_in_flight_ms": statistics.median(x[3] for x in rows),
        "allreduce_mb": statistics.median(x[4] for x in rows) / 1e6,
        "buckets": statistics.median(x[5] for x in rows),
        "model": a.model, "encoder": a.encoder, "width_mult": a.width_mult, "height": a.height,
        "width": a.width, "channels_last": a.channels_last, "torch": torch.__version__,
    }
    backend = "gloo DDP" if world > 1 else "one process, no DDP"
    print(f"train end to end (pytorch {torch.__version__}, {backend}) {a.model} {a.encoder} width_mult "
          f"{a.width_mult} {a.height}x{a.width} {'channels-last' if a.channels_last else 'NCHW'}: world size "
          f"{world}, {r['threads_per_rank']} threads/rank, batch {a.batch}/rank, {a.workers} workers/rank, "
          f"{len(rows)} timed steps")
    print(f"median {r['median_ms']:.1f} ms/step, mean {r['mean_ms']:.1f} ms/step, {r['examples_per_s']:.2f} "
          f"examples/s over all ranks, median data wait {r['median_data_wait_ms']:.1f} ms")
    if world > 1:
        print(f"all-reduce per step (median): {r['allreduce_ms']:.1f} ms summed over {r['buckets']:g} buckets, "
              f"{r['allreduce_in_flight_ms']:.1f} ms with one in flight, {r['allreduce_mb']:.2f} MB")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(r, f, indent=2)
            f.write("\n")
    print(f"median_ms={r['median_ms']:.3f} examples_per_s={r['examples_per_s']:.3f} "
          f"allreduce_ms={r['allreduce_ms']:.3f} allreduce_mb={r['allreduce_mb']:.3f}", flush=True)


def main():
    a = parse_args()
    rank, world = init_distributed(a.timeout_s)
    try:
        torch.set_num_threads(a.threads)
        torch.manual_seed(0)  # the same initial weights on every rank (DDP broadcasts rank 0's anyway)
        model, params, timer = build_model(a, world)
        torch.manual_seed(rank)  # loader worker seeds and the automask noise differ per rank
        random.seed(rank)
        loader, sampler = build_loader(a, rank, world)
        rows = run_steps(a, model, params, timer, loader, sampler)
        if rank == 0:
            report(a, world, rows)
    except KeyboardInterrupt:
        # No traceback; the peers see the closed connection (or --timeout-s) and stop too.
        print(f"rank {rank}: interrupted", file=sys.stderr)
        return 130
    if world > 1:
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
