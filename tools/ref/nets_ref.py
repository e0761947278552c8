#!/usr/bin/env python3
"""PyTorch reference networks of groco (spec §2) and the generator of the groco-nn network fixtures.

Run by hand (CI never runs Python):

    /work/main/.venv/bin/python tools/ref/nets_ref.py            # writes crates/groco-nn/tests/fixtures/nets_*

The model classes are at module level so that other scripts can import them
(``sys.path.insert(0, "tools/ref"); from nets_ref import ResnetEncoder, DepthDecoder, PoseDecoder``).
torchvision is NOT required: the torchvision ResNet (v1.5 Bottleneck) is re-written here with torchvision's
attribute names (conv1, bn1, layer1.0.conv1, downsample.0, ...) but without the unused ``fc`` layer, so the
state_dict keys equal those of GroCo / monodepth2 ``encoder.pth`` (minus ``encoder.fc.*``) and ``depth.pth``.

Parity without committing weights: every parameter and buffer is filled, here and in the Rust tests, with
``fill_values(key, shape)`` below: a splitmix64 hash of (FNV-1a(key), flat index) mapped to a uniform value
u in [-1, 1) with 24-bit resolution (bit-exact in both languages, and full-rank unlike a sine of the index),
scaled per tensor role. Inputs are made the same way (``hash_uniform``). The fixtures then only hold
outputs: small tensors in full, larger ones as 256 samples at flat indices ``k*numel//256`` plus their mean
and mean |x| (float64).
"""

import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

# ------------------------------------------------------------------------------------------------
# Deterministic fill (mirrored in crates/groco-nn/tests/networks.rs)
# ------------------------------------------------------------------------------------------------

MASK64 = (1 << 64) - 1


def fnv1a32(key: str) -> int:
    """FNV-1a 32-bit hash of the UTF-8 bytes of ``key``."""
    h = 2166136261
    for b in key.encode("utf-8"):
        h ^= b
        h = (h * 16777619) & 0xFFFFFFFF
    return h


def hash_uniform(key: str, n: int) -> np.ndarray:
    """n values in [-1, 1) (float64, multiples of 2^-23): splitmix64(fnv1a32(key) * 2^32 + i)."""
    seed = np.uint64((fnv1a32(key) << 32) & MASK64)
    z = seed + np.arange(n, dtype=np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    r = (z >> np.uint64(40)).astype(np.float64) / float(1 << 24)
    return 2.0 * r - 1.0


def fill_values(key: str, shape) -> np.ndarray:
    """The parity value of tensor ``key`` (float32, ``shape``), by role: conv weight u*sqrt(3/fan_in),
    BN weight 1+0.1u, bias 0.1u, running_mean 0.1u, running_var 0.75+0.25u, scale_param (θ) 3+0.25u."""
    n = int(np.prod(shape)) if len(shape) > 0 else 1
    u = hash_uniform(key, n)
    name = key.rsplit(".", 1)[-1]
    if name == "scale_param":
        v = 3.0 + 0.25 * u
    elif name == "running_var":
        v = 0.75 + 0.25 * u
    elif name == "running_mean":
        v = 0.1 * u
    elif name == "bias":
        v = 0.1 * u
    elif name == "weight" and len(shape) == 1:
        v = 1.0 + 0.1 * u
    elif name == "weight":
        fan_in = n // shape[0]
        v = u * math.sqrt(3.0 / fan_in)
    else:
        raise ValueError(f"no fill rule for {key}")
    return v.astype(np.float32).reshape(shape)


def fill_module(module: nn.Module, prefix: str = ""):
    """Fills every parameter and float buffer of ``module`` (keys prefixed with ``prefix``)."""
    with torch.no_grad():
        for k, t in module.state_dict(keep_vars=True).items():
            if k.endswith("num_batches_tracked"):
                continue
            t.copy_(torch.from_numpy(fill_values(prefix + k, tuple(t.shape))))


def input_rgb(key: str, shape) -> torch.Tensor:
    """An RGB-like input in [0, 1)."""
    n = int(np.prod(shape))
    return torch.from_numpy((0.5 + 0.5 * hash_uniform(key, n)).astype(np.float32).reshape(shape))


def input_ground_m(key: str, shape) -> torch.Tensor:
    """A ground prior in metres: 60+40u in [20, 100), zero (invalid) where a second hash is < -0.3."""
    n = int(np.prod(shape))
    g = 60.0 + 40.0 * hash_uniform(key, n)
    g[hash_uniform(key + ".mask", n) < -0.3] = 0.0
    return torch.from_numpy(g.astype(np.float32).reshape(shape))


def input_plain(key: str, shape) -> torch.Tensor:
    """A plain u in [-1, 1) input (already normalised encoder input)."""
    n = int(np.prod(shape))
    return torch.from_numpy(hash_uniform(key, n).astype(np.float32).reshape(shape))


# ------------------------------------------------------------------------------------------------
# torchvision ResNet (attribute names as torchvision; no fc), width multiplier
# ------------------------------------------------------------------------------------------------


def scaled(c: int, width_mult: float) -> int:
    """Channel count ``c`` scaled by ``width_mult`` (round half away from zero, at least 1)."""
    return max(1, int(math.floor(c * width_mult + 0.5)))


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x):
        identity = x
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        if self.downsample is not None:
            identity = self.downsample(x)
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """ResNet v1.5: the stride is on the 3x3 conv."""

    expansion = 4

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        identity = x
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        if self.downsample is not None:
            identity = self.downsample(x)
        return self.relu(out + identity)


RESNET_LAYERS = {18: (BasicBlock, [2, 2, 2, 2]), 34: (BasicBlock, [3, 4, 6, 3]), 50: (Bottleneck, [3, 4, 6, 3])}


class ResNet(nn.Module):
    """torchvision ResNet without avgpool/fc."""

    def __init__(self, num_layers, in_channels=3, width_mult=1.0):
        super().__init__()
        block, layers = RESNET_LAYERS[num_layers]
        self.inplanes = scaled(64, width_mult)
        self.conv1 = nn.Conv2d(in_channels, self.inplanes, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(self.inplanes)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(block, scaled(64, width_mult), layers[0])
        self.layer2 = self._make_layer(block, scaled(128, width_mult), layers[1], 2)
        self.layer3 = self._make_layer(block, scaled(256, width_mult), layers[2], 2)
        self.layer4 = self._make_layer(block, scaled(512, width_mult), layers[3], 2)

    def _make_layer(self, block, planes, blocks, stride=1):
        downsample = None
        if stride != 1 or self.inplanes != planes * block.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                nn.BatchNorm2d(planes * block.expansion),
            )
        mods = [block(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes * block.expansion
        for _ in range(1, blocks):
            mods.append(block(self.inplanes, planes))
        return nn.Sequential(*mods)


class ResnetEncoder(nn.Module):
    """GroCo/monodepth2 ResnetEncoder; the input is ALREADY normalised (the Rust encoder does not normalise)."""

    def __init__(self, num_layers, in_channels=3, width_mult=1.0):
        super().__init__()
        self.encoder = ResNet(num_layers, in_channels, width_mult)
        e = 4 if num_layers > 34 else 1
        self.num_ch_enc = [scaled(64, width_mult)] + [scaled(c, width_mult) * e for c in (64, 128, 256, 512)]

    def forward(self, x):
        e = self.encoder
        f = [e.relu(e.bn1(e.conv1(x)))]
        f.append(e.layer1(e.maxpool(f[-1])))
        f.append(e.layer2(f[-1]))
        f.append(e.layer3(f[-1]))
        f.append(e.layer4(f[-1]))
        return f


# ------------------------------------------------------------------------------------------------
# Depth decoder (GroCo / monodepth2), LightNeck, pose decoder
# ------------------------------------------------------------------------------------------------


class Conv3x3(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(int(cin), int(cout), 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = Conv3x3(cin, cout)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class LightNeck(nn.Module):
    """GroCo's ground-attention head (spec §2.4); returns the logits."""

    def __init__(self, in_chs, out_ch=1):
        super().__init__()
        h = in_chs[0]
        self.convfinal = nn.Conv2d(h, out_ch, 3, 1, 1)
        self.conv0 = nn.Conv2d(in_chs[4], h, 3, 1, 1)
        self.conv1 = nn.Conv2d(in_chs[3], h, 3, 1, 1)
        self.conv2 = nn.Conv2d(in_chs[2], h, 3, 1, 1)
        self.conv3 = nn.Conv2d(in_chs[1], h, 3, 1, 1)
        self.conv4 = nn.Conv2d(in_chs[0], h, 3, 1, 1)

    def forward(self, inputs):
        x0, x1, x2, x3, x4 = inputs
        size = [x4.shape[2], x4.shape[3]]
        y = self.conv4(x4)
        for conv, x in ((self.conv0, x0), (self.conv1, x1), (self.conv2, x2), (self.conv3, x3)):
            y = y + F.interpolate(conv(x), size=size, mode="bilinear", align_corners=True)
        return self.convfinal(y)


NUM_CH_DEC = [16, 32, 64, 128, 256]


class DepthDecoder(nn.Module):
    """monodepth2 DepthDecoder + (GroCo) ``ground_attn`` and ``scale_param``.

    kind = "softplus_exp" (GroCo: depth = softplus(out)*exp(θ)) or "sigmoid" (monodepth2: disp = sigmoid(out)).
    forward returns (raw per-scale conv outputs [s=0..3], decoder features feat_4..feat_0, attention or None).
    """

    def __init__(self, num_ch_enc, kind="softplus_exp", attention=True, theta_init=3.5):
        super().__init__()
        self.kind = kind
        self.convs = {}
        for i in range(4, -1, -1):
            cin = num_ch_enc[-1] if i == 4 else NUM_CH_DEC[i + 1]
            self.convs[("upconv", i, 0)] = ConvBlock(cin, NUM_CH_DEC[i])
            cin = NUM_CH_DEC[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.convs[("upconv", i, 1)] = ConvBlock(cin, NUM_CH_DEC[i])
        for s in range(4):
            self.convs[("outconv", s)] = Conv3x3(NUM_CH_DEC[s], 1)
        self.decoder = nn.ModuleList(list(self.convs.values()))
        self.ground_attn = None
        if attention:
            self.ground_attn = LightNeck(NUM_CH_DEC, 1)
            self.ground_attn.convfinal.bias.data.fill_(-3)
        if kind == "softplus_exp":
            self.scale_param = nn.Parameter(torch.tensor(float(theta_init)).view(1, 1, 1, 1))

    def forward(self, feats):
        x = feats[-1]
        features, raw = [], [None] * 4
        for i in range(4, -1, -1):
            x = self.convs[("upconv", i, 0)](x)
            x = [F.interpolate(x, scale_factor=2, mode="nearest")]
            if i > 0:
                x += [feats[i - 1]]
            x = self.convs[("upconv", i, 1)](torch.cat(x, 1))
            features.append(x)
            if i < 4:
                raw[i] = self.convs[("outconv", i)](x)
        attn = torch.sigmoid(self.ground_attn(features)) if self.ground_attn is not None else None
        return raw, features, attn


def depth_net_forward(encoder, decoder, rgb, ground_m, max_ground_m=100.0, min_depth=0.1, max_depth=100.0):
    """The full DepthNet forward (spec §1.3 normalisation, §2.3 output). Returns (depth list, disp list, attn)."""
    x = rgb if ground_m is None else torch.cat([rgb, ground_m / max_ground_m], 1)
    raw, _, attn = decoder(encoder((x - 0.45) / 0.225))
    if decoder.kind == "softplus_exp":
        return [F.softplus(r) * torch.exp(decoder.scale_param) for r in raw], [], attn
    disp = [torch.sigmoid(r) for r in raw]
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return [1.0 / (lo + (hi - lo) * d) for d in disp], disp, attn


def fuse_with_ground(depth_m, attn, ground_m):
    """Spec §2.5: α' = α·[G>0], D = (1−α')·up(D̂) + α'·G (bilinear, align_corners=False)."""
    if depth_m.shape[-2:] != ground_m.shape[-2:]:
        depth_m = F.interpolate(depth_m, size=list(ground_m.shape[-2:]), mode="bilinear", align_corners=False)
    a = attn * (ground_m > 0).float()
    return (1 - a) * depth_m + a * ground_m, a


class PoseDecoder(nn.Module):
    """monodepth2 PoseDecoder with num_input_features=1, num_frames_to_predict_for=2 (keys net.0..net.3)."""

    def __init__(self, num_ch_enc, rot_scale=0.01, trans_scale=0.01):
        super().__init__()
        self.net = nn.ModuleList(
            [nn.Conv2d(num_ch_enc[-1], 256, 1), nn.Conv2d(256, 256, 3, 1, 1), nn.Conv2d(256, 256, 3, 1, 1),
             nn.Conv2d(256, 12, 1)]
        )
        self.rot_scale, self.trans_scale = rot_scale, trans_scale

    def forward(self, f4):
        out = F.relu(self.net[0](f4))
        out = F.relu(self.net[1](out))
        out = F.relu(self.net[2](out))
        out = self.net[3](out).mean(3).mean(2).view(-1, 2, 1, 6)
        return self.rot_scale * out[:, 0, 0, :3], self.trans_scale * out[:, 0, 0, 3:]


# ------------------------------------------------------------------------------------------------
# Fixture generation
# ------------------------------------------------------------------------------------------------

N_SAMPLES = 256
FULL_MAX = 4096


def record(out: dict, name: str, t: torch.Tensor):
    """Stores tensor ``t`` as ``name`` (full if small, else samples) + ``name.stats`` = [mean, mean|x|]."""
    a = t.detach().contiguous().numpy().astype(np.float32)
    flat = a.reshape(-1)
    n = flat.size
    if n <= FULL_MAX:
        out[name + ".full"] = a
    else:
        idx = (np.arange(N_SAMPLES, dtype=np.int64) * n) // N_SAMPLES
        out[name + ".samples"] = flat[idx].copy()
    f64 = flat.astype(np.float64)
    out[name + ".stats"] = np.array([f64.mean(), np.abs(f64).mean()], dtype=np.float64)
    out[name + ".shape"] = np.array(a.shape, dtype=np.int64)


def key_list(*modules_with_prefix):
    keys = []
    for prefix, m in modules_with_prefix:
        for k, t in m.state_dict().items():
            keys.append([prefix + k, list(t.shape)])
    return keys


def main():
    from safetensors.numpy import save_file

    torch.set_num_threads(1)
    torch.manual_seed(0)
    out_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../crates/groco-nn/tests/fixtures")
    os.makedirs(out_dir, exist_ok=True)
    H, W = 64, 96

    # --- encoders (eval), input = already normalised u in [-1,1) ----------------------------------
    enc = {}
    for name, layers, cin, wm in [("r18", 18, 4, 1.0), ("r34", 34, 4, 1.0), ("r50", 50, 4, 1.0),
                                  ("r18_w05", 18, 4, 0.5), ("r50_w05", 50, 3, 0.5)]:
        m = ResnetEncoder(layers, cin, wm).eval()
        fill_module(m)
        x = input_plain("input.encoder", (1, cin, H, W))
        with torch.no_grad():
            feats = m(x)
        for i, f in enumerate(feats):
            record(enc, f"{name}.f{i}", f)
        print(name, "num_ch_enc", m.num_ch_enc, "f4 mean|x|", feats[4].abs().mean().item())
    save_file(enc, os.path.join(out_dir, "nets_encoders.safetensors"))

    # --- depth nets -------------------------------------------------------------------------------
    dep = {}
    rgb = input_rgb("input.rgb", (1, 3, H, W))
    ground = input_ground_m("input.ground", (1, 1, H, W))
    # GroCo R18, eval
    e = ResnetEncoder(18, 4).eval()
    d = DepthDecoder(e.num_ch_enc, "softplus_exp", True).eval()
    fill_module(e)
    fill_module(d)
    with torch.no_grad():
        depth, _, attn = depth_net_forward(e, d, rgb, ground)
        fused1, _ = fuse_with_ground(depth[1], attn, ground)
        pred = torch.clamp(fuse_with_ground(depth[0], attn, ground)[0], 0.1, 100.0)
    for s in range(4):
        record(dep, f"groco_r18.depth{s}", depth[s])
    record(dep, "groco_r18.attention", attn)
    record(dep, "groco_r18.fused_from_scale1", fused1)
    record(dep, "groco_r18.predicted", pred)
    print("groco depth0 mean", depth[0].mean().item(), "attn mean", attn.mean().item())
    # GroCo R18, train mode (batch statistics, running stats updated with momentum 0.1), batch 2
    e = ResnetEncoder(18, 4).train()
    d = DepthDecoder(e.num_ch_enc, "softplus_exp", True).train()
    fill_module(e)
    fill_module(d)
    rgb2 = input_rgb("input.rgb_b2", (2, 3, H, W))
    ground2 = input_ground_m("input.ground_b2", (2, 1, H, W))
    depth, _, attn = depth_net_forward(e, d, rgb2, ground2)
    for s in range(4):
        record(dep, f"groco_r18_train.depth{s}", depth[s])
    record(dep, "groco_r18_train.attention", attn)
    sd = e.state_dict()
    for k in ["encoder.bn1.running_mean", "encoder.bn1.running_var", "encoder.layer4.1.bn2.running_mean",
              "encoder.layer4.1.bn2.running_var"]:
        record(dep, "groco_r18_train." + k, sd[k])
    # monodepth2 baseline R18 (3-channel input, sigmoid disparity, no attention)
    e = ResnetEncoder(18, 3).eval()
    d = DepthDecoder(e.num_ch_enc, "sigmoid", False).eval()
    fill_module(e)
    fill_module(d)
    with torch.no_grad():
        depth, disp, _ = depth_net_forward(e, d, rgb, None)
    for s in range(4):
        record(dep, f"md2_r18.depth{s}", depth[s])
        record(dep, f"md2_r18.disp{s}", disp[s])
    # pose net R18 under prefixes pose_encoder / pose
    pe = ResnetEncoder(18, 6).eval()
    pd = PoseDecoder(pe.num_ch_enc).eval()
    fill_module(pe, "pose_encoder.")
    fill_module(pd, "pose.")
    fa = input_rgb("input.frame_a", (2, 3, H, W))
    fb = input_rgb("input.frame_b", (2, 3, H, W))
    with torch.no_grad():
        aa, tr = pd(pe((torch.cat([fa, fb], 1) - 0.45) / 0.225)[-1])
    record(dep, "pose_r18.axisangle", aa)
    record(dep, "pose_r18.translation", tr)
    print("pose axisangle", aa.numpy(), "translation", tr.numpy())
    save_file(dep, os.path.join(out_dir, "nets_depth.safetensors"))

    # --- key lists (state_dict keys incl. num_batches_tracked) ------------------------------------
    keys = {}
    for name, layers in [("groco_r18", 18), ("groco_r50", 50)]:
        e = ResnetEncoder(layers, 4)
        d = DepthDecoder(e.num_ch_enc, "softplus_exp", True)
        keys[name] = key_list(("", e), ("", d))
        n_params = sum(p.numel() for p in e.parameters()) + sum(p.numel() for p in d.parameters())
        keys[name + ".num_params"] = n_params
        print(name, "params", n_params)
    e = ResnetEncoder(18, 3)
    keys["md2_r18"] = key_list(("", e), ("", DepthDecoder(e.num_ch_enc, "sigmoid", False)))
    pe = ResnetEncoder(18, 6)
    keys["pose_r18"] = key_list(("pose_encoder.", pe), ("pose.", PoseDecoder(pe.num_ch_enc)))
    with open(os.path.join(out_dir, "nets_keys.json"), "w") as f:
        json.dump(keys, f, separators=(",", ":"))
    for fn in sorted(os.listdir(out_dir)):
        if fn.startswith("nets_"):
            print(fn, os.path.getsize(os.path.join(out_dir, fn)), "bytes")


if __name__ == "__main__":
    sys.exit(main())
