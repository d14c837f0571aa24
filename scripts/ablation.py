"""The paper's ablations in one run: tables and plots in one report folder.

    python scripts/ablation.py [bundle=FILE] [out=reports/ablation] [n=2] [seed=0]

1. gen_data makes n tracking sequences of the shipped box (fast motion, a full occlusion, leaving the
   frame), and a copy of each whose mesh is scaled by 3 (a CAD model of the wrong scale).
2. rgbtrack.track runs RGBTrack (RGB only), "+ depth", "last depth" and "no recovery" on the sequences,
   and on the scaled copies without and with scale recovery (first-frame depth, the paper's search).
3. rgbtrack.eval writes metrics.json, the tracking / recovery / scale tables (Markdown, CSV) and the
   error-over-frames plots into OUT/report.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import trimesh

from rgbtrack.cli import SHIPPED_BUNDLE, split_keys
from rgbtrack.data.layouts import DEMO_PATHS, GEN_PATHS, TrackOutput

WRONG_SCALE = 3.0
# method -> (track overrides, on the scaled copies?)
METHODS = {
    "rgbtrack": (["mode=rgbtrack"], False),
    "depth": (["mode=depth"], False),
    "last_depth": (["mode=last_depth"], False),
    "no_recovery": (["mode=no_recovery"], False),
    "scale3_unrecovered": (["mode=rgbtrack"], True),
    "scale3_recovered": (["mode=rgbtrack", "scale.mode=depth"], True),
}


def _run(module: str, *args: str) -> None:
    subprocess.run([sys.executable, "-m", module, *args], check=True)


def scaled_copy(seq: Path, dst: Path, factor: float) -> None:
    """The sequence with its mesh scaled by ``factor`` (frames linked, not copied)."""
    dst.mkdir(parents=True, exist_ok=True)
    mesh_name = DEMO_PATHS["mesh_dir"]
    for child in seq.iterdir():
        if child.name != mesh_name and not (dst / child.name).exists():
            (dst / child.name).symlink_to(child.resolve(), target_is_directory=child.is_dir())
    mesh_dir = dst / mesh_name
    if not mesh_dir.is_dir():
        shutil.copytree(seq / mesh_name, mesh_dir)
        obj = next(mesh_dir.glob("*.obj"))
        mesh = trimesh.load(obj, force="mesh")
        mesh.apply_scale(factor)
        mesh.export(obj)


def main(argv: list[str]) -> None:
    args, rest = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "out": "reports/ablation", "n": "2", "seed": "0"})
    out = Path(args["out"])
    data = out / "data"
    if not (data / GEN_PATHS["sequences"]).is_dir():
        _run("rgbtrack.gen_data", f"n={args['n']}", "mode=sequence", "object_set=box", f"seed={args['seed']}",
             f"out={data}", "progress=false")
    seqs = sorted((data / GEN_PATHS["sequences"]).iterdir())
    for seq in seqs:
        scaled_copy(seq, out / "scaled" / seq.name, WRONG_SCALE)
    for method, (overrides, scaled) in METHODS.items():
        for seq in seqs:
            src = out / "scaled" / seq.name if scaled else seq
            dst = out / "pred" / method / seq.name
            # overwrite: a rerun of the script tracks into the same folders again
            _run("rgbtrack.track", f"seq={src}", f"bundle={args['bundle']}", f"out={dst}", "units=m",
                 "overwrite=true", "progress=false", *overrides, *rest)
            # The ground truth the tracker does not know: the factor that undoes the copy's scaling.
            track = TrackOutput(dst)
            scale = track.read_scale()
            if scale is not None:
                track.write_scale(replace(scale, true_scale=1.0 / WRONG_SCALE if scaled else 1.0))
    _run("rgbtrack.eval", f"pred={out / 'pred'}", f"gt={data}", f"out={out / 'report'}")
    for table in ("table_tracking.md", "table_recovery.md", "table_scale.md"):
        path = out / "report" / table
        if path.is_file():
            print(f"\n## {table}\n{path.read_text()}")


if __name__ == "__main__":
    main(sys.argv[1:])
