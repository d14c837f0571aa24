"""The mask-area depth cue: how far away the object is, from how large its mask is.

A silhouette's area falls as 1/d^2 with the distance d, so a mask that is the object's whole silhouette
and a pose rendered at distance d with area A_render put the object at d * sqrt(A_render / A_mask). The cue
is only as good as the mask: one cut by the image border or by an occluder says the object is farther than it
is. ``AreaDepthCue`` keeps the last trusted log(A_mask / A_render) and refuses a mask whose ratio moved faster
than a depth error can (an occluder entering, or the 2D tracker losing part of the object).
"""

from __future__ import annotations

import numpy as np

from rgbtrack.infer.estimator import MaskStats


class AreaDepthCue:
    """The distance a mask's area implies, gated against occlusion; one per tracked object.

    Args:
        image_size: (H, W) of the frames (a mask touching the border is not the whole silhouette).
        area_jump: how far log(mask area / rendered area) may move per frame from its last trusted value;
            the allowance grows with the square root of the frames since (the depth error's random walk).
    """

    def __init__(self, image_size: tuple[int, int], area_jump: float):
        if not area_jump > 0:
            raise ValueError(f"area_jump must be > 0, got {area_jump}")
        self.hw = tuple(image_size)
        self.area_jump = float(area_jump)
        self.reset()

    def reset(self) -> None:
        """Forget the trusted ratio (a new registration)."""
        self.ref: tuple[float, int] | None = None  # (log(mask area / rendered area), frame) last trusted

    def clear_of_border(self, ms: MaskStats) -> bool:
        """The mask's box stays off the image border (its area is then the whole visible silhouette)."""
        H, W = self.hw
        return ms.box is not None and ms.box[0] > 1 and ms.box[1] > 1 and ms.box[2] < W - 2 and ms.box[3] < H - 2

    def _consistent(self, q: float, frame: int) -> bool:
        """Whether q is within reach of the trusted ratio; if so it becomes the trusted one."""
        if self.ref is not None:
            q_ref, f_ref = self.ref
            if abs(q - q_ref) > self.area_jump * np.sqrt(frame - f_ref):
                return False
        self.ref = (q, frame)
        return True

    def distance(self, T: np.ndarray, ms: MaskStats, render_area: float, frame: int,
                 max_gap: float | None = 0.25) -> float | None:
        """The distance from the camera at which pose T (4, 4)'s render (``render_area`` px) would cover the
        mask's area, or None where the mask cannot be taken for the object's whole silhouette: cut by the
        border, more than ``max_gap`` (relative) from the render's area (None: any gap, for a pose in doubt),
        or changed faster than motion allows. A mask it trusts becomes the reference."""
        if ms.area <= 0 or render_area <= 0 or not self.clear_of_border(ms):
            return None
        q = float(np.log(ms.area / render_area))
        if (max_gap is not None and abs(q) > np.log1p(max_gap)) or not self._consistent(q, frame):
            return None
        return float(np.linalg.norm(T[:3, 3])) * float(np.exp(-0.5 * q))

    def rebase(self, ms: MaskStats, render_area: float, frame: int) -> None:
        """After a recovery that trusted this frame's mask: its ratio to the recovered pose's render is the
        new reference."""
        if self.ref is not None and self.ref[1] == frame and render_area > 0 and ms.area > 0:
            self.ref = (float(np.log(ms.area / render_area)), frame)
