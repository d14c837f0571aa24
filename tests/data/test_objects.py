"""Mesh loading: units, recentring, diameter, model points, and one-line errors for bad files."""

from __future__ import annotations

import hashlib
import logging
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from rgbtrack.cli import builtin_object
from rgbtrack.data.objects import MODEL_POINTS, MeshError, load_object, mesh_diameter, surface_sample


def _box_file(tmp_path, extents, offset=(0, 0, 0), name="box.ply"):
    m = trimesh.creation.box(extents)
    m.apply_translation(offset)
    path = tmp_path / name
    m.export(path)
    return path


def test_units_and_recentring(tmp_path):
    path = _box_file(tmp_path, (100, 60, 40), offset=(10, 20, 30))  # millimetres, off-centre
    obj = load_object(path, units="mm")
    assert np.allclose(obj.mesh.extents, [0.1, 0.06, 0.04])
    assert np.allclose(obj.mesh.bounds.mean(axis=0), 0, atol=1e-9)
    assert np.allclose(obj.offset, [0.01, 0.02, 0.03])
    assert obj.diameter == pytest.approx(np.linalg.norm([0.1, 0.06, 0.04]))
    # T_centred_user maps the user's points (in metres) onto the centred mesh
    user_pts = trimesh.load(path).vertices * 0.001
    centred = trimesh.transform_points(user_pts, obj.T_centred_user)
    assert np.allclose(np.sort(centred, axis=0), np.sort(obj.mesh.vertices, axis=0))
    info = obj.models_info()
    assert info["size_x"] == pytest.approx(0.1) and info["min_y"] == pytest.approx(-0.03)


def test_auto_units_warns(tmp_path, caplog):
    path = _box_file(tmp_path, (10, 6, 4))  # centimetres
    with caplog.at_level(logging.WARNING):
        obj = load_object(path, units="auto")
    assert obj.units == "cm" and "look like cm" in caplog.text
    assert np.allclose(obj.mesh.extents, [0.1, 0.06, 0.04])


def test_mm_mesh_declared_as_metres_is_refused(tmp_path):
    path = _box_file(tmp_path, (100, 60, 40))
    with pytest.raises(MeshError, match=r"box.ply: declared units 'm' give a .*units=mm"):
        load_object(path, units="m")


@pytest.mark.parametrize(
    "content, match",
    [(None, "mesh file not found"), (b"ply\nformat garbage\n", "cannot read mesh"), (b"", "cannot read mesh|no faces")],
)
def test_bad_files(tmp_path, content, match):
    path = tmp_path / "bad.ply"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(MeshError, match=match) as e:
        load_object(path)
    assert "\n" not in str(e.value) and "bad.ply" in str(e.value)


def test_no_faces(tmp_path):
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n")
    with pytest.raises(MeshError, match="points.obj: not a mesh, or a mesh with no faces"):
        load_object(path)


def test_missing_texture_image(tmp_path):
    src = builtin_object("can")
    for f in src.parent.iterdir():
        if f.suffix != ".png":
            (tmp_path / f.name).write_bytes(f.read_bytes())
    with pytest.raises(MeshError, match=r"can.obj: texture image can.png .* not found"):
        load_object(tmp_path / "can.obj")


def test_shipped_objects_load_textured():
    for name in ("box", "can", "bottle"):
        obj = load_object(builtin_object(name), units="auto")
        assert obj.units == "m" and obj.textured
        assert 0.05 < obj.diameter < 0.3


def test_diameter_matches_brute_force():
    pts = np.random.default_rng(0).normal(size=(300, 3))
    brute = np.linalg.norm(pts[:, None] - pts[None], axis=-1).max()
    assert mesh_diameter(pts) == pytest.approx(brute)


def test_obj_with_a_latin1_comment_loads(tmp_path):
    """Many exporters write comments in the OS's code page; trimesh decodes them with charset_normalizer."""
    path = tmp_path / "latin.obj"
    text = trimesh.exchange.obj.export_obj(trimesh.creation.box((0.1, 0.06, 0.04)))
    path.write_bytes("# modèle créé à Montréal\n".encode("latin-1") + text.encode())
    assert load_object(path, units="m").diameter == pytest.approx(np.linalg.norm([0.1, 0.06, 0.04]))


def test_an_image_renamed_to_obj_is_not_a_mesh(tmp_path):
    path = tmp_path / "texture.obj"
    path.write_bytes(builtin_object("box").with_suffix(".png").read_bytes())
    with pytest.raises(MeshError, match="texture.obj: not a mesh, the file is a PNG image"):
        load_object(path, units="m")


def test_model_points_are_area_uniform_on_the_surface(tmp_path):
    """A box has 8 vertices; its model points cover each face pair in proportion to its area."""
    extents = np.array([0.1, 0.06, 0.04])
    obj = load_object(_box_file(tmp_path, extents * 1000, offset=(10, 20, 30)), units="mm")
    assert len(obj.mesh.vertices) == 8
    pts = obj.model_points()
    assert pts.shape == (MODEL_POINTS, 3) and pts.dtype == np.float64
    on_face = np.abs(np.abs(pts) - extents / 2) < 1e-9  # (P, 3): on the face pair normal to each axis
    assert np.all(np.abs(pts) <= extents / 2 + 1e-9) and np.all(on_face.any(axis=1))  # on the surface
    areas = np.array([extents[1] * extents[2], extents[0] * extents[2], extents[0] * extents[1]])
    np.testing.assert_allclose(on_face.mean(axis=0), areas / areas.sum(), atol=0.03)  # binomial sd ~0.009
    np.testing.assert_allclose(obj.model_points_user(), pts + [0.01, 0.02, 0.03], atol=1e-12)


def test_model_points_are_deterministic(tmp_path):
    path = _box_file(tmp_path, (100, 60, 40))
    obj = load_object(path, units="mm")
    pts = obj.model_points()
    assert obj.model_points() is pts and not pts.flags.writeable  # computed once, kept read-only
    np.testing.assert_array_equal(load_object(path, units="mm").model_points(), pts)
    assert obj.model_points(500).shape == (500, 3)
    code = ("import hashlib, trimesh; from rgbtrack.data.objects import surface_sample; "
            "print(hashlib.sha256(surface_sample(trimesh.creation.box((0.1, 0.06, 0.04))).tobytes()).hexdigest())")
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    here = surface_sample(trimesh.creation.box((0.1, 0.06, 0.04)))
    assert other == hashlib.sha256(here.tobytes()).hexdigest()  # the same points in another process
