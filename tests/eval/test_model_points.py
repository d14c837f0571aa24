"""ADD and ADD-S are taken over the object's seeded surface sample: on a low-poly model (a box, 8 vertices)
they agree with a dense reference, where the vertices' figures are far off."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from rgbtrack.data.layouts import TrackOutput, write_pose
from rgbtrack.data.objects import load_object, surface_sample
from rgbtrack.eval.sequences import evaluate
from rgbtrack.geometry.pose_error import add, adds
from rgbtrack.geometry.se3 import make_T

EXTENTS = (0.1, 0.06, 0.04)
OFFSET = np.array([0.01, 0.02, 0.03])  # the user's mesh is not centred on its bounding box
T_GT = make_T(np.eye(3), [0.0, 0.0, 0.5])
# A perturbed estimate: 20 deg about an oblique axis and 2.2 cm off (ADD-S ~1 cm).
T_EST = make_T(Rotation.from_rotvec(np.radians(20) * np.array([1, 2, 3]) / np.sqrt(14)).as_matrix(),
               [0.02, 0.0, 0.51])


@pytest.fixture
def box():
    m = trimesh.creation.box(EXTENTS)
    m.apply_translation(OFFSET)
    return m


def _errors(pts):
    args = (T_EST[:3, :3], T_EST[:3, 3], T_GT[:3, :3], T_GT[:3, 3], pts)
    return add(*args), adds(*args)


def test_sample_agrees_with_a_dense_reference_where_vertices_do_not(box, tmp_path):
    path = tmp_path / "box.obj"
    box.export(path)
    obj = load_object(path, units="m")
    add_ref, adds_ref = _errors(surface_sample(box, 20000, seed=1))  # independent, dense, in the user frame
    add_s, adds_s = _errors(obj.model_points_user())
    add_v, adds_v = _errors(np.asarray(box.vertices))
    assert add_s == pytest.approx(add_ref, rel=0.02)
    # ADD-S on P points is biased up by about half their spacing (~0.45 mm for 3000 points on this box).
    assert adds_s == pytest.approx(adds_ref, rel=0.06)
    assert abs(add_v / add_ref - 1) > 0.1 and adds_v / adds_ref > 2  # the 8 corners: 12 % and 2.6x off


def test_eval_takes_the_sample(box, tmp_path):
    """``evaluate`` scores a sequence (poses in the user's mesh frame) on the sample, not on the vertices."""
    seq = tmp_path / "gt" / "seq"
    (seq / "mesh").mkdir(parents=True)
    box.export(seq / "mesh" / "box.obj")
    write_pose(seq / "annotated_poses" / "000000.txt", T_GT)
    TrackOutput.create(tmp_path / "pred").write_pose("000000", T_EST)
    e = evaluate(tmp_path / "pred", tmp_path / "gt", units="m").errors["pred"]["seq"]
    obj = load_object(seq / "mesh" / "box.obj", units="m")
    add_s, adds_s = _errors(obj.model_points_user())
    assert e.add[0] == pytest.approx(add_s, rel=1e-9) and e.adds[0] == pytest.approx(adds_s, rel=1e-9)
    _, adds_ref = _errors(surface_sample(box, 20000, seed=1))
    assert e.adds[0] == pytest.approx(adds_ref, rel=0.06)
