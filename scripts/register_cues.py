"""What ranks registration's candidates best: each cue's top pick on held-out first frames.

    python scripts/register_cues.py [bundle=FILE] [data=data/box_sequences] [object_set=box] [n=20]
        [sets=new_pool,other_renderer] [scorer=FILE] [flow=FILE]

For the first frame of each of the first ``n`` sequences of each held-out set, the template matcher's
candidates (``Registrar.candidates``) are refined as the default registration refines them (the bundle's
refiner, ``register.first_iterations``), then ranked by each cue alone and by sums of standardised cues:

- ``scorer``: the bundle's scorer; ``scorer2``: another bundle's scorer (``scorer=FILE``, e.g. one trained
  on registration's candidates, ``model.hypotheses.source=templates``);
- ``iou``: the mask IoU of the candidates' renders (``Registrar.mask_ious``);
- ``energy``: the contour step's energy (lower is better), colour histograms read from the mask;
- ``flow``: the share of a flow head's correspondences with confidence >= 0.9 (``flow=FILE``, a bundle with a
  flow-head refiner), GoTrack's ranking with no scoring network.

Per set and ranking: how often the top pick is within 15 deg (symmetry-aware) and within 0.1 d (ADD-S),
before the feature and contour steps; ``oracle``: any candidate. The ground truth scores only.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from rgbtrack.cli import SHIPPED_BUNDLE, compose, split_keys
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.layouts import GEN_PATHS
from rgbtrack.errors import main_guard
from rgbtrack.eval.heldout import make_sequence_sets
from rgbtrack.geometry.flow import subsample
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.build import build_estimator, registrar
from rgbtrack.infer.contour import ColorHistograms, ContourRefiner
from rgbtrack.infer.estimator import Observation
from rgbtrack.infer.sources import open_input
from rgbtrack.models.bundle import load_bundle
from rgbtrack.models.predictors import PoseRefiner, PoseScorer
from rgbtrack.models.refiner import FLOW_STRIDE
from rgbtrack.train.perturb import symmetric_rotation_error

COMBOS = {  # name: {cue: weight}, each cue standardised over the candidates
    "scorer + 0.5 iou (default)": {"scorer": 1.0, "iou": 0.5},
    "scorer + 0.5 iou + 0.5 energy": {"scorer": 1.0, "iou": 0.5, "energy": 0.5},
    "scorer + 0.5 iou + 0.5 flow": {"scorer": 1.0, "iou": 0.5, "flow": 0.5},
    "iou + energy": {"iou": 1.0, "energy": 1.0},
    "scorer2 + 0.5 iou": {"scorer2": 1.0, "iou": 0.5},
}


def standardised(x: np.ndarray) -> np.ndarray:
    x = np.where(np.isfinite(x), x, np.nanmin(np.where(np.isfinite(x), x, np.nan)) if np.isfinite(x).any() else 0)
    return (x - x.mean()) / (x.std() + 1e-9)


def flow_share(flow: PoseRefiner, target) -> np.ndarray:
    """(N,) the share of each hypothesis' rendered pixels whose flow confidence is >= 0.9."""
    A, B, _ = flow.crop_inputs(target)
    with torch.no_grad():
        out = flow.model(A, B)
    n = len(A)
    conf = torch.sigmoid(out.conf.float()).cpu().numpy().reshape(n, -1)
    rendered = np.abs(subsample(A[:, 3:6].float(), FLOW_STRIDE).cpu().numpy().reshape(n, 3, -1)).sum(1) > 0
    return ((conf >= 0.9) & rendered).sum(1) / np.maximum(rendered.sum(1), 1)


def main(argv: list[str]) -> None:
    args, overrides = split_keys(argv, {"bundle": str(SHIPPED_BUNDLE), "data": "data/box_sequences", "n": "20",
                                        "sets": "new_pool,other_renderer", "object_set": "box", "scorer": "",
                                        "flow": ""})
    n = int(args["n"])
    _, sets = make_sequence_sets(args["sets"], args["bundle"], Path(args["data"]), n=n,
                                 object_set=args["object_set"])
    est = reg = None
    hits: dict[tuple[str, str], list[tuple[bool, bool]]] = {}
    for data in sets:
        for sd in sorted(p for p in (data.path / GEN_PATHS["sequences"]).iterdir() if not p.name.startswith("."))[:n]:
            inp = open_input(sd, units="m")
            if est is None:
                cfg = compose("track", [f"seq={sd}", f"bundle={args['bundle']}", "out=unused", *overrides])
                est, contour = build_estimator(cfg, inp.objects), ContourRefiner()
                reg = registrar(cfg, est)
                model = est.contour_model(0, contour.settings.views, contour.settings.points)
                obj, pts = est.objects[0], est.objects[0].model_points()
                more = {}
                if args["scorer"]:
                    e = load_bundle(args["scorer"], require=("scorer",))["scorer"]
                    more["scorer2"] = PoseScorer(e.build(), est.renderer, e.inputs)
                flow = None
                if args["flow"]:
                    e = load_bundle(args["flow"], require=("refiner",))["refiner"]
                    flow = PoseRefiner(e.build(), est.renderer, e.inputs)
            G = obj.to_centred(DemoSequence(sd).gt_pose(0))
            obs = Observation(inp.rgb(0), inp.K, mask=inp.first_mask, source=str(sd))
            T = est.refine(obs, 0, reg.candidates(obs, 0).T_cam_obj, reg.settings.first_iterations)
            cues = {"scorer": est.score(obs, 0, T), "iou": reg.mask_ious(obs, 0, T)}
            for k, sc in more.items():
                cues[k] = sc.score(est.target(obs, 0, T))
            hist = ColorHistograms(contour.settings.bins)
            contour.update_histograms(hist, obs.rgb, obs.K, model, T[0], mask=obs.mask)
            cues["energy"] = -np.array([contour.energy(obs.rgb, obs.K, model, Ti, 2.0, hist) for Ti in T])
            if flow is not None:
                cues["flow"] = flow_share(flow, est.target(obs, 0, T))
            rankings = dict(cues)
            for name, w in COMBOS.items():
                if set(w) <= set(cues):
                    rankings[name] = sum(v * standardised(cues[k]) for k, v in w.items())
            rot = np.rad2deg(symmetric_rotation_error(T[:, :3, :3], G[:3, :3], obj.symmetries))
            err = np.array([adds(x[:3, :3], x[:3, 3], G[:3, :3], G[:3, 3], pts) for x in T]) / obj.diameter
            for name, v in rankings.items():
                i = int(np.argmax(v))
                hits.setdefault((data.key, name), []).append((rot[i] < 15, err[i] < 0.1))
            hits.setdefault((data.key, "oracle"), []).append((rot.min() < 15, err.min() < 0.1))
    print(f"{'set':16s} {'ranking':32s} within 15 deg  within 0.1 d   (top pick among the refined candidates)")
    for (key, name), v in hits.items():
        v = np.array(v)
        print(f"{key:16s} {name:32s} {v[:, 0].mean():13.2f} {v[:, 1].mean():12.2f}")


if __name__ == "__main__":
    with main_guard("register_cues"):
        main(sys.argv[1:])
