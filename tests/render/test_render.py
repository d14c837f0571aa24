"""Renders are right: silhouettes, metric depth, crops, both backends, no leak.

Each backend runs in its own spawned process: two GL libraries' contexts do not mix in one process, and a
real program uses one backend anyway.
"""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_dilation
from scipy.spatial.transform import Rotation

from rgbtrack.cli import builtin_object
from rgbtrack.data.objects import load_object
from rgbtrack.geometry.crop import crop_K, crop_window
from rgbtrack.render import SceneState, default_lights, make_renderer

W, H = 320, 240
K = np.array([[300.0, 0, 155.3], [0, 300.0, 122.7], [0, 0, 1]])


def _pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _meshes():
    can = load_object(builtin_object("can"), units="m").mesh
    box = trimesh.creation.box((0.08, 0.05, 0.04))
    box.visual.face_colors = np.random.default_rng(0).integers(0, 255, (len(box.faces), 4))
    return [can, box]


POSES = [_pose([0.4, -0.3, 0.2], [0.01, 0.0, 0.45]), _pose([0.0, 1.2, 0.5], [-0.04, 0.03, 0.35])]


def _state(visible=(True, True)):
    return SceneState(T_cam_mesh=np.stack(POSES), visible=np.array(visible), K=K, width=W, height=H,
                      lights=default_lights())


def _checks(backend: str) -> dict:
    meshes = _meshes()
    r = make_renderer(backend)
    r.set_meshes(meshes)
    out = r.render(_state(), mask_ids=[0, 1], amodal=True)
    res = {"instance": out.instance[0], "depth": out.depth[0], "full": out.masks_full[0]}

    # projected vertices fall inside the silhouette (1 px tolerance for vertices on the outline)
    inside = []
    for k, mesh in enumerate(meshes):
        v = trimesh.transform_points(mesh.vertices, POSES[k])
        uv = np.round(v[:, :2] / v[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        sil = binary_dilation(out.masks_full[0, k], iterations=1)
        inside.append(float(sil[uv[ok, 1], uv[ok, 0]].mean()))
    res["inside"] = inside

    # depth against a ray cast at 200 pixels of the visible box
    box = meshes[1].copy().apply_transform(POSES[1])
    ys, xs = np.nonzero(out.instance[0] == 2)
    sel = np.random.default_rng(0).choice(len(xs), 200, replace=False)
    dirs = np.stack([(xs[sel] - K[0, 2]) / K[0, 0], (ys[sel] - K[1, 2]) / K[1, 1], np.ones(200)], 1)
    locs, ray_idx, _ = box.ray.intersects_location(np.zeros((200, 3)), dirs, multiple_hits=False)
    res["depth_err"] = float(np.abs(locs[:, 2] - out.depth[0][ys[sel][ray_idx], xs[sel][ray_idx]]).max())
    res["n_rays"] = len(ray_idx)

    # rendering straight into a crop window equals rendering the full frame and cropping
    box_px = np.array([100.5, 60.5, 180.5, 140.5])  # 80 x 80 pixel-aligned window
    A = crop_window(box_px, (80, 80))
    crop = r.render_poses(0, POSES[0][None], crop_K(K, A), 80, 80)
    full = r.render_poses(0, POSES[0][None], K, W, H)
    res["crop"] = (crop.depth[0], full.depth[0][61:141, 101:181], crop.rgb[0], full.rgb[0][61:141, 101:181])

    # memory stays flat over thousands of renders on one renderer
    import psutil

    proc = psutil.Process()
    for _ in range(300):
        r.render_poses(1, POSES[1][None], K, 160, 120)
    rss0 = proc.memory_info().rss
    for i in range(2500):
        r.render_poses(i % 2, POSES[i % 2][None], K, 160, 120)
    res["rss_growth_mb"] = (proc.memory_info().rss - rss0) / 2**20
    return res


def _in_process(backend: str) -> dict:
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_checks, (backend,))


@pytest.fixture(scope="module")
def results():
    return {b: _in_process(b) for b in ("mujoco", "pyrender")}


@pytest.mark.parametrize("backend", ["mujoco", "pyrender"])
def test_silhouette_contains_projected_vertices(results, backend):
    assert min(results[backend]["inside"]) > 0.99


@pytest.mark.parametrize("backend", ["mujoco", "pyrender"])
def test_depth_matches_ray_cast(results, backend):
    assert results[backend]["n_rays"] > 150
    assert results[backend]["depth_err"] < 1e-3


@pytest.mark.parametrize("backend", ["mujoco", "pyrender"])
def test_crop_render_equals_full_render_cropped(results, backend):
    d_crop, d_full, rgb_crop, rgb_full = results[backend]["crop"]
    assert (d_crop > 0).sum() > 500
    assert ((d_crop > 0) != (d_full > 0)).mean() < 0.002
    both = (d_crop > 0) & (d_full > 0)
    assert np.abs(d_crop[both] - d_full[both]).max() < 1e-4
    assert np.abs(rgb_crop[both].astype(int) - rgb_full[both].astype(int)).mean() < 2.0


@pytest.mark.parametrize("backend", ["mujoco", "pyrender"])
def test_occlusion_masks(results, backend):
    res = results[backend]
    inst, full = res["instance"], res["full"]
    # the box (nearer) hides part of the can: visible can = can's silhouette minus the box's front
    assert (inst == 1).sum() < full[0].sum()
    assert ((inst == 1) & ~full[0]).sum() == 0
    assert ((inst == 2) == full[1]).mean() > 0.999


def test_backends_agree(results):
    a, b = results["mujoco"], results["pyrender"]
    for k in (1, 2):
        ma, mb = a["instance"] == k, b["instance"] == k
        assert (ma & mb).sum() / (ma | mb).sum() > 0.99
    both = (a["depth"] > 0) & (b["depth"] > 0)
    assert np.abs(a["depth"][both] - b["depth"][both]).max() < 1e-3


@pytest.mark.parametrize("backend", ["mujoco", "pyrender"])
def test_memory_flat(results, backend):
    assert results[backend]["rss_growth_mb"] < 20
