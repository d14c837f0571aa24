"""A pose step from image features (issue 25 item 4): keypoints matched between the rendered and the observed
crop, lifted to 3D by the rendered depth, and a RANSAC PnP.

It needs texture, not training: SIFT keypoints of the mesh rendered at the hypothesis are matched (ratio test)
to those of the observed image cut by the same window, and each rendered keypoint's depth gives its object
point, so a match is a 2D-3D correspondence in the observed crop. ``cv2.solvePnPRansac`` from the hypothesis
solves the pose; too few inliers, or a jump beyond what a local step may move, leave the pose as it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import cv2
import numpy as np

from rgbtrack.config import Configurable
from rgbtrack.geometry.camera import backproject
from rgbtrack.geometry.se3 import inv_T, make_T, rotation_angle, transform_points
from rgbtrack.models.crops import crop_pairs


@dataclass(frozen=True)
class FeatureSettings(Configurable):
    """The feature step's settings (``features`` in conf/track.yaml, where the defaults and their meaning are).

    use: run it in the tracker; crop_size: side of the crops the features are found in (the object spans
    about 1/crop_ratio of it); ratio: Lowe's ratio test; reproj_px: RANSAC's inlier threshold in crop pixels;
    min_inliers: fewer leave the pose unchanged; max_rot_deg, max_shift (in object radii): a solve that moves
    the pose further is refused (a wrong solution from a few repeated-texture matches); iterations:
    render-and-match rounds."""

    CONF: ClassVar[tuple[str, str]] = ("track.yaml", "features")

    use: bool
    crop_size: int
    crop_ratio: float
    ratio: float
    reproj_px: float
    min_inliers: int
    max_rot_deg: float
    max_shift: float
    iterations: int


@dataclass
class FeatureResult:
    """T_cam_obj (4, 4): the pose after the step; inliers: PnP inliers of the last round (0: no update)."""

    T_cam_obj: np.ndarray
    inliers: int


class FeatureRefiner:
    """Pose updates from SIFT matches between the rendered and the observed crop.

    renderer: holds the mesh as ``mesh_id``; the poses are of the mesh the renderer draws."""

    def __init__(self, renderer, settings: FeatureSettings | None = None):
        self.renderer = renderer
        self.settings = settings or FeatureSettings.from_config()
        self.sift = cv2.SIFT_create()
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)

    def _correspondences(self, rgb_A, depth_A, rgb_B, K_crop, T_cam_obj):
        """Object points (M, 3) and their observed crop pixels (M, 2) from the ratio-tested matches."""
        on_object = (depth_A > 0).astype(np.uint8)
        kp_A, des_A = self.sift.detectAndCompute(cv2.cvtColor(rgb_A, cv2.COLOR_RGB2GRAY), on_object)
        kp_B, des_B = self.sift.detectAndCompute(cv2.cvtColor(rgb_B, cv2.COLOR_RGB2GRAY), None)
        if des_A is None or des_B is None or len(kp_A) < 2 or len(kp_B) < 2:
            return np.zeros((0, 3)), np.zeros((0, 2))
        pairs = [m for m in self.matcher.knnMatch(des_A, des_B, k=2)
                 if len(m) == 2 and m[0].distance < self.settings.ratio * m[1].distance]
        uv_A = np.array([kp_A[m[0].queryIdx].pt for m in pairs], np.float64).reshape(-1, 2)
        uv_B = np.array([kp_B[m[0].trainIdx].pt for m in pairs], np.float64).reshape(-1, 2)
        s = depth_A.shape[0]
        ij = np.clip(np.round(uv_A).astype(int), 0, s - 1)
        z = depth_A[ij[:, 1], ij[:, 0]].astype(np.float64)
        ok = z > 0
        X_cam = backproject(uv_A[ok], z[ok], K_crop.astype(np.float64))
        return transform_points(inv_T(T_cam_obj), X_cam), uv_B[ok]

    def refine(self, rgb: np.ndarray, K: np.ndarray, mesh_id: int, radius: float,
               T_cam_obj: np.ndarray) -> FeatureResult:
        """rgb (H, W, 3) uint8, K (3, 3), the mesh's radius (metres), T_cam_obj (4, 4) the start pose."""
        st = self.settings
        T = np.asarray(T_cam_obj, np.float64).copy()
        inliers = 0
        for _ in range(st.iterations):
            if T[2, 3] <= 0:
                break
            p = crop_pairs(self.renderer, mesh_id, rgb, None, K, T[None], radius, st.crop_ratio, st.crop_size)
            X, uv = self._correspondences(p.rgb_A[0], p.depth_A[0], p.rgb_B[0], p.K_crop[0], T)
            if len(X) < st.min_inliers:
                break
            rvec, _ = cv2.Rodrigues(T[:3, :3])
            ok, rvec, tvec, idx = cv2.solvePnPRansac(
                X, uv, p.K_crop[0].astype(np.float64), None, rvec, T[:3, 3].copy(), useExtrinsicGuess=True,
                iterationsCount=200, reprojectionError=st.reproj_px, flags=cv2.SOLVEPNP_ITERATIVE)
            if not ok or idx is None or len(idx) < st.min_inliers or tvec[2, 0] <= 0:
                break
            T_new = make_T(cv2.Rodrigues(rvec)[0], tvec[:, 0])
            if (rotation_angle(T_new[:3, :3], T[:3, :3]) > np.deg2rad(st.max_rot_deg)
                    or np.linalg.norm(T_new[:3, 3] - T[:3, 3]) > st.max_shift * radius):
                break
            inliers, T = len(idx), T_new
        return FeatureResult(T_cam_obj=T, inliers=inliers)
