#!/usr/bin/env python3
"""groco's weights.safetensors into GroCo's PyTorch networks (nets_ref.py: the networks and keys of
GroCo's / monodepth2's released code), with no export step: the ten lines between the markers
(docs/export.md quotes them). Run by hand, not in CI:

    .venv/bin/python tools/ref/load_safetensors.py --weights RUN_DIR [--groco target/release/groco]

After loading, runs the networks on two network-size images and compares the depth with
`groco infer --save npy` on the same images and camera (pth_check.py's comparison). Needs torch,
numpy, safetensors. Exit status 1 when the depth differs by more than --tol (default 1e-4).
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pth_check import add_args, compare, groco_reference, predict, weights_file  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_args(ap)
    args = ap.parse_args()
    path = str(weights_file(args.weights))

    # --- the ten lines (run from the repository root; `path`: a groco weights.safetensors) -------
    import sys; sys.path.insert(0, "tools/ref")  # noqa: E702  nets_ref.py: GroCo's / monodepth2's networks and keys
    from safetensors import safe_open; from safetensors.torch import load_file  # noqa: E702
    from nets_ref import ResnetEncoder, DepthDecoder
    meta = safe_open(path, "pt").metadata()  # architecture, encoder, width_mult, height, width, theta, ...
    groco = meta["architecture"] == "groco"  # else monodepth2: RGB only, sigmoid disparity
    sd = {k: v for k, v in load_file(path).items() if not k.startswith("pose")}  # the pose net: pose*.
    enc = ResnetEncoder(int(meta["encoder"][6:]), 4 if groco else 3, float(meta["width_mult"])).eval()
    dec = DepthDecoder(enc.num_ch_enc, "softplus_exp" if groco else "sigmoid", attention=groco).eval()
    enc.load_state_dict({k: v for k, v in sd.items() if k.startswith("encoder.")})  # strict
    dec.load_state_dict({k: v for k, v in sd.items() if not k.startswith("encoder.")})  # decoder., ground_attn., scale_param
    # ------------------------------------------------------------------------------------------

    import torch
    torch.set_num_threads(args.threads)
    print(f"{path}: {meta['architecture']} {meta['encoder']} x{meta['width_mult']}, {len(sd)} tensors loaded "
          f"strictly (BatchNorm fills in the num_batches_tracked groco does not store); torch {torch.__version__}")
    if not groco:
        import tomllib
        m = tomllib.loads(meta["config"]).get("model", {})
        meta["min_depth_m"], meta["max_depth_m"] = m.get("min_depth_m", 0.1), m.get("max_depth_m", 100.0)
    meta["input_height"], meta["input_width"] = meta["height"], meta["width"]
    meta.setdefault("max_ground_depth_m", "100")
    work = Path(args.work or tempfile.mkdtemp(prefix="load_safetensors_"))
    x, prior, ref = groco_reference(args, work, meta)
    ok = compare("nets_ref + weights.safetensors", predict(enc, dec, meta, x, prior), ref, args.tol)
    print(f"  {'OK' if ok else 'FAIL'} (tolerance {args.tol:g}); files in {work}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
