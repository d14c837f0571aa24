"""The training results on held-out scenes, trained weights against untrained ones on the same inputs.

Refiner: mean ADD-S (and rotation / translation errors) of perturbed ground-truth poses (the training
perturbation, fixed seed) after 0..k refine iterations.
Scorer: for each held-out instance, the 252 grid rotations at a translation guess (the visible mask's box
centre back-projected at the true depth, which registration's depth search stands in for) are refined, then
scored; the top pick is right when within 15 deg of ground truth (symmetry-aware). "oracle" is the best
refined hypothesis, what a perfect scorer would pick.

    python scripts/train_results.py bundle=runs/box.pt data=data/box [n_refine=100] [n_score=40]
        [iterations=3] [register_iterations=2] [out=FILE.json]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from rgbtrack.data.bop import BopDataset
from rgbtrack.geometry.camera import backproject
from rgbtrack.geometry.rotations import rotation_grid
from rgbtrack.geometry.se3 import make_T
from rgbtrack.infer.predictors import PoseRefiner, PoseScorer
from rgbtrack.models.bundle import build_net, load_bundle
from rgbtrack.render import make_renderer
from rgbtrack.train.perturb import perturb_poses
from rgbtrack.train.samples import list_instances, load_dataset_objects, split_scenes
from rgbtrack.train.tasks import load_val_frames, pose_errors


def _args(argv: list[str]) -> dict:
    args = {"n_refine": "100", "n_score": "40", "iterations": "3", "register_iterations": "2", "out": ""}
    for a in argv:
        k, _, v = a.partition("=")
        args[k] = v
    return args


def _untrained(entry, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build_net(entry.kind, entry.net).eval()


def refiner_table(refiners: dict, frames, trans_max, rot_max_deg, iterations: int) -> dict:
    rng = np.random.default_rng(12345)
    starts = [perturb_poses(f.T_gt[None], rng, trans_max, np.deg2rad(rot_max_deg))[0] for f in frames]
    out = {}
    for name, ref in refiners.items():
        errs = np.zeros((iterations + 1, len(frames), 3))
        for j, (f, T) in enumerate(zip(frames, starts, strict=True)):
            for it in range(iterations + 1):
                if it:
                    T = ref(f).refine(f.rgb, f.K, T[None], 1)[0]
                errs[it, j] = pose_errors(T, f)
        m = errs.mean(1)
        out[name] = {"adds_mm": m[:, 0].round(2).tolist(), "rot_deg": m[:, 1].round(2).tolist(),
                     "trans_mm": m[:, 2].round(2).tolist(), "adds_ratio": float(m[-1, 0] / m[0, 0])}
    return out


def scorer_table(refiner, scorers: dict, frames, iterations: int, ok_deg: float = 15.0) -> dict:
    R_grid = rotation_grid()
    picks = {name: [] for name in [*scorers, "oracle"]}
    t0 = time.perf_counter()
    for f in frames:
        rows, cols = np.nonzero(f.mask)
        uv = np.array([(cols.min() + cols.max()) / 2.0, (rows.min() + rows.max()) / 2.0])
        t_guess = backproject(uv, f.T_gt[2, 3], f.K)
        T = refiner(f).refine(f.rgb, f.K, make_T(R_grid, np.broadcast_to(t_guess, (len(R_grid), 3))), iterations)
        rot = np.array([pose_errors(Ti, f)[1] for Ti in T])
        picks["oracle"].append(rot.min())
        for name, sc in scorers.items():
            picks[name].append(rot[int(np.argmax(sc(f).score(f.rgb, f.K, T)))])
    sec = (time.perf_counter() - t0) / len(frames)
    return {name: {"within_15deg": float(np.mean(np.array(v) < ok_deg)), "median_rot_deg": float(np.median(v))}
            for name, v in picks.items()} | {"seconds_per_case": round(sec, 2)}


def main(argv: list[str]) -> None:
    args = _args(argv)
    entries = load_bundle(args["bundle"], require=("refiner", "scorer"))
    data = Path(args["data"])
    cfg = entries["refiner"].provenance["config"]
    ds = BopDataset(data)
    _, val_scenes = split_scenes(ds.scene_ids(), cfg["cache"]["val_fraction"])
    objects = load_dataset_objects(data)
    inst = list_instances(ds, val_scenes, cfg["obj_ids"], cfg["cache"]["min_visib"])
    renderer = make_renderer(cfg["renderer"])
    renderer.set_meshes([objects[i].mesh for i in sorted(objects)])

    def wrap(cls, model, entry):
        return lambda f: cls(model, renderer, f.obj_id - 1, objects[f.obj_id].radius, entry.inputs)

    er, es = entries["refiner"], entries["scorer"]
    refiners = {"trained": wrap(PoseRefiner, er.build(), er), "untrained": wrap(PoseRefiner, _untrained(er), er)}
    hyp = cfg["model"]["hypotheses"]
    frames = load_val_frames(ds, inst, objects, int(args["n_refine"]))
    result = {"bundle": args["bundle"], "val_scenes": len(val_scenes), "refiner_cases": len(frames),
              "refiner": refiner_table(refiners, frames, hyp["trans_max"], hyp["rot_max_deg"],
                                       int(args["iterations"]))}
    frames = load_val_frames(ds, inst, objects, int(args["n_score"]))
    scorers = {"trained": wrap(PoseScorer, es.build(), es), "untrained": wrap(PoseScorer, _untrained(es), es)}
    result["scorer_cases"] = len(frames)
    result["scorer"] = scorer_table(refiners["trained"], scorers, frames, int(args["register_iterations"]))
    print(json.dumps(result, indent=1))
    r, s = result["refiner"], result["scorer"]
    print(f"refiner ADD-S after {args['iterations']} iterations: {r['trained']['adds_ratio']:.1%} of the start "
          f"(untrained {r['untrained']['adds_ratio']:.1%}); scorer top pick within 15 deg: "
          f"{s['trained']['within_15deg']:.0%} (untrained {s['untrained']['within_15deg']:.0%}, "
          f"oracle {s['oracle']['within_15deg']:.0%})")
    if args["out"]:
        Path(args["out"]).parent.mkdir(parents=True, exist_ok=True)
        Path(args["out"]).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
