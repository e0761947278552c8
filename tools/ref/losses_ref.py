#!/usr/bin/env python3
"""PyTorch reference of groco-nn's view synthesis and losses (spec §2.6, §3) + fixture generator.

The functions follow nianticlabs/monodepth2 `layers.py` / `trainer.py` (BackprojectDepth,
Project3D, transformation_from_parameters, SSIM, get_smooth_loss, compute_reprojection_loss,
automasking) except where the groco spec decides otherwise: grid_sample with align_corners=True
(sampling at exact pixel coordinates), padding "border". GroCo's two ground losses follow spec §3.5.
They are module-level so other scripts can import them (`from losses_ref import warp_image`).

Usage (by hand; CI never runs Python):
    .venv/bin/python tools/ref/losses_ref.py [--out crates/groco-nn/tests/fixtures]
writes loss_ssim.safetensors, loss_minreproj.safetensors, loss_warp.safetensors,
loss_ground.safetensors. Inputs are stored as float32; the reference outputs are computed in
float64 from those float32 values (so a float64 Rust run can match them tightly) and stored as
float32 for image-sized tensors, float64 for small ones.
"""

import argparse
import os

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

EPS = 1e-7
SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2
IDENTITY_NOISE_STD = 1e-5


# ---------------------------------------------------------------- geometry (monodepth2 layers.py)
def rot_from_axisangle(vec):
    """B×3 axis-angle → B×4×4 homogeneous rotation (monodepth2, θ + 1e-7)."""
    vec = vec.unsqueeze(1)  # B×1×3 as monodepth2 expects
    angle = torch.norm(vec, 2, 2, True)
    axis = vec / (angle + EPS)
    ca, sa = torch.cos(angle), torch.sin(angle)
    C = 1 - ca
    x, y, z = axis[..., 0].unsqueeze(1), axis[..., 1].unsqueeze(1), axis[..., 2].unsqueeze(1)
    xs, ys, zs = x * sa, y * sa, z * sa
    xC, yC, zC = x * C, y * C, z * C
    xyC, yzC, zxC = x * yC, y * zC, z * xC
    rot = torch.zeros((vec.shape[0], 4, 4), dtype=vec.dtype)
    rot[:, 0, 0] = torch.squeeze(x * xC + ca)
    rot[:, 0, 1] = torch.squeeze(xyC - zs)
    rot[:, 0, 2] = torch.squeeze(zxC + ys)
    rot[:, 1, 0] = torch.squeeze(xyC + zs)
    rot[:, 1, 1] = torch.squeeze(y * yC + ca)
    rot[:, 1, 2] = torch.squeeze(yzC - xs)
    rot[:, 2, 0] = torch.squeeze(zxC - ys)
    rot[:, 2, 1] = torch.squeeze(yzC + xs)
    rot[:, 2, 2] = torch.squeeze(z * zC + ca)
    rot[:, 3, 3] = 1
    return rot


def get_translation_matrix(t):
    T = torch.zeros(t.shape[0], 4, 4, dtype=t.dtype)
    T[:, 0, 0] = T[:, 1, 1] = T[:, 2, 2] = T[:, 3, 3] = 1
    T[:, :3, 3, None] = t.contiguous().view(-1, 3, 1)
    return T


def transformation_from_parameters(axisangle, translation, invert=False):
    """B×3, B×3 → B×4×4 cam_T_cam(0→f): T·R, or Rᵀ·T(−t) when inverted (spec §2.6)."""
    R = rot_from_axisangle(axisangle)
    t = translation.clone()
    if invert:
        R = R.transpose(1, 2)
        t = t * -1
    T = get_translation_matrix(t)
    return torch.matmul(R, T) if invert else torch.matmul(T, R)


def pixel_grid(h, w, dtype=torch.float64):
    """3×(H·W) homogeneous integer pixel centres [u; v; 1]."""
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=dtype)], 0)


def backproject(depth, inv_K):
    """B×1×H×W, B×3×3 → B×4×(H·W) homogeneous camera points (monodepth2 BackprojectDepth)."""
    b, _, h, w = depth.shape
    pix = pixel_grid(h, w, depth.dtype).unsqueeze(0).repeat(b, 1, 1)
    cam = depth.view(b, 1, -1) * torch.matmul(inv_K[:, :3, :3], pix)
    return torch.cat([cam, torch.ones(b, 1, h * w, dtype=depth.dtype)], 1)


def to_4x4(K):
    K4 = torch.eye(4, dtype=K.dtype).unsqueeze(0).repeat(K.shape[0], 1, 1)
    K4[:, :3, :3] = K
    return K4


def project(points, K, T, h, w):
    """monodepth2 Project3D without its normalisation: pixel coords B×H×W×2 (u', v')."""
    P = torch.matmul(to_4x4(K), T)[:, :3, :]
    cam = torch.matmul(P, points)
    pix = cam[:, :2, :] / (cam[:, 2, :].unsqueeze(1) + EPS)
    return pix.view(points.shape[0], 2, h, w).permute(0, 2, 3, 1)


def pixels_to_grid(uv, h, w):
    g = uv.clone()
    g[..., 0] = g[..., 0] / (w - 1)
    g[..., 1] = g[..., 1] / (h - 1)
    return (g - 0.5) * 2


def sample_border(image, uv):
    h, w = image.shape[2:]
    return F.grid_sample(image, pixels_to_grid(uv, h, w), mode="bilinear", padding_mode="border", align_corners=True)


def warp_image(source, depth, inv_K, K, T):
    """→ (warped B×C×H×W, source pixel coords B×H×W×2)."""
    h, w = depth.shape[2:]
    uv = project(backproject(depth, inv_K), K, T, h, w)
    return sample_border(source, uv), uv


# ---------------------------------------------------------------- losses
def ssim_loss(x, y):
    """monodepth2 SSIM module: B×C×H×W."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    pool = lambda t: F.avg_pool2d(t, 3, 1)
    mu_x, mu_y = pool(x), pool(y)
    sigma_x = pool(x ** 2) - mu_x ** 2
    sigma_y = pool(y ** 2) - mu_y ** 2
    sigma_xy = pool(x * y) - mu_x * mu_y
    n = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    d = (mu_x ** 2 + mu_y ** 2 + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return torch.clamp((1 - n / d) / 2, 0, 1)


def photometric_error(pred, target, ssim_weight=0.85):
    """monodepth2 compute_reprojection_loss: B×1×H×W."""
    l1 = torch.abs(target - pred).mean(1, True)
    return ssim_weight * ssim_loss(pred, target).mean(1, True) + (1 - ssim_weight) * l1


def min_reprojection(reprojection, identity=None, identity_noise=None):
    """Lists of B×1×H×W maps; noise = N(0,1) samples B×n_id×H×W (scaled by 1e-5 here).
    → (loss_per_pixel B×1×H×W, identity_selected bool B×1×H×W, index B×1×H×W)."""
    parts = []
    n_id = 0
    if identity:
        ident = torch.cat(identity, 1)
        if identity_noise is not None:
            ident = ident + identity_noise * IDENTITY_NOISE_STD
        parts.append(ident)
        n_id = ident.shape[1]
    parts.append(torch.cat(reprojection, 1))
    loss, idx = torch.min(torch.cat(parts, 1), dim=1, keepdim=True)
    return loss, idx < n_id, idx


def mean_normalise(disp):
    return disp / (disp.mean(2, True).mean(3, True) + EPS)


def smoothness(disp, img):
    """monodepth2 get_smooth_loss (disparity used as given)."""
    grad_disp_x = torch.abs(disp[:, :, :, :-1] - disp[:, :, :, 1:])
    grad_disp_y = torch.abs(disp[:, :, :-1, :] - disp[:, :, 1:, :])
    grad_img_x = torch.mean(torch.abs(img[:, :, :, :-1] - img[:, :, :, 1:]), 1, keepdim=True)
    grad_img_y = torch.mean(torch.abs(img[:, :, :-1, :] - img[:, :, 1:, :]), 1, keepdim=True)
    return (grad_disp_x * torch.exp(-grad_img_x)).mean() + (grad_disp_y * torch.exp(-grad_img_y)).mean()


def edge_aware_smoothness(disp, img):
    return smoothness(mean_normalise(disp), img)


def upsample_to(x, h, w):
    return F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False)


def loss_reg(attention_masked, tau):
    """batch mean of max(0, τ_b − mean α'_b)² / τ_b² (spec §3.5)."""
    m = attention_masked.mean(dim=(1, 2, 3))
    return (torch.clamp(tau - m, min=0) ** 2 / tau ** 2).mean()


def loss_const(attention_masked, depth_raw, ground):
    """mean(α'²·|up(D̂) − G|), G constant (spec §3.5)."""
    h, w = ground.shape[2:]
    if depth_raw.shape[2:] != ground.shape[2:]:
        depth_raw = upsample_to(depth_raw, h, w)
    return (attention_masked ** 2 * torch.abs(depth_raw - ground.detach())).mean()


# ---------------------------------------------------------------- fixtures
def f32(t):
    """Round to float32 (what is stored) and compute on in float64."""
    return t.float().double()


def save(tensors, path):
    save_file({k: v.detach().contiguous() for k, v in tensors.items()}, path)


def kitti_k(b, h, w):
    K = torch.zeros(b, 3, 3, dtype=torch.float64)
    for i in range(b):
        fx = (0.58 + 0.03 * i) * w
        K[i] = torch.tensor([[fx, 0, 0.5 * w + i], [0, 1.92 * h, 0.5 * h - 0.5 * i], [0, 0, 1]], dtype=torch.float64)
    return K


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "../../crates/groco-nn/tests/fixtures"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(20240917)
    rand = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)
    randn = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)
    B, H, W = 2, 24, 32
    os.makedirs(args.out, exist_ok=True)

    # --- SSIM / photometric error: y = partly correlated with x so SSIM spans its range.
    x = f32(rand(B, 3, H, W))
    y = f32((0.6 * x + 0.4 * rand(B, 3, H, W)).clamp(0, 1))
    save({
        "x": x.float(), "y": y.float(),
        "ssim": ssim_loss(x, y).float(),
        "pe": photometric_error(x, y, 0.85).float(),
        "pe_w05": photometric_error(x, y, 0.5).float(),
    }, os.path.join(args.out, "loss_ssim.safetensors"))

    # --- min reprojection: errors from images; identity wins where the source equals the target.
    target = f32(rand(B, 3, H, W))
    warp_m1 = f32((0.7 * target + 0.3 * rand(B, 3, H, W)))
    warp_p1 = f32((0.7 * target + 0.3 * rand(B, 3, H, W)))
    src_m1 = rand(B, 3, H, W)
    src_m1[..., :10] = target[..., :10] + 0.01 * randn(B, 3, H, 10)
    src_p1 = rand(B, 3, H, W)
    # Both identity errors exactly 0 in this corner: the tie-break noise decides the minimum value.
    src_p1[:, :, :8, 20:] = target[:, :, :8, 20:]
    src_m1[:, :, :8, 20:] = target[:, :, :8, 20:]
    reproj = f32(torch.cat([photometric_error(warp_m1, target), photometric_error(warp_p1, target)], 1))
    ident = f32(torch.cat([photometric_error(f32(src_m1), target), photometric_error(f32(src_p1), target)], 1))
    noise = f32(randn(B, 2, H, W))
    rl = [reproj[:, 0:1], reproj[:, 1:2]]
    il = [ident[:, 0:1], ident[:, 1:2]]
    auto_loss, auto_mask, auto_idx = min_reprojection(rl, il, noise)
    auto_nonoise_loss, _, _ = min_reprojection(rl, il, None)
    noauto_loss, noauto_mask, noauto_idx = min_reprojection(rl, None, None)
    save({
        "reprojection": reproj.float(), "identity": ident.float(), "noise": noise.float(),
        "auto_loss": auto_loss, "auto_identity_selected": auto_mask.to(torch.uint8), "auto_index": auto_idx,
        "auto_nonoise_loss": auto_nonoise_loss,
        "noauto_loss": noauto_loss, "noauto_index": noauto_idx,
    }, os.path.join(args.out, "loss_minreproj.safetensors"))
    print("automask: identity selected at", int(auto_mask.sum()), "of", auto_mask.numel(), "pixels")

    # --- warp: random texture, random depth 4..20 m, small motion; both invert modes.
    source = f32(rand(B, 3, H, W))
    depth = f32(4 + 16 * rand(B, 1, H, W))
    K = f32(kitti_k(B, H, W))
    inv_K = torch.linalg.inv(K)
    inv_K = f32(inv_K)
    axisangle = f32(0.02 * randn(B, 3))
    translation = f32(torch.tensor([[0.05, -0.02, 0.9], [-0.3, 0.05, -0.6]], dtype=torch.float64) + 0.01 * randn(B, 3))
    M_fwd = transformation_from_parameters(axisangle, translation, False)
    M_inv = transformation_from_parameters(axisangle, translation, True)
    warped_fwd, uv_fwd = warp_image(source, depth, inv_K, K, M_fwd)
    warped_inv, uv_inv = warp_image(source, depth, inv_K, K, M_inv)
    outside = ((uv_fwd[..., 0] < 0) | (uv_fwd[..., 0] > W - 1) | (uv_fwd[..., 1] < 0) | (uv_fwd[..., 1] > H - 1))
    print("warp: fraction of forward samples outside the image", float(outside.double().mean()))
    save({
        "source": source.float(), "depth_m": depth.float(), "k": K.float(), "inv_k": inv_K.float(),
        "axisangle": axisangle.float(), "translation": translation.float(),
        "cam_from_cam_fwd": M_fwd, "cam_from_cam_inv": M_inv,
        "warped_fwd": warped_fwd.float(), "warped_inv": warped_inv.float(),
        "uv_fwd": uv_fwd.float(), "uv_inv": uv_inv.float(),
    }, os.path.join(args.out, "loss_warp.safetensors"))

    # --- smoothness and the GroCo ground losses.
    disp = f32(0.05 + rand(B, 1, H, W) * 0.2)
    image = f32(rand(B, 3, H, W))
    att = rand(B, 1, H, W)
    att[0] *= 0.3  # masked mean ≈ 0.1 < τ = 0.25: active hinge
    att[1] = att[1] * 0.3 + 0.7  # masked mean ≈ 0.57 > τ = 0.5: inactive
    att = f32(att)
    tau = f32(torch.tensor([0.25, 0.5], dtype=torch.float64))
    ground = f32(5 + 30 * rand(B, 1, H, W))
    ground[:, :, : H // 3] = 0  # sky: no ground prior
    att_masked = att * (ground > 0)
    depth_raw = f32(5 + 30 * rand(B, 1, H // 2, W // 2))
    save({
        "disp": disp.float(), "image": image.float(),
        "mean_normalised": mean_normalise(disp).float(),
        "smoothness": smoothness(disp, image).reshape(1),
        "edge_aware_smoothness": edge_aware_smoothness(disp, image).reshape(1),
        "attention_masked": att_masked.float(), "tau": tau.float(),
        "loss_reg": loss_reg(att_masked, tau).reshape(1),
        "depth_raw_m": depth_raw.float(), "ground_m": ground.float(),
        "depth_raw_upsampled": upsample_to(depth_raw, H, W).float(),
        "loss_const": loss_const(att_masked, depth_raw, ground).reshape(1),
    }, os.path.join(args.out, "loss_ground.safetensors"))
    for name in sorted(os.listdir(args.out)):
        if name.startswith("loss_"):
            print(name, os.path.getsize(os.path.join(args.out, name)), "bytes")


if __name__ == "__main__":
    main()
