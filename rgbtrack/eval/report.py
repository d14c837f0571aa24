"""Evaluation outputs: metrics.json, the paper's tables (Markdown and CSV) and error-over-frames plots, in
the folder layout ``rgbtrack.data.layouts.EVAL_PATHS``.

Tables (``out/table_*.{md,csv}``), after the RGBTrack paper:
    tracking  Table I: per sequence (and all frames pooled), per method: recall, T.Err (m), R.Err (deg),
              ADD and ADD-S AUC.
    recovery  Table II: per sequence: frames of full occlusion, and per method the frames to recover after
              it (until ADD-S < 0.1 d again; "never") and the ADD-S AUC. Needs the BOP copy (visibility).
    scale     Table III: per method and sequence with a scale.json: true and recovered scale, relative
              error, and the tracking metrics of that run.
Plots (``out/plots/METHOD_SEQ.png``), after Fig. 6: ADD-S per frame with the tracker state shaded and the
frames where the object is not visible marked; ``compare_SEQ.png`` overlays the methods.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from rgbtrack.data.io import write_bytes_atomic
from rgbtrack.data.layouts import EVAL_PATHS
from rgbtrack.eval.sequences import (
    AUC_MAX_M,
    FULL_OCCLUSION_MIN_FRAMES,
    RECALL_FRACTION,
    Evaluation,
    SequenceErrors,
    occlusion_runs,
)
from rgbtrack.geometry.masks import true_runs

ALL_ROW = "all (pooled)"
# Table I columns: (metrics key, Markdown header, decimals).
TRACKING_COLUMNS = (("recall", "Rec", 3), ("t_err_m", "T.Err (m)", 4), ("r_err_deg", "R.Err (deg)", 2),
                    ("add_auc", "ADD AUC", 3), ("adds_auc", "ADD-S AUC", 3))
ADDS_FLOOR_MM = 0.01  # log axis: errors below this (e.g. exact poses) are drawn at it
STATE_COLOURS = {"lost": ("tab:red", 0.18), "recovering": ("orange", 0.3)}  # tracking: not shaded


def _fmt(v, digits: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def _recover_text(frames: list) -> str:
    return ", ".join("never" if f is None else str(f) for f in frames) if frames else "-"


class Table:
    """A table with one header row; rendered as Markdown (formatted cells) and CSV (raw values)."""

    def __init__(self, header: list[str], csv_header: list[str]):
        self.header, self.csv_header = header, csv_header
        self.rows: list[list[str]] = []
        self.csv_rows: list[list] = []

    def add(self, cells: list[str], values: list) -> None:
        self.rows.append(cells)
        self.csv_rows.append(values)

    def markdown(self, title: str = "") -> str:
        lines = [f"{title}\n"] if title else []
        lines += ["| " + " | ".join(self.header) + " |", "|" + "---|" * len(self.header)]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.csv_header)
        for r in self.csv_rows:
            w.writerow(["" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v for v in r])
        return buf.getvalue()


def _sequences(results: dict) -> list[str]:
    return sorted({s for r in results.values() for s in r["sequences"]})


def tracking_table(results: dict) -> Table:
    """Table I from ``Evaluation.metrics()``: rows = sequences + all frames pooled, column groups = methods."""
    methods = list(results)
    t = Table(["Sequence"] + [f"{m} {h}" for m in methods for _, h, _ in TRACKING_COLUMNS],
              ["sequence"] + [f"{m}/{k}" for m in methods for k, _, _ in TRACKING_COLUMNS])
    for s in [*_sequences(results), ALL_ROW]:
        rs = [results[m]["overall"] if s == ALL_ROW else results[m]["sequences"].get(s) for m in methods]
        t.add([s] + [_fmt(None if r is None else r[k], d) for r in rs for k, _, d in TRACKING_COLUMNS],
              [s] + [None if r is None else r[k] for r in rs for k, _, _ in TRACKING_COLUMNS])
    return t


def recovery_table(results: dict) -> Table | None:
    """Table II: per sequence with visibility, frames not visible, per method frames to recover and ADD-S AUC."""
    methods = list(results)
    seqs = [s for s in _sequences(results)
            if any("occluded_frames" in results[m]["sequences"].get(s, {}) for m in methods)]
    if not seqs:
        return None
    t = Table(["Sequence", "Full occlusion (frames)"] + [f"{m} {h}" for m in methods
                                                        for h in ("recover (frames)", "ADD-S AUC")],
              ["sequence", "occluded_frames"] + [f"{m}/{k}" for m in methods for k in ("recover_frames", "adds_auc")])
    for s in seqs:
        rs = [results[m]["sequences"].get(s) for m in methods]
        occ = next(r["occluded_frames"] for r in rs if r is not None and "occluded_frames" in r)
        cells, values = [s, str(occ)], [s, occ]
        for r in rs:
            rec = None if r is None else r.get("recover_frames")
            cells += ["-" if rec is None else _recover_text(rec), _fmt(None if r is None else r["adds_auc"], 3)]
            values += [None if rec is None else ";".join("never" if f is None else str(f) for f in rec),
                       None if r is None else r["adds_auc"]]
        t.add(cells, values)
    return t


def scale_table(results: dict) -> Table | None:
    """Table III: each method and sequence with a scale.json; None when there is none."""
    t = Table(["Method", "Sequence", "True scale", "Recovered scale", "Rel. error", "Rec", "T.Err (m)",
               "R.Err (deg)"],
              ["method", "sequence", "true_scale", "recovered_scale", "rel_error", "recall", "t_err_m", "r_err_deg"])
    for m, r in results.items():
        for s, q in sorted(r["sequences"].items()):
            sc = q.get("scale")
            if sc is None:
                continue
            t.add([m, s, _fmt(sc["true_scale"], 3), _fmt(sc["recovered_scale"], 3), _fmt(sc["rel_error"], 3),
                   _fmt(q["recall"], 3), _fmt(q["t_err_m"], 4), _fmt(q["r_err_deg"], 2)],
                  [m, s, sc["true_scale"], sc["recovered_scale"], sc["rel_error"], q["recall"], q["t_err_m"],
                   q["r_err_deg"]])
    return t if t.rows else None


def _mark_frames(ax, e: SequenceErrors, states: bool = True) -> None:
    """Shade the tracker states (lost, recovering) and hatch the full occlusions along the frame axis."""
    f = e.frames
    if states and e.states is not None:
        st = np.array(e.states)
        for name, (colour, alpha) in STATE_COLOURS.items():
            for a, b in true_runs(st == name):
                ax.axvspan(f[a] - 0.5, f[b - 1] + 0.5, color=colour, alpha=alpha, lw=0, label=name)
    if e.visib is not None:
        for a, b in occlusion_runs(e.visib):
            ax.axvspan(f[a] - 0.5, f[b - 1] + 0.5, facecolor="none", edgecolor="0.4", hatch="///", lw=0,
                       label="fully occluded")


def _finish(fig, ax, e: SequenceErrors, title: str, mm: list[np.ndarray]) -> bytes:
    """Threshold line, log axis down to the smallest error plotted (mm: the (N,) series), legend; -> PNG."""
    thr = RECALL_FRACTION * e.diameter * 1000
    ax.axhline(thr, color="k", ls="--", lw=0.8, label=f"0.1 d = {thr:.1f} mm")
    ax.set_yscale("log")
    finite = [m[np.isfinite(m)] for m in mm]
    low = min([thr / 2, *(float(m.min()) for m in finite if len(m))])
    high = max([thr * 2, *(float(m.max()) for m in finite if len(m))])
    ax.set_ylim(10 ** np.floor(np.log10(low)), high * 2.5)  # room above for the "no pose" marks
    ax.set_xlim(e.frames[0] - 0.5, e.frames[-1] + 0.5)
    ax.set_xlabel("frame")
    ax.set_ylabel("ADD-S (mm)")
    ax.set_title(title, fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    seen = dict(zip(labels, handles, strict=True))  # one entry per label
    ax.legend(seen.values(), seen.keys(), fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(9, 3.2))


def _adds_mm(e: SequenceErrors) -> tuple[np.ndarray, np.ndarray]:
    """(N,) ADD-S in mm (NaN without a pose, floored for the log axis), (N,) bool no pose."""
    mm = np.maximum(e.adds * 1000.0, ADDS_FLOOR_MM)
    missing = ~e.has_pose
    mm[missing] = np.nan
    return mm, missing


def error_plot(e: SequenceErrors) -> bytes:
    """PNG of one method on one sequence: ADD-S (mm) per frame, tracker states and occlusions marked."""
    fig, ax = _figure()
    _mark_frames(ax, e)
    mm, missing = _adds_mm(e)
    ax.plot(e.frames, mm, color="tab:blue", lw=1.2, marker=".", ms=3, label="ADD-S")
    if missing.any():
        ax.plot(e.frames[missing], np.full(missing.sum(), 0.97), "x", color="k", ms=4,
                transform=ax.get_xaxis_transform(), label="no pose")
    n_ok = int(e.ok.sum())
    return _finish(fig, ax, e, f"{e.method} / {e.sequence}: ADD-S < 0.1 d in {n_ok}/{len(e.frames)} frames", [mm])


def compare_plot(errs: list[SequenceErrors]) -> bytes:
    """PNG of several methods on one sequence: ADD-S (mm) per frame, occlusions marked (no states)."""
    fig, ax = _figure()
    _mark_frames(ax, errs[0], states=False)
    series = []
    for e in errs:
        mm, _ = _adds_mm(e)
        ax.plot(e.frames, mm, lw=1.2, label=e.method)
        series.append(mm)
    return _finish(fig, ax, errs[0], f"{errs[0].sequence}: ADD-S per frame", series)


def _json_safe(v):
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def write_report(out: str | os.PathLike, ev: Evaluation, plots: bool = True, settings: dict | None = None) -> dict:
    """Write metrics.json, the tables and (plots=True) the plots under ``out`` (``EVAL_PATHS``).

    Returns:
        {"metrics": the metrics dict, "files": [written paths relative to out]}.
    """
    out = Path(out)
    results = ev.metrics()
    written = []

    def put(name: str, data: bytes) -> None:
        write_bytes_atomic(out / name, data)
        written.append(name)

    definitions = {"recall": f"ADD-S < {RECALL_FRACTION} x diameter, over all frames (no pose = failure)",
                   "auc": f"accuracy over thresholds 0..{AUC_MAX_M} m; trapezoid (FoundationPose), vocap (YCB-Video)",
                   "t_err_m, r_err_deg": "means over the frames with a pose (rotation error not symmetry-aware)",
                   "full occlusion": f"visible fraction 0 for >= {FULL_OCCLUSION_MIN_FRAMES} frames (BOP copy)",
                   "recover_frames": "frames from the object's return until ADD-S < 0.1 d (null: never)"}
    doc = {"settings": settings or {}, "definitions": definitions, "methods": results}
    put(EVAL_PATHS["metrics"], (json.dumps(_json_safe(doc), indent=1, allow_nan=False) + "\n").encode())
    tables = {"tracking": (tracking_table(results), "Tracking (recall = ADD-S < 0.1 d over all frames; T.Err, "
                                                    "R.Err: means over frames with a pose; AUC 0..0.1 m)"),
              "recovery": (recovery_table(results), "Recovery after full occlusion (frames from the object's "
                                                    "return until ADD-S < 0.1 d)"),
              "scale": (scale_table(results), "Scale recovery")}
    for name, (table, title) in tables.items():
        if table is not None:
            put(EVAL_PATHS["table_md"].format(name=name), table.markdown(f"**{title}**").encode())
            put(EVAL_PATHS["table_csv"].format(name=name), table.csv().encode())
    if plots:
        by_seq: dict[str, list[SequenceErrors]] = {}
        for m, seqs in ev.errors.items():
            for s, e in seqs.items():
                put(EVAL_PATHS["plot"].format(method=m, seq=s), error_plot(e))
                by_seq.setdefault(s, []).append(e)
        for s, errs in sorted(by_seq.items()):
            if len(errs) > 1:
                put(EVAL_PATHS["compare_plot"].format(seq=s), compare_plot(errs))
    return {"metrics": results, "files": written}
