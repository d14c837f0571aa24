"""Geometry for RGB-only 6D pose: SE(3), cameras, crops, masks, rotation grids and object
symmetries.

Conventions: metres and radians, OpenCV camera (x right, y down, z forward), ``T_cam_obj`` maps
object points to camera points, pixel centres at integer coordinates.
"""

from rgbtrack.geometry.camera import Intrinsics, backproject, project_points
from rgbtrack.geometry.crop import box_3d, crop_K, crop_window, warp_to_crop
from rgbtrack.geometry.masks import mask_box, true_runs
from rgbtrack.geometry.rotations import (
    cluster_rotations,
    icosphere_views,
    rotation_grid,
    view_rotation,
)
from rgbtrack.geometry.se3 import (
    axis_angle_to_matrix,
    check_shape,
    inv_T,
    make_T,
    matrix_to_axis_angle,
    rotation_6d_to_matrix,
    rotation_angle,
    transform_points,
)
from rgbtrack.geometry.symmetry import symmetry_transforms

__all__ = [
    "Intrinsics",
    "axis_angle_to_matrix",
    "backproject",
    "box_3d",
    "check_shape",
    "cluster_rotations",
    "crop_K",
    "crop_window",
    "icosphere_views",
    "inv_T",
    "make_T",
    "mask_box",
    "matrix_to_axis_angle",
    "project_points",
    "rotation_6d_to_matrix",
    "rotation_angle",
    "rotation_grid",
    "symmetry_transforms",
    "transform_points",
    "true_runs",
    "view_rotation",
    "warp_to_crop",
]
