"""Accuracy curves over pose errors (FoundationPose / YCB-Video style)."""

from __future__ import annotations

import numpy as np


def auc(errors, max_threshold: float = 0.1, step: float = 0.001) -> float:
    """Area under the accuracy-vs-threshold curve, thresholds 0..max_threshold (metres), normalised to 0..1.

    errors: (N,) per-frame errors in metres; a missing pose is +inf. Trapezoid rule over ``step`` spaced
    thresholds, as FoundationPose's evaluation does.
    """
    e = np.asarray(errors, np.float64)
    if e.size == 0:
        return float("nan")
    th = np.arange(0.0, max_threshold + step / 2, step)
    acc = (e[None, :] <= th[:, None]).mean(1)
    return float(((acc[1:] + acc[:-1]) / 2 * np.diff(th)).sum() / max_threshold)


def recall(errors, threshold: float) -> float:
    """Fraction of frames with error below ``threshold`` (missing poses count as failures)."""
    e = np.asarray(errors, np.float64)
    return float(np.mean(e < threshold)) if e.size else float("nan")
