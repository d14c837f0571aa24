"""How hard a tracking sequence is, by the project's definitions (shared/notes/interfaces.md).

- fast stretch: centre moves >= 20 px or the object rotates >= 8 deg per frame, for >= 10 frames in a row;
- full occlusion: visible fraction 0 for >= 5 frames in a row;
- leaving the frame: >= 50 % of the silhouette outside the image.
"""

from __future__ import annotations

import numpy as np

from rgbtrack.geometry.masks import true_runs

FAST_PX, FAST_DEG, FAST_RUN = 20.0, 8.0, 10
OCCLUDED_RUN = 5
OUTSIDE_FRACTION = 0.5


def longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of True in a (F,) bool array."""
    return max((b - a for a, b in true_runs(flags)), default=0)


def sequence_difficulty(centre_px: np.ndarray, rot_deg: np.ndarray, visib: np.ndarray,
                        outside: np.ndarray) -> dict:
    """Per-sequence difficulty.

    Args:
        centre_px: (F, 2) projected object centre; rot_deg: (F,) rotation from the previous frame (0 first).
        visib: (F,) visible fraction; outside: (F,) fraction of the silhouette outside the image.
    """
    step = np.r_[0.0, np.linalg.norm(np.diff(np.asarray(centre_px, float), axis=0), axis=1)]
    fast = (step >= FAST_PX) | (np.asarray(rot_deg) >= FAST_DEG)
    return {
        "frames": len(step),
        "fast_run": longest_run(fast),
        "occluded_run": longest_run(np.asarray(visib) == 0),
        "outside_frames": int((np.asarray(outside) >= OUTSIDE_FRACTION).sum()),
        "max_step_px": round(float(step.max()), 1),
        "max_rot_deg": round(float(np.max(rot_deg)), 1),
        "has_fast": bool(longest_run(fast) >= FAST_RUN),
        "has_full_occlusion": bool(longest_run(np.asarray(visib) == 0) >= OCCLUDED_RUN),
        "leaves_frame": bool((np.asarray(outside) >= OUTSIDE_FRACTION).any()),
    }
