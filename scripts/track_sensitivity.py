"""How far the tracker's result moves when its input moves by one grey level: the knife-edge probe.

Frame 0 of a ground-truth sequence gets seeded ±1 LSB noise (run k = 1..n; run 0 is the sequence as it
is). Each copy is tracked by ``python -m rgbtrack.track`` and scored against the ground truth. Printed:
ADD-S AUC and mean rotation error per run. Then, for each perturbed run, the first frame whose pose parts
from run 0's by more than 1 mm or 1 deg (the rounding showing), the first by more than 10 mm or 5 deg (the
change amplified), the tracker states at each, and the largest gap: this says which stage amplifies the
change (registration at frame 0, tracking, or a recovery after a loss).
The same comparison between two CPUs: run it with ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 in
the environment, which makes torch take its AVX2 kernels.

    python scripts/track_sensitivity.py seq=DIR bundle=FILE [n=3] [units=m] [out=runs/sensitivity]
        [track config keys, e.g. register.inplane=3]
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from rgbtrack.cli import split_keys
from rgbtrack.data.io import read_image, write_image_atomic
from rgbtrack.data.layouts import DEMO_PATHS, TrackOutput, image_files
from rgbtrack.data.objects import load_object
from rgbtrack.errors import RgbtrackError, main_guard
from rgbtrack.eval.sequences import find_gt, sequence_errors, summarize
from rgbtrack.geometry.pose_error import re, te

THRESHOLDS = {"parts": (1.0, 1.0), "diverges": (10.0, 5.0)}  # (mm, deg) apart


def _args(argv: list[str]) -> dict:
    args, rest = split_keys(argv, {"seq": "", "bundle": "", "n": "3", "units": "m", "out": "runs/sensitivity"})
    bad = [a for a in rest if "=" not in a or "." not in a.partition("=")[0]]
    if bad:
        raise RgbtrackError(f"track_sensitivity: unknown argument {bad[0]!r} (seq=, bundle=, n=, units=, out=, "
                            "or a track config key like register.inplane=3)")
    args["overrides"] = rest  # track config keys (register.inplane=3): passed on to every run
    for k in ("seq", "bundle"):
        if not args[k]:
            raise RgbtrackError(f"track_sensitivity: {k}= is required")
    return args


def perturbed_copy(seq: Path, dst: Path, k: int) -> Path:
    """seq copied to dst with frame 0's rgb moved by seeded noise in {-1, 0, 1} (k = 0: unchanged)."""
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(seq, dst)
    if k:
        first = image_files(dst / DEMO_PATHS["rgb_dir"])[0]
        rgb = read_image(first).astype(np.int16)
        rgb += np.random.default_rng(k).integers(-1, 2, size=rgb.shape, dtype=np.int16)
        write_image_atomic(first, np.clip(rgb, 0, 255).astype(np.uint8))
    return dst


def parting(a: TrackOutput, b: TrackOutput, stems: tuple[str, ...]) -> dict:
    """Where run b's poses part from run a's: for each of THRESHOLDS the first frame beyond it and the two
    runs' states there; and the largest gap."""
    sa, sb = a.read_states() or {}, b.read_states() or {}
    gaps = []
    for s in stems:
        Ta, Tb = a.read_pose(s), b.read_pose(s)
        if Ta is None or Tb is None:
            gaps.append((np.inf, np.inf))
            continue
        gaps.append((te(Ta[:3, 3], Tb[:3, 3]) * 1000.0, re(Ta[:3, :3], Tb[:3, :3])))
    g = np.array(gaps)
    out = {"max_gap_mm": float(g[:, 0].max()), "max_gap_deg": float(g[:, 1].max())}
    for name, (mm, deg) in THRESHOLDS.items():
        apart = np.flatnonzero((g[:, 0] > mm) | (g[:, 1] > deg))
        i = int(apart[0]) if len(apart) else None
        out[f"{name}_at"] = None if i is None else stems[i]
        out[f"{name}_states"] = None if i is None else [sa.get(stems[i], ""), sb.get(stems[i], "")]
    return out


def main(argv: list[str]) -> None:
    args = _args(argv)
    seq, out = Path(args["seq"]), Path(args["out"])
    gt = next(iter(find_gt(seq).values()))
    obj = load_object(gt.mesh_path(), units="auto")
    runs = []
    for k in range(int(args["n"]) + 1):
        copy = perturbed_copy(seq, out / "seqs" / f"{k}" / seq.name, k)
        pred = out / "tracks" / f"{k}"
        proc = subprocess.run([sys.executable, "-m", "rgbtrack.track", f"seq={copy}", f"bundle={args['bundle']}",
                               f"out={pred}", f"units={args['units']}", "overwrite=true", "progress=false",
                               *args["overrides"]],
                              capture_output=True, text=True)
        if proc.returncode:
            raise RgbtrackError(f"track failed on {copy}: {proc.stderr.strip().splitlines()[-1]}")
        m = summarize([sequence_errors(gt, pred, obj)])
        runs.append({"run": k, "adds_auc": m["adds_auc"], "r_err_deg": m["r_err_deg"], "pred": str(pred)})
        print(f"run {k}{' (as is)' if k == 0 else ' (frame 0 +-1 LSB)'}: ADD-S AUC {m['adds_auc']:.3f}, "
              f"mean rotation error {m['r_err_deg']:.1f} deg", flush=True)
    base = TrackOutput(Path(runs[0]["pred"]))
    for r in runs[1:]:
        r.update(parting(base, TrackOutput(Path(r["pred"])), gt.stems))
        where = [f"{name} at frame {r[name + '_at']} (states {' / '.join(r[name + '_states'])})"
                 if r[name + "_at"] is not None else f"never {name}" for name in THRESHOLDS]
        print(f"run {r['run']} against run 0: {'; '.join(where)}; at most {r['max_gap_mm']:.1f} mm / "
              f"{r['max_gap_deg']:.1f} deg apart")
    auc = [r["adds_auc"] for r in runs]
    print(f"ADD-S AUC spread {max(auc) - min(auc):.3f} over {len(runs)} runs")
    (out / "sensitivity.json").write_text(json.dumps(runs, indent=1))


if __name__ == "__main__":
    with main_guard("track_sensitivity"):
        main(sys.argv[1:])
