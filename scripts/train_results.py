"""The training results on held-out data, trained weights against untrained ones on the same inputs, in three
columns (rgbtrack.eval.heldout): **same pool** (the training folder's held-out scenes: the training seed, to
show the gap), **new pool** (a gen_data folder of another seed, same renderer) and **other renderer** (another
seed rendered by pyrender with MSAA and shadows). The two held-out folders look like the training data (its
manifest's objects, units and scene settings; n_heldout images, evaluated whole) and are made once under
heldout= (default DATA_heldout/), reused after.

Refiner: mean ADD-S (and rotation / translation errors) of perturbed ground-truth poses after 0..k refine
iterations; the start poses are drawn as the bundle's training drew them (the uniform recipe: its full range;
fixed seed), or with start=gaussian (MegaPose's) or start=uniform from conf/model/refiner.yaml's ranges of that
distribution, so that bundles trained otherwise compare on the same start.
The trained refiner's results are also given in quartiles of the true distance. contour=1 adds the contour
step (rgbtrack.infer.contour, conf/track.yaml's settings) alone from the same starts, its colours read from the
start's silhouette or from the visible mask, and after the trained refiner's last iteration (one row each: its
"iteration 1" is the whole step). features=1 adds the feature step (rgbtrack.infer.features: SIFT matches
between the rendered and the observed crop, RANSAC PnP) alone and after the trained refiner, then the
contour step.
Scorer groups: how often the top of a group of hypotheses drawn as in training is the positive.
Scorer on the grid: for each held-out instance, the 252 grid rotations at a translation guess (the visible mask's box
centre back-projected at the depth registration estimates with that scorer, or with grid_depth=true at the true
depth) are refined, then scored; the top pick is right when within 15 deg of ground truth (symmetry-aware).
"oracle" is the best refined hypothesis, what a perfect scorer would pick.

    python scripts/train_results.py bundle=runs/box.pt data=data/box [n_refine=100] [n_score=40]
        [iterations=3] [register_iterations=2] [grid_depth=registered|true] [n_heldout=200] [heldout=DIR]
        [sets=same_pool,new_pool,other_renderer] [other_renderer=pyrender_hq] [start=bundle|gaussian|uniform]
        [contour=0|1] [features=0|1] [out=FILE.json]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from rgbtrack.cli import compose, script_keys
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import read_gen_manifest
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.errors import RgbtrackError, main_guard
from rgbtrack.eval.heldout import (
    EVAL_SETS,
    check_held_out,
    gen_args_like,
    make_eval_set,
    three_column_table,
    training_pool,
)
from rgbtrack.geometry.camera import poses_on_ray
from rgbtrack.geometry.masks import box_centre, mask_box
from rgbtrack.geometry.rotations import rotation_grid
from rgbtrack.infer.contour import ContourRefiner, ContourSettings
from rgbtrack.infer.estimator import Observation, PoseEstimator
from rgbtrack.infer.features import FeatureRefiner
from rgbtrack.infer.register import Registrar
from rgbtrack.models.bundle import build_net, load_bundle
from rgbtrack.models.predictors import PoseRefiner, PoseScorer
from rgbtrack.render import renderer_from_config
from rgbtrack.render.templates import build_contour_model
from rgbtrack.train.build import hypotheses_from_config, task_from_config
from rgbtrack.train.samples import DISTRIBUTIONS, list_instances, split_scenes
from rgbtrack.train.tasks import ValFrame, load_val_frames, pose_error_table, pose_errors


def _args(argv: list[str]) -> dict:
    return script_keys(argv, {"n_refine": "100", "n_score": "40", "iterations": "3", "register_iterations": "2",
                              "grid_depth": "registered", "out": "", "start": "bundle", "n_heldout": "200",
                              "heldout": "", "sets": ",".join(EVAL_SETS), "other_renderer": "", "contour": "0",
                              "features": "0", "bundle": "", "data": ""}, "train_results", __doc__)


def _untrained(entry, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build_net(entry.kind, entry.net).eval()


def recorded_renderer(cfg: dict):
    """The renderer a bundle's recorded train config names: the ``renderer`` group ({backend, args}), or the
    plain backend name that configs recorded before the group existed hold."""
    r = cfg["renderer"]
    return renderer_from_config({"backend": r} if isinstance(r, str) else r)


def scorer_table(refiner: PoseRefiner, scorers: dict[str, PoseScorer], frames: list[ValFrame], iterations: int,
                 objects, grid_depth: str = "registered", ok_deg: float = 15.0) -> dict:
    """Each scorer's top pick among the 252 grid rotations refined ``iterations`` times at the visible mask's
    box centre, back-projected at the depth that registration (``Registrar``, its default method, with that
    scorer) estimates, or at the true depth (grid_depth "true"). "oracle": the best refined hypothesis
    (at the trained scorer's registered depth)."""
    if grid_depth not in ("registered", "true"):
        raise RgbtrackError(f"grid_depth={grid_depth}: use registered or true")
    R_grid = rotation_grid()
    models = [objects[i] for i in sorted(objects, key=objects.index)]  # in mesh-index order
    registrars = {name: Registrar(PoseEstimator(refiner, sc, models)) for name, sc in scorers.items()}
    picks = {name: [] for name in [*scorers, "oracle"]}
    dz = {name: [] for name in scorers}
    t0 = time.perf_counter()
    for f in frames:
        uv = box_centre(mask_box(f.mask))
        for name, sc in scorers.items():
            if grid_depth == "true":
                z = f.T_gt[2, 3]
            else:
                obs = Observation(f.rgb, f.K, f.mask, source="held-out frame")
                z = registrars[name](obs, f.mesh_id).T_cam_obj[2, 3]
            dz[name].append(abs(z - f.T_gt[2, 3]) * 1000.0)
            T = refiner.refine([f.target(poses_on_ray(R_grid, uv, z, f.K), depth=False)],
                               iterations)[0]
            rot = np.array([pose_errors(Ti, f)[1] for Ti in T])
            picks[name].append(rot[int(np.argmax(sc.score(f.target(T, depth=False))))])
            if name == "trained":
                picks["oracle"].append(rot.min())
    sec = (time.perf_counter() - t0) / len(frames)
    out = {name: {"within_15deg": float(np.mean(np.array(v) < ok_deg)), "median_rot_deg": float(np.median(v))}
           for name, v in picks.items()}
    for name, v in dz.items():
        out[name]["median_depth_error_mm"] = float(np.median(v))
    return out | {"grid_depth": grid_depth, "seconds_per_case": round(sec, 2)}


def contour_poses(frames: list[ValFrame], starts: np.ndarray, renderer, colours: str) -> np.ndarray:
    """Poses (N, 4, 4) after the contour step (conf/track.yaml's ``contour``) from starts (N, 4, 4); its colour
    histograms read each start's own silhouette (colours "pose") or the frame's visible mask ("mask": what a
    perfect 2D tracker would give)."""
    settings = ContourSettings.from_config()
    step = ContourRefiner(settings)
    models = {}
    out = np.zeros_like(starts)
    for j, (f, T) in enumerate(zip(frames, starts, strict=True)):
        if f.mesh_id not in models:
            models[f.mesh_id] = build_contour_model(renderer, f.mesh_id, f.radius, settings.views, settings.points)
        out[j] = step.refine(f.rgb, f.K, models[f.mesh_id], T, mask=f.mask if colours == "mask" else None).T_cam_obj
    return out


def feature_poses(frames: list[ValFrame], starts: np.ndarray, renderer) -> np.ndarray:
    """Poses (N, 4, 4) after the feature step (rgbtrack.infer.features' defaults) from starts (N, 4, 4)."""
    step = FeatureRefiner(renderer)
    return np.stack([step.refine(f.rgb, f.K, f.mesh_id, f.radius, T).T_cam_obj
                     for f, T in zip(frames, starts, strict=True)])


def by_distance(poses: np.ndarray, errs: np.ndarray, frames, n_bins: int = 4) -> list[dict]:
    """The trained refiner's results in bins of the true distance (quantiles): poses (k+1, N, 4, 4) from
    RefinerTask.refine_poses, errs (k+1, N, 3) their pose_error_table. The depth error is also given
    relative to the distance."""
    z = np.array([f.T_gt[2, 3] for f in frames])
    adds = errs[..., 0]
    dz = poses[-1, :, 2, 3] - z
    edges = np.quantile(z, np.linspace(0, 1, n_bins + 1))
    bins = np.searchsorted(edges[1:-1], z, side="right")
    rows = []
    for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        k = bins == b
        rows.append({"z_m": [round(float(lo), 3), round(float(hi), 3)], "cases": int(k.sum()),
                     "adds_mm_start": float(adds[0, k].mean()), "adds_mm_end": float(adds[-1, k].mean()),
                     "adds_ratio": float(adds[-1, k].mean() / adds[0, k].mean()),
                     "abs_dz_mm": float(np.abs(dz[k]).mean() * 1000), "signed_dz_mm": float(dz[k].mean() * 1000),
                     "abs_dz_percent_of_z": float(np.mean(np.abs(dz[k]) / z[k]) * 100)})
    return rows


def evaluate_set(data: Path, scenes: list[int] | None, nets: dict, entries: dict, tasks: tuple, renderer,
                 args: dict) -> dict:
    """The refiner and scorer results on the instances of ``data``'s ``scenes`` (None: all)."""
    cfg = entries["refiner"].provenance["config"]
    ref_task, sco_task = tasks
    er, es = entries["refiner"], entries["scorer"]
    seed = int(cfg["seed"])
    ds = BopDataset(data)
    scenes = ds.scene_ids() if scenes is None else scenes
    objects = load_dataset_objects(data)
    renderer.set_meshes(objects.meshes)
    inst = list_instances(ds, scenes, cfg["obj_ids"], cfg["cache"]["min_visib"])
    # The training validations, on more held-out instances: refine perturbed poses 1..k times; pick the
    # positive out of groups of hypotheses drawn as in training.
    frames = load_val_frames(ds, inst, objects, int(args["n_refine"]))
    if not frames:
        raise RgbtrackError(f"{data}: no instance of the trained objects visible enough (min_visib) in its scenes")
    poses, ms = {}, {}
    for k, m in nets["refiner"].items():
        t0 = time.perf_counter()
        poses[k] = ref_task.refine_poses(m, frames, renderer, seed, "cpu")
        ms[k] = (time.perf_counter() - t0) * 1000.0 / len(frames) / max(1, len(poses[k]) - 1)
    if args["contour"] == "1":  # the contour step alone from the same starts, and after the trained refiner
        start = poses["trained"][0]
        for colours in ("pose", "mask"):
            t0 = time.perf_counter()
            alone = contour_poses(frames, start, renderer, colours)
            name = f"contour alone ({colours} colours)"
            ms[name] = (time.perf_counter() - t0) * 1000.0 / len(frames)
            poses[name] = np.stack([start, alone])
        poses["trained + contour (pose colours)"] = np.stack(
            [start, contour_poses(frames, poses["trained"][-1], renderer, "pose")])
    if args["features"] == "1":  # the feature step alone, and after the trained refiner (then the contour step)
        start = poses["trained"][0]
        t0 = time.perf_counter()
        alone = feature_poses(frames, start, renderer)
        ms["features alone"] = (time.perf_counter() - t0) * 1000.0 / len(frames)
        poses["features alone"] = np.stack([start, alone])
        after = feature_poses(frames, poses["trained"][-1], renderer)
        poses["trained + features"] = np.stack([start, after])
        poses["trained + features + contour (pose colours)"] = np.stack(
            [start, contour_poses(frames, after, renderer, "pose")])
    errs = {k: pose_error_table(P, frames) for k, P in poses.items()}
    z_gt = np.array([f.T_gt[2, 3] for f in frames])
    result = {"data": str(data), "scenes": len(scenes), "cases": len(frames),
              "refiner": {k: ref_task.summary(e) for k, e in errs.items()},
              # a network's: per pair and iteration (crops, forward, solve); a step's: per pair, the whole step
              "refiner_ms_per_pair": {k: round(v, 1) for k, v in ms.items()},
              # the depth error, mm, after each iteration (0: the start): the axis RGB gets least right
              "refiner_depth_mm": {k: [round(float(np.abs(P[i, :, 2, 3] - z_gt).mean() * 1000.0), 1)
                                       for i in range(len(P))] for k, P in poses.items()},
              "refiner_by_distance": by_distance(poses["trained"], errs["trained"], frames),
              "scorer_groups": {k: sco_task.validate(m, frames, renderer, seed, "cpu")
                                for k, m in nets["scorer"].items()}}
    frames = load_val_frames(ds, inst, objects, int(args["n_score"])) if int(args["n_score"]) > 0 else []
    result["grid_cases"] = len(frames)
    if frames:
        refiner = PoseRefiner(nets["refiner"]["trained"], renderer, er.inputs)
        scorers = {k: PoseScorer(m, renderer, es.inputs) for k, m in nets["scorer"].items()}
        result["scorer_grid"] = scorer_table(refiner, scorers, frames, int(args["register_iterations"]), objects,
                                             args["grid_depth"])
    return result


# table rows: (label, the result's keys, the variants shown)
TABLE_ROWS = (("refiner ADD-S after {it} iterations / start", ("refiner", "adds_ratio"), ("trained", "untrained")),
              ("scorer: positive on top of a group", ("scorer_groups", "top1_within_deg"), ("trained", "untrained")),
              ("refined grid: top pick within 15 deg", ("scorer_grid", "within_15deg"),
               ("trained", "untrained", "oracle")))


def table(sets: dict, headers: dict, iterations: str) -> str:
    """The three-column table of the headline numbers, trained beside untrained."""
    rows: dict[str, dict[str, float]] = {}
    for label, (part, metric), variants in TABLE_ROWS:
        for w in variants:
            for key, r in sets.items():
                if part in r:
                    rows.setdefault(f"{label.format(it=iterations)}, {w}", {})[key] = r[part][w][metric]
    return three_column_table(rows, "train_results", headers)


def main(argv: list[str]) -> None:
    args = _args(argv)
    entries = load_bundle(args["bundle"], require=("refiner", "scorer"))
    data = Path(args["data"])
    cfg = entries["refiner"].provenance["config"]
    pool = training_pool(entries)
    manifest = read_gen_manifest(data)
    keys = [k for k in args["sets"].split(",") if k]
    unknown = [k for k in keys if k not in EVAL_SETS]
    if unknown:
        raise RgbtrackError(f"sets: unknown {unknown} (use {', '.join(EVAL_SETS)})")
    if not set(keys) - {"same_pool"}:
        raise RgbtrackError("sets: the same pool is shown only beside new_pool and/or other_renderer")
    # same pool: the training folder's own held-out scenes (the split training used)
    folders: dict[str, tuple[Path, list[int] | None, str]] = {}
    if "same_pool" in keys:
        rel = check_held_out(pool, data, "same_pool")
        _, val_scenes = split_scenes(BopDataset(data).scene_ids(), cfg["cache"]["val_fraction"])
        seed = manifest["seed"] if manifest else "?"
        folders["same_pool"] = (data, val_scenes, f"same pool (held-out scenes of {data.name}, seed {seed}"
                                                  + ("" if rel == "same pool" else f"; relation {rel}") + ")")
    others = [k for k in keys if k != "same_pool"]
    if others and manifest is None:
        raise RgbtrackError(f"{data}: no gen_data manifest, so no look-alike held-out folders can be made "
                            f"(give sets=same_pool, or a gen_data training folder)")
    root = Path(args["heldout"]) if args["heldout"] else data.with_name(f"{data.name}_heldout")
    for k in others:
        d = make_eval_set(k, pool, root, mode="train", n=int(args["n_heldout"]), gen_args=gen_args_like(manifest),
                          renderer=(args["other_renderer"] or None) if k == "other_renderer" else None)
        folders[k] = (d.path, None, d.header)
    renderer = recorded_renderer(cfg)
    er, es = entries["refiner"], entries["scorer"]
    nets = {"refiner": {"trained": er.build(), "untrained": _untrained(er)},
            "scorer": {"trained": es.build(), "untrained": _untrained(es)}}
    ref_task, _, _ = task_from_config(OmegaConf.create(cfg))
    ref_task.val_iterations = int(args["iterations"])
    if args["start"] in DISTRIBUTIONS:  # the default recipe's ranges of that distribution: bundles trained
        # otherwise compare on the same start poses
        node = compose("train", ["model=refiner", f"model.hypotheses.distribution={args['start']}"]).model.hypotheses
        ref_task.hypotheses = hypotheses_from_config(node)
    elif args["start"] != "bundle":
        raise RgbtrackError(f"start={args['start']}: use bundle (as the bundle trained) or one of {DISTRIBUTIONS}")
    # a scorer of grid groups validates on groups the bundle's own refiner refines
    sco_task, _, _ = task_from_config(OmegaConf.create(es.provenance["config"]), refiner=er)
    sets = {k: evaluate_set(path, scenes, nets, entries, (ref_task, sco_task), renderer, args)
            for k, (path, scenes, _) in folders.items()}
    headers = {k: h for k, (_, _, h) in folders.items()}
    result = {"bundle": args["bundle"], "train_pool": pool.to_json(), "headers": headers, "sets": sets,
              "table": table(sets, headers, args["iterations"])}
    print(json.dumps(result, indent=1))
    for k, r in sets.items():
        ref, g = r["refiner"], r["scorer_groups"]
        print(f"\n{headers[k]}: {r['cases']} cases from {r['scenes']} scenes of {r['data']}")
        print(f"refiner ADD-S after {args['iterations']} iterations: {ref['trained']['adds_ratio']:.1%} of the start "
              f"(untrained {ref['untrained']['adds_ratio']:.1%}); scorer picks the positive of a group: "
              f"{g['trained']['top1_within_deg']:.0%} (untrained {g['untrained']['top1_within_deg']:.0%})")
        for name, v in ref.items():
            if "contour" in name or "features" in name:
                print(f"  {name}: ADD-S {v['adds_ratio']:.1%} of the start; rotation {v['rot_deg/iter0']:.1f} -> "
                      f"{v['rot_deg/iter1']:.1f} deg, translation {v['trans_mm/iter0']:.1f} -> "
                      f"{v['trans_mm/iter1']:.1f} mm")
        for b in r["refiner_by_distance"]:
            print(f"  true depth {b['z_m'][0]:.2f}-{b['z_m'][1]:.2f} m ({b['cases']} cases): "
                  f"ADD-S {b['adds_mm_start']:.1f} -> {b['adds_mm_end']:.1f} mm ({b['adds_ratio']:.1%}), "
                  f"depth error {b['abs_dz_mm']:.1f} mm "
                  f"({b['abs_dz_percent_of_z']:.1f} % of the distance, mean signed {b['signed_dz_mm']:+.1f} mm)")
        if "scorer_grid" in r:
            s = r["scorer_grid"]
            print(f"scorer top pick among the refined grid within 15 deg: {s['trained']['within_15deg']:.0%} "
                  f"(untrained {s['untrained']['within_15deg']:.0%}, best available {s['oracle']['within_15deg']:.0%})")
    print(f"\nTraining pool: {pool.describe()} ({pool.source})\n\n{result['table']}", end="")
    if args["out"]:
        Path(args["out"]).parent.mkdir(parents=True, exist_ok=True)
        Path(args["out"]).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    with main_guard("train_results"):
        main(sys.argv[1:])
