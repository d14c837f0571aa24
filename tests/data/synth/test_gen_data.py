"""gen_data end to end on small configs: BOP output, determinism, shards, resume after a kill, bad input."""

from __future__ import annotations

import dataclasses
import hashlib
import subprocess
import sys
import time

import numpy as np
import pytest

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.objects import load_object
from rgbtrack.data.synth.job import run
from rgbtrack.data.synth.scenes import SceneConfig
from rgbtrack.errors import ConfigError
from rgbtrack.gen_data import job_from_config
from tests.conftest import REPO, compose_config, refused, run_cli


def _digest(root):
    """{relative path: sha1} of every file a run wrote (the manifest aside: it holds absolute paths)."""
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _run(overrides):
    return run(job_from_config(compose_config("gen_data", overrides)))


def test_bop_output_is_consistent(small_gen, tmp_path):
    summary = _run([*small_gen, "n=12", "seed=3"])
    assert summary["images"] == 12 and summary["scenes"] == 3 and 0 < summary["mean_visib_fract"] <= 1
    ds = BopDataset(tmp_path / "gen", "train_pbr")
    assert ds.scene_ids() == [0, 1, 2]
    info = ds.models_info()
    assert sorted(info) == [1, 2, 3] and all(0.05 < i["diameter"] < 0.3 for i in info.values())
    n_frames = 0
    for scene in ds.scene_ids():
        for im in ds.im_ids(scene):
            f = ds.read_frame(scene, im)
            n_frames += 1
            assert f.rgb.shape == (120, 160, 3) and f.depth.dtype == np.float32
            for gt, m, mv, inf in zip(f.gts, f.masks, f.masks_visib, f.infos, strict=True):
                assert not (mv & ~m).any()  # visible part lies inside the full silhouette
                assert inf.px_count_visib == mv.sum()
                c = f.camera.K @ gt.T_cam_obj[:3, 3]
                u, v = (c[:2] / c[2]).round().astype(int)
                if inf.visib_fract > 0.9 and 0 <= u < 160 and 0 <= v < 120:
                    # an unoccluded object's silhouette surrounds its projected centre (convex-ish shapes)
                    ys, xs = np.nonzero(m)
                    assert xs.min() - 1 <= u <= xs.max() + 1 and ys.min() - 1 <= v <= ys.max() + 1
                # depth on the visible silhouette is near the object's distance
                if mv.sum() > 20:
                    d = np.median(f.depth[mv])
                    assert abs(d - gt.T_cam_obj[2, 3]) < info[gt.obj_id]["diameter"]
    assert n_frames == 12


@pytest.mark.slow
def test_same_seed_same_images_any_workers_or_shards(small_gen, tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    base = ["scene=small", "progress=false", "n=15", "seed=5"]
    _run([*base, f"out={a}"])
    run_cli("gen_data", *base, f"out={b}", "workers=2")
    run_cli("gen_data", *base, f"out={c}", "shard=0", "num_shards=2")
    run_cli("gen_data", *base, f"out={c}", "shard=1", "num_shards=2")
    da, db, dc = _digest(a), _digest(b), _digest(c)
    assert len(da) > 50 and da == db == dc
    other = tmp_path / "d"
    _run([*base[:-1], "seed=6", f"out={other}"])
    assert _digest(other)["train_pbr/000000/rgb/000000.jpg"] != da["train_pbr/000000/rgb/000000.jpg"]


@pytest.mark.slow
def test_resume_after_kill_completes_without_duplicates(tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    base = ["scene=small", "progress=false", "n=40", "seed=1", "scene.images_per_scene=4"]
    _run([*base, f"out={ref}"])
    proc = subprocess.Popen([sys.executable, "-m", "rgbtrack.gen_data", *base, f"out={out}"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "train_pbr" / "000002").exists():
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    done_before = sorted(p.name for p in (out / "train_pbr").iterdir() if not p.name.startswith("."))
    assert 0 < len(done_before) < 10, "the kill should land mid-run"
    summary = _run([*base, f"out={out}"])
    assert summary["skipped"] >= 4 * len(done_before) - 4 and summary["made"] + summary["skipped"] == 40
    assert not [p for p in (out / "train_pbr").iterdir() if p.name.startswith(".tmp")]
    assert _digest(out) == _digest(ref)


def test_rerun_with_other_settings_is_refused(small_gen):
    _run([*small_gen, "n=5", "seed=0"])
    with pytest.raises(ValueError, match="generated with other settings.*seed"):
        _run([*small_gen, "n=5", "seed=1"])


def test_sequence_mode_is_hard_and_in_demo_layout(small_gen, tmp_path):
    summary = _run([*small_gen, "n=1", "mode=sequence"])
    (seq,) = summary["sequences"]
    d = seq["difficulty"]
    assert d["has_fast"] and d["has_full_occlusion"] and d["leaves_frame"]
    demo = DemoSequence(tmp_path / "gen" / "sequences" / "000000")
    bop = BopDataset(tmp_path / "gen", "test")
    assert len(demo) == len(bop.im_ids(0)) == d["frames"]
    assert demo.mask(0) is not None and demo.mask(1) is None  # only the first mask: the tracker's input
    obj = load_object(demo.mesh_path, units="m")
    for i in (0, 10, len(demo) - 1):
        T_bop = bop.gt(0, i)[0].T_cam_obj  # centred model frame
        T_user = demo.gt_pose(i)  # the demo mesh's own frame
        assert np.allclose(T_user @ np.linalg.inv(obj.T_centred_user), T_bop, atol=1e-6)
    assert np.allclose(demo.K, bop.camera(0, 0).K)


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [
        (["n=0"], "n must be > 0"),
        (["objects=[missing.obj]"], "missing.obj: mesh file not found"),
        (["n=5", "no_such_key=1"], "no_such_key"),
        (["n=5", "mode=banana"], "unknown mode"),
    ],
)
def test_bad_input_one_line_error(tmp_path, args, message):
    assert message in refused("gen_data", f"out={tmp_path / 'o'}", "progress=false", *args)
    assert not (tmp_path / "o" / "train_pbr").exists()


@pytest.mark.slow
def test_mm_mesh_declared_as_m_and_unwritable_out(tmp_path):
    import trimesh

    mesh = tmp_path / "big.ply"
    trimesh.creation.box((100, 60, 40)).export(mesh)
    stderr = refused("gen_data", f"out={tmp_path / 'o'}", f"objects=[{mesh}]", "units=m")
    assert "set units=mm" in stderr.splitlines()[-1]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "not writable" in refused("gen_data", f"out={blocker / 'sub'}", "n=5").splitlines()[-1]


@pytest.mark.parametrize("option", ["default", "near", "small"])
def test_scene_settings_are_built_from_their_yaml_node_only(option):
    # one rule for defaults: SceneConfig has none of its own; conf/scene/default.yaml has a key per field
    assert all(f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
               for f in dataclasses.fields(SceneConfig))
    node = compose_config("gen_data", [f"scene={option}"]).scene
    assert set(node) == {f.name for f in dataclasses.fields(SceneConfig)}
    scene = SceneConfig.from_config(node)
    assert scene == job_from_config(compose_config("gen_data", [f"scene={option}"])).scene
    assert isinstance(scene.focal, tuple) and isinstance(scene.segments, list)
    if option == "default":
        assert scene == SceneConfig.from_config()
    with pytest.raises(ConfigError, match=r"^scene.width: expected an integer, got 'wide'"):
        SceneConfig.from_config(node, width="wide")
