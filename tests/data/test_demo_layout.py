"""FoundationPose demo / YCBInEOAT sequence layout: round trip and errors."""

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from rgbtrack.data.demo_layout import DemoSequence, write_demo_frame, write_demo_mesh
from rgbtrack.data.io import write_image_atomic
from rgbtrack.data.layouts import DEMO_PATHS, read_cam_K, read_pose, write_cam_K, write_pose

H, W = 24, 32
K = np.array([[500.123456789, 0.0, 15.5], [0.0, 501.0, 11.5], [0.0, 0.0, 1.0]])


def _pose(seed: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = [0.01 * seed, -0.02, 0.5 + 1e-7 * seed]
    return T


def _textured_mesh() -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    image = Image.fromarray(np.random.default_rng(1).integers(0, 256, (16, 16, 3), dtype=np.uint8))
    mesh.visual = trimesh.visual.TextureVisuals(
        uv=uv, material=trimesh.visual.material.SimpleMaterial(image=image)
    )
    return mesh


def test_sequence_round_trip(tmp_path):
    seq = tmp_path / "seq"
    rng = np.random.default_rng(0)
    rgbs = rng.integers(0, 256, (3, H, W, 3), dtype=np.uint8)
    depths = rng.uniform(0.3, 2.0, (3, H, W)).astype(np.float32)
    depths[:, :2] = 0.0
    mask = np.zeros((H, W), bool)
    mask[5:15, 8:20] = True
    for i in range(3):
        write_demo_frame(
            seq,
            i,
            rgbs[i],
            depth_m=depths[i] if i < 2 else None,
            mask=mask if i == 0 else None,
            T_cam_obj=_pose(i),
        )
    write_cam_K(seq / DEMO_PATHS["cam_K"], K)
    mesh = _textured_mesh()
    obj_path = write_demo_mesh(seq, mesh, "thing")
    assert sorted(p.name for p in obj_path.parent.iterdir()) == ["thing.mtl", "thing.obj", "thing.png"]

    s = DemoSequence(seq)
    assert len(s) == 3 and [p.name for p in s.rgb_paths] == ["000000.png", "000001.png", "000002.png"]
    np.testing.assert_array_equal(s.K, K)  # exact: floats written at full precision
    for i in range(3):
        np.testing.assert_array_equal(s.rgb(i), rgbs[i])
        np.testing.assert_array_equal(s.gt_pose(i), _pose(i))
    for i in range(2):
        d = s.depth(i)
        assert d.dtype == np.float32 and np.all(d[:2] == 0)
        assert np.abs(d - depths[i]).max() <= 0.0005 + 1e-6  # millimetre storage
    assert s.depth(2) is None
    np.testing.assert_array_equal(s.mask(0), mask)
    assert s.mask(1) is None

    assert s.mesh_path == obj_path
    back = trimesh.load(s.mesh_path, force="mesh")
    assert back.visual.material.image is not None and back.visual.material.image.size == (16, 16)
    assert back.visual.uv.shape == (len(back.vertices), 2)
    np.testing.assert_allclose(back.bounds, mesh.bounds, atol=1e-7)  # metres kept


def test_timestamp_named_frames(tmp_path):
    """Original YCBInEOAT sequences name frames by timestamp: masks and poses match by file stem."""
    seq = tmp_path / "seq"
    stem = "1581120424100262102"
    write_image_atomic(seq / DEMO_PATHS["rgb_dir"] / f"{stem}.png", np.zeros((H, W, 3), np.uint8))
    colour_mask = np.zeros((H, W, 3), np.uint8)
    colour_mask[3:6, 4:9, 1] = 255
    write_image_atomic(seq / DEMO_PATHS["mask"].format(stem=stem), colour_mask)
    write_cam_K(seq / "cam_K.txt", K)
    s = DemoSequence(seq)
    assert s.mask(0).sum() == 15 and s.gt_pose(0) is None and s.depth(0) is None and s.mesh_path is None


def test_errors_name_the_file(tmp_path):
    seq = tmp_path / "seq"
    with pytest.raises(FileNotFoundError, match="seq/rgb: rgb folder missing"):
        DemoSequence(seq)
    (seq / "rgb").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="seq/rgb: no image frames"):
        DemoSequence(seq)
    write_demo_frame(seq, 0, np.zeros((H, W, 3), np.uint8))
    with pytest.raises(FileNotFoundError, match="cam_K.txt: no such file"):
        DemoSequence(seq)

    k_path = seq / "cam_K.txt"
    k_path.write_text("1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match=r"cam_K.txt: expected a 3x3 matrix, got \(2, 3\)"):
        read_cam_K(k_path)
    k_path.write_text("1 0 0\n0 1 0\n0 0 nan\n")
    with pytest.raises(ValueError, match="cam_K.txt: non-finite"):
        read_cam_K(k_path)
    k_path.write_text("1 0 zero\n")
    with pytest.raises(ValueError, match="cam_K.txt: not a whitespace-separated"):
        DemoSequence(seq)

    pose_path = tmp_path / "p.txt"
    write_pose(pose_path, np.eye(4))
    np.testing.assert_array_equal(read_pose(pose_path), np.eye(4))
    pose_path.write_text("1 0 0\n0 1 0\n0 0 1\n")
    with pytest.raises(ValueError, match="p.txt: expected a 4x4"):
        read_pose(pose_path)
    with pytest.raises(FileNotFoundError, match="q.txt"):
        read_pose(tmp_path / "q.txt")
    with pytest.raises(ValueError, match="overflows uint16"):
        write_demo_frame(seq, 1, np.zeros((H, W, 3), np.uint8), depth_m=np.full((H, W), 70.0))
