"""The object model of an external BOP folder, as train, infer and eval all make it (``load_dataset_objects``):
models not centred, non-contiguous obj_ids, a symmetric object; the training crops drawn where the object is."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from rgbtrack.data.bop import (
    BopDataset,
    BopSceneWriter,
    CameraInfo,
    GTPose,
    models_info_from_mm,
    scene_dir,
    write_models,
)
from rgbtrack.data.objects import ObjectSet, load_dataset_objects, models_info_from_mesh, symmetries_from_info
from rgbtrack.geometry.se3 import make_T, transform_points
from rgbtrack.render import make_renderer
from rgbtrack.train.samples import CacheSpec, HypothesisSpec, Instance, render_item

W, H = 320, 240
K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
OFFSETS = {3: np.array([0.04, -0.02, 0.03]), 7: np.array([-0.03, 0.05, 0.0])}  # model centres, metres
FLIP_Z = make_T(np.diag([-1.0, -1.0, 1.0]), np.zeros(3))  # 180 deg about z, through the origin


def _meshes() -> dict[int, trimesh.Trimesh]:
    """Two boxes in their BOP model frames (metres), neither centred on its origin."""
    out = {}
    for obj_id, extents in ((3, (0.08, 0.05, 0.04)), (7, (0.05, 0.05, 0.09))):
        m = trimesh.creation.box(extents)
        m.apply_translation(OFFSETS[obj_id])
        m.visual.vertex_colors = np.tile([200, 120 if obj_id == 3 else 40, 60, 255], (len(m.vertices), 1))
        out[obj_id] = m
    return out


@pytest.fixture(scope="module")
def bop_root(tmp_path_factory):
    """models/ (ids 3 and 7, mm, off-centre; object 3 symmetric about a z axis through (40, -20) mm), and one
    train_pbr frame where both are rendered from their model frames at known poses."""
    root = tmp_path_factory.mktemp("external_bop")
    meshes = _meshes()
    infos = {i: models_info_from_mesh(m) for i, m in meshes.items()}
    # The symmetry of object 3 in its model frame: rotate about the z axis through its centre.
    c = OFFSETS[3]
    infos[3]["symmetries_discrete"] = [make_T(np.eye(3), c) @ FLIP_Z @ make_T(np.eye(3), -c)]
    write_models(root / "models", meshes, infos)
    poses = {3: make_T(np.eye(3), [-0.14, 0.0, 0.6]), 7: make_T(np.eye(3), [0.14, 0.01, 0.55])}
    r = make_renderer("mujoco")
    r.set_meshes([meshes[3], meshes[7]])  # the raw model-frame meshes: the true image
    ren = [r.render_poses(k, poses[i][None], K, W, H) for k, i in enumerate((3, 7))]
    rgb = np.full((H, W, 3), 90, np.uint8)
    depth = np.zeros((H, W), np.float32)
    masks = np.stack([o.depth[0] > 0 for o in ren])
    for o, m in zip(ren, masks, strict=True):
        rgb[m] = o.rgb[0][m]
        depth[m] = o.depth[0][m]
    with BopSceneWriter(scene_dir(root, "train_pbr", 0), rgb_ext=".png") as w:
        w.add_frame(0, rgb, depth, CameraInfo(K), [GTPose(i, poses[i]) for i in (3, 7)], masks, masks)
    return root


def test_ids_meshes_and_frames(bop_root):
    objects = load_dataset_objects(bop_root)
    assert list(objects) == [3, 7] and objects.index(3) == 0 and objects.index(7) == 1
    for obj_id, o in objects.items():
        np.testing.assert_allclose(o.offset, OFFSETS[obj_id], atol=1e-6)  # kept, so poses stay in BOP's frame
        np.testing.assert_allclose(o.mesh.bounds.mean(0), 0, atol=1e-9)
        user = np.asarray(o.mesh.vertices) + o.offset
        np.testing.assert_allclose(np.sort(user, 0), np.sort(_meshes()[obj_id].vertices, 0), atol=1e-6)
    with pytest.raises(ValueError, match="object 4 is not in the dataset"):
        objects.index(4)


def test_symmetries_in_metres(bop_root):
    """models_info is read in metres once: the symmetry's translation is 2 x the centre offset, not 1000x less."""
    o = load_dataset_objects(bop_root)[3]
    assert len(o.symmetries) == 2 and len(load_dataset_objects(bop_root)[7].symmetries) == 1
    S_user = o.symmetries_user[1]
    np.testing.assert_allclose(S_user[:3, 3], 2 * OFFSETS[3] * [1, 1, 0], atol=1e-9)
    # in the centred frame it is a plain rotation about the origin, and it maps the mesh onto itself
    np.testing.assert_allclose(o.symmetries[1], FLIP_Z, atol=1e-9)
    moved = trimesh.transform_points(o.mesh.vertices, o.symmetries[1])
    assert np.abs(np.sort(moved, 0) - np.sort(o.mesh.vertices, 0)).max() < 1e-9


@pytest.mark.parametrize("obj_id", [3, 7])
def test_training_crops_are_drawn_where_the_object_is(bop_root, obj_id):
    """A cache row at zero perturbation renders the mesh over the object in the observed crop."""
    ds = BopDataset(bop_root)
    objects = load_dataset_objects(bop_root)
    r = make_renderer("mujoco")
    r.set_meshes(objects.meshes)
    hyp = HypothesisSpec(group_size=1, trans_max=(0.0, 0.0, 0.0), rot_max_deg=0.0, trans_scale_p=0.0)
    spec = CacheSpec(scene_ids=(0,), obj_ids=None, min_visib=0.1, per_instance=1, crop_size=64, crop_ratio=1.2,
                     hypotheses=hyp, seed=0, renderer="mujoco", with_depth=True)
    gt_id = [3, 7].index(obj_id)
    frame = ds.read_frame(0, 0)
    item = render_item(r, objects, frame, Instance(0, 0, gt_id, obj_id), spec, np.random.default_rng(0))
    rendered = item["depth_A"][0] > 0
    observed = item["depth_B"][0] > 0  # the observed depth warped into the same crop: the object itself
    assert rendered.sum() > 200
    iou = (rendered & observed).sum() / (rendered | observed).sum()
    assert iou > 0.9, f"the rendered crop misses the object (IoU {iou:.2f})"
    # the row's target is the pose of the centred mesh the renderer drew
    np.testing.assert_allclose(item["T_gt"][0], objects[obj_id].to_centred(frame.gts[gt_id].T_cam_obj), atol=1e-5)


def test_models_info_converts_mm_to_m():
    """A models_info.json entry (mm) read as BopDataset reads it: the symmetries come out in metres, once."""
    lengths = {"diameter": 120.0, "min_x": -50.0, "min_y": -50.0, "min_z": -50.0, "size_x": 100.0,
               "size_y": 100.0, "size_z": 100.0}
    info = models_info_from_mm({
        **lengths,
        "symmetries_discrete": [[1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 50.0, 0, 0, 0, 1]],
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [10.0, 0, 0]}],
    })
    S = symmetries_from_info(info, np.radians(30.0))
    assert S.shape == (2 * 12, 4, 4)
    np.testing.assert_allclose(S[12], [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.05], [0, 0, 0, 1]])
    on_axis = np.array([[0.01, 0.0, z] for z in (-0.1, 0.0, 0.2)])
    np.testing.assert_allclose(
        transform_points(S[:12], on_axis), np.broadcast_to(on_axis, (12, 3, 3)), atol=1e-12
    )
    np.testing.assert_array_equal(symmetries_from_info(models_info_from_mm(lengths)), np.eye(4)[None])


def test_fingerprint_changes_with_what_the_renderer_draws(bop_root):
    """Training caches are keyed by it: the same objects hash alike, other geometry or colours do not."""
    a, b = load_dataset_objects(bop_root), load_dataset_objects(bop_root)
    assert a.fingerprint() == b.fingerprint()
    obj_id = min(a)
    recoloured = a[obj_id].mesh.copy()
    recoloured.visual.vertex_colors = np.full((len(recoloured.vertices), 4), 200, np.uint8)
    moved = a[obj_id].mesh.copy().apply_translation([0.001, 0, 0])
    for mesh in (recoloured, moved):
        other = ObjectSet({**{i: a[i] for i in a}, obj_id: replace(a[obj_id], mesh=mesh)})
        assert other.fingerprint() != a.fingerprint()
