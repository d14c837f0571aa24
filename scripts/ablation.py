"""The paper's ablations in one run, on the three sets of the held-out protocol: tables and plots in one
report folder.

    python scripts/ablation.py [bundle=FILE] [out=reports/ablation] [n=2]
        [sets=same_pool,new_pool,other_renderer] [other_renderer=pyrender_hq] [scene=GROUP] [object_set=box]
        [track config overrides]

1. gen_data makes n tracking sequences of the shipped box (fast motion, a full occlusion, leaving the
   frame) for each set of rgbtrack.eval.heldout.EVAL_SETS: **same pool** (the bundle's training seed, to show
   the gap), **new pool** (another seed, same renderer), **other renderer** (another seed, pyrender with MSAA
   and shadows), in OUT/data/KEY_seedS_RENDERER; and a copy of each sequence whose mesh is scaled by 3 (a CAD
   model of the wrong scale).
2. rgbtrack.track runs RGBTrack (RGB only), the paper's method as written and "no recovery" on the
   sequences, and on the scaled copies without and with scale recovery (first-frame depth). The paper's
   "+ depth" and "last depth" rows are not run: no bundle here was trained with depth input.
3. rgbtrack.eval writes metrics.json, the tracking / recovery / scale tables (Markdown, CSV) and the
   error-over-frames plots of each set into OUT/report/KEY; OUT/report/table_heldout.md has ADD-S AUC per
   method in three columns (same pool | new pool | other renderer).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import trimesh

from rgbtrack.cli import SHIPPED_BUNDLE, split_keys
from rgbtrack.data.layouts import DEMO_PATHS, EVAL_PATHS, GEN_PATHS, TrackOutput
from rgbtrack.errors import main_guard
from rgbtrack.eval.heldout import EVAL_SETS, eval_table, make_sequence_sets

WRONG_SCALE = 3.0
# method -> (track overrides, on the scaled copies?)
METHODS = {
    "rgbtrack": (["mode=rgbtrack"], False),
    "paper": (["mode=paper"], False),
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
    args, rest = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "out": "reports/ablation", "n": "2",
                                   "sets": ",".join(EVAL_SETS), "other_renderer": "", "scene": "",
                                   "object_set": "box"})
    out = Path(args["out"])
    pool, made = make_sequence_sets(args["sets"], args["bundle"], out / "data", n=int(args["n"]),
                                    other_renderer=args["other_renderer"], scene=args["scene"],
                                    object_set=args["object_set"])
    for d in made:
        seqs = sorted((d.path / GEN_PATHS["sequences"]).iterdir())[: int(args["n"])]
        for seq in seqs:
            scaled_copy(seq, out / "scaled" / d.key / seq.name, WRONG_SCALE)
        for method, (overrides, scaled) in METHODS.items():
            for seq in seqs:
                src = out / "scaled" / d.key / seq.name if scaled else seq
                dst = out / "pred" / d.key / method / seq.name
                # overwrite: a rerun of the script tracks into the same folders again
                _run("rgbtrack.track", f"seq={src}", f"bundle={args['bundle']}", f"out={dst}", "units=m",
                     "overwrite=true", "progress=false", *overrides, *rest)
                # The ground truth the tracker does not know: the factor that undoes the copy's scaling.
                track = TrackOutput(dst)
                scale = track.read_scale()
                if scale is not None:
                    track.write_scale(replace(scale, true_scale=1.0 / WRONG_SCALE if scaled else 1.0))
        _run("rgbtrack.eval", f"pred={out / 'pred' / d.key}", f"gt={d.path}", f"out={out / 'report' / d.key}")
    for d in made:
        for name in ("tracking", "recovery", "scale"):
            table = EVAL_PATHS["table_md"].format(name=name)
            path = out / "report" / d.key / table
            if path.is_file():
                print(f"\n## {d.header}: {table}\n{path.read_text()}")
    combined = eval_table({d.key: out / "report" / d.key for d in made}, "adds_auc",
                          {d.key: d.header for d in made}, "ADD-S AUC")
    (out / "report" / EVAL_PATHS["heldout_table"]).write_text(combined)
    print(f"\n## ADD-S AUC per method (training pool: {pool.describe()})\n{combined}", end="")


if __name__ == "__main__":
    with main_guard("ablation"):
        main(sys.argv[1:])
