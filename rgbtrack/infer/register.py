"""First-frame registration: the object's pose from one RGB image and its mask (paper section 4).

Without depth the translation's z is unknown, so it is searched:

- ``binary_search`` is the paper's Algorithm 1 as written: at the midpoint z of [z_min, z_max], rotation
  hypotheses at the mask centre are refined and scored; the best one's rendered silhouette is compared
  with the mask (larger -> too close -> raise the lower bound, else lower the upper bound); stop when the
  refined z moves < ``tol`` or the range is < ``tol``.
- ``templates`` (the default): candidates from the silhouette before any network. The object's template
  bank (``rgbtrack.render.templates``: a few thousand views times in-plane steps, cached on disk) is
  matched against the mask; every template sits at the depth its own area implies, its centroid on the
  mask centroid's ray. The ``candidates`` best, spread over distinct rotations, are refined, and ranked
  by the scorer plus ``iou_weight`` times the IoU of their rendered silhouettes with the mask (both
  standardised over the candidates). No depth rounds follow: the tracker's feature and contour steps fix
  the depth (rounds measured worse, docs/results.md).
- ``area_search``: a silhouette's area scales as 1/z^2, so the mask's area gives each grid rotation's z
  directly (its own silhouette area at 1 m, from the template bank), then the best hypothesis' rendered
  area corrects it. Only the first round runs the full grid (one refine iteration); the ``keep`` best go on.
(The brute-force ``depth_sampling`` and FoundationPose's "+ depth" initialisation were removed: no bundle was
trained with depth, and sampling depths measured no better than area_search at several times its cost.)

All of them return a ``Registration``; hypotheses go through the networks in bounded mini-batches.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from rgbtrack.config import Configurable
from rgbtrack.errors import RgbtrackError
from rgbtrack.geometry.camera import poses_on_ray
from rgbtrack.geometry.masks import mask_iou
from rgbtrack.geometry.rotations import cluster_rotations, rotation_grid
from rgbtrack.infer.estimator import Observation, PoseEstimator, mask_stats
from rgbtrack.render.templates import ContourModel, SilhouetteCandidates, area_depth, match_silhouette

METHODS = ("templates", "area_search", "binary_search")


class RegistrationError(RgbtrackError):
    """Registration cannot start (empty mask, mask and image of different sizes ...); one line."""


@dataclass
class Registration:
    """T_cam_obj (4, 4) of the centred mesh, its score, and how the search went (trials: (z, area ratio);
    pool: (N, 4, 4) the refined hypotheses the pose was chosen from, when the search keeps them)."""

    T_cam_obj: np.ndarray
    score: float
    trials: list[tuple[float, float]] = field(default_factory=list)
    hypotheses: int = 0
    seconds: float = 0.0
    pool: np.ndarray | None = None


@dataclass
class RegisterSettings(Configurable):
    """Search settings (metres).

    iterations: refine iterations per round; first_iterations: the first round's, over all hypotheses
    (area_search's grid, whose ``keep`` best are then refined ``iterations`` more times before the depth
    rounds; the templates' candidates); max_rounds: depth rounds at most; tol: the stop tolerance on z;
    views, inplane: the rotation grid, icosphere subdivisions (0, 1, 2: 12, 42, 162 views) times in-plane
    rotations (``rotation_grid``; 1, 6 = FoundationPose's 252). templates: bank_views (icosphere
    subdivisions, 4: 2562 views), bank_points (contour points per view), bank_inplane (in-plane steps),
    candidates (refined and ranked), min_sep_deg (between candidates' rotations), iou_weight (the mask
    IoU's weight in the ranking, against the scorer's 1).
    Values: the ``register`` node of conf/track.yaml (``RegisterSettings.from_config()``)."""

    CONF: ClassVar[tuple[str, str]] = ("track.yaml", "register")

    method: str
    z_range: tuple[float, float]
    iterations: int
    first_iterations: int
    keep: int
    max_rounds: int
    tol: float
    views: int
    inplane: int
    bank_views: int
    bank_points: int
    bank_inplane: int
    candidates: int
    min_sep_deg: float
    iou_weight: float

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"register method must be one of {list(METHODS)}, got {self.method!r}")
        self.z_range = (float(self.z_range[0]), float(self.z_range[1]))
        if not 0 < self.z_range[0] < self.z_range[1]:
            raise ValueError(f"register z_range must be 0 < z_min < z_max, got {self.z_range}")
        if self.views not in (0, 1, 2) or self.inplane < 1:
            raise ValueError(f"register views must be 0, 1 or 2 and inplane >= 1, got {self.views}, {self.inplane}")
        if not 1 <= self.bank_views <= 5 or self.bank_points < 8 or self.bank_inplane < 1 or self.candidates < 1:
            raise ValueError(f"register bank_views must be 1-5, bank_points >= 8, bank_inplane and candidates >= 1, "
                             f"got {self.bank_views}, {self.bank_points}, {self.bank_inplane}, {self.candidates}")


class Registrar:
    """Registers objects of a ``PoseEstimator`` from a mask (and optionally depth).

    R_grid: (M, 3, 3) rotation hypotheses (default: the settings' grid, FoundationPose's 252-rotation
    icosphere grid unless changed). Each object searches ``grid(obj)``, this grid thinned by its symmetries.
    """

    def __init__(self, estimator: PoseEstimator, settings: RegisterSettings | None = None,
                 R_grid: np.ndarray | None = None):
        self.est = estimator
        self.settings = settings or RegisterSettings.from_config()
        self.R_grid = rotation_grid(self.settings.views, self.settings.inplane) if R_grid is None \
            else np.asarray(R_grid, np.float64)
        self._grids: dict[int, np.ndarray] = {}

    def __call__(self, obs: Observation, obj: int, method: str | None = None) -> Registration:
        """Register object ``obj`` in ``obs`` (its mask required)."""
        m = mask_stats(obs.mask)
        if obs.mask is None or m.area == 0:
            raise RegistrationError(f"{obs.source}: the mask is empty; registration needs the object's mask")
        t0 = time.perf_counter()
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
        return poses_on_ray(self.R_grid if R is None else R, mask_stats(obs.mask).centre, z, obs.K)

    def refine_score(self, obs: Observation, obj: int, T: np.ndarray,
                     iterations: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        T = self.est.refine(obs, obj, T, self.settings.iterations if iterations is None else iterations)
        return T, self.est.score(obs, obj, T)

    def refine_rounds(self, obs: Observation, obj: int, T: np.ndarray, first: int, keep: int,
                      iterations: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Hypotheses T (N, 4, 4) refined ``first`` times and scored; the ``keep`` best-scored refined
        ``iterations`` (default the settings') more times and scored again -> (T (keep, 4, 4), scores (keep,))."""
        T, scores = self.refine_score(obs, obj, T, first)
        best = np.argsort(-scores)[:keep]
        return self.refine_score(obs, obj, T[best], iterations)

    def area_ratio(self, obs: Observation, obj: int, T: np.ndarray) -> float:
        """Rendered silhouette area of pose T over the mask's area (> 1: the object is drawn too close)."""
        return float(self.est.silhouettes(obs, obj, T[None]).area[0]) / mask_stats(obs.mask).area

    def bank(self, obj: int) -> ContourModel:
        """Object ``obj``'s template bank (built on first use, or read from the on-disk cache)."""
        s = self.settings
        return self.est.contour_model(obj, s.bank_views, s.bank_points)

    def area_depths(self, obs: Observation, obj: int, R: np.ndarray) -> np.ndarray:
        """(N,) the depth at which each rotation R (N, 3, 3), centred on the mask's ray, draws a silhouette of
        the mask's area (areas at 1 m from the template bank, in-plane invariant), clipped to z_range."""
        m = mask_stats(obs.mask)
        ray = np.linalg.solve(obs.K, np.array([*m.centre, 1.0]))
        z = area_depth(self.bank(obj).area_1m(R), m.area, obs.K, ray / np.linalg.norm(ray))
        return np.clip(z, *self.settings.z_range)

    def candidates(self, obs: Observation, obj: int, n: int | None = None) -> SilhouetteCandidates:
        """The ``n`` (default ``candidates``) best template matches of the mask (``match_silhouette``)."""
        s = self.settings
        return match_silhouette(self.bank(obj), obs.mask, obs.K, s.bank_inplane, n or s.candidates,
                                sym_R=self.est.objects[obj].symmetries[:, :3, :3], min_sep_deg=s.min_sep_deg,
                                z_range=s.z_range)

    def mask_ious(self, obs: Observation, obj: int, T: np.ndarray) -> np.ndarray:
        """(N,) IoU of the rendered silhouettes of poses T (N, 4, 4) with the observation's mask."""
        sil = self.est.silhouettes(obs, obj, T)
        return np.array([mask_iou(sil.image_mask(i, obs.hw), obs.mask) for i in range(len(T))])

    def rank(self, obs: Observation, obj: int, T: np.ndarray, scores: np.ndarray) -> np.ndarray:
        """(N,) ranking values of refined hypotheses T (N, 4, 4) with scores (N,): the standardised score plus
        ``iou_weight`` times the standardised mask IoU."""
        def z(x):
            return (x - x.mean()) / (x.std() + 1e-9)
        w = self.settings.iou_weight
        return z(scores) + (w * z(self.mask_ious(obs, obj, T)) if w and len(T) > 1 else 0.0)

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
            pool = T
            if abs(z - last_z) < s.tol or abs(high - low) < s.tol:
                break
            last_z = z
            if ratio > 1:
                low = mid
            elif ratio < 1:
                high = mid
            else:
                break
        return Registration(best_T, best_score, trials, n, pool=pool)

    def templates(self, obs: Observation, obj: int) -> Registration:
        """The template bank's candidates, refined and ranked (module doc)."""
        c = self.candidates(obs, obj)
        T, scores = self.refine_score(obs, obj, c.T_cam_obj, self.settings.first_iterations)
        i = int(np.argmax(self.rank(obs, obj, T, scores)))
        return Registration(T[i], float(scores[i]), [], len(T), pool=T)

    def area_search(self, obs: Observation, obj: int) -> Registration:
        """Each grid rotation at the depth its own silhouette area implies, then the best hypotheses re-placed
        at the depth their rendered area implies until z moves < tol (module doc)."""
        s = self.settings
        R = self.grid(obj)
        T, scores = self.refine_rounds(obs, obj, poses_on_ray(R, mask_stats(obs.mask).centre,
                                                              self.area_depths(obs, obj, R), obs.K),
                                       s.first_iterations, s.keep)
        reg = self.depth_rounds(obs, obj, T, scores, s.max_rounds)
        reg.hypotheses += len(T) + len(self.grid(obj))
        reg.pool = T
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
