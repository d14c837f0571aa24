"""Scale recovery for a CAD model of unknown scale (paper section 6).

A mesh scaled by s at translation t projects exactly like the unscaled mesh at t / s, so every scale
trial is a registration of the unscaled mesh at depth z / s: no mesh is rescaled or re-uploaded.

- ``scale_binary_search`` (the paper): with a first-frame depth, the object centre's depth z_d is the
  median depth inside the mask. For a trial scale s the mesh is registered at z_d / s (rotation refined,
  depth held at z_d / s) and its silhouette area compared with the mask: larger -> s too big.
  Bisection (in log scale) over [s_min, s_max] stops when the areas differ by < ``area_tol_px`` or the
  range is < ``tol``.
- ``scale_from_depth`` (the default with depth): a depth for each rotation makes scale one-dimensional. The
  unscaled mesh is registered from RGB (registration's own search), which fixes its rotation and its
  ray; a mesh scaled by s draws the same image with every depth times s, so s is the ratio of the observed
  to the rendered depth over the pixels both cover (medians): one render, no search.
- ``scale_from_distance`` (RGB only): when the user knows the object's distance, s = z_known / z_rgb,
  z_rgb the depth at which the unscaled mesh matches the mask (depth search of registration).
- ``scale_from_size``: when the user knows the object's true diameter, s = true / mesh diameter.

The returned scale multiplies the mesh (``load_object(..., scale=s)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rgbtrack.infer.estimator import Observation, mask_stats
from rgbtrack.infer.register import Registrar, RegistrationError


@dataclass
class ScaleResult:
    """scale: factor for the mesh; T_cam_obj: (4, 4) pose of the rescaled (centred) mesh; trials: (s, area ratio)."""

    scale: float
    T_cam_obj: np.ndarray
    trials: list[tuple[float, float]] = field(default_factory=list)


def _unscaled_to_scaled(T: np.ndarray, s: float) -> np.ndarray:
    T = T.copy()
    T[:3, 3] *= s
    return T


def _median_depth(obs: Observation) -> float:
    d = obs.depth[obs.mask & (obs.depth > 0.001)] if obs.depth is not None and obs.mask is not None else []
    if len(d) == 0:
        raise RegistrationError(f"{obs.source}: scale recovery needs valid depth inside the mask")
    return float(np.median(d))


def scale_binary_search(registrar: Registrar, obs: Observation, obj: int, s_range=(0.2, 5.0), tol: float = 0.01,
                        area_tol_px: float = 20.0, max_steps: int = 30) -> ScaleResult:
    """The paper's search of the mesh scale against the first frame's depth (module doc)."""
    if mask_stats(obs.mask).area == 0:
        raise RegistrationError(f"{obs.source}: the mask is empty; scale recovery needs the object's mask")
    z_d = _median_depth(obs)
    rgb_only = Observation(obs.rgb, obs.K, mask=obs.mask, source=obs.source)
    area = mask_stats(obs.mask).area
    lo, hi = np.log(s_range[0]), np.log(s_range[1])
    R, trials, best = registrar.grid(obj), [], None
    for _ in range(max_steps):
        s = float(np.exp((lo + hi) / 2))
        T, scores = registrar.refine_score(rgb_only, obj, registrar.hypotheses(rgb_only, z_d / s, R))
        order = np.argsort(-scores)
        # After the first trial only the best rotations are worth refining again.
        R = T[order[: registrar.settings.keep], :3, :3]
        # The refiner moves z to where the (wrongly sized) mesh looks right; the trial is about the depth
        # the sensor gives, so the best pose is slid back along its ray to z_d / s before comparing areas.
        T_best = T[order[0]].copy()
        T_best[:3, 3] *= (z_d / s) / T_best[2, 3]
        ratio = registrar.area_ratio(rgb_only, obj, T_best)
        trials.append((s, ratio))
        best = (s, T_best)
        if abs(ratio - 1) * area < area_tol_px or np.exp(hi) - np.exp(lo) < tol:
            break
        if ratio > 1:
            hi = np.log(s)
        else:
            lo = np.log(s)
    s, T = best
    return ScaleResult(s, _unscaled_to_scaled(T, s), trials)


def scale_from_depth(registrar: Registrar, obs: Observation, obj: int) -> ScaleResult:
    """The scale from the first frame's depth and an RGB registration of the unscaled mesh (module doc)."""
    _median_depth(obs)  # refuses a frame without valid depth in the mask
    z_obs = obs.depth
    rgb_only = Observation(obs.rgb, obs.K, mask=obs.mask, source=obs.source)
    reg = registrar(rgb_only, obj)
    rendered = registrar.est.silhouettes(rgb_only, obj, reg.T_cam_obj[None]).image_depth(0, obs.hw)
    both = obs.mask & (rendered > 0) & (z_obs > 0.001)
    if not both.any():
        raise RegistrationError(f"{obs.source}: the registered pose does not cover the mask; no scale from depth")
    s = float(np.median(z_obs[both]) / np.median(rendered[both]))
    return ScaleResult(s, _unscaled_to_scaled(reg.T_cam_obj, s), [(s, 1.0)])


def scale_from_distance(registrar: Registrar, obs: Observation, obj: int, distance: float) -> ScaleResult:
    """RGB-only: the scale that puts the mask-matching pose of the mesh at ``distance`` metres (centre z)."""
    if distance <= 0:
        raise ValueError(f"distance must be > 0 m, got {distance}")
    reg = registrar(Observation(obs.rgb, obs.K, mask=obs.mask, source=obs.source), obj)
    s = distance / float(reg.T_cam_obj[2, 3])
    return ScaleResult(s, _unscaled_to_scaled(reg.T_cam_obj, s), reg.trials)


def scale_from_size(mesh_diameter: float, true_diameter: float) -> float:
    """The factor that gives the mesh its true diameter (both metres)."""
    if mesh_diameter <= 0 or true_diameter <= 0:
        raise ValueError(f"diameters must be > 0 m, got mesh {mesh_diameter}, true {true_diameter}")
    return true_diameter / mesh_diameter
