"""BOP writer/reader round trip, GT info as bop_toolkit computes it, models, errors, atomic writes."""

import json
import os
import subprocess

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from rgbtrack.data.bop import (
    BopDataset,
    BopFormatError,
    BopSceneWriter,
    CameraInfo,
    GTInfo,
    GTPose,
    scene_dir,
    write_models,
)
from rgbtrack.data.io import (
    atomic_dir,
    read_image,
    remove_stale_tmp,
    write_bytes_atomic,
    write_image_atomic,
    write_json_atomic,
)
from rgbtrack.data.layouts import BOP_PATHS
from rgbtrack.data.objects import models_info_from_mesh

H, W = 48, 64
K = np.array([[80.0, 0.0, 31.5], [0.0, 82.0, 23.5], [0.0, 0.0, 1.0]])
DEPTH_SCALE = 0.1  # mm per depth unit -> 1e-4 m resolution


def _pose(seed: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = [0.05 * seed - 0.03, 0.0123, 0.6 + 0.01 * seed]
    return T


def _frame(seed: int):
    """Object 1 (rows 10..29, cols 5..24) half hidden by object 2 (rows 20..39, cols 0..44) in front of it,
    plus an object outside the image; a 10-pixel hole without depth on object 1's visible part."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    masks = np.zeros((3, H, W), bool)
    masks[0, 10:30, 5:25] = True
    masks[1, 20:40, 0:45] = True
    visib = masks.copy()
    visib[0] &= ~masks[1]
    depth = np.full((H, W), 1.23456, np.float32)
    depth[visib[0]] = 0.51234
    depth[visib[1]] = 0.40007
    depth[10:12, 5:10] = 0.0
    gts = [GTPose(1, _pose(seed)), GTPose(2, _pose(seed + 10)), GTPose(1, _pose(seed + 20))]
    return rgb, depth, gts, masks, visib


EXPECTED_INFOS = [
    GTInfo([5, 10, 19, 19], [5, 10, 19, 9], 400, 390, 200, 0.5),
    GTInfo([0, 20, 44, 19], [0, 20, 44, 19], 900, 900, 900, 1.0),
    GTInfo([-1, -1, -1, -1], [-1, -1, -1, -1], 0, 0, 0, 0.0),
]


def _write_scene(root, n_frames=2):
    frames = [_frame(i) for i in range(n_frames)]
    T_cam_world = _pose(7)
    with BopSceneWriter(scene_dir(root, "train_pbr", 0), rgb_ext=".png", depth_scale=DEPTH_SCALE) as w:
        infos = []
        for im_id, (rgb, depth, gts, masks, visib) in enumerate(frames):
            cam = CameraInfo(K, T_cam_world=T_cam_world if im_id == 0 else None)
            infos.append(w.add_frame(im_id, rgb, depth, cam, gts, masks, visib))
    return frames, infos, T_cam_world


def test_scene_round_trip(tmp_path):
    frames, infos, T_cam_world = _write_scene(tmp_path)
    assert infos[0] == EXPECTED_INFOS

    ds = BopDataset(tmp_path, "train_pbr")
    assert ds.scene_ids() == [0]
    assert ds.im_ids(0) == [0, 1]
    for im_id, (rgb, depth, gts, masks, visib) in enumerate(frames):
        fr = ds.read_frame(0, im_id)
        assert (fr.scene_id, fr.im_id) == (0, im_id)
        np.testing.assert_array_equal(fr.rgb, rgb)
        assert fr.depth.dtype == np.float32 and fr.depth.shape == (H, W)
        assert np.all((fr.depth == 0) == (depth == 0))
        assert np.abs(fr.depth - depth).max() <= 0.5 * DEPTH_SCALE / 1000 + 1e-6
        np.testing.assert_array_equal(fr.masks, masks)
        np.testing.assert_array_equal(fr.masks_visib, visib)
        assert fr.masks.dtype == bool and fr.masks.shape == (3, H, W)
        assert fr.infos == EXPECTED_INFOS
        np.testing.assert_array_equal(fr.camera.K, K)
        assert fr.camera.depth_scale == DEPTH_SCALE
        for got, want in zip(fr.gts, gts, strict=True):
            assert got.obj_id == want.obj_id
            np.testing.assert_allclose(got.T_cam_obj[:3, :3], want.T_cam_obj[:3, :3], rtol=0, atol=1e-9)
            np.testing.assert_allclose(got.T_cam_obj[:3, 3], want.T_cam_obj[:3, 3], rtol=0, atol=1e-6)
            np.testing.assert_array_equal(got.T_cam_obj[3], [0, 0, 0, 1])
    np.testing.assert_allclose(ds.camera(0, 0).T_cam_world, T_cam_world, atol=1e-9)
    assert ds.camera(0, 1).T_cam_world is None

    # the files themselves: string keys, millimetres
    sdir = scene_dir(tmp_path, "train_pbr", 0)
    scene_gt = json.loads((sdir / BOP_PATHS["scene_gt"]).read_text())
    assert list(scene_gt) == ["0", "1"]
    np.testing.assert_allclose(scene_gt["0"][0]["cam_t_m2c"], frames[0][2][0].T_cam_obj[:3, 3] * 1000)
    cam = json.loads((sdir / BOP_PATHS["scene_camera"]).read_text())["0"]
    assert cam["depth_scale"] == DEPTH_SCALE and len(cam["cam_K"]) == 9
    np.testing.assert_allclose(cam["cam_t_w2c"], T_cam_world[:3, 3] * 1000)
    depth_png = read_image(sdir / BOP_PATHS["depth"].format(im_id=0))
    assert depth_png.dtype == np.uint16 and depth_png[30, 30] == round(400.07 / DEPTH_SCALE)
    mask_png = read_image(sdir / BOP_PATHS["mask_visib"].format(im_id=0, gt_id=0))
    assert mask_png.dtype == np.uint8 and set(np.unique(mask_png)) == {0, 255}


def test_jpeg_rgb_and_depth_overflow(tmp_path):
    rgb, depth, gts, masks, visib = _frame(0)
    w = BopSceneWriter(tmp_path / "s", rgb_ext=".jpg", depth_scale=DEPTH_SCALE)
    w.add_frame(0, rgb, depth, CameraInfo(K), gts, masks, visib)
    assert (tmp_path / "s" / BOP_PATHS["rgb"].format(im_id=0, ext=".jpg")).is_file()
    too_far = depth.copy()
    too_far[0, 0] = 7.0  # > 65535 * 0.1 mm
    with pytest.raises(ValueError, match="overflows uint16"):
        w.add_frame(1, rgb, too_far, CameraInfo(K), gts, masks, visib)
    with pytest.raises(ValueError, match="added twice"):
        w.add_frame(0, rgb, depth, CameraInfo(K), gts, masks, visib)


def _textured_box() -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    image = Image.fromarray(np.random.default_rng(1).integers(0, 256, (8, 8, 3), dtype=np.uint8))
    box.visual = trimesh.visual.TextureVisuals(
        uv=uv, material=trimesh.visual.material.SimpleMaterial(image=image)
    )
    return box


def test_models_round_trip(tmp_path):
    box = _textured_box()
    info = models_info_from_mesh(box)
    assert info["diameter"] == pytest.approx(np.sqrt(0.1**2 + 0.2**2 + 0.3**2))
    assert info["min_x"] == pytest.approx(-0.05) and info["size_z"] == pytest.approx(0.3)
    sym = np.eye(4)
    sym[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    sym[:3, 3] = [0.0, 0.0, 0.01]
    info["symmetries_discrete"] = [sym]
    info["symmetries_continuous"] = [
        {"axis": np.array([0.0, 0.0, 1.0]), "offset": np.array([0.0, 0.0, 0.005])}
    ]
    models_dir = tmp_path / BOP_PATHS["models_dir"]
    write_models(models_dir, {3: box}, {3: info})

    raw = json.loads((models_dir / BOP_PATHS["models_info"]).read_text())["3"]
    assert raw["diameter"] == pytest.approx(1000 * info["diameter"])
    assert raw["symmetries_discrete"][0][11] == pytest.approx(10.0)  # translation z, mm
    assert raw["symmetries_continuous"][0]["offset"] == pytest.approx([0.0, 0.0, 5.0])

    back = BopDataset(tmp_path).models_info()[3]
    for k in ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
        assert back[k] == pytest.approx(info[k], abs=1e-12)
    np.testing.assert_allclose(back["symmetries_discrete"][0], sym, atol=1e-12)
    np.testing.assert_allclose(back["symmetries_continuous"][0]["offset"], [0, 0, 0.005], atol=1e-12)

    ply = trimesh.load(BopDataset(tmp_path).model_path(3), force="mesh")
    np.testing.assert_allclose(ply.extents, 1000 * box.extents, rtol=1e-6)
    assert ply.visual.kind == "vertex" and ply.visual.vertex_colors.shape[0] == len(ply.vertices)
    with pytest.raises(BopFormatError, match="obj_000004.ply"):
        BopDataset(tmp_path).model_path(4)


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_missing_and_corrupt_scene_gt(tmp_path):
    _write_scene(tmp_path, n_frames=1)
    gt_path = scene_dir(tmp_path, "train_pbr", 0) / BOP_PATHS["scene_gt"]

    with pytest.raises(BopFormatError) as exc:
        BopDataset(tmp_path).gt(0, 5)
    assert "scene_gt.json: frame 5 missing" in _one_line(exc)

    gt_path.write_text('{"0": [{"cam_R_m2c": [1, 0, 0]')
    with pytest.raises(BopFormatError) as exc:
        BopDataset(tmp_path).read_frame(0, 0)
    assert "scene_gt.json" in _one_line(exc) and "invalid JSON" in str(exc.value)

    gt_path.write_text('{"0": [{"cam_R_m2c": [1, 0, 0], "cam_t_m2c": [0, 0, 1], "obj_id": 1}]}')
    with pytest.raises(BopFormatError, match="scene_gt.json: frame 0 .* cam_R_m2c must be 9"):
        BopDataset(tmp_path).im_ids(0)

    gt_path.unlink()
    with pytest.raises(BopFormatError) as exc:
        BopDataset(tmp_path).im_ids(0)
    assert "scene_gt.json: missing in" in _one_line(exc) and str(gt_path.parent) in str(exc.value)

    with pytest.raises(BopFormatError, match="test: split folder missing"):
        BopDataset(tmp_path, "test").scene_ids()


def test_missing_image_names_file(tmp_path):
    _write_scene(tmp_path, n_frames=1)
    mask = scene_dir(tmp_path, "train_pbr", 0) / BOP_PATHS["mask"].format(im_id=0, gt_id=1)
    mask.unlink()
    with pytest.raises(BopFormatError, match="000000_000001.png"):
        BopDataset(tmp_path).read_frame(0, 0)
    mask.write_bytes(b"not a png")
    with pytest.raises(BopFormatError, match="cannot decode"):
        BopDataset(tmp_path).read_frame(0, 0)


def test_atomic_dir(tmp_path):
    final = tmp_path / "000001"
    with pytest.raises(RuntimeError), atomic_dir(final) as tmp:
        write_json_atomic(tmp / "a.json", {"x": 1})
        raise RuntimeError("killed half way")
    assert not final.exists() and list(tmp_path.iterdir()) == []

    with atomic_dir(final) as tmp:
        write_json_atomic(tmp / "a.json", {"x": 1})
        assert not final.exists()
    assert json.loads((final / "a.json").read_text()) == {"x": 1}
    with pytest.raises(FileExistsError), atomic_dir(final):
        pass
    with atomic_dir(final, overwrite=True) as tmp:
        write_json_atomic(tmp / "b.json", [1, 2])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000001"]
    assert sorted(p.name for p in final.iterdir()) == ["b.json"]


def test_remove_stale_tmp(tmp_path):
    proc = subprocess.Popen(["true"])
    proc.wait()  # a pid that is no longer alive
    dead, alive = proc.pid, os.getpid()
    (tmp_path / f".tmp-000002-{dead}").mkdir()
    (tmp_path / f".tmp-scene_gt.json-{dead}.0a1b2c3d").write_text("partial")
    (tmp_path / f".tmp-000003-{alive}").mkdir()
    (tmp_path / "000004").mkdir()
    removed = remove_stale_tmp(tmp_path)
    assert sorted(p.name for p in removed) == sorted(
        [f".tmp-000002-{dead}", f".tmp-scene_gt.json-{dead}.0a1b2c3d"]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f".tmp-000003-{alive}", "000004"])
    assert remove_stale_tmp(tmp_path / "missing") == []


def test_image_io(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    rgb[0, 0] = [255, 0, 0]
    np.testing.assert_array_equal(read_image(write_image_atomic(tmp_path / "c.png", rgb)), rgb)
    jpg = read_image(write_image_atomic(tmp_path / "c.jpg", np.full((8, 8, 3), [200, 30, 10], np.uint8)))
    assert np.abs(jpg.astype(int) - [200, 30, 10]).max() < 8  # RGB order kept through BGR files
    d16 = np.array([[0, 1], [65535, 1234]], np.uint16)
    np.testing.assert_array_equal(read_image(write_image_atomic(tmp_path / "d.png", d16)), d16)
    m = np.array([[True, False]])
    np.testing.assert_array_equal(read_image(write_image_atomic(tmp_path / "m.png", m)), [[255, 0]])

    with pytest.raises(ValueError, match="f.png"):
        write_image_atomic(tmp_path / "f.png", np.zeros((2, 2), np.float32))
    with pytest.raises(FileNotFoundError, match="nope.png"):
        read_image(tmp_path / "nope.png")
    write_bytes_atomic(tmp_path / "bad.png", b"\x89PNG garbage")
    with pytest.raises(ValueError, match="bad.png: cannot decode"):
        read_image(tmp_path / "bad.png")
    with pytest.raises(ValueError, match="n.json"):
        write_json_atomic(tmp_path / "n.json", {"x": float("nan")})
    # failed writes leave neither the file nor a temp behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.png", "c.jpg", "c.png", "d.png", "m.png"]
