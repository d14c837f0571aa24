"""The contour step: its viewpoint model against real renders, and poses it corrects on gen_data's frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.data.bop import BopDataset
from rgbtrack.geometry.pose_error import adds
from rgbtrack.geometry.rotations import icosphere_views, view_rotation
from rgbtrack.geometry.se3 import make_T
from rgbtrack.infer.contour import ColorHistograms, ContourRefiner

from .conftest import gt_centred


@pytest.fixture(scope="module")
def contour_model(estimator):
    return estimator.contour_model(0, views=2, points=200)


def test_contour_points_lie_on_the_edge_of_the_rendered_silhouette(estimator, contour_model):
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    errs = []
    for d in icosphere_views(1)[::5]:  # views between the model's own
        T = make_T(Rotation.from_rotvec([0, 0, 0.7]).as_matrix() @ view_rotation(d), np.array([0.03, -0.02, 0.6]))
        sil = (estimator.renderer.render_poses(0, T[None], K, 640, 480).depth[0] > 0).astype(np.uint8)
        # signed distance to the silhouette's edge, half a pixel either side of it
        outside = cv2.distanceTransform(1 - sil, cv2.DIST_L2, 5) - 0.5
        inside = cv2.distanceTransform(sil, cv2.DIST_L2, 5) - 0.5
        v = contour_model.view(T)
        p = contour_model.points[v] @ T[:3, :3].T + T[:3, 3]
        uv = np.round(p[:, :2] / p[:, 2:] * 600 + [320, 240]).astype(int)
        errs.append(np.where(sil[uv[:, 1], uv[:, 0]] > 0, inside[uv[:, 1], uv[:, 0]], outside[uv[:, 1], uv[:, 0]]))
    errs = np.concatenate(errs)
    assert np.median(np.abs(errs)) < 1.0 and np.percentile(np.abs(errs), 90) < 3.0


def test_histograms_tell_the_object_from_its_background():
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[:] = (30, 90, 200)
    rgb[20:40, 30:50] = (220, 40, 20)
    mask = np.zeros((60, 80), bool)
    mask[20:40, 30:50] = True
    hist = ColorHistograms(bins=8)
    hist.update(rgb[mask], rgb[~mask], rate=0.2)  # the first update replaces the flat start
    p = hist.posterior(rgb)
    assert p[30, 40] > 0.99 and p[5, 5] < 0.01


def _perturbed(T: np.ndarray, deg: float, metres: float, rng) -> np.ndarray:
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(deg)).as_matrix() @ T[:3, :3]
    out[:3, 3] += shift / np.linalg.norm(shift) * metres
    return out


def test_the_contour_step_corrects_perturbed_poses_on_gen_data_frames(box_data, box_seq, box_object, contour_model):
    """8 deg and 1.5 cm off, on the sequence's first 20 frames (the box moving, before the occlusion): the
    contour step with histograms from the frame's visible mask (what a 2D tracker gives) and from the start
    pose's own silhouette."""
    rng = np.random.default_rng(0)
    pts = box_object.model_points()
    step = ContourRefiner()
    ratios = {"mask": [], "pose": []}
    ds = BopDataset(box_data, "test")
    for i in range(0, 20, 2):
        frame = ds.read_frame(0, ds.im_ids(0)[i])
        mask, rgb, K = frame.masks_visib[0], frame.rgb, frame.camera.K
        T_gt = gt_centred(box_seq, box_object, i)
        T0 = _perturbed(T_gt, 8.0, 0.015, rng)
        e0 = adds(T0[:3, :3], T0[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts)
        for key, m in (("mask", mask), ("pose", None)):
            T = step.refine(rgb, K, contour_model, T0, mask=m).T_cam_obj
            ratios[key].append(adds(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], pts) / e0)
    print({k: np.round(v, 2) for k, v in ratios.items()})
    assert np.mean(ratios["mask"]) < 0.45
    assert np.mean(ratios["pose"]) < 0.85


def test_a_pose_off_the_image_or_behind_the_camera_is_left_as_it_is(contour_model):
    rgb = np.full((120, 160, 3), 100, np.uint8)
    K = np.array([[200.0, 0, 80], [0, 200, 60], [0, 0, 1]])
    step = ContourRefiner()
    for t in ([5.0, 0.0, 0.5], [0.0, 0.0, -0.5]):  # far to the side; behind the camera
        T = make_T(np.eye(3), np.array(t))
        res = step.refine(rgb, K, contour_model, T)
        assert np.array_equal(res.T_cam_obj, T) and res.energy == float("inf") and res.histograms.empty
