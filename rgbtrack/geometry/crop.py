"""Object-centred crop windows (FoundationPose "box_3d") and warping images into them.

Boxes are [x0, y0, x1, y1] in continuous pixel coordinates with pixel centres at integers: the
slice ``image[r0:r1, c0:c1]`` is the box [c0 - 0.5, r0 - 0.5, c1 - 0.5, r1 - 0.5].
"""

import kornia
import numpy as np
import torch

from rgbtrack.geometry.camera import project_points
from rgbtrack.geometry.se3 import _like, _zeros, check_shape

# Centre, then +-x and +-y of the camera frame: offsets that, scaled by the radius, span the crop.
_BOX_OFFSETS = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=np.float64)


def box_3d(K, t_cam, radius):
    """Square crop box around a 3D sphere, as FoundationPose's compute_crop_window_tf_batch("box_3d").

    K: (..., 3, 3), t_cam: (..., 3) sphere centre in the camera frame (metres), radius: float or (...)
    metres, typically mesh_diameter * crop_ratio / 2 -> box: (..., 4) [x0, y0, x1, y1] pixels.
    The half-size is the largest pixel offset of the centre +- radius along camera x and y; it bounds
    the sphere's cross-section parallel to the image, not its full silhouette (slightly larger up close).
    """
    K = check_shape(K, (..., 3, 3), "K")
    t_cam = check_shape(t_cam, (..., 3), "t_cam")
    radius = _like(radius, t_cam)
    pts = t_cam[..., None, :] + radius[..., None, None] * _like(_BOX_OFFSETS, t_cam)
    uv = project_points(pts, K)
    centre = uv[..., 0, :]
    xp = torch if isinstance(uv, torch.Tensor) else np
    half = xp.amax(abs(uv - centre[..., None, :]), (-2, -1))
    return xp.stack(
        [centre[..., 0] - half, centre[..., 1] - half, centre[..., 0] + half, centre[..., 1] + half], -1
    )


def crop_window(box, out_size):
    """Affine map from full-image pixels to the pixels of an ``out_size`` crop of ``box``.

    box: (..., 4) [x0, y0, x1, y1], out_size: (H, W) -> A: (..., 3, 3), uv_crop = A @ (u, v, 1).
    Box edges map to crop edges, so crop pixel j has its centre at x0 + (j + 0.5) * (x1 - x0) / W.
    """
    box = check_shape(box, (..., 4), "box")
    out_h, out_w = out_size
    sx = out_w / (box[..., 2] - box[..., 0])
    sy = out_h / (box[..., 3] - box[..., 1])
    A = _zeros(box.shape[:-1] + (3, 3), box)
    A[..., 0, 0] = sx
    A[..., 0, 2] = -box[..., 0] * sx - 0.5
    A[..., 1, 1] = sy
    A[..., 1, 2] = -box[..., 1] * sy - 0.5
    A[..., 2, 2] = 1.0
    return A


def crop_K(K, A):
    """Intrinsics of the crop: projecting with ``A @ K`` equals applying A to full-image pixels.

    K: (..., 3, 3), A: (..., 3, 3) from crop_window -> (..., 3, 3).
    """
    return check_shape(A, (..., 3, 3), "A") @ check_shape(K, (..., 3, 3), "K")


def warp_to_crop(image, A, out_size, mode="bilinear"):
    """Resample full images into crops; pixels outside the image become 0.

    image: (B, C, H, W) torch, or (1, C, H, W): one image cut by all B windows; A: (B, 3, 3) from
    crop_window, out_size: (H_out, W_out), mode: "bilinear" | "nearest" -> (B, C, H_out, W_out) with image's
    dtype. Integer/bool images (masks, ids) are sampled in float32 and rounded back, exact for values below
    2**24.
    """
    image = check_shape(image, ("B", "C", "H", "W"), "image")
    A = check_shape(A, (image.shape[0] if image.shape[0] > 1 else "B", 3, 3), "A")
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f'mode must be "bilinear" or "nearest", got {mode!r}')
    # one image is converted once and shared by the windows (a view, not B copies)
    src = (image if image.is_floating_point() else image.float()).expand(A.shape[0], -1, -1, -1)
    # align_corners=True makes kornia's normalised grid treat integer pixel coordinates as pixel centres,
    # which is the convention A is written in.
    out = kornia.geometry.transform.warp_perspective(
        src,
        torch.as_tensor(A, dtype=src.dtype, device=src.device),
        tuple(out_size),
        mode=mode,
        align_corners=True,
    )
    return out if image.is_floating_point() else out.round().to(image.dtype)
