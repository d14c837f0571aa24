"""BOP19 average recall of a BOP results CSV against a BOP dataset split (bop_toolkit's protocol, simplified
to one estimate per ground-truth instance: the best-scored estimate of that object in that image).

The CSV is BOP's: ``scene_id,im_id,obj_id,score,R,t,time`` with R row-major and t in millimetres (what
``rgbtrack.track`` writes). Every ground-truth instance at least 10 % visible in the images the CSV
names is a target; one without an estimate fails every threshold.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgbtrack.data.bop import MM_PER_M, BopDataset
from rgbtrack.eval.metrics import BOP19_VSD_DELTA, BOP19_VSD_TAUS, bop19_ar
from rgbtrack.eval.pose_error import mspd, mssd, vsd_render
from rgbtrack.train.samples import object_symmetries

MIN_VISIB = 0.1  # BOP19 targets: instances at least 10 % visible


class BopResultsError(ValueError):
    """A results file that cannot be read; the one-line message names the file and the row."""


@dataclass
class Estimate:
    """score, R (3, 3), t (3,) metres."""

    score: float
    R: np.ndarray
    t: np.ndarray


def read_bop_results(path: str | Path) -> dict[tuple[int, int, int], Estimate]:
    """{(scene_id, im_id, obj_id): best-scored estimate} from a BOP results CSV."""
    path = Path(path)
    if not path.is_file():
        raise BopResultsError(f"{path}: results file not found")
    best: dict[tuple[int, int, int], Estimate] = {}
    with path.open() as f:
        for n, row in enumerate(csv.DictReader(f), start=2):
            try:
                key = (int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"]))
                est = Estimate(float(row["score"]), np.array(row["R"].split(), float).reshape(3, 3),
                               np.array(row["t"].split(), float) / MM_PER_M)
            except (KeyError, ValueError, TypeError, AttributeError) as e:
                raise BopResultsError(f"{path}: row {n} is not a BOP result ({type(e).__name__}: {e})") from None
            if key not in best or est.score > best[key].score:
                best[key] = est
    if not best:
        raise BopResultsError(f"{path}: no results")
    return best


def evaluate_bop(results: str | Path, dataset: str | Path, split: str = "test", renderer="mujoco") -> dict:
    """BOP19 AR (VSD, MSSD, MSPD) of ``results`` on the images it names -> {ar, ar_vsd, ar_mssd, ar_mspd,
    targets, missing}; ``renderer``: a backend name or a Renderer (its meshes are replaced)."""
    from rgbtrack.render import make_renderer
    from rgbtrack.train.samples import load_dataset_objects

    est = read_bop_results(results)
    ds = BopDataset(dataset, split)
    objects = load_dataset_objects(Path(dataset))
    syms = object_symmetries(ds)
    ids = sorted(objects)
    r = make_renderer(renderer) if isinstance(renderer, str) else renderer
    r.set_meshes([objects[i].mesh for i in ids])
    vsd_e, mssd_e, mspd_e, diam, width = [], [], [], [], None
    missing = 0
    for scene_id, im_id in sorted({(s, i) for s, i, _ in est}):
        frame = ds.read_frame(scene_id, im_id)
        width = frame.rgb.shape[1]
        for gt, info in zip(frame.gts, frame.infos, strict=True):
            if info.visib_fract < MIN_VISIB:
                continue
            obj = objects[gt.obj_id]
            pts = np.asarray(obj.mesh.vertices) + obj.offset  # the dataset model's frame, like the poses
            R_gt, t_gt = gt.T_cam_obj[:3, :3], gt.T_cam_obj[:3, 3]
            e = est.get((scene_id, im_id, gt.obj_id))
            diam.append(obj.diameter)
            if e is None:
                missing += 1
                vsd_e.append(np.ones(len(BOP19_VSD_TAUS)))
                mssd_e.append(np.inf)
                mspd_e.append(np.inf)
                continue
            # The renderer holds the mesh recentred by obj.offset: move both poses to that frame.
            vsd_e.append(vsd_render(r, ids.index(gt.obj_id), e.R, e.t + e.R @ obj.offset, R_gt,
                                    t_gt + R_gt @ obj.offset, frame.depth, frame.camera.K, BOP19_VSD_DELTA,
                                    BOP19_VSD_TAUS, obj.diameter))
            mssd_e.append(mssd(e.R, e.t, R_gt, t_gt, pts, syms[gt.obj_id]))
            mspd_e.append(mspd(e.R, e.t, R_gt, t_gt, frame.camera.K, pts, syms[gt.obj_id]))
    out = bop19_ar(np.array(vsd_e), np.array(mssd_e), np.array(mspd_e), np.array(diam), width)
    return {**{k: float(v) for k, v in out.items()}, "targets": len(diam), "missing": missing}
