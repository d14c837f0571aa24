"""Recovery after a tracking loss, and the rotation check (paper section 5).

``Recovery.recover`` re-registers from ~20 hypotheses around the filter's prediction: the predicted
rotation, the grid rotations nearest it and an even spread over the rest of the grid, at the mask's centre.
A mask the 2D tracker found anywhere in the image (the object reappeared or entered the frame) starts from
that mask alone: the predicted rotation and a spread over the whole grid, not a search around a prediction
that went stale while the object was away. (The template matcher's candidates in their place measured
worse: docs/results.md#registration-from-silhouette-candidates.)

``Recovery.rotation_check`` guards against a wrong rotation with a right silhouette, which passes every
loss test: the pose is scored against grid rotations more than 30 deg away, refined at its translation.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rgbtrack.geometry.camera import poses_on_ray
from rgbtrack.geometry.se3 import make_T, rotation_angle
from rgbtrack.infer.estimator import Observation, mask_stats
from rgbtrack.infer.register import Registrar

_FAR = np.deg2rad(30.0)  # a rotation this far from the pose is another answer, not a refinement of it


class Recovery:
    """Re-registration around a prediction, and the rotation check, with a ``Registrar``'s networks and grid.

    Args:
        registrar: the first frame's registrar (its grid, z_range and networks).
        hypotheses: poses per recovery (the paper: ~20); also the rotation check's.
        iterations: refine iterations per recovery.
        keep: after the first iteration over all hypotheses, only the ``keep`` best-scored go on to the
            others (as registration's rounds do); None: all of them.
        margin: the score an alternative rotation must beat the pose's by in the rotation check.
    """

    def __init__(self, registrar: Registrar, hypotheses: int, iterations: int, margin: float,
                 keep: int | None = None):
        if hypotheses < 2 or iterations < 1 or (keep is not None and keep < 1):
            raise ValueError(f"recovery needs >= 2 hypotheses, >= 1 iteration and keep >= 1, got {hypotheses}, "
                             f"{iterations}, {keep}")
        self.registrar = registrar
        self.n, self.iterations, self.margin = int(hypotheses), int(iterations), float(margin)
        self.keep = None if keep is None else int(keep)

    def hypotheses(self, obj: int, T_pred: np.ndarray, centre: np.ndarray, K: np.ndarray, z: float | None = None,
                   around_prediction: bool = True) -> np.ndarray:
        """(n, 4, 4): the predicted rotation of T_pred (4, 4), the grid rotations nearest it (unless
        ``around_prediction`` is False) and an even spread over the rest of the grid, at pixel ``centre`` (2,)
        and depth z (default the prediction's; clipped to z_range)."""
        R_grid = self.registrar.grid(obj)
        cos = np.einsum("nij,ij->n", R_grid, T_pred[:3, :3])  # trace(R_pred^T R_i): larger = closer
        near = np.argsort(-cos)[: (self.n - 1) // 2] if around_prediction else np.zeros(0, int)
        rest = np.setdiff1d(np.arange(len(R_grid)), near)
        spread = rest[np.linspace(0, len(rest) - 1, self.n - 1 - len(near)).round().astype(int)]
        R = np.concatenate([T_pred[None, :3, :3], R_grid[near], R_grid[spread]])
        z = float(np.clip(T_pred[2, 3] if z is None else z, *self.registrar.settings.z_range))
        return poses_on_ray(R, centre, z, K)

    def recover(self, obs: Observation, obj: int, T_pred: np.ndarray, z: float | None = None,
                detected: bool = False) -> tuple[np.ndarray, float]:
        """The best-scored refined hypothesis around T_pred (4, 4) at ``obs.mask``'s centre, depth z (default
        the prediction's); ``detected``: the mask was found afresh in the whole frame, so the rotations spread
        over the whole grid. -> (T_cam_obj (4, 4), score)."""
        hyps = self.hypotheses(obj, T_pred, mask_stats(obs.mask).centre, obs.K, z, around_prediction=not detected)
        if self.keep is None or self.iterations == 1:
            T, scores = self.registrar.refine_score(obs, obj, hyps, self.iterations)
        else:
            T, scores = self.registrar.refine_rounds(obs, obj, hyps, 1, self.keep, self.iterations - 1)
        i = int(np.argmax(scores))
        return T[i], float(scores[i])

    def rotation_check(self, obs: Observation, obj: int, T: np.ndarray,
                       accept: Callable[[np.ndarray], bool]) -> tuple[np.ndarray, float, bool]:
        """Score pose T (4, 4) against n - 1 grid rotations more than 30 deg from it, each refined at T's
        translation; an alternative that scores ``margin`` higher and passes ``accept`` (the loss tests)
        replaces it. -> (the pose to keep, its score, whether it is an alternative)."""
        R_grid = self.registrar.grid(obj)
        far = np.flatnonzero(rotation_angle(R_grid, T[:3, :3]) > _FAR)
        pick = far[np.linspace(0, len(far) - 1, min(self.n - 1, len(far))).round().astype(int)]
        hyps = make_T(np.concatenate([T[None, :3, :3], R_grid[pick]]), np.broadcast_to(T[:3, 3], (len(pick) + 1, 3)))
        T_h, scores = self.registrar.refine_score(obs, obj, hyps, self.iterations)
        for i in np.argsort(-scores):
            if i == 0 or scores[i] < scores[0] + self.margin:
                break
            if rotation_angle(T_h[i, :3, :3], T_h[0, :3, :3]) > _FAR and accept(T_h[i]):
                return T_h[i], float(scores[i]), True
        return T, float(scores[0]), False
