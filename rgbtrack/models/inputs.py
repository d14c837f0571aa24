"""Network inputs from crops: RGB in [0, 1] and FoundationPose's normalised xyz maps.

xyz maps are camera-frame points relative to the hypothesis centre in units of the crop radius. Pixels
without usable depth are 0, the same value as a point exactly at the centre (a channel telling the two
apart measured worse, docs/training.md#measured-choices).
"""

import torch

from rgbtrack.geometry.camera import backproject
from rgbtrack.geometry.se3 import check_shape

IN_CHANNELS = 6  # each crop's network input: RGB, then xyz


def xyz_map(depth, K_crop, t_center, radius, min_depth: float):
    """Normalised xyz map of a crop, FoundationPose's geometric input.

    depth: (N, S, S) metres, K_crop: (N, 3, 3) crop intrinsics, t_center: (N, 3) hypothesis translation
    (metres, camera frame), radius: (N,) or float metres -> (N, 3, S, S) float32 = (xyz - t_center) / radius,
    0 where depth < min_depth or any |component| >= 2.
    """
    depth = torch.as_tensor(check_shape(depth, ("N", "H", "W"), "depth"), dtype=torch.float32)
    n, h, w = depth.shape
    device = depth.device
    K_crop = torch.as_tensor(check_shape(K_crop, (n, 3, 3), "K_crop"), dtype=torch.float32, device=device)
    t_center = torch.as_tensor(check_shape(t_center, (n, 3), "t_center"), dtype=torch.float32, device=device)
    radius = torch.as_tensor(radius, dtype=torch.float32, device=device).reshape(-1, 1, 1, 1)
    rows, cols = torch.meshgrid(
        torch.arange(h, dtype=torch.float32, device=device),
        torch.arange(w, dtype=torch.float32, device=device),
        indexing="ij",
    )
    uv = torch.stack([cols, rows], -1).reshape(-1, 2)  # crop pixel (row i, col j) sits at (u, v) = (j, i)
    # the rays at depth 1, channels first, then scaled by depth: one layout change on the rays, not on xyz
    rays = backproject(uv, torch.ones(h * w, device=device), K_crop).transpose(1, 2).reshape(n, 3, h, w)
    xyz = (rays * depth[:, None] - t_center[:, :, None, None]) / radius
    # Comparisons with NaN are False, so NaN or infinite depth counts as missing too.
    valid = (depth >= min_depth) & (xyz.abs() < 2).all(1)
    return torch.where(valid[:, None], xyz, torch.zeros((), device=device))


def _rgb(rgb, device):
    """(N, S, S, 3) uint8 or (N, 3, S, S) float in [0, 1] -> (N, 3, S, S) float32 on ``device``."""
    rgb = torch.as_tensor(rgb, device=device)
    if rgb.dtype == torch.uint8:
        return check_shape(rgb, ("N", "H", "W", 3), "uint8 rgb").permute(0, 3, 1, 2).float() / 255.0
    return check_shape(rgb, ("N", 3, "H", "W"), "float rgb").float()


def pair_inputs(
    rgb_A,
    depth_A,
    rgb_B,
    depth_B,
    K_crop,
    t_center,
    radius,
    min_depth: float = 0.001,
):
    """Network inputs for crop pairs (A rendered at the hypothesis, B observed), numpy or torch.

    rgb_A, rgb_B: (N, S, S, 3) uint8 or (N, 3, S, S) float in [0, 1]; depth_A: (N, S, S) metres;
    depth_B: (N, S, S) metres or None for RGB-only (B's xyz channels exactly 0); K_crop: (N, 3, 3) shared
    by both crops; t_center: (N, 3); radius: (N,) or float -> A, B: (N, 6, S, S) float32 (RGB then xyz), on rgb_A's
    device (CPU for numpy).
    """
    device = rgb_A.device if isinstance(rgb_A, torch.Tensor) else None
    rgb_A, rgb_B = _rgb(rgb_A, device), _rgb(rgb_B, device)
    n, _, h, w = rgb_A.shape
    check_shape(rgb_B, tuple(rgb_A.shape), "rgb_B")
    depth_A = check_shape(torch.as_tensor(depth_A, device=device), (n, h, w), "depth_A")
    xyz_A = xyz_map(depth_A, K_crop, t_center, radius, min_depth)
    if depth_B is None:
        xyz_B = torch.zeros_like(xyz_A)
    else:
        depth_B = check_shape(torch.as_tensor(depth_B, device=device), (n, h, w), "depth_B")
        xyz_B = xyz_map(depth_B, K_crop, t_center, radius, min_depth)
    return torch.cat([rgb_A, xyz_A], 1), torch.cat([rgb_B, xyz_B], 1)
