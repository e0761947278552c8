#!/usr/bin/env python3
"""Tiny real-PyTorch `.pth` fixtures of `groco import-weights` (issue #17; run by hand, outputs committed).

    .venv/bin/python tools/ref/make_pth_fixtures.py      # writes crates/groco-cli/tests/fixtures/pth/

The files test the format and the key handling, not the architecture (a handful of keys each, a few KB
in all); the full-size round trips are made by the Rust tests from random groco weights.

- ``groco_encoder_zip.pth`` / ``groco_encoder_legacy.pth``: one object written by ``torch.save`` in the
  zip format (PyTorch >= 1.6) and in the legacy one (``_use_new_zipfile_serialization=False``, the
  format of monodepth2's 2019 release): a real ``state_dict()`` (a ``collections.OrderedDict`` with
  ``_metadata``) of a tiny module in GroCo's ``encoder.pth`` layout (``encoder.conv1.weight`` with 4
  input channels, ``encoder.bn1.*`` with ``num_batches_tracked``, the unused ``encoder.fc.*``) plus
  monodepth2's ``height``, ``width``, ``use_stereo``, and parsing cases: a transposed (non-contiguous)
  tensor, a slice at a storage offset sharing its storage with another entry, float64 / float16 /
  int64 / bool / uint8 tensors, a 0-d and an empty tensor.
- ``groco_depth_zip.pth``: GroCo's ``depth.pth`` layout (``decoder.*``, ``ground_attn.*``,
  ``scale_param``), tiny.
- ``md2_pose_legacy.pth``: monodepth2's ``pose.pth`` layout (its PoseDecoder's ModuleList,
  ``net.0.weight`` ... ``net.3.bias``), tiny, legacy format.
- ``custom_object.pth``: a dict holding a tensor and an instance of a custom class.
- ``malicious.pth``: a dict whose value's ``__reduce__`` calls ``open("groco_pickle_ran", "w")`` (pickled as ``io.open``):
  unpickling it with ``torch.load(weights_only=False)`` creates that file in the current directory
  (checked here in a temporary directory); groco must refuse it without creating anything.

``--check-import GROCO_BINARY`` (by hand, nothing written to the repository) also saves full-size
models of nets_ref.py's networks with random weights as the releases do (a ResNet-50 GroCo model in the
zip format with torchvision's ``fc``; a ResNet-18 Monodepth2 model with its pose network, four files in
the legacy format), imports them with ``groco import-weights`` and checks every imported tensor equals
PyTorch's bit for bit (``weights.safetensors`` read with safetensors).

Every value is a fixed function of its index (``value(i) = (i mod 7) * 0.25 - 0.5 + i / 64``), which the
Rust tests recompute.
"""

import collections
import os
import sys
import tempfile
from pathlib import Path

import torch
import torch.nn as nn

OUT = Path(__file__).resolve().parents[2] / "crates/groco-cli/tests/fixtures/pth"


def values(n, dtype=torch.float32):
    i = torch.arange(n, dtype=torch.float64)
    return ((i % 7) * 0.25 - 0.5 + i / 64).to(dtype)


def fill(sd):
    """Every floating tensor of a state_dict set to ``values`` in its shape (in place)."""
    with torch.no_grad():
        for t in sd.values():
            if isinstance(t, torch.Tensor) and t.is_floating_point():
                t.copy_(values(t.numel()).view(t.shape))


class Encoder(nn.Module):
    """GroCo's ResnetEncoder layout: the torchvision ResNet under ``encoder``, cut to conv1, bn1 and fc."""

    def __init__(self):
        super().__init__()
        self.encoder = nn.Module()
        self.encoder.conv1 = nn.Conv2d(4, 2, 1, bias=False)
        self.encoder.bn1 = nn.BatchNorm2d(2)
        self.encoder.fc = nn.Linear(2, 3)


def encoder_object():
    sd = Encoder().state_dict()  # an OrderedDict with _metadata, as every state_dict()
    fill(sd)
    sd["encoder.bn1.num_batches_tracked"].fill_(1234)
    sd["height"] = 192
    sd["width"] = 640
    sd["use_stereo"] = False
    base = values(8)
    sd["parse.base"] = base
    sd["parse.slice"] = base[2:5]  # storage offset 2, the storage of parse.base
    sd["parse.transposed"] = values(6).view(2, 3).t()  # strides (1, 3)
    sd["parse.f64"] = values(3, torch.float64)
    sd["parse.f16"] = values(3, torch.float16)
    sd["parse.i64"] = torch.tensor([-3, 0, 2**40], dtype=torch.int64)
    sd["parse.bool"] = torch.tensor([True, False, True])
    sd["parse.u8"] = torch.tensor([0, 7, 255], dtype=torch.uint8)
    sd["parse.scalar"] = torch.tensor(2.5)
    sd["parse.empty"] = torch.zeros(0, 3)
    return sd


def depth_object():
    sd = collections.OrderedDict()
    sd["decoder.0.conv.conv.weight"] = values(2 * 2 * 3 * 3).view(2, 2, 3, 3)
    sd["decoder.0.conv.conv.bias"] = values(2)
    sd["ground_attn.conv0.weight"] = values(2 * 4 * 3 * 3).view(2, 4, 3, 3)
    sd["ground_attn.conv0.bias"] = values(2)
    sd["scale_param"] = torch.full((1, 1, 1, 1), 2.75)
    return sd


def pose_object():
    net = nn.ModuleList([nn.Conv2d(3, 2, 1), nn.Conv2d(2, 2, 3, 1, 1), nn.Conv2d(2, 2, 3, 1, 1), nn.Conv2d(2, 12, 1)])
    holder = nn.Module()
    holder.net = net
    sd = holder.state_dict()
    fill(sd)
    return sd


class Custom:
    """A user class: torch.save pickles its instance by reference to ``__main__.Custom``."""

    def __init__(self):
        self.learning_rate = 1e-4


class Malicious:
    """Unpickling calls builtins.open("groco_pickle_ran", "w"): creates that file."""

    def __reduce__(self):
        return (open, ("groco_pickle_ran", "w"))


def save(obj, name, legacy=False):
    path = OUT / name
    torch.save(obj, path, _use_new_zipfile_serialization=not legacy)
    return path


def check_import(groco):
    """Full-size released-layout files (GroCo zip, Monodepth2 legacy with pose) through import-weights."""
    import subprocess

    from safetensors.torch import load_file

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from nets_ref import DepthDecoder, PoseDecoder, ResnetEncoder

    torch.manual_seed(17)
    work = Path(tempfile.mkdtemp(prefix="import_check_"))
    ok = True
    for kind, layers, legacy in [("groco", 50, False), ("monodepth2", 18, True)]:
        groco_kind = kind == "groco"
        enc = ResnetEncoder(layers, 4 if groco_kind else 3, 1.0)
        dec = DepthDecoder(enc.num_ch_enc, "softplus_exp" if groco_kind else "sigmoid", attention=groco_kind)
        parts = {"encoder.pth": (enc, ""), "depth.pth": (dec, "")}
        if not groco_kind:
            penc = ResnetEncoder(18, 6, 1.0)
            parts.update({"pose_encoder.pth": (penc, "pose_encoder."), "pose.pth": (PoseDecoder(penc.num_ch_enc), "pose.")})
        src = work / kind
        src.mkdir()
        for name, (m, _) in parts.items():
            sd = m.state_dict()
            with torch.no_grad():
                for k, v in sd.items():
                    if v.is_floating_point():
                        v.copy_(torch.randn_like(v) * 0.1 + (1.0 if k.endswith("running_var") else 0.0))
            if name.endswith("encoder.pth"):
                c = int(m.num_ch_enc[-1])  # torchvision's classifier, unused
                sd["encoder.fc.weight"], sd["encoder.fc.bias"] = torch.zeros(1000, c), torch.zeros(1000)
            if name == "encoder.pth":
                sd["height"], sd["width"], sd["use_stereo"] = 192, 640, False
            torch.save(sd, src / name, _use_new_zipfile_serialization=not legacy)
        out = work / f"{kind}_run"
        r = subprocess.run([groco, "import-weights", "--dir", str(src), "--out", str(out)], capture_output=True, text=True)
        sys.stdout.write(r.stdout + r.stderr)
        if r.returncode != 0:
            ok = False
            continue
        st = load_file(str(out / "weights.safetensors"))
        n = 0
        for name, (_, prefix) in parts.items():
            for k, v in torch.load(src / name, weights_only=True).items():
                if isinstance(v, torch.Tensor) and not k.endswith("num_batches_tracked") and ".fc." not in k:
                    if not torch.equal(st[prefix + k], v):
                        print(f"  FAIL: {name} {k} differs")
                        ok = False
                    n += 1
        print(f"  {kind} ({'legacy' if legacy else 'zip'} format): {n} tensors compared with PyTorch's")
    print("OK" if ok else "FAIL", f"(files in {work})")
    return 0 if ok else 1


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--check-import":
        sys.exit(check_import(sys.argv[2]))
    OUT.mkdir(parents=True, exist_ok=True)
    enc = encoder_object()
    written = [
        save(enc, "groco_encoder_zip.pth"),
        save(enc, "groco_encoder_legacy.pth", legacy=True),
        save(depth_object(), "groco_depth_zip.pth"),
        save(pose_object(), "md2_pose_legacy.pth", legacy=True),
        save({"encoder.conv1.weight": values(4).view(1, 4, 1, 1), "net": Custom()}, "custom_object.pth"),
        save({"encoder.conv1.weight": Malicious()}, "malicious.pth"),
    ]

    # Checks: the zip and legacy files hold the same object; weights_only loads refuse the last two;
    # the malicious one really runs its code when fully unpickled.
    a = torch.load(OUT / "groco_encoder_zip.pth", weights_only=True)
    b = torch.load(OUT / "groco_encoder_legacy.pth", weights_only=True)
    assert type(a) is collections.OrderedDict and list(a) == list(b) == list(enc)
    for k, v in a.items():
        assert (torch.equal(v, b[k]) and v.dtype == b[k].dtype) if isinstance(v, torch.Tensor) else v == b[k], k
    assert b["parse.slice"].storage_offset() == 2 and b["parse.transposed"].stride() == (1, 3)
    for name in ("custom_object.pth", "malicious.pth"):
        try:
            torch.load(OUT / name, weights_only=True)
            sys.exit(f"{name}: torch.load(weights_only=True) accepted it")
        except Exception as e:  # noqa: BLE001 (pickle.UnpicklingError)
            print(f"{name}: torch.load(weights_only=True) refuses it: {str(e).splitlines()[0][:100]}")
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as d:
        os.chdir(d)
        try:
            obj = torch.load(OUT / "malicious.pth", weights_only=False)
            obj["encoder.conv1.weight"].close()
            assert (Path(d) / "groco_pickle_ran").exists(), "the malicious fixture did not run"
            print("malicious.pth: torch.load(weights_only=False) creates groco_pickle_ran (as intended)")
        finally:
            os.chdir(cwd)
    total = 0
    for p in written:
        total += p.stat().st_size
        print(f"{p.relative_to(OUT.parents[4])}: {p.stat().st_size} bytes")
    print(f"{len(written)} files, {total} bytes, torch {torch.__version__}")


if __name__ == "__main__":
    main()
