"""NumPy reference for crates/groco-core/src/metrics.rs (run by hand; CI never runs it).

    python3 tools/ref/metrics_ref.py

Prints the values the Rust tests (crates/groco-core/tests/metrics.rs) assert, computed with
Monodepth2's compute_errors / evaluate_depth.py semantics.
"""
import numpy as np


def compute_errors(gt, pred):  # Monodepth2 evaluate_depth.py, verbatim semantics
    thresh = np.maximum((gt / pred), (pred / gt))
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25 ** 2).mean()
    a3 = (thresh < 1.25 ** 3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3


def show(name, vals):
    print(name, " ".join(f"{v!r}" for v in map(float, vals)))


show("hand3", compute_errors(np.array([1.0, 2.0, 4.0]), np.array([1.1, 1.8, 5.0])))
show("deltas", compute_errors(np.array([1.0, 4, 3, 10, 2]), np.array([1.1, 5, 2, 19, 5])))
g = np.array([1.0, 2, 4, 8])
show("x1.1", compute_errors(g, 1.1 * g))

for H, W in [(375, 1242), (370, 1224), (352, 1216), (376, 1241)]:
    print("garg", H, W, np.array([0.40810811 * H, 0.99189189 * H, 0.03594771 * W, 0.96405229 * W]).astype(np.int32))

print("median odd/even", np.median([3.0, 1, 2]), np.median([4.0, 1, 3, 2]))
for r in ([1.0, 2, 3, 4], [0.5, 1, 2]):
    r = np.array(r)
    med = np.median(r)
    print("ratios", r.tolist(), "med", med, "std", float(np.std(r / med)))
print("f32 mask edge: float32(1e-3) > 1e-3 ->", bool(np.array([1e-3], np.float32)[0] > 1e-3),
      "| float32(80) < 80 ->", bool(np.array([80], np.float32)[0] < 80))


def eval_image(gt, pred, min_d=1e-3, max_d=80.0, positive=False, median=False):
    gt = gt.astype(np.float32); pred = pred.astype(np.float32)
    mask = gt > 0 if positive else np.logical_and(gt > min_d, gt < max_d)
    p, g = pred[mask], gt[mask]
    ratio = None
    if median:
        ratio = np.median(g) / np.median(p)
        p = p * ratio
    p[p < min_d] = min_d
    p[p > max_d] = max_d
    return compute_errors(g.astype(np.float64), p.astype(np.float64)), ratio, int(mask.sum())


# 2x3 pipeline example used in tests/metrics.rs (`pipeline_known_values`)
gt = np.array([[0.0, 2.0, 4.0], [90.0, 8.0, 1.0]])
pred = np.array([[5.0, 1.0, 4.0], [70.0, 100.0, 0.0005]])
for positive in (False, True):
    for median in (False, True):
        m, r, n = eval_image(gt, pred, positive=positive, median=median)
        show(f"pipeline positive={positive} median={median} ratio={r} n={n}", m)
