"""The feature step: SIFT matches between the rendered and the observed crop, and RANSAC PnP."""

from __future__ import annotations

import numpy as np

from rgbtrack.data.bop import BopDataset
from rgbtrack.geometry.pose_error import adds
from rgbtrack.infer.features import FeatureRefiner

from .conftest import gt_centred
from .test_contour import _perturbed


def test_the_feature_step_corrects_perturbed_poses_of_the_textured_box(box_data, box_seq, box_object, estimator):
    """8 deg and 1.5 cm off, on the sequence's first 20 frames: the box's texture gives matches enough to
    move most poses closer; a frame without texture gives none, and the pose is left as it was."""
    rng = np.random.default_rng(0)
    pts = box_object.model_points()
    step = FeatureRefiner(estimator.renderer)
    ratios, inliers = [], []
    ds = BopDataset(box_data, "test")
    for i in range(0, 20, 2):
        frame = ds.read_frame(0, ds.im_ids(0)[i])
        T_gt = gt_centred(box_seq, box_object, i)
        T0 = _perturbed(T_gt, 8.0, 0.015, rng)
        out = step.refine(frame.rgb, frame.camera.K, 0, box_object.radius, T0)
        T = out.T_cam_obj
        ratios.append(adds(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts)
                      / adds(T0[:3, :3], T0[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts))
        inliers.append(out.inliers)
    print(np.round(ratios, 2), inliers)
    assert np.median(ratios) < 0.5 and sum(n > 0 for n in inliers) >= 5
    flat = np.full_like(frame.rgb, 128)
    out = step.refine(flat, frame.camera.K, 0, box_object.radius, T0)
    assert out.inliers == 0 and np.array_equal(out.T_cam_obj, T0)
