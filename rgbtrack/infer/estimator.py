"""One bundle's networks and one renderer, shared by every object tracked in a process.

``PoseEstimator`` is what registration, tracking and recovery call: refine hypotheses (several objects'
hypotheses go through the network in one batch), score them, and render their silhouettes to compare
with an observed mask. ``Observation`` is the frame they look at.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from rgbtrack.data.layouts import template_bank_file
from rgbtrack.data.objects import ObjectModel
from rgbtrack.geometry.camera import project_points
from rgbtrack.geometry.crop import box_3d, crop_K, crop_window
from rgbtrack.geometry.masks import box_centre, mask_box
from rgbtrack.models.bundle import BundleError, load_bundle
from rgbtrack.models.predictors import CropTarget, PoseRefiner, PoseScorer
from rgbtrack.models.segmenter import Segmenter
from rgbtrack.render.templates import ContourModel, bank_key, template_bank


@dataclass
class Observation:
    """A camera frame: rgb (H, W, 3) uint8, K (3, 3), mask (H, W) bool or None, depth (H, W) metres or None.

    ``source`` names the file(s) in error messages. Raises ValueError when the parts disagree in size.
    """

    rgb: np.ndarray
    K: np.ndarray
    mask: np.ndarray | None = None
    depth: np.ndarray | None = None
    source: str = "frame"

    def __post_init__(self):
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"{self.source}: expected an (H, W, 3) uint8 image, got {rgb.dtype} {rgb.shape}")
        hw = rgb.shape[:2]
        for name in ("mask", "depth"):
            a = getattr(self, name)
            if a is not None and np.asarray(a).shape != hw:
                raise ValueError(f"{self.source}: {name} is {np.asarray(a).shape[1]}x{np.asarray(a).shape[0]} "
                                 f"but the image is {hw[1]}x{hw[0]}")
        self.K = np.asarray(self.K, np.float64)
        if self.K.shape != (3, 3):
            raise ValueError(f"{self.source}: K must be 3x3, got {self.K.shape}")

    @property
    def hw(self) -> tuple[int, int]:
        return self.rgb.shape[:2]


@dataclass
class MaskStats:
    """area (pixels), centre (2,) of the bounding box (u, v), box (4,) [x0, y0, x1, y1]."""

    area: int
    centre: np.ndarray
    box: np.ndarray


def mask_stats(mask: np.ndarray | None) -> MaskStats:
    """Area, box centre and box of a (H, W) bool mask; an empty or missing mask has area 0 and no centre."""
    box = None if mask is None else mask_box(mask)
    if box is None:
        return MaskStats(0, None, None)
    box = box.astype(np.float64)
    return MaskStats(int(np.count_nonzero(mask)), box_centre(box), box)


@dataclass
class Silhouettes:
    """Rendered silhouettes of N poses, each drawn into a window around the pose.

    area: (N,) pixels inside the image, in full-image pixels; centre: (N, 2) projected object centres;
    crop: (N, S, S) bool; A: (N, 3, 3) image -> crop maps; depth: (N, S, S) metres of the render.
    """

    area: np.ndarray
    centre: np.ndarray
    crop: np.ndarray
    A: np.ndarray
    depth: np.ndarray

    def _to_image(self, i: int, crop: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
        return cv2.warpAffine(crop, self.A[i][:2], (hw[1], hw[0]), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)

    def image_mask(self, i: int, hw: tuple[int, int]) -> np.ndarray:
        """Silhouette i as a (H, W) bool image mask."""
        return self._to_image(i, self.crop[i].astype(np.uint8), hw) > 0

    def image_depth(self, i: int, hw: tuple[int, int]) -> np.ndarray:
        """Render i's depth as a (H, W) float32 image, metres (0 outside the silhouette)."""
        return self._to_image(i, self.depth[i].astype(np.float32), hw)


log = logging.getLogger("rgbtrack.infer")
WARN_SIZE_RATIO = 1.5  # a mesh this much larger or smaller than the bundle's objects is warned about


class PoseEstimator:
    """A bundle's refiner and scorer (and its segmenter, when it has one) with one renderer holding every
    object's mesh.

    Objects are indices into ``objects`` (centred meshes in metres, ``ObjectModel``); poses are
    T_cam_obj of the centred mesh, (N, 4, 4) float64.
    """

    def __init__(self, refiner: PoseRefiner, scorer: PoseScorer, objects: list[ObjectModel],
                 silhouette_size: int = 128, provenance: dict | None = None, segmenter: Segmenter | None = None):
        if refiner.renderer is not scorer.renderer:
            raise ValueError("the refiner and the scorer must share one renderer")
        self.refiner, self.scorer = refiner, scorer
        self.segmenter = segmenter  # the bundle's 2D segmenter, when it holds one
        self.renderer = refiner.renderer
        self.objects = list(objects)
        self.silhouette_size = silhouette_size
        self.provenance = provenance or {}
        self._contour_models: dict[tuple[int, int, int], ContourModel] = {}

    @classmethod
    def from_bundle(cls, bundle: str | Path, objects: list[ObjectModel], renderer="mujoco",
                    device: str = "cpu", batch_size: int = 64, untrained: bool = False,
                    max_size_ratio: float = 5.0, precision: str = "fp32") -> PoseEstimator:
        """Load a bundle (BundleError on a bad file) and a renderer for ``objects``.

        renderer: a backend name, or a Renderer to share (its meshes are replaced by ``objects``).
        untrained: random weights of the same networks (the learning-matters comparison).
        max_size_ratio: refuse meshes more than this factor larger or smaller than the objects the
        bundle was trained on (when the bundle records them).
        precision: the networks' arithmetic (``rgbtrack.models.precision``: auto = bf16 where the device
        runs it natively, else fp32); fp32 by default, as ``python -m rgbtrack.track``.
        """
        from rgbtrack.models.bundle import build_net
        from rgbtrack.render import make_renderer

        entries = load_bundle(bundle, require=("refiner", "scorer"))
        trained_on = entries["refiner"].provenance.get("objects") or {}
        if trained_on:
            lo, hi = min(trained_on.values()), max(trained_on.values())
            for o in objects:
                if not lo / max_size_ratio <= o.diameter <= hi * max_size_ratio:
                    raise BundleError(f"{o.path}: mesh diameter {o.diameter:.3f} m is far from the objects {bundle} "
                                      f"was trained on ({lo:.3f}-{hi:.3f} m): wrong units or wrong bundle?")
                if not lo / WARN_SIZE_RATIO <= o.diameter <= hi * WARN_SIZE_RATIO:
                    # A mesh of the wrong scale gives depth wrong by the same factor, silently.
                    log.warning("%s: mesh diameter %.3f m is %.1fx the objects %s was trained on (%.3f-%.3f m): if "
                                "the mesh's scale is not the object's, give units= or scale.mode=depth|distance|size",
                                o.path, o.diameter, o.diameter / (hi if o.diameter > hi else lo), bundle,
                                lo, hi)
        r = make_renderer(renderer) if isinstance(renderer, str) else renderer
        r.set_meshes([o.mesh for o in objects])

        def net(kind):
            e = entries[kind]
            if untrained:
                torch.manual_seed(0)
                return build_net(e.kind, e.net).eval().to(device)
            return e.build().to(device)

        ref = PoseRefiner(net("refiner"), r, entries["refiner"].inputs, device, batch_size, precision)
        sco = PoseScorer(net("scorer"), r, entries["scorer"].inputs, device, precision=precision)
        seg = None
        if "segmenter" in entries:
            seg = Segmenter(net("segmenter"), entries["segmenter"].inputs, device, ref.precision)
        return cls(ref, sco, objects, provenance={"bundle": str(bundle), "untrained": untrained,
                                                  "precision": ref.precision,
                                                  "kinds": list(entries)}, segmenter=seg)

    def target(self, obs: Observation, obj: int, T: np.ndarray) -> CropTarget:
        """Hypotheses T (N, 4, 4) of object ``obj`` in ``obs``, as the networks take them."""
        return CropTarget(obs.rgb, obs.K, obs.depth, obj, self.objects[obj].radius, T)

    def refine(self, obs: Observation, obj: int, T: np.ndarray, iterations: int) -> np.ndarray:
        """Refine hypotheses T (N, 4, 4) of object ``obj`` ``iterations`` times -> (N, 4, 4)."""
        return self.refine_many([(obs, obj, T)], iterations)[0]

    def refine_many(self, jobs: list[tuple[Observation, int, np.ndarray]], iterations: int,
                    observed_xyz: bool | None = None) -> list[np.ndarray]:
        """Refine several objects' hypotheses together (``PoseRefiner.refine``)."""
        return self.refiner.refine([self.target(*j) for j in jobs], iterations, observed_xyz)

    def score(self, obs: Observation, obj: int, T: np.ndarray) -> np.ndarray:
        """Scores (N,) of hypotheses T (N, 4, 4), compared as one group; higher is better."""
        return self.scorer.score(self.target(obs, obj, T))

    def contour_model(self, obj: int, views: int, points: int) -> ContourModel:
        """Object ``obj``'s viewpoint model (the contour step's, and registration's template bank) at
        ``views`` icosphere subdivisions and ``points`` contour points: from the user's cache
        (``template_bank_file``) when it holds one of this very mesh (``template_bank``), else built from renders
        and cached; kept in memory."""
        key = (obj, int(views), int(points))
        if key not in self._contour_models:
            o, v, p = self.objects[obj], int(views), int(points)
            path = template_bank_file(bank_key(o.mesh.vertices, o.mesh.faces, v, p))
            self._contour_models[key] = template_bank(self.renderer, obj, o.mesh, o.radius, v, p, path)
        return self._contour_models[key]

    def silhouettes(self, obs: Observation, obj: int, T: np.ndarray) -> Silhouettes:
        """Render object ``obj`` at poses T (N, 4, 4) into windows around them (cheaper than full frames)."""
        T = np.asarray(T, np.float64).reshape(-1, 4, 4)
        S = self.silhouette_size
        n = len(T)
        Ks = np.broadcast_to(obs.K, (n, 3, 3))
        boxes = box_3d(Ks, T[:, :3, 3], self.objects[obj].radius * 1.05)
        A = crop_window(boxes, (S, S))
        ren = self.renderer.render_poses(obj, T, crop_K(obs.K, A), S, S, rgb=False)
        crop = ren.depth > 0
        # Crop pixels whose image position falls outside the frame are not comparable with a mask.
        H, W = obs.hw
        j = (np.arange(S) + 0.5)
        u = boxes[:, 0, None] + j[None] * (boxes[:, 2] - boxes[:, 0])[:, None] / S - 0.5
        v = boxes[:, 1, None] + j[None] * (boxes[:, 3] - boxes[:, 1])[:, None] / S - 0.5
        inside = ((v >= -0.5) & (v < H - 0.5))[:, :, None] & ((u >= -0.5) & (u < W - 0.5))[:, None, :]
        px = ((boxes[:, 2] - boxes[:, 0]) / S) * ((boxes[:, 3] - boxes[:, 1]) / S)
        area = (crop & inside).sum((1, 2)) * px
        centre = project_points(T[:, None, :3, 3], Ks)[:, 0]
        return Silhouettes(area=area, centre=centre, crop=crop, A=A, depth=ren.depth)
