"""``python -m rgbtrack.track`` end to end: outputs for every frame, BOP scenes as input, clear errors."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import trimesh

from rgbtrack.cli import SHIPPED_BUNDLE, compose
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.layouts import TrackOutput, read_pose
from rgbtrack.errors import RgbtrackError
from rgbtrack.infer.pipeline import run
from tests.conftest import FAST_REGISTER, refused, run_cli


def _track_args(seq, out, *extra) -> list[str]:
    args = {"seq": seq, "bundle": SHIPPED_BUNDLE, "out": out, "units": "m", "progress": "false",
            **dict(a.split("=", 1) for a in FAST_REGISTER)}
    args.update(a.split("=", 1) for a in extra)
    return [f"{k}={v}" for k, v in args.items()]


def _track(seq, out, *extra):
    return run_cli("track", *_track_args(seq, out, *extra))


@pytest.mark.slow
def test_track_writes_a_pose_for_every_frame(box_data, box_seq, tmp_path):
    seq = box_data / "sequences" / "000000"
    _track(seq, tmp_path / "out", "overlay=true")
    poses = sorted((tmp_path / "out" / "ob_in_cam").glob("*.txt"))
    assert len(poses) == len(box_seq)
    # Frames of the full occlusion still get a pose (the filter's prediction), flagged in the log.
    log = (tmp_path / "out" / "track_log.csv").read_text().splitlines()
    assert len(log) == len(box_seq) + 1 and any(",lost,1," in row for row in log)
    T = read_pose(poses[3])
    G = box_seq.gt_pose(3)
    assert np.linalg.norm(T[:3, 3] - G[:3, 3]) < 0.03
    csv = (tmp_path / "out" / "results_bop.csv").read_text().splitlines()
    assert csv[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(csv) == len(box_seq) + 1
    assert len(list((tmp_path / "out" / "overlay").glob("*.png"))) == len(box_seq)


@pytest.mark.slow
def test_track_reads_a_video_with_its_files_named(box_data, box_seq, tmp_path):
    """seq=clip.avi mask= cam_K= mesh=: the frames of a video, named by index, tracked like the folder."""
    seq = box_data / "sequences" / "000000"
    n = 8
    clip = tmp_path / "clip.avi"
    rgb0 = cv2.imread(str(seq / "rgb" / "000000.png"))
    # lossless (FFV1): the frames are the folder's, so the poses are what tracking the folder gives
    w = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (rgb0.shape[1], rgb0.shape[0]))
    for i in range(n):
        w.write(cv2.imread(str(seq / "rgb" / f"{i:06d}.png")))
    w.release()
    mesh = next((seq / "mesh").glob("*.obj"))
    files = [f"mask={seq / 'masks' / '000000.png'}", f"cam_K={seq / 'cam_K.txt'}", f"mesh={mesh}"]
    _track(clip, tmp_path / "out", *files)
    poses = sorted(p.stem for p in (tmp_path / "out" / "ob_in_cam").glob("*.txt"))
    assert poses == [f"{i:06d}" for i in range(n)]
    T, G = read_pose(tmp_path / "out" / "ob_in_cam" / "000003.txt"), box_seq.gt_pose(3)
    assert np.linalg.norm(T[:3, 3] - G[:3, 3]) < 0.03  # as test_track_writes_a_pose_for_every_frame
    err = _error(clip, tmp_path, *files[1:])
    assert "clip.avi: a video needs mask=FILE" in err
    # the same keys replace a folder's own files
    other_K = tmp_path / "K.txt"
    other_K.write_text("1000 0 960\n0 1000 540\n0 0 1\n")
    assert "K.txt: principal point cx=960.0" in _error(seq, tmp_path, f"cam_K={other_K}")


@pytest.mark.slow
def test_track_reads_a_bop_scene(box_data, tmp_path):
    """A BOP scene as input: one pose per image, named by its im_id, in the BOP model's frame (mm PLY)."""
    _track(box_data / "test" / "000000", tmp_path / "bop", "mode=no_recovery")
    ds = BopDataset(box_data, "test")
    im_ids = ds.im_ids(0)
    poses = sorted((tmp_path / "bop" / "ob_in_cam").glob("*.txt"))
    assert [p.stem for p in poses] == [f"{i:06d}" for i in im_ids]
    K = ds.camera(0, im_ids[0]).K
    for i in im_ids[:4]:  # before the fast motion: the object's centre where the ground truth has it
        # (in the image, within 20 px: the dataset's PLY has vertex colours only, and registration with it
        # is worse than with the textured mesh, by 11 px and 13 cm in depth on frame 0 when measured)
        T, G = read_pose(poses[i]), ds.gt(0, i)[0].T_cam_obj
        uv = [(K @ x)[:2] / (K @ x)[2] for x in (T[:3, 3], G[:3, 3])]
        assert np.linalg.norm(uv[0] - uv[1]) < 20.0, i


@pytest.fixture
def broken_seq(box_data, tmp_path):
    """A copy of the sequence's first 3 frames to break."""
    return _first_frames(box_data / "sequences" / "000000", tmp_path / "seq", 3)


def _first_frames(src, dst, n, subdirs=("rgb",)):
    """A copy of demo folder ``src``'s first ``n`` frames (of each of ``subdirs``) at ``dst``."""
    shutil.copytree(src / "mesh", dst / "mesh")
    shutil.copytree(src / "masks", dst / "masks")
    for sub in subdirs:
        (dst / sub).mkdir()
        for f in sorted((src / sub).iterdir())[:n]:
            shutil.copy(f, dst / sub)
    shutil.copy(src / "cam_K.txt", dst)
    return dst


def _error(seq, tmp_path, *extra):
    return refused("track", *_track_args(seq, tmp_path / "o", *extra)).strip().splitlines()[-1]


def _run_error(seq, tmp_path, *extra) -> str:
    """The error ``python -m rgbtrack.track`` would print, raised in this process (the CLI's one-line printing
    is checked by test_bad_input_gives_one_clear_line); these all fail before any rendering."""
    args = {"seq": seq, "bundle": SHIPPED_BUNDLE, "out": tmp_path / "o", "units": "m", "progress": "false"}
    args.update(a.split("=", 1) for a in extra)
    with pytest.raises(RgbtrackError) as e:
        run(compose("track", [f"{k}={v}" for k, v in args.items()]))
    assert "\n" not in str(e.value)
    return str(e.value)


@pytest.mark.slow
def test_bad_input_gives_one_clear_line(broken_seq, tmp_path):
    (broken_seq / "cam_K.txt").rename(broken_seq / "K.bak")
    assert "cam_K.txt: intrinsics missing" in _error(broken_seq, tmp_path)  # through the CLI: one line
    (broken_seq / "K.bak").rename(broken_seq / "cam_K.txt")
    good_K = (broken_seq / "cam_K.txt").read_text()
    (broken_seq / "cam_K.txt").write_text("1000 0 960\n0 1000 540\n0 0 1\n")  # K of a 1920x1080 camera
    assert "cam_K.txt: principal point cx=960.0 is far outside the 640x480 image" in _run_error(broken_seq, tmp_path)
    (broken_seq / "cam_K.txt").write_text(good_K)

    mask = broken_seq / "masks" / "000000.png"
    good = cv2.imread(str(mask), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(mask), cv2.resize(good, (320, 240)))
    assert "mask is 320x240 but the frames are 640x480" in _run_error(broken_seq, tmp_path)
    cv2.imwrite(str(mask), np.zeros_like(good))
    assert "first-frame mask is empty" in _run_error(broken_seq, tmp_path)
    cv2.imwrite(str(mask), np.full_like(good, 255))  # a whole-image placeholder
    assert "first-frame mask covers 100% of the image" in _run_error(broken_seq, tmp_path)
    frame = np.zeros_like(good)
    frame[0, :] = frame[-1, :] = frame[:, 0] = frame[:, -1] = 255  # an inverted mask's outline
    cv2.imwrite(str(mask), frame)
    assert "first-frame mask touches all four image borders" in _run_error(broken_seq, tmp_path)
    cv2.imwrite(str(mask), good)

    assert "declared units 'mm' give a 0.000114 m object" in _run_error(broken_seq, tmp_path, "units=mm")
    # A plausible mesh, but 8 times the size of what the bundle was trained on.
    big = trimesh.load(broken_seq / "mesh" / "box.obj", force="mesh")
    big.apply_scale(8.0)
    big.export(tmp_path / "big.ply")
    assert "far from the objects" in _run_error(broken_seq, tmp_path, f"mesh={tmp_path / 'big.ply'}")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(SHIPPED_BUNDLE.read_bytes()[:1000])
    assert "corrupt or truncated bundle" in _run_error(broken_seq, tmp_path, f"bundle={bad}")
    assert "mask_tracker.kind=sam2 needs mask_tracker.checkpoint=PATH" in _run_error(
        broken_seq, tmp_path, "mask_tracker.kind=sam2")
    assert "nope.pt: SAM2 checkpoint not found" in _run_error(
        broken_seq, tmp_path, "mask_tracker.kind=sam2", f"mask_tracker.checkpoint={tmp_path / 'nope.pt'}",
        "mask_tracker.model_cfg=configs/sam2.1/sam2.1_hiera_s.yaml")
    second = mask.with_name("second.png")
    shutil.copy(mask, second)
    box = broken_seq / "mesh" / "box.obj"
    assert "recovers one object's scale" in _run_error(broken_seq, tmp_path, f"mask=[{mask},{second}]",
                                                       f"mesh=[{box},{box}]", "scale.mode=size", "scale.diameter=0.1")
    second.unlink()
    # 3 times the size: tracked (a scanned mesh may be in other units), with a warning naming the way out
    big.apply_scale(3.0 / 8.0)
    big.export(tmp_path / "big3.ply")
    warned = _track(broken_seq, tmp_path / "o3", f"mesh={tmp_path / 'big3.ply'}", "mode=no_recovery")
    assert "is 3.0x the objects" in warned.stderr and "scale.mode=depth|distance|size" in warned.stderr
    assert "scale.mode=depth needs a first-frame depth image" in _run_error(broken_seq, tmp_path, "scale.mode=depth")


@pytest.mark.slow
def test_grey_and_16_bit_frames_are_tracked(broken_seq, tmp_path):
    """Frames as cameras store them: grey 8-bit (H, W), 16-bit colour; converted, not refused."""
    frames = sorted((broken_seq / "rgb").iterdir())
    grey = cv2.cvtColor(cv2.imread(str(frames[0])), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(frames[0]), grey)
    cv2.imwrite(str(frames[1]), cv2.imread(str(frames[1])).astype(np.uint16) * 257)
    assert cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED).ndim == 2
    _track(broken_seq, tmp_path / "o", "mode=no_recovery")
    assert len(TrackOutput(tmp_path / "o").pose_stems()) == 3


@pytest.mark.slow
def test_sensitivity_probe_perturbs_only_frame_0_and_reports_where_runs_part(box_data, tmp_path):
    import json
    import subprocess
    import sys

    from rgbtrack.data.io import read_image
    from tests.conftest import REPO

    # the smooth start and the fast stretch: where two runs part is the probe's to find, not their length
    seq = _first_frames(box_data / "sequences" / "000000", tmp_path / "000000", 14, ("rgb", "annotated_poses"))
    out = tmp_path / "sens"
    proc = subprocess.run([sys.executable, "scripts/track_sensitivity.py", f"seq={seq}", f"bundle={SHIPPED_BUNDLE}",
                           "n=1", f"out={out}", *FAST_REGISTER, "track.recovery=false"],  # two runs, cheaply
                          capture_output=True, text=True, timeout=600,
                          cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    copy = out / "seqs" / "1" / seq.name
    rgbs = sorted((seq / "rgb").glob("*.png"))
    diff = np.abs(read_image(copy / "rgb" / rgbs[0].name).astype(int) - read_image(rgbs[0]).astype(int))
    assert diff.max() == 1 and diff.mean() > 0.3  # each pixel moved by a draw from {-1, 0, 1}, clipped to 0..255
    assert all((copy / "rgb" / p.name).read_bytes() == p.read_bytes() for p in rgbs[1:])
    runs = json.loads((out / "sensitivity.json").read_text())
    assert [r["run"] for r in runs] == [0, 1] and all(0.0 <= r["adds_auc"] <= 1.0 for r in runs)
    assert {"parts_at", "diverges_at", "max_gap_mm"} <= set(runs[1]) and "ADD-S AUC spread" in proc.stdout
    bad = subprocess.run([sys.executable, "scripts/track_sensitivity.py", f"seq={seq}"], capture_output=True,
                         text=True, cwd=REPO)
    assert bad.returncode != 0 and "bundle= is required" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_track_follows_several_objects_each_into_its_own_folder(box_data, box_seq, tmp_path):
    """masks/000000_<name>.png with mesh/<name>.obj: the objects are tracked together (one network batch a
    frame) into OUT/<name>/, each with its own poses, log and summary, the overlay drawing both. The two
    objects here are the box under two names, so each must get the pose the one-object run gets."""
    src = box_data / "sequences" / "000000"
    one, seq = tmp_path / "one", tmp_path / "two"
    for d in (one, seq):
        (d / "rgb").mkdir(parents=True)
        (d / "masks").mkdir()
        for i in range(6):
            shutil.copy(src / "rgb" / f"{i:06d}.png", d / "rgb")
        shutil.copy(src / "cam_K.txt", d)
    shutil.copytree(src / "mesh", one / "mesh")
    shutil.copy(src / "masks" / "000000.png", one / "masks")
    (seq / "mesh").mkdir()
    mesh = next((src / "mesh").glob("*.obj"))
    for name in ("left", "right"):
        shutil.copy(src / "masks" / "000000.png", seq / "masks" / f"000000_{name}.png")
        for f in (src / "mesh").iterdir():  # the .obj with its material and texture
            shutil.copy(f, seq / "mesh" / (f"{name}.obj" if f == mesh else f.name))
    _track(seq, tmp_path / "out", "overlay=true")
    _track(one, tmp_path / "one_out")
    for name in ("left", "right"):
        poses = sorted((tmp_path / "out" / name / "ob_in_cam").glob("*.txt"))
        assert [p.stem for p in poses] == [f"{i:06d}" for i in range(6)]
        assert (tmp_path / "out" / name / "summary.json").is_file()
        for p in poses:
            np.testing.assert_allclose(read_pose(p), read_pose(tmp_path / "one_out" / "ob_in_cam" / p.name), atol=1e-4)
    assert len(list((tmp_path / "out" / "overlay").glob("*.png"))) == 6
    assert not (tmp_path / "out" / "ob_in_cam").exists()
    err = _run_error(seq, tmp_path, f"mask=[{seq / 'masks' / '000000_left.png'},{seq / 'masks' / '000000_right.png'}]",
                     f"mesh=[{seq / 'mesh' / 'left.obj'}]")
    assert "2 masks but 1 meshes" in err
    assert "mesh= names one mesh but the folder has 2 objects" in _run_error(seq, tmp_path, f"mesh={mesh}")
    (seq / "mesh" / "right.obj").unlink()
    assert "right.obj: mesh missing" in _run_error(seq, tmp_path)
