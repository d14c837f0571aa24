"""The template bank: built from renders, cached on disk for its own mesh only (in the user's cache by default),
matched against a mask."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rgbtrack.cli import builtin_object
from rgbtrack.data.layouts import USER_CACHE_ENV, template_bank_file, user_cache_dir
from rgbtrack.data.objects import load_object
from rgbtrack.geometry.se3 import make_T, rotation_angle
from rgbtrack.render import make_renderer, templates
from rgbtrack.render.templates import bank_key, match_silhouette, template_bank

W, H = 640, 480
K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])


def _file(root, mesh, subdivisions, n_points):
    """The bank's file in the cache folder ``root``, as the callers of template_bank name it."""
    return template_bank_file(bank_key(mesh.vertices, mesh.faces, subdivisions, n_points), root)


@pytest.fixture(scope="module")
def bottle():
    """The shipped bottle (no symmetries) in a MuJoCo renderer, and the renderer."""
    obj = load_object(builtin_object("bottle"), units="m")
    r = make_renderer("mujoco")
    r.set_meshes([obj.mesh])
    return obj, r


@pytest.mark.parametrize("rotvec,t", [([0.4, -0.3, 0.2], [0.06, -0.04, 0.5]), ([1.9, 0.3, -0.8], [-0.1, 0.05, 0.7])])
def test_matching_a_rendered_mask_finds_its_pose(bottle, tmp_path, rotvec, t):
    obj, r = bottle
    bank = template_bank(r, 0, obj.mesh, obj.radius, 3, 64, cache=_file(tmp_path, obj.mesh, 3, 64))
    T_gt = make_T(Rotation.from_rotvec(rotvec).as_matrix(), np.array(t))
    mask = r.render_poses(0, T_gt[None], K, W, H).depth[0] > 0
    c = match_silhouette(bank, mask, K, inplane=36, top=16)
    rot = np.rad2deg(rotation_angle(c.T_cam_obj[:, :3, :3], T_gt[:3, :3]))
    z_err = np.abs(c.T_cam_obj[:, 2, 3] - T_gt[2, 3]) / T_gt[2, 3]
    best = int(np.argmin(rot))
    # Off the optical axis the template, matched in the camera that looks down the mask's ray, still fits:
    # a candidate within the bank's spacing (8 deg views, 10 deg in-plane), at the depth its area implies.
    assert rot[best] < 12 and z_err[best] < 0.05, (rot, z_err)
    assert np.linalg.norm(c.T_cam_obj[best, :2, 3] - T_gt[:2, 3]) < 0.1 * obj.radius
    assert c.iou[0] > 0.85 and np.all(np.diff(c.cost) >= 0)
    # every candidate is 10 deg or more from every other (no symmetries here)
    sep = np.rad2deg(rotation_angle(c.T_cam_obj[:, None, :3, :3], c.T_cam_obj[None, :, :3, :3]))
    assert sep[~np.eye(len(sep), dtype=bool)].min() >= 10 - 1e-6


def test_a_cached_bank_serves_its_own_mesh_only(bottle, tmp_path, monkeypatch):
    obj, r = bottle
    first = template_bank(r, 0, obj.mesh, obj.radius, 1, 32, cache=_file(tmp_path, obj.mesh, 1, 32))
    files = list((tmp_path / "templates").glob("*.npz"))
    assert len(files) == 1 and files[0].stem == bank_key(obj.mesh.vertices, obj.mesh.faces, 1, 32)
    assert files[0].stat().st_size < 50e6

    built = []
    real = templates.build_contour_model
    monkeypatch.setattr(templates, "build_contour_model", lambda *a, **k: built.append(a) or real(*a, **k))
    again = template_bank(r, 0, obj.mesh, obj.radius, 1, 32, cache=_file(tmp_path, obj.mesh, 1, 32))
    assert not built and np.allclose(again.points, first.points, atol=1e-6) and np.allclose(again.area, first.area)

    # another mesh (the same shape, larger), or other settings: another key, so a new build
    bigger = obj.mesh.copy()
    bigger.apply_scale(1.5)
    template_bank(r, 0, bigger, obj.radius, 1, 32, cache=_file(tmp_path, bigger, 1, 32))
    template_bank(r, 0, obj.mesh, obj.radius, 1, 16, cache=_file(tmp_path, obj.mesh, 1, 16))
    assert len(built) == 2 and len(list((tmp_path / "templates").glob("*.npz"))) == 3

    # a file under this mesh's name that holds another's bank is rebuilt, never used
    other = tmp_path / "templates" / f"{bank_key(bigger.vertices, bigger.faces, 1, 32)}.npz"
    files[0].write_bytes(other.read_bytes())
    template_bank(r, 0, obj.mesh, obj.radius, 1, 32, cache=files[0])
    assert len(built) == 3
    # no cache file: built every time, nothing written
    template_bank(r, 0, obj.mesh, obj.radius, 1, 32, cache=None)
    assert len(built) == 4 and len(list((tmp_path / "templates").glob("*.npz"))) == 3


def test_the_user_cache_is_rgbtrack_cache_else_xdg_else_home(tmp_path, monkeypatch):
    """$RGBTRACK_CACHE (set for the test session by conftest), else $XDG_CACHE_HOME/rgbtrack, else
    ~/.cache/rgbtrack; a bank's file is templates/KEY.npz in it."""
    monkeypatch.setenv(USER_CACHE_ENV, str(tmp_path / "mine"))
    assert user_cache_dir() == tmp_path / "mine"
    assert template_bank_file("abc") == tmp_path / "mine" / "templates" / "abc.npz"
    assert template_bank_file("abc", tmp_path) == tmp_path / "templates" / "abc.npz"
    monkeypatch.delenv(USER_CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert user_cache_dir() == tmp_path / "xdg" / "rgbtrack"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert user_cache_dir() == tmp_path / "home" / ".cache" / "rgbtrack"


def test_areas_follow_the_inverse_square_of_depth(bottle, tmp_path):
    obj, r = bottle
    bank = template_bank(r, 0, obj.mesh, obj.radius, 1, 32, cache=_file(tmp_path, obj.mesh, 1, 32))
    R = Rotation.from_rotvec([0.3, 1.1, -0.4]).as_matrix()
    mask = r.render_poses(0, make_T(R, np.array([0.0, 0.0, 0.8]))[None], K, W, H).depth[0] > 0
    # the nearest of 42 views: within 20 %, and the in-plane angle changes nothing
    expect = bank.area_1m(R[None])[0] * K[0, 0] * K[1, 1] / 0.8**2
    assert abs(mask.sum() / expect - 1) < 0.2
    Rz = Rotation.from_rotvec([0, 0, 1.0]).as_matrix()
    assert bank.area_1m((Rz @ R)[None])[0] == bank.area_1m(R[None])[0]
