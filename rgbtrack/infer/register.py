"""First-frame registration: the object's pose from one RGB image and its mask (paper section 4).

Without depth the translation's z is unknown, so it is searched:

- ``binary_search`` is the paper's Algorithm 1 as written: at the midpoint z of [z_min, z_max], rotation
  hypotheses at the mask centre are refined and scored; the best one's rendered silhouette is compared
  with the mask (larger -> too close -> raise the lower bound, else lower the upper bound); stop when the
  refined z moves < ``tol`` or the range is < ``tol``.
- ``area_search`` (the default, faster): a silhouette's area scales as 1/z^2, so the mask's area gives z
  directly, first from the mesh's mean silhouette area over the grid, then from the best hypothesis'
  rendered area. Only the first round runs the full grid (one refine iteration); the ``keep`` best go on.
- ``depth_sampling``: the brute-force ablation, the full grid at ``samples`` depths spread over the range,
  keeping the hypothesis whose silhouette area matches best among the best-scored of each depth.
- ``with_depth``: FoundationPose's "+ depth" initialisation, z from the median depth inside the mask.

All of them return a ``Registration``; hypotheses go through the networks in bounded mini-batches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rgbtrack.config import yaml_defaults
from rgbtrack.geometry.camera import backproject
from rgbtrack.geometry.rotations import cluster_rotations, rotation_grid
from rgbtrack.geometry.se3 import make_T
from rgbtrack.infer.estimator import Observation, PoseEstimator, mask_stats

METHODS = ("area_search", "binary_search", "depth_sampling")


class RegistrationError(ValueError):
    """Registration cannot start (empty mask, mask and image of different sizes ...); one line."""


@dataclass
class Registration:
    """T_cam_obj (4, 4) of the centred mesh, its score, and how the search went (trials: (z, area ratio))."""

    T_cam_obj: np.ndarray
    score: float
    trials: list[tuple[float, float]] = field(default_factory=list)
    hypotheses: int = 0
    seconds: float = 0.0


_DEFAULTS = yaml_defaults("track.yaml", "register")


@dataclass
class RegisterSettings:
    """Search settings (metres). iterations: refine iterations per round; first_iterations: area_search's
    full-grid round (its ``keep`` best are then refined ``iterations`` more times before the depth
    rounds); max_rounds: depth rounds at most; samples: depths of depth_sampling; tol: the stop tolerance
    on z; views, inplane: the rotation grid, icosphere subdivisions (0, 1, 2: 12, 42, 162 views) times in-plane
    rotations (``rotation_grid``; 1, 6 = FoundationPose's 252). Defaults: the ``register`` node of
    conf/track.yaml."""

    method: str = _DEFAULTS["method"]
    z_range: tuple[float, float] = _DEFAULTS["z_range"]
    iterations: int = _DEFAULTS["iterations"]
    first_iterations: int = _DEFAULTS["first_iterations"]
    keep: int = _DEFAULTS["keep"]
    max_rounds: int = _DEFAULTS["max_rounds"]
    samples: int = _DEFAULTS["samples"]
    tol: float = _DEFAULTS["tol"]
    views: int = _DEFAULTS["views"]
    inplane: int = _DEFAULTS["inplane"]

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"register method must be one of {list(METHODS)}, got {self.method!r}")
        self.z_range = (float(self.z_range[0]), float(self.z_range[1]))
        if not 0 < self.z_range[0] < self.z_range[1]:
            raise ValueError(f"register z_range must be 0 < z_min < z_max, got {self.z_range}")
        if self.views not in (0, 1, 2) or self.inplane < 1:
            raise ValueError(f"register views must be 0, 1 or 2 and inplane >= 1, got {self.views}, {self.inplane}")


class Registrar:
    """Registers objects of a ``PoseEstimator`` from a mask (and optionally depth).

    R_grid: (M, 3, 3) rotation hypotheses (default: the settings' grid, FoundationPose's 252-rotation
    icosphere grid unless changed). Each object searches ``grid(obj)``, this grid thinned by its symmetries.
    """

    def __init__(self, estimator: PoseEstimator, settings: RegisterSettings | None = None,
                 R_grid: np.ndarray | None = None):
        self.est = estimator
        self.settings = settings or RegisterSettings()
        self.R_grid = rotation_grid(self.settings.views, self.settings.inplane) if R_grid is None \
            else np.asarray(R_grid, np.float64)
        self._mean_area_1m: dict[int, float] = {}
        self._grids: dict[int, np.ndarray] = {}

    def __call__(self, obs: Observation, obj: int, method: str | None = None) -> Registration:
        """Register object ``obj`` in ``obs`` (its mask required; with depth, the "+ depth" initialisation)."""
        m = mask_stats(obs.mask)
        if obs.mask is None or m.area == 0:
            raise RegistrationError(f"{obs.source}: the mask is empty; registration needs the object's mask")
        t0 = time.perf_counter()
        if obs.depth is not None:
            reg = self.with_depth(obs, obj)
        else:
            reg = getattr(self, method or self.settings.method)(obs, obj)
        reg.seconds = time.perf_counter() - t0
        return reg

    # ---- shared pieces -------------------------------------------------------------------------------

    def grid(self, obj: int) -> np.ndarray:
        """(M_obj, 3, 3) the rotation hypotheses of object ``obj``: R_grid thinned by its symmetries.

        As FoundationPose: two rotations closer than 30 deg up to a symmetry of the object render nearly the
        same image, so only the first of them is kept (``cluster_rotations``). An object without symmetries
        (S = 1) keeps the whole R_grid. Computed once per object.
        """
        if obj not in self._grids:
            sym_R = self.est.objects[obj].symmetries[:, :3, :3]
            self._grids[obj] = self.R_grid if len(sym_R) == 1 else self.R_grid[cluster_rotations(self.R_grid, sym_R)]
        return self._grids[obj]

    def hypotheses(self, obs: Observation, z: float, R: np.ndarray | None = None) -> np.ndarray:
        """Rotations R (default the whole R_grid; the searches pass ``grid(obj)``) at the mask centre
        back-projected at depth z -> (M, 4, 4)."""
        R = self.R_grid if R is None else R
        t = backproject(mask_stats(obs.mask).centre[None], np.array([z]), obs.K)[0]
        return make_T(R, np.broadcast_to(t, (len(R), 3)))

    def refine_score(self, obs: Observation, obj: int, T: np.ndarray,
                     iterations: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        T = self.est.refine(obs, obj, T, self.settings.iterations if iterations is None else iterations)
        return T, self.est.score(obs, obj, T)

    def area_ratio(self, obs: Observation, obj: int, T: np.ndarray) -> float:
        """Rendered silhouette area of pose T over the mask's area (> 1: the object is drawn too close)."""
        return float(self.est.silhouettes(obs, obj, T[None]).area[0]) / mask_stats(obs.mask).area

    def mean_area_1m(self, obs: Observation, obj: int) -> float:
        """Mean silhouette area (pixels) of the object over the grid's rotations at 1 m, with obs.K."""
        if obj not in self._mean_area_1m:
            T = make_T(self.R_grid[:: max(1, len(self.R_grid) // 42)], np.array([0.0, 0.0, 1.0]))
            self._mean_area_1m[obj] = float(self.est.silhouettes(obs, obj, T).area.mean())
        return self._mean_area_1m[obj]

    # ---- the searches ----------------------------------------------------------------------------------

    def binary_search(self, obs: Observation, obj: int) -> Registration:
        """The paper's Algorithm 1 (module doc)."""
        s = self.settings
        low, high = s.z_range
        last_z, trials, n = np.inf, [], 0
        best_T, best_score = None, -np.inf
        while low <= high:
            mid = (low + high) / 2
            T, scores = self.refine_score(obs, obj, self.hypotheses(obs, mid, self.grid(obj)))
            n += len(T)
            i = int(np.argmax(scores))
            best_T, best_score = T[i], float(scores[i])
            ratio = self.area_ratio(obs, obj, best_T)
            trials.append((float(best_T[2, 3]), ratio))
            z = best_T[2, 3]
            if abs(z - last_z) < s.tol or abs(high - low) < s.tol:
                break
            last_z = z
            if ratio > 1:
                low = mid
            elif ratio < 1:
                high = mid
            else:
                break
        return Registration(best_T, best_score, trials, n)

    def area_search(self, obs: Observation, obj: int) -> Registration:
        """z from the mask area (area ~ 1/z^2), then the best hypotheses re-placed at the depth their own
        rendered area implies until z moves < tol (module doc)."""
        s = self.settings
        z = float(np.clip(np.sqrt(self.mean_area_1m(obs, obj) / mask_stats(obs.mask).area), *s.z_range))
        T, scores = self.refine_score(obs, obj, self.hypotheses(obs, z, self.grid(obj)), s.first_iterations)
        keep = np.argsort(-scores)[: s.keep]
        T, scores = self.refine_score(obs, obj, T[keep])
        reg = self.depth_rounds(obs, obj, T, scores, s.max_rounds)
        reg.hypotheses += len(keep) + len(self.grid(obj))
        return reg

    def depth_rounds(self, obs: Observation, obj: int, T: np.ndarray, scores: np.ndarray, rounds: int,
                     iterations: int | None = None) -> Registration:
        """Up to ``rounds`` times: the best-scored of hypotheses T (N, 4, 4) implies a depth by its rendered
        area against the mask's; all slide along their viewing rays to it and are refined and scored again.
        Stops when z moves < tol. Also re-places recovered poses (``Tracker.recover``)."""
        s = self.settings
        trials, n = [], 0
        for _ in range(rounds):
            best = T[int(np.argmax(scores))]
            ratio = self.area_ratio(obs, obj, best)
            trials.append((float(best[2, 3]), ratio))
            z_new = float(np.clip(best[2, 3] * np.sqrt(ratio), *s.z_range))
            if abs(z_new - best[2, 3]) < s.tol:
                break
            T = T.copy()
            T[:, :3, 3] *= (z_new / T[:, 2, 3])[:, None]
            T, scores = self.refine_score(obs, obj, T, iterations)
            n += len(T)
        i = int(np.argmax(scores))
        return Registration(T[i], float(scores[i]), trials, n)

    def depth_sampling(self, obs: Observation, obj: int) -> Registration:
        """Brute force: the full grid at ``samples`` depths; the best-scored pose of each depth is kept,
        and the one whose silhouette area matches the mask best wins."""
        s = self.settings
        cands, trials, n = [], [], 0
        for z in np.geomspace(*s.z_range, s.samples):
            T, scores = self.refine_score(obs, obj, self.hypotheses(obs, float(z), self.grid(obj)))
            n += len(T)
            i = int(np.argmax(scores))
            ratio = self.area_ratio(obs, obj, T[i])
            trials.append((float(T[i][2, 3]), ratio))
            cands.append((abs(np.log(ratio)) if ratio > 0 else np.inf, T[i], float(scores[i])))
        _, T, score = min(cands, key=lambda c: c[0])
        return Registration(T, score, trials, n)

    def with_depth(self, obs: Observation, obj: int) -> Registration:
        """FoundationPose's initialisation: the mask's box centre at the median depth inside the mask."""
        d = obs.depth[obs.mask & (obs.depth > 0.001)]
        if d.size == 0:
            raise RegistrationError(f"{obs.source}: no valid depth inside the mask")
        T, scores = self.refine_score(obs, obj, self.hypotheses(obs, float(np.median(d)), self.grid(obj)))
        i = int(np.argmax(scores))
        return Registration(T[i], float(scores[i]), [(float(T[i][2, 3]), self.area_ratio(obs, obj, T[i]))], len(T))
