"""Depth metrics: the paper's (on normalised values, per image, mean +- standard error over images) and the
metre-scale figures a roboticist reads, over all cells and over cells nearer than 10 m.

Paper definitions (Table 2), per image over its 144 cells, y and y_hat in [-1, 1]:
MAE = mean |y - y_hat|; MSE = mean (y - y_hat)^2; RMSLE = sqrt(mean (log(2 - y) - log(2 - y_hat))^2);
Huber (delta = 1) = mean of 0.5 e^2 if |e| <= 1 else |e| - 0.5 (the paper's formula drops the square: a typo).
"""

from __future__ import annotations

import numpy as np

NEAR_M = 10.0


def _mean_se(per_image: np.ndarray) -> tuple[float, float]:
    n = len(per_image)
    se = float(per_image.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    return float(per_image.mean()), se


def depth_metrics(true_m: np.ndarray, estimate_m: np.ndarray, max_depth_m: float = 30.0) -> dict[str, float]:
    """Metrics of estimates (N, 9, 16) metres against truth (N, 9, 16) metres."""
    true_m = np.asarray(true_m, np.float64)
    estimate_m = np.clip(np.asarray(estimate_m, np.float64), 0.0, max_depth_m)
    if true_m.shape != estimate_m.shape or true_m.ndim != 3:
        raise ValueError(f"need matching (N, rows, cols) arrays, got {true_m.shape} and {estimate_m.shape}")
    y = np.clip(true_m, 0, max_depth_m) * (2 / max_depth_m) - 1
    y_hat = estimate_m * (2 / max_depth_m) - 1
    error = y - y_hat
    abs_error = np.abs(error)
    per_image = {
        "mae": abs_error.mean(axis=(1, 2)),
        "mse": (error**2).mean(axis=(1, 2)),
        "rmsle": np.sqrt(((np.log(2 - y) - np.log(2 - y_hat)) ** 2).mean(axis=(1, 2))),
        "huber": np.where(abs_error <= 1.0, 0.5 * error**2, abs_error - 0.5).mean(axis=(1, 2)),
    }
    out: dict[str, float] = {"frames": len(true_m)}
    for name, values in per_image.items():
        out[name], out[f"{name}_se"] = _mean_se(values)
    for suffix, mask in (("", np.ones_like(true_m, bool)), ("_near", true_m < NEAR_M)):
        d, d_hat = true_m[mask], np.maximum(estimate_m[mask], 1e-3)
        out[f"cells{suffix}"] = int(mask.sum())
        if not mask.any():
            continue
        out[f"mae_m{suffix}"] = float(np.abs(d - d_hat).mean())
        out[f"abs_rel{suffix}"] = float((np.abs(d - d_hat) / np.maximum(d, 1e-3)).mean())
        out[f"delta_1.25{suffix}"] = float((np.maximum(d / d_hat, d_hat / np.maximum(d, 1e-3)) < 1.25).mean())
    return out
