"""BOP19 average recall of a BOP results CSV against a BOP dataset split (bop_toolkit's protocol, simplified
to one estimate per ground-truth instance: the best-scored estimate of that object in that image).

The CSV is BOP's: ``scene_id,im_id,obj_id,score,R,t,time`` with R row-major and t in millimetres (what
``rgbtrack.track`` writes). Every ground-truth instance at least 10 % visible in the images the CSV
names is a target; one without an estimate fails every threshold. MSSD and MSPD are taken over the
object's seeded area-uniform surface sample (``ObjectModel.model_points_user``, as every rgbtrack pose
error), where bop_toolkit takes the model's vertices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import BopResult, read_bop_results
from rgbtrack.data.objects import load_dataset_objects
from rgbtrack.eval.metrics import BOP19_VSD_DELTA, BOP19_VSD_TAUS, bop19_ar
from rgbtrack.geometry.pose_error import mspd, mssd, vsd_render
from rgbtrack.geometry.se3 import make_T
from rgbtrack.render import make_renderer

MIN_VISIB = 0.1  # BOP19 targets: instances at least 10 % visible


def best_estimates(results: list[BopResult]) -> dict[tuple[int, int, int], BopResult]:
    """{(scene_id, im_id, obj_id): the best-scored result} (one estimate per ground-truth instance)."""
    best: dict[tuple[int, int, int], BopResult] = {}
    for r in results:
        key = (r.scene_id, r.im_id, r.obj_id)
        if key not in best or r.score > best[key].score:
            best[key] = r
    return best


def evaluate_bop(results: str | Path, dataset: str | Path, split: str = "test", renderer="mujoco") -> dict:
    """BOP19 AR (VSD, MSSD, MSPD) of ``results`` on the images it names -> {ar, ar_vsd, ar_mssd, ar_mspd,
    targets, missing}; ``renderer``: a backend name or a Renderer (its meshes are replaced)."""
    est = best_estimates(read_bop_results(results))
    ds = BopDataset(dataset, split)
    objects = load_dataset_objects(Path(dataset), split)
    r = make_renderer(renderer) if isinstance(renderer, str) else renderer
    r.set_meshes(objects.meshes)
    vsd_e, mssd_e, mspd_e, diam, width = [], [], [], [], None
    missing = 0
    for scene_id, im_id in sorted({(s, i) for s, i, _ in est}):
        frame = ds.read_frame(scene_id, im_id)
        width = frame.rgb.shape[1]
        for gt, info in zip(frame.gts, frame.infos, strict=True):
            if info.visib_fract < MIN_VISIB:
                continue
            obj = objects[gt.obj_id]
            pts, syms = obj.model_points_user(), obj.symmetries_user  # the dataset model's frame, like the poses
            R_gt, t_gt = gt.T_cam_obj[:3, :3], gt.T_cam_obj[:3, 3]
            e = est.get((scene_id, im_id, gt.obj_id))
            diam.append(obj.diameter)
            if e is None:
                missing += 1
                vsd_e.append(np.ones(len(BOP19_VSD_TAUS)))
                mssd_e.append(np.inf)
                mspd_e.append(np.inf)
                continue
            # The renderer holds the centred mesh: both poses move to that frame.
            T_e = obj.to_centred(make_T(e.R, e.t))
            T_g = obj.to_centred(gt.T_cam_obj)
            vsd_e.append(vsd_render(r, objects.index(gt.obj_id), T_e[:3, :3], T_e[:3, 3], T_g[:3, :3], T_g[:3, 3],
                                    frame.depth, frame.camera.K, BOP19_VSD_DELTA, BOP19_VSD_TAUS, obj.diameter))
            mssd_e.append(mssd(e.R, e.t, R_gt, t_gt, pts, syms))
            mspd_e.append(mspd(e.R, e.t, R_gt, t_gt, frame.camera.K, pts, syms))
    out = bop19_ar(np.array(vsd_e), np.array(mssd_e), np.array(mspd_e), np.array(diam), width)
    return {**{k: float(v) for k, v in out.items()}, "targets": len(diam), "missing": missing}
