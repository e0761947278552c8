#!/usr/bin/env python3
"""Convert a PyTorch .pth checkpoint to .safetensors for groco (crates/groco-nn/src/weights.rs).

Usage:
    python convert_torchvision.py resnet18-f37072fd.pth resnet18.safetensors   # torchvision ImageNet weights
    python convert_torchvision.py GroCo/encoder.pth encoder.safetensors          # GroCo / monodepth2 checkpoints
    python convert_torchvision.py GroCo/depth.pth depth.safetensors
    python convert_torchvision.py mono_640x192/pose_encoder.pth pose_encoder.safetensors --prefix pose_encoder

What it does:
  * loads the file on the CPU (``torch.load(..., weights_only=True)``; pass --unsafe-pickle for old pickles
    that need full unpickling — only for files you trust);
  * unwraps a ``{"state_dict": ...}`` / ``{"model": ...}`` wrapper if present;
  * keeps every tensor entry (made contiguous, dtype unchanged; torchvision weights are float32) under its
    key, optionally prefixed with ``--prefix P`` (key -> ``P.key``);
  * drops non-tensor entries (monodepth2/GroCo store ``height``, ``width``, ``use_stereo`` in encoder.pth)
    and records them as string metadata (``height=192``), together with ``source=<file name>``;
  * keeps ``fc.*`` and ``*.num_batches_tracked``: groco's loaders ignore ``num_batches_tracked`` by default,
    ``load_imagenet_encoder`` ignores ``fc.*``; for a GroCo/monodepth2 ``encoder.pth`` (which has
    ``encoder.fc.*``) load with ``LoadOptions { ignore_prefixes: ["encoder.fc."] }`` or pass ``--drop-fc``.

How groco uses the results:
  * torchvision file -> ``weights::load_imagenet_encoder(net.encoder(), path)`` (conv1 surgery for 4/6 channels);
  * GroCo ``encoder.pth`` + ``depth.pth`` -> a depth net built at the VarStore root has exactly these keys:
    ``weights::load(path, &set, &opts)`` with ``set = TensorSet::from_var_store(&vs)`` retained to ``encoder.*``
    (resp. all but ``encoder.*``);
  * monodepth2 ``pose_encoder.pth`` / ``pose.pth`` -> ``weights::load_var_store_prefixed(path, &vs,
    "pose_encoder" | "pose", &opts)`` (or convert with ``--prefix`` and load into the whole store).
"""

import argparse
import os
import sys

import torch
from safetensors.torch import save_file


def convert(src, dst, prefix="", drop_fc=False, unsafe_pickle=False):
    obj = torch.load(src, map_location="cpu", weights_only=not unsafe_pickle)
    if isinstance(obj, dict):
        for wrapper in ("state_dict", "model"):
            if wrapper in obj and isinstance(obj[wrapper], dict):
                obj = obj[wrapper]
                break
    else:
        raise SystemExit(f"{src}: expected a dict of tensors, got {type(obj).__name__}")
    tensors, metadata = {}, {"source": os.path.basename(src)}
    for k, v in obj.items():
        if isinstance(v, torch.Tensor):
            if drop_fc and (k.startswith("fc.") or ".fc." in k):
                continue
            key = f"{prefix}.{k}" if prefix else k
            tensors[key] = v.detach().contiguous().clone()
        else:
            metadata[str(k)] = str(v)
    if not tensors:
        raise SystemExit(f"{src}: no tensors found")
    save_file(tensors, dst, metadata=metadata)
    return tensors, metadata


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", help=".pth file (torchvision, GroCo or monodepth2)")
    ap.add_argument("dst", help="output .safetensors")
    ap.add_argument("--prefix", default="", help="prepend 'PREFIX.' to every key")
    ap.add_argument("--drop-fc", action="store_true", help="drop the classifier (fc.* / *.fc.*)")
    ap.add_argument("--unsafe-pickle", action="store_true", help="torch.load with weights_only=False (trusted files)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    tensors, metadata = convert(a.src, a.dst, a.prefix, a.drop_fc, a.unsafe_pickle)
    n = sum(t.numel() for t in tensors.values())
    print(f"{a.dst}: {len(tensors)} tensors, {n} values; metadata {metadata}")


if __name__ == "__main__":
    sys.exit(main())
