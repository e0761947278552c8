#!/usr/bin/env python3
"""OpenCV reference fixtures for groco's lens undistortion (geometry/distortion.rs), checked by
crates/groco-core/tests/undistort_opencv.rs.

Run by hand (needs numpy and opencv-python-headless 4.x:
`.venv/bin/pip install numpy "opencv-python-headless<5"`):

    .venv/bin/python tools/ref/undistort_ref.py [--out crates/groco-core/tests/fixtures/undistort]

For each model (plumb_bob, equidistant) it writes a small textured distorted RGB image
`<model>_distorted.png`, OpenCV's undistorted image `<model>_opencv.png` (cv2.undistort /
cv2.fisheye.undistortImage with OpenCV's own new K) and, in `reference.json`, K, D, the image
size, OpenCV's new K (getOptimalNewCameraMatrix(alpha=0) / fisheye.
estimateNewCameraMatrixForUndistortRectify(balance=0)), undistortPoints of a few pixels
(converged: tight criteria, reprojection residual recorded), plus new K of a few realistic
full-size cameras (no images).

The distorted image is rendered analytically: each distorted pixel is undistorted (converged
OpenCV undistortPoints) and a smooth procedural texture is evaluated at its pinhole position, so
no interpolation is baked into the input. Pixels whose ray has no pinhole position (fisheye,
beyond 90°) are black.
"""

import argparse
import json
import os

import cv2
import numpy as np

W, H = 96, 64
TIGHT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-14)

# Image cases: a strong wide-angle plumb_bob lens with an off-centre principal point, and an
# Intel T265-like equidistant lens whose image corners are beyond 90° off-axis.
IMAGE_CASES = {
    "plumb_bob": {
        "K": [[80.0, 0.0, 47.3], [0.0, 78.0, 31.6], [0.0, 0.0, 1.0]],
        "D": [-0.28, 0.09, 0.001, -0.0015, -0.01],
    },
    "equidistant": {
        "K": [[45.0, 0.0, 47.8], [0.0, 45.2, 31.1], [0.0, 0.0, 1.0]],
        "D": [-0.0078, 0.043, -0.040, 0.0073],
    },
}

# New-K-only cases at realistic sizes.
K_CASES = [
    ("plumb_bob", "1280x720 barrel (ROS camera_calibration-like)", 1280, 720,
     [[911.09, 0.0, 652.27], [0.0, 909.71, 361.40], [0.0, 0.0, 1.0]], [-0.321385, 0.114872, 0.000839, -0.0006, 0.0]),
    ("plumb_bob", "640x480 OpenCV calibration sample", 640, 480,
     [[535.9157, 0.0, 342.2832], [0.0, 535.9157, 235.5708], [0.0, 0.0, 1.0]],
     [-0.26637, -0.038589, 0.0017832, -0.00028122, 0.23839]),
    ("plumb_bob", "1280x720 pincushion", 1280, 720,
     [[910.0, 0.0, 652.1], [0.0, 908.0, 361.4], [0.0, 0.0, 1.0]], [0.12, -0.05, 0.0008, -0.0006, 0.01]),
    ("equidistant", "848x800 Intel T265-like (corners beyond 90 degrees)", 848, 800,
     [[285.7, 0.0, 421.2], [0.0, 286.1, 398.4], [0.0, 0.0, 1.0]], [-0.0078, 0.043, -0.040, 0.0073]),
    ("equidistant", "1280x720 wide-angle", 1280, 720,
     [[600.0, 0.0, 645.0], [0.0, 601.0, 358.0], [0.0, 0.0, 1.0]], [0.05, -0.01, 0.003, -0.001]),
]


def undistort_points(model, K, D, pix):
    """Converged undistortPoints: normalised (x, y) for pixel positions `pix` (N x 2)."""
    src = np.asarray(pix, np.float64).reshape(-1, 1, 2)
    if model == "plumb_bob":
        out = cv2.undistortPointsIter(src, K, D, None, None, TIGHT)
    else:
        out = cv2.fisheye.undistortPoints(src, K, D, criteria=TIGHT)
    return out.reshape(-1, 2)


def distort_points(model, K, D, xy):
    """Pixels of normalised undistorted points (OpenCV's forward model)."""
    pts = np.asarray(xy, np.float64).reshape(-1, 1, 2)
    if model == "plumb_bob":
        obj = np.concatenate([pts, np.ones_like(pts[..., :1])], axis=-1)
        out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), K, D)
    else:
        out = cv2.fisheye.distortPoints(pts, K, D)
    return out.reshape(-1, 2)


def new_k(model, K, D, size):
    if model == "plumb_bob":
        return cv2.getOptimalNewCameraMatrix(K, D, size, 0)[0]
    return cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, D, size, np.eye(3), balance=0)


def texture(px, py):
    """Smooth RGB texture at pinhole pixel positions (≤ ~50 grey levels a pixel)."""
    r = 128 + 70 * np.sin(0.45 * px + 0.3 * py) * np.cos(0.33 * py)
    g = 128 + 60 * np.sin(0.21 * (px - py) + 1.0) + 30 * np.cos(0.5 * px)
    b = 128 + 90 * np.sin(0.12 * np.hypot(px - 40, py - 30))
    return np.stack([r, g, b], axis=-1)


def render(model, K, D, newK):
    """The distorted image of the texture as seen through the pinhole camera newK."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=-1)
    xy = undistort_points(model, K, D, pix)
    back = distort_points(model, K, D, xy)
    valid = np.hypot(*(back - pix).T) < 1e-6
    px, py = newK[0, 0] * xy[:, 0] + newK[0, 2], newK[1, 1] * xy[:, 1] + newK[1, 2]
    rgb = np.where(valid[:, None], texture(px, py), 0.0)
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8).reshape(H, W, 3), int((~valid).sum())


def probe_points(model):
    """A few pixels: centre, mid-image and near the corners (inside the model's range)."""
    if model == "plumb_bob":
        return [[47.3, 31.6], [10.0, 12.0], [90.5, 5.25], [3.0, 60.0], [95.0, 63.0], [60.0, 40.0]]
    return [[47.8, 31.1], [10.0, 12.0], [90.5, 5.25], [3.0, 31.0], [95.0, 30.0], [60.0, 40.0]]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="crates/groco-core/tests/fixtures/undistort")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    ref = {"opencv_version": cv2.__version__, "width": W, "height": H, "images": {}, "new_k_cases": []}
    for model, case in IMAGE_CASES.items():
        K, D = np.array(case["K"]), np.array(case["D"])
        nk = new_k(model, K, D, (W, H))
        img, black = render(model, K, D, nk)
        if model == "plumb_bob":
            und = cv2.undistort(img, K, D, None, nk)
        else:
            und = cv2.fisheye.undistortImage(img, K, D, Knew=nk, new_size=(W, H))
        # PNG files are RGB; OpenCV writes BGR, so swap the channels on the way out.
        cv2.imwrite(os.path.join(a.out, f"{model}_distorted.png"), img[..., ::-1])
        cv2.imwrite(os.path.join(a.out, f"{model}_opencv.png"), und[..., ::-1])
        pts = probe_points(model)
        xy = undistort_points(model, K, D, pts)
        residual = float(np.abs(distort_points(model, K, D, xy) - np.array(pts)).max())
        assert residual < 1e-9, (model, residual)
        ref["images"][model] = {
            "K": K.tolist(),
            "D": D.tolist(),
            "new_K": nk.tolist(),
            "black_pixels_in_distorted": black,
            "points_px": pts,
            "undistorted_normalised": xy.tolist(),
            "reprojection_residual_px": residual,
        }
        print(f"{model}: new K fx={nk[0, 0]:.4f} fy={nk[1, 1]:.4f} cx={nk[0, 2]:.4f} cy={nk[1, 2]:.4f}, "
              f"{black} black pixels, residual {residual:.2e} px")
    for model, what, w, h, K, D in K_CASES:
        nk = new_k(model, np.array(K), np.array(D), (w, h))
        ref["new_k_cases"].append({"model": model, "what": what, "width": w, "height": h, "K": K, "D": D,
                                   "new_K": nk.tolist()})
        print(f"{what}: fx={nk[0, 0]:.4f} fy={nk[1, 1]:.4f} cx={nk[0, 2]:.4f} cy={nk[1, 2]:.4f}")
    with open(os.path.join(a.out, "reference.json"), "w") as f:
        json.dump(ref, f, indent=1)
        f.write("\n")
    total = sum(os.path.getsize(os.path.join(a.out, n)) for n in os.listdir(a.out))
    print(f"wrote {a.out}: {total} bytes")


if __name__ == "__main__":
    main()
