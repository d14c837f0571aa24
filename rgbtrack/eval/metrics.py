"""Scores over per-frame pose errors: accuracy-curve AUCs (FoundationPose, YCB-Video) and BOP19 average recall.

Every function takes per-frame errors; a missing pose is passed as +inf (any non-finite error, NaN
included, counts as a failure).
"""

from __future__ import annotations

import numpy as np

# BOP19 (bop_toolkit scripts/eval_bop19_pose.py): VSD tolerances tau and correctness thresholds, fractions
# of the object diameter; MSPD thresholds in pixels at an image width of 640.
BOP19_VSD_TAUS = np.arange(0.05, 0.51, 0.05)
BOP19_THRESHOLDS = np.arange(0.05, 0.51, 0.05)
BOP19_MSPD_THRESHOLDS_PX = np.arange(5, 51, 5)
BOP19_VSD_DELTA = 0.015  # metres (BOP: 15 mm)


def _errors(errors) -> np.ndarray:
    """float64 copy with every non-finite value (missing pose, NaN) as +inf."""
    e = np.array(errors, np.float64)
    e[~np.isfinite(e)] = np.inf
    return e


def auc(errors, max_threshold: float = 0.1, step: float = 0.001) -> float:
    """Area under the accuracy-vs-threshold curve, thresholds 0..max_threshold (metres), normalised to 0..1.

    errors: (N,) per-frame errors in metres; a missing pose is +inf. Trapezoid rule over ``step`` spaced
    thresholds, as FoundationPose's evaluation does; accuracy at threshold th is the fraction of errors
    <= th (so errors of exactly 0 count as correct at the first threshold, 0). Empty input -> nan.
    """
    e = _errors(errors)
    if e.size == 0:
        return float("nan")
    th = np.arange(0.0, max_threshold + step / 2, step)
    acc = (e[None, :] <= th[:, None]).mean(1)
    return float(((acc[1:] + acc[:-1]) / 2 * np.diff(th)).sum() / max_threshold)


def auc_vocap(errors, max_threshold: float = 0.1) -> float:
    """YCB-Video / PoseCNN AUC (``VOCap`` of the YCB_Video_toolbox), normalised so that perfect = 1.

    errors: (N,) metres; errors above max_threshold and missing poses (+inf) are failures. The errors are
    sorted, accuracy k/N is attached to the k-th smallest, the curve gets the sentinels (0, 0) and
    (max_threshold, last accuracy), a running-max envelope, and the area sum((mrec[i] - mrec[i-1]) *
    mpre[i]) over the indices where mrec changes, divided by max_threshold. As in the toolbox, tied
    errors take the accuracy of the first of them on the step before them (N errors all equal to x give
    (1 - x / max) + x / (max * N)). Empty input -> nan; no error within max_threshold -> 0.
    """
    e = _errors(errors)
    if e.size == 0:
        return float("nan")
    e[e > max_threshold] = np.inf
    d = np.sort(e)
    acc = np.arange(1, len(d) + 1) / len(d)
    keep = np.isfinite(d)
    d, acc = d[keep], acc[keep]
    if d.size == 0:
        return 0.0
    mrec = np.concatenate([[0.0], d, [max_threshold]])
    mpre = np.maximum.accumulate(np.concatenate([[0.0], acc, [acc[-1]]]))
    i = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_threshold)


def recall(errors, threshold: float) -> float:
    """Fraction of frames with error below ``threshold`` (missing poses count as failures)."""
    e = _errors(errors)
    return float(np.mean(e < threshold)) if e.size else float("nan")


def _mean_recall(errors: np.ndarray, thresholds: np.ndarray) -> float:
    """Mean over thresholds of the fraction of errors strictly below them (bop_toolkit's ``<``).

    errors: (N, ...) broadcastable against thresholds on a trailing axis of size len(thresholds).
    """
    if errors.shape[0] == 0:
        return float("nan")
    return float(np.mean(errors[..., None] < thresholds))


def ar_vsd(vsd_errors, thresholds=BOP19_THRESHOLDS) -> float:
    """BOP19 AR_VSD: mean over the (tau, threshold) pairs of the fraction of VSD errors < threshold.

    vsd_errors: (N, n_tau) errors in [0, 1] (one column per tau, e.g. BOP19_VSD_TAUS); a missing pose is
    a row of inf. thresholds: (n_th,) -> float (nan for N = 0).
    """
    e = _errors(vsd_errors)
    if e.ndim != 2:
        raise ValueError(f"ar_vsd: vsd_errors must be (N, n_tau), got shape {e.shape}")
    return _mean_recall(e, np.asarray(thresholds, np.float64))


def ar_mssd(mssd_errors, diameter, thresholds=BOP19_THRESHOLDS) -> float:
    """BOP19 AR_MSSD: mean over thresholds of the fraction of MSSD errors < threshold * diameter.

    mssd_errors: (N,) metres; diameter: metres, a scalar or (N,) (one per error, several objects);
    thresholds: (n_th,) fractions of the diameter -> float (nan for N = 0).
    """
    e = _errors(mssd_errors).reshape(-1)
    d = np.broadcast_to(np.asarray(diameter, np.float64), e.shape)
    # e < th * d  <=>  e / d < th (d > 0)
    return _mean_recall(e / d, np.asarray(thresholds, np.float64))


def ar_mspd(mspd_errors, image_width, thresholds=BOP19_MSPD_THRESHOLDS_PX) -> float:
    """BOP19 AR_MSPD: mean over thresholds (pixels at width 640) of the fraction of MSPD errors < threshold.

    mspd_errors: (N,) pixels in an image ``image_width`` wide, multiplied by 640 / image_width before the
    comparison (the project's rule, so images of any width score alike); thresholds: (n_th,) pixels.
    """
    e = _errors(mspd_errors).reshape(-1) * (640.0 / float(image_width))
    return _mean_recall(e, np.asarray(thresholds, np.float64))


def bop19_ar(vsd_errors, mssd_errors, mspd_errors, diameter, image_width) -> dict:
    """BOP19 average recall: dict(ar=, ar_vsd=, ar_mssd=, ar_mspd=), ar the mean of the three.

    vsd_errors: (N, n_tau) at BOP19_VSD_TAUS; mssd_errors: (N,) metres; mspd_errors: (N,) pixels;
    diameter: metres (scalar or (N,)); image_width: pixels. Missing poses: inf errors.
    """
    out = {
        "ar_vsd": ar_vsd(vsd_errors),
        "ar_mssd": ar_mssd(mssd_errors, diameter),
        "ar_mspd": ar_mspd(mspd_errors, image_width),
    }
    out["ar"] = float(np.mean([out["ar_vsd"], out["ar_mssd"], out["ar_mspd"]]))
    return {"ar": out["ar"], "ar_vsd": out["ar_vsd"], "ar_mssd": out["ar_mssd"], "ar_mspd": out["ar_mspd"]}


