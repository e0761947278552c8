#!/usr/bin/env python3
"""Latency of an exported groco ONNX model in ONNX Runtime (CPU), batch 1, for docs/deploy.md's table.

Run by hand (scripts/bench_deploy.sh runs it beside groco, tract and PyTorch):

    .venv/bin/python tools/ref/latency_onnx.py MODEL.onnx --threads 2 [--iters 20] [--warmup 3]

Prints one JSON line: {"runtime": "onnxruntime", "median_ms": ..., "threads": N, ...}.
"""
import argparse
import json
import time

import numpy as np
import onnxruntime as ort


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    a = ap.parse_args()
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(a.model, so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feed = {}
    for i in sess.get_inputs():
        shape = [1 if not isinstance(d, int) else d for d in i.shape]
        scale = 30.0 if len(shape) == 4 and shape[1] == 1 else 1.0
        feed[i.name] = (rng.random(shape, dtype=np.float32) * scale).astype(np.float32)
    for _ in range(a.warmup):
        sess.run(None, feed)
    ms = []
    for _ in range(a.iters):
        t = time.perf_counter()
        sess.run(None, feed)
        ms.append((time.perf_counter() - t) * 1e3)
    ms.sort()
    print(json.dumps({"runtime": "onnxruntime", "version": ort.__version__, "model": a.model,
                      "median_ms": round(ms[len(ms) // 2], 2), "min_ms": round(ms[0], 2),
                      "iters": a.iters, "threads": a.threads}))


if __name__ == "__main__":
    main()
