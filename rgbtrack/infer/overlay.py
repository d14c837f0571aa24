"""Pose overlays: the mesh's 3D bounding box and axes drawn over a frame, with the tracker state."""

from __future__ import annotations

import cv2
import numpy as np

from rgbtrack.geometry.camera import project_points
from rgbtrack.geometry.se3 import transform_points

_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
STATE_COLOURS = {"tracking": (0, 200, 0), "recovering": (255, 160, 0), "lost": (230, 0, 0)}


def box_corners(bounds: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box given as bounds (2, 3) [min, max]."""
    b = np.asarray(bounds, np.float64)
    return np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def draw_pose(rgb: np.ndarray, T_cam_obj: np.ndarray, K: np.ndarray, bounds: np.ndarray,
              state: str = "tracking", text: str = "", text_row: int = 0) -> np.ndarray:
    """Copy of rgb (H, W, 3) uint8 with the box (bounds (2, 3) in the object frame, metres) and the
    object's x/y/z axes (red/green/blue) at pose T_cam_obj (4, 4); the box is coloured by ``state``;
    ``text`` goes on line ``text_row`` (one per object when several are drawn)."""
    img = np.ascontiguousarray(rgb.copy())
    if T_cam_obj[2, 3] <= 0:
        return img
    corners = transform_points(T_cam_obj, box_corners(bounds))
    if np.all(corners[:, 2] > 1e-3):
        uv = project_points(corners, K).round().astype(int)
        for a, b in _EDGES:
            cv2.line(img, tuple(uv[a]), tuple(uv[b]), STATE_COLOURS.get(state, (255, 255, 255)), 2, cv2.LINE_AA)
    size = 0.5 * float(np.max(np.asarray(bounds)[1] - np.asarray(bounds)[0]))
    axes = transform_points(T_cam_obj, np.vstack([np.zeros(3), np.eye(3) * size]))
    if np.all(axes[:, 2] > 1e-3):
        uv = project_points(axes, K).round().astype(int)
        for k, colour in enumerate([(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
            cv2.line(img, tuple(uv[0]), tuple(uv[k + 1]), colour, 2, cv2.LINE_AA)
    if text:
        cv2.putText(img, text, (8, 22 + 24 * text_row), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    STATE_COLOURS.get(state, (255, 255, 255)), 2, cv2.LINE_AA)
    return img
