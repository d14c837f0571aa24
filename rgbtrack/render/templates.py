"""Silhouette templates of a mesh: the sparse viewpoint model of the contour step and of registration.

``ContourModel`` holds, for each of V view directions (an icosphere's vertices), the silhouette's contour
sampled at P points (object-frame points and normals, SRT3D's sparse viewpoint model), the silhouette's
area and the offset of its centroid from the projected object centre, both at 1 m and a focal length of 1.
An in-plane rotation about the optical axis turns the projected contour rigidly, so V views times any
number of in-plane steps are templates without another render.

``template_bank`` builds one from renders, or loads it from an on-disk cache file keyed by the mesh (vertices
and faces) and the view settings (``bank_key``): a cached file of another mesh or other settings is rebuilt,
never used. Where that file lies is the caller's (``rgbtrack.data.layouts.template_bank_file``: the user's
cache, $RGBTRACK_CACHE/templates/KEY.npz).

``match_silhouette`` ranks every template against an observed mask before any network runs: each template
is placed at the depth its own area implies and with its centroid on the mask centroid's ray (exactly, for
a pinhole camera: the template is matched in the virtual camera looking down that ray), scored by the
chamfer distance of its contour to the mask's contour (a distance transform) and then by IoU; the best K,
spread over distinct rotations, are the registration's candidates.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from rgbtrack.geometry.camera import backproject
from rgbtrack.geometry.rotations import cluster_rotations, icosphere_views, view_rotation
from rgbtrack.geometry.se3 import make_T

log = logging.getLogger(__name__)

BANK_VERSION = 1  # bump when what a bank file holds, or how it is built, changes


@dataclass(frozen=True)
class ContourModel:
    """Contour points of one object seen from V directions.

    dirs: (V, 3) unit object-frame directions from the object's centre to the camera; points: (V, P, 3)
    object-frame contour points, metres; normals: (V, P, 3) unit object-frame vectors, outward in the image;
    loop: (V, P) int, which closed contour of the view each point lies on (points of a loop are in order);
    area: (V,) silhouette area at 1 m in normalised image units (pixels / f^2); centroid: (V, 2) the
    silhouette centroid minus the projected object centre at 1 m, normalised units (view_rotation's axes).
    """

    dirs: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    loop: np.ndarray
    area: np.ndarray
    centroid: np.ndarray

    def view(self, T_cam_obj: np.ndarray) -> int:
        """The stored view nearest the one of pose T_cam_obj (4, 4)."""
        R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
        d = -R.T @ t
        return int(np.argmax(self.dirs @ (d / np.linalg.norm(d))))

    @property
    def R_views(self) -> np.ndarray:
        """(V, 3, 3) R_cam_obj of each view at in-plane angle 0 (``view_rotation``)."""
        return view_rotation(self.dirs)

    def area_1m(self, R_cam_obj: np.ndarray) -> np.ndarray:
        """(N,) silhouette areas at 1 m (normalised units) of rotations R_cam_obj (N, 3, 3), from the nearest
        view (an in-plane rotation keeps the area)."""
        d = -np.asarray(R_cam_obj)[:, 2, :]  # the object-frame direction to a camera on its optical axis
        return self.area[np.argmax(d @ self.dirs.T, axis=1)]


def _outward_normals(pts: np.ndarray, mask: np.ndarray, k: int = 3) -> np.ndarray:
    """(M, 2) unit image normals of a closed contour's pixels pts (M, 2) (x, y), pointing out of ``mask``."""
    tangent = np.roll(pts, -k, 0) - np.roll(pts, k, 0)
    n = np.stack([tangent[:, 1], -tangent[:, 0]], 1).astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    h, w = mask.shape
    probe = np.round(pts + 2.0 * n).astype(int)
    inside = mask[np.clip(probe[:, 1], 0, h - 1), np.clip(probe[:, 0], 0, w - 1)]
    n[inside] *= -1.0
    return n


def build_contour_model(renderer, mesh_id: int, radius: float, subdivisions: int, n_points: int,
                        size: int = 256, batch: int = 64) -> ContourModel:
    """Render object ``mesh_id`` (of ``renderer``'s meshes; ``radius`` in metres) from the icosphere's
    10 * 4**subdivisions + 2 directions (642 for 3, 2562 for 4) and sample ``n_points`` along each
    silhouette's contour."""
    dirs = icosphere_views(subdivisions)
    f = 2.0 * size
    c = (size - 1) / 2
    K = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
    z0 = 2.0 * radius * f / (0.8 * size)  # the object fills about 80 % of the view
    V = len(dirs)
    points, normals = np.zeros((V, n_points, 3)), np.zeros((V, n_points, 3))
    loop = np.zeros((V, n_points), int)
    area, centroid = np.zeros(V), np.zeros((V, 2))
    R_all = view_rotation(dirs)
    for b in range(0, V, batch):
        T = make_T(R_all[b: b + batch], np.broadcast_to([0.0, 0.0, z0], (len(R_all[b: b + batch]), 3)))
        depths = renderer.render_poses(mesh_id, T, K, size, size, rgb=False).depth
        for j, depth in enumerate(depths):
            v, R = b + j, R_all[b + j]
            mask = depth > 0
            mask8 = mask.astype(np.uint8)
            contours, _ = cv2.findContours(mask8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            contours = [c_[:, 0, :] for c_ in contours if len(c_) >= 8]
            if not contours:
                raise ValueError(f"mesh {mesh_id}: no silhouette from view {v}")
            lengths = np.array([len(c_) for c_ in contours], float)
            counts = np.maximum(1, np.round(n_points * lengths / lengths.sum()).astype(int))
            counts[np.argmax(counts)] += n_points - counts.sum()  # exactly n_points in all
            rows = []
            for i, (c_, m) in enumerate(zip(contours, counts, strict=True)):
                n2 = _outward_normals(c_, mask)
                pick = np.linspace(0, len(c_), m, endpoint=False).astype(int)
                rows.append((c_[pick], n2[pick], np.full(m, i)))
            px, n2, ids = (np.concatenate(x) for x in zip(*rows, strict=True))
            # a contour pixel is inside the silhouette: its edge is half a pixel out
            p_cam = backproject(px + 0.5 * n2, depth[px[:, 1], px[:, 0]].astype(np.float64), K)
            points[v] = (p_cam - T[j, :3, 3]) @ R  # R^T (p - t), row-wise
            normals[v] = np.concatenate([n2, np.zeros((len(n2), 1))], 1) @ R
            loop[v] = ids
            mom = cv2.moments(mask8, binaryImage=True)  # pixel count and sums of x and y
            area[v] = mom["m00"] * (z0 / f) ** 2
            centroid[v] = (np.array([mom["m10"], mom["m01"]]) / mom["m00"] - c) * z0 / f
    return ContourModel(dirs=dirs, points=points, normals=normals, loop=loop, area=area, centroid=centroid)


# ---- the on-disk cache -------------------------------------------------------------------------------------


def bank_key(vertices: np.ndarray, faces: np.ndarray, subdivisions: int, n_points: int) -> str:
    """The cache key of a bank: the mesh's geometry (metres, centred) and the view settings."""
    h = hashlib.sha256(f"bank{BANK_VERSION}:{subdivisions}:{n_points}:".encode())
    h.update(np.ascontiguousarray(np.round(np.asarray(vertices, np.float64), 7)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(faces, np.int64)).tobytes())
    return h.hexdigest()[:32]


def _stored(model: ContourModel) -> dict[str, np.ndarray]:
    """The arrays as the cache file holds them (float32, int16 loop indices)."""
    return {k.name: getattr(model, k.name).astype(np.float32 if k.name != "loop" else np.int16)
            for k in fields(ContourModel)}


def _from_stored(arrays) -> ContourModel:
    return ContourModel(**{k.name: np.asarray(arrays[k.name]).astype(np.int64 if k.name == "loop" else np.float64)
                           for k in fields(ContourModel)})


def _save(model: ContourModel, path: Path, key: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp.npz", delete=False) as f:
        np.savez(f, key=key, **_stored(model))
    os.chmod(f.name, 0o644)  # a cache, not a secret (mkstemp makes it 0600)
    os.replace(f.name, path)  # whole or not at all: an interrupted build leaves no half file


def _load(path: Path, key: str) -> ContourModel | None:
    try:
        with np.load(path) as z:
            if str(z["key"]) != key:
                return None
            return _from_stored(z)
    except (OSError, KeyError, ValueError) as e:
        log.warning("%s: unreadable template bank (%s); rebuilding it", path, e)
        return None


def template_bank(renderer, mesh_id: int, mesh, radius: float, subdivisions: int, n_points: int,
                  cache: str | os.PathLike | None) -> ContourModel:
    """Object ``mesh_id``'s contour model, loaded from the cache file ``cache`` when it holds one built for
    this very mesh (``mesh``: its centred trimesh in metres, as the renderer holds it) and these settings,
    else built (``build_contour_model``) and written there; None: built, never cached. The caller names the
    file, by ``bank_key`` of the same mesh and settings (``rgbtrack.data.layouts.template_bank_file``); a file
    that holds another key's bank is rebuilt, never used.
    A model just built is returned at the cache's precision, so poses never depend on whether it was cached."""
    key = bank_key(mesh.vertices, mesh.faces, subdivisions, n_points)
    if cache is None:
        return _from_stored(_stored(build_contour_model(renderer, mesh_id, radius, subdivisions, n_points)))
    path = Path(cache)
    if path.exists() and (model := _load(path, key)) is not None:
        return model
    model = _from_stored(_stored(build_contour_model(renderer, mesh_id, radius, subdivisions, n_points)))
    try:
        _save(model, path, key)
    except OSError as e:  # a read-only home still registers, it only rebuilds next time
        log.warning("%s: cannot cache the template bank (%s)", path, e)
    return model


# ---- matching against a mask -------------------------------------------------------------------------------


@dataclass
class SilhouetteCandidates:
    """The templates that match a mask best, best first.

    T_cam_obj: (N, 4, 4) poses of the centred mesh (each at the depth its template's area implies);
    chamfer: (N,) mean distance of the template's contour to the mask's, relative to sqrt(mask area);
    iou: (N,) of the template's silhouette and the mask; cost: (N,) the ranking cost (chamfer - iou).
    """

    T_cam_obj: np.ndarray
    chamfer: np.ndarray
    iou: np.ndarray
    cost: np.ndarray


def area_depth(area_1m: np.ndarray, area_px: float, K: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """Depths (...) at which silhouettes of area_1m (..., normalised units at 1 m) cover ``area_px`` pixels
    of a mask seen along the unit ray (3,) of camera K (3, 3): the mask's area is mapped into the virtual
    camera that looks down the ray (a pixel there is ray_z^3 times smaller), where area ~ 1/z^2."""
    area_n = area_px * np.linalg.det(np.linalg.inv(K)[:2, :2]) * ray[2] ** 3
    return np.sqrt(np.asarray(area_1m) / area_n)


def _fill(shape: tuple[int, int], uv: np.ndarray, loop: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """A (h, w) uint8 image of the polygons uv (P, 2) (one per loop id), shifted by -origin (2,)."""
    img = np.zeros(shape, np.uint8)
    polys = [np.round((uv[loop == i] - origin) * 4).astype(np.int32) for i in np.unique(loop)]
    cv2.fillPoly(img, polys, 1, lineType=cv2.LINE_8, shift=2)
    return img


def match_silhouette(model: ContourModel, mask: np.ndarray, K: np.ndarray, inplane: int = 36, top: int = 32,
                     shortlist: int = 256, sym_R: np.ndarray | None = None, min_sep_deg: float = 10.0,
                     z_range: tuple[float, float] = (0.05, 20.0)) -> SilhouetteCandidates:
    """The ``top`` templates of ``model`` (its V views times ``inplane`` in-plane steps) that match the
    (H, W) bool ``mask`` best, with K (3, 3) the camera's intrinsics.

    Every template is placed in the virtual camera that looks down the ray of the mask's centroid, at the
    depth where its area equals the mask's (the mask's area is mapped into that camera exactly at its
    centroid), with its own centroid on the ray. All are ranked by the chamfer distance of their contour
    points to the mask's contour; the ``shortlist`` best by chamfer - IoU; then, best first, a template is
    kept only if its rotation is at least ``min_sep_deg`` from every kept one up to the symmetries sym_R
    (S, 3, 3), so look-alikes of distinct rotations (a box seen face-on) all stay.
    """
    mask = np.asarray(mask, bool)
    H, W = mask.shape
    m8 = mask.astype(np.uint8)
    mom = cv2.moments(m8, binaryImage=True)
    if mom["m00"] == 0:
        raise ValueError("match_silhouette: the mask is empty")
    area_px = mom["m00"]
    c_px = np.array([mom["m10"] / area_px, mom["m01"] / area_px])
    d = np.linalg.solve(K, np.array([c_px[0], c_px[1], 1.0]))
    d /= np.linalg.norm(d)
    R_ray = Rotation.align_vectors(d[None], np.array([[0.0, 0.0, 1.0]]))[0].as_matrix()  # optical axis -> d
    z = np.clip(area_depth(model.area, area_px, K, d), *z_range)  # (V,) each view's own depth

    # Contour points of each view at its depth, centroid on the axis, projected in the virtual camera.
    R_v = model.R_views
    t_v = np.concatenate([-model.centroid, z[:, None]], 1)  # (V, 3)
    Y = np.einsum("vij,vpj->vpi", R_v, model.points) + t_v[:, None]
    q = (Y[..., :2] / Y[..., 2:3]).astype(np.float32)  # (V, P, 2)
    ang = 2 * np.pi * np.arange(inplane) / inplane
    M = (K @ R_ray).astype(np.float32)

    edge = m8 - cv2.erode(m8, np.ones((3, 3), np.uint8))
    dt = cv2.distanceTransform((edge == 0).astype(np.uint8), cv2.DIST_L2, 3)
    scale = np.sqrt(area_px)

    def pixels(qv: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points qv (..., P, 2) turned in-plane by angles a (...) and mapped to the real image's pixels."""
        cs, sn = np.cos(a).astype(np.float32)[..., None], np.sin(a).astype(np.float32)[..., None]
        x = cs * qv[..., 0] - sn * qv[..., 1]
        y = sn * qv[..., 0] + cs * qv[..., 1]
        den = M[2, 0] * x + M[2, 1] * y + M[2, 2]
        return (M[0, 0] * x + M[0, 1] * y + M[0, 2]) / den, (M[1, 0] * x + M[1, 1] * y + M[1, 2]) / den

    def chamfer_of(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        ui = np.clip(np.round(u), 0, W - 1).astype(np.int32)
        vi = np.clip(np.round(v), 0, H - 1).astype(np.int32)
        out = np.abs(u - ui) + np.abs(v - vi)  # how far a point lies outside the image
        return np.minimum(dt[vi, ui] + out, 0.5 * scale).mean(-1) / scale

    # coarse to fine: every template on a quarter of its points, the best of them on all
    V, P = q.shape[:2]
    step = max(1, P // 16)
    coarse = chamfer_of(*pixels(q[:, None, ::step], np.broadcast_to(ang, (V, inplane))))  # (V, A)
    fine_n = min(coarse.size, max(8 * shortlist, 2048))
    idx = np.argpartition(coarse, fine_n - 1, axis=None)[:fine_n]
    vs, As = np.unravel_index(idx, coarse.shape)
    u, v = pixels(q[vs], ang[As])  # (F, P)
    fine = chamfer_of(u, v)
    pick = np.argsort(fine)[:shortlist]
    vs, As, u, v, chamfer = vs[pick], As[pick], u[pick], v[pick], fine[pick]

    # IoU of the shortlist, in a window around the mask (the mask lies wholly inside it)
    ys, xs = np.nonzero(mask)
    pad = 0.5 * max(xs.max() - xs.min(), ys.max() - ys.min()) + 4
    x0, y0 = int(max(0, xs.min() - pad)), int(max(0, ys.min() - pad))
    x1, y1 = int(min(W, xs.max() + pad + 1)), int(min(H, ys.max() + pad + 1))
    win = mask[y0:y1, x0:x1]
    iou = np.zeros(len(vs))
    for i, vv in enumerate(vs):
        # the template's area is the mask's by its depth
        inter = np.count_nonzero(_fill(win.shape, np.stack([u[i], v[i]], 1), model.loop[vv], np.array([x0, y0])) & win)
        iou[i] = inter / max(2 * area_px - inter, 1.0)
    cost = chamfer - iou

    # poses: R_cam = R_ray Rz(a) R_view, t_cam = R_ray Rz(a) t_v
    Rz = Rotation.from_rotvec(ang[As, None] * np.array([0.0, 0.0, 1.0])).as_matrix()
    R = R_ray @ Rz @ R_v[vs]
    t = np.einsum("ij,njk,nk->ni", R_ray, Rz, t_v[vs])
    order = np.argsort(cost)
    sym = np.eye(3)[None] if sym_R is None else np.asarray(sym_R, np.float64)
    kept = order[cluster_rotations(R[order], sym, np.deg2rad(min_sep_deg))[:top]]
    return SilhouetteCandidates(make_T(R[kept], t[kept]), chamfer[kept], iou[kept], cost[kept])
