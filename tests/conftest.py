"""Shared fixtures: small Hydra configs composed from the real rgbtrack/conf/, helpers to run the CLIs, and
generated sequences shared by the test modules."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from rgbtrack.cli import compose

REPO = Path(__file__).resolve().parent.parent


compose_config = compose


def run_cli(module: str, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``python -m rgbtrack.<module> args...`` in a fresh process (its own GL context)."""
    proc = subprocess.run([sys.executable, "-m", f"rgbtrack.{module}", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**os.environ, "HYDRA_FULL_ERROR": "0"})
    if check and proc.returncode != 0:
        raise AssertionError(f"rgbtrack.{module} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


@pytest.fixture
def small_gen(tmp_path):
    """Overrides for a tiny, fast gen_data run into a temp folder."""
    return ["scene=small", "progress=false", f"out={tmp_path / 'gen'}"]


# gen_data's sequence mode (n=1, the shipped box), by name. Each is generated once per session, on first use.
SEQUENCES = {
    # 640x480, 34 frames: smooth, fast, a full occlusion, smooth (the README's quick path, shortened); the
    # inference tests' sequence
    "box": ("object_set=box", "scene.segments=[[smooth,8],[fast,10],[occlusion,8],[smooth,8]]"),
    # scene=small: 160x120, 44 frames: smooth, fast, a full occlusion, leaving the frame, smooth
    "small_box": ("object_set=box", "scene=small"),
}


@pytest.fixture(scope="session")
def sequence_data(tmp_path_factory) -> Callable[[str], Path]:
    """``sequence_data(name)`` -> DIR of gen_data's sequence mode for ``SEQUENCES[name]``: DIR/sequences/000000
    (demo layout) and DIR/test/000000 (BOP). Shared by every test of the session: read it, never write into it.
    """
    made: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in made:
            out = tmp_path_factory.mktemp(f"seq_{name}")
            run_cli("gen_data", "n=1", "mode=sequence", *SEQUENCES[name], f"out={out}", "progress=false")
            made[name] = out
        return made[name]

    return get
