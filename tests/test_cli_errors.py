"""What a user sees from the entry points: one line for bad input (never a traceback), JSON alone on stdout,
nothing written where it was not asked for, and an install that works outside the source tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rgbtrack.cli import SHIPPED_BUNDLE, builtin_object
from rgbtrack.models.bundle import load_bundle, save_bundle
from tests.conftest import REPO, refused, run_cli


def _last_line(stderr: str) -> str:
    return stderr.strip().splitlines()[-1]


def _error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return _last_line(proc.stderr)


def test_a_value_of_the_wrong_type_names_its_key(tmp_path):
    # once as a user runs it, in a fresh process: the exit's one line is what the interpreter prints
    line = _error_line(run_cli("gen_data", "n=abc", f"out={tmp_path}", check=False))
    assert line == "gen_data: error: n: expected an integer, got 'abc'"
    line = _last_line(refused("gen_data", "n=2", "scene.width=wide", f"out={tmp_path}"))
    assert line == "gen_data: error: scene.width: expected an integer, got 'wide'"
    line = _last_line(refused("track", f"bundle={SHIPPED_BUNDLE}", f"out={tmp_path / 'out'}"))
    assert line == "track: error: seq: required, give seq=VALUE"


@pytest.mark.slow
def test_an_unknown_renderer_is_one_line(tmp_path):
    line = _last_line(refused("train", f"data={tmp_path}", "renderer.backend=foo"))
    assert line.startswith("train: error: ") and "foo" in line
    # a missing data folder is named before anything is built
    line = _last_line(refused("train", f"data={tmp_path / 'none'}"))
    assert line.startswith("train: error: ") and "none: data folder not found" in line
    # renderer=foo is a config group Hydra itself refuses, listing the choices (its own short message)
    stderr = refused("train", f"data={tmp_path}", "renderer=foo")
    assert "renderer/foo" in stderr and "pyrender" in stderr


@pytest.mark.slow
def test_an_image_named_like_a_mesh(tmp_path):
    fake = tmp_path / "object.obj"
    shutil.copy(builtin_object("box").with_suffix(".png"), fake)
    line = _last_line(refused("gen_data", "n=2", f"objects=[{fake}]", f"out={tmp_path / 'o'}"))
    assert line == f"gen_data: error: {fake}: not a mesh, the file is a PNG image"


@pytest.mark.slow
def test_bundle_may_be_a_run_folder(tmp_path):
    """A training run's folder stands for its bundle.pt; one that holds only a refiner says to export."""
    entries = load_bundle(SHIPPED_BUNDLE)
    run_dir = tmp_path / "run"
    save_bundle(run_dir / "bundle.pt", {"refiner": entries["refiner"]})
    assert set(load_bundle(run_dir, require=("refiner",))) == {"refiner"}
    seq, out = tmp_path / "seq", tmp_path / "out"
    seq.mkdir()
    line = _last_line(refused("track", f"seq={seq}", f"bundle={run_dir}", f"out={out}"))
    assert "rgb folder missing" in line or "intrinsics missing" in line or "neither a demo folder" in line
    from rgbtrack.infer.estimator import PoseEstimator

    with pytest.raises(ValueError, match="no scorer network.*python -m rgbtrack.export refiner=RUNDIR scorer=RUNDIR"):
        PoseEstimator.from_bundle(run_dir, [])


@pytest.mark.slow
def test_stdout_holds_only_the_json_result_and_no_log_file_is_left(tmp_path):
    """export: the one JSON line on stdout, log lines on stderr, no export.log in the user's folder."""
    proc = subprocess.run([sys.executable, "-m", "rgbtrack.export", f"refiner={SHIPPED_BUNDLE}",
                           f"scorer={SHIPPED_BUNDLE}", f"out={tmp_path / 'b.pt'}"], cwd=tmp_path,
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["out"] == str(tmp_path / "b.pt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.pt"]


@pytest.mark.slow
def test_a_non_editable_install_finds_its_configs(tmp_path):
    """pip install . (not editable) and run gen_data from another folder: configs and assets are packaged."""
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    f"--target={site}", str(REPO)], check=True, capture_output=True, timeout=600)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = subprocess.run([sys.executable, "-m", "rgbtrack.gen_data", "n=2", "out=gen", "scene=small",
                           "object_set=box", "progress=false"], cwd=work, capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.splitlines()[0])["made"] == 2
    assert (work / "gen" / "train_pbr" / "000000" / "scene_gt.json").is_file()
    probe = subprocess.run([sys.executable, "-c", "import rgbtrack; print(rgbtrack.__file__)"], cwd=work,
                           capture_output=True, text=True, env=env)
    assert Path(probe.stdout.strip()).is_relative_to(site)
    mode = subprocess.run([sys.executable, "-W", "error", "-c", "from rgbtrack.config import compose; "
                           "print(compose('track', ['mode=paper']).track.start)"], cwd=work, capture_output=True,
                          text=True, env=env)
    assert mode.stdout.strip() == "last", mode.stderr[-2000:]  # the mode files (their own search path) ship too


@pytest.mark.slow
@pytest.mark.parametrize("renderer", ["mujoco", "pyrender"])
def test_gen_data_prints_only_json(tmp_path, renderer):
    """Both backends: the summary line alone on stdout (pyrender's teardown used to print after it)."""
    proc = run_cli("gen_data", "n=2", "scene=small", f"renderer={renderer}", f"out={tmp_path}", "progress=false")
    assert [json.loads(line)["made"] for line in proc.stdout.strip().splitlines()] == [2]
