"""The shipped flow-head refiner against doing nothing, on held-out frames (the tests' seed-2 sequence)."""

from __future__ import annotations

import numpy as np

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.data.bop import BopDataset
from rgbtrack.geometry.pose_error import adds
from rgbtrack.models.bundle import build_net, load_bundle
from rgbtrack.models.predictors import CropTarget, PoseRefiner
from rgbtrack.train.perturb import perturb_poses

from .conftest import gt_centred

FLOW_REFINER = SHIPPED_BUNDLE  # its refiner is the flow head (rgbtrack/assets/bundles/box_cpu.pt)


def test_one_flow_refiner_iteration_beats_doing_nothing_on_held_out_frames(box_data, box_seq, box_object, estimator):
    """From the training start distribution (up to 20 deg and 2, 2, 5 cm), one iteration leaves less than 0.8
    of the start ADD-S, where doing nothing leaves 1 and untrained weights (no confident match) leave 1."""
    entry = load_bundle(FLOW_REFINER, require=("refiner",))["refiner"]
    assert entry.net["head"] == "flow"
    trained = PoseRefiner(entry.build(), estimator.renderer, entry.inputs)
    untrained = PoseRefiner(build_net("refiner", entry.net).eval(), estimator.renderer, entry.inputs)
    ds = BopDataset(box_data, "test")
    ims = ds.im_ids(0)
    rng = np.random.default_rng(0)
    pts = box_object.model_points()
    err = {"start": [], "trained": [], "untrained": []}
    for i in [*range(0, 18), *range(26, 34)]:  # the frames before and after the full occlusion
        frame = ds.read_frame(0, ims[i])
        T_gt = gt_centred(box_seq, box_object, i)
        T0 = perturb_poses(T_gt[None], rng, (0.02, 0.02, 0.05), np.deg2rad(20.0))
        target = CropTarget(frame.rgb, frame.camera.K, None, 0, box_object.radius, T0)
        for name, T in (("start", T0[0]), *((n, r.refine([target], 1)[0][0])
                                            for n, r in (("trained", trained), ("untrained", untrained)))):
            err[name].append(adds(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts))
    ratio = {k: float(np.mean(v) / np.mean(err["start"])) for k, v in err.items()}
    print(ratio)
    assert ratio["trained"] < 0.8 and ratio["untrained"] > 0.95, ratio
