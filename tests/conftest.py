"""Shared fixtures: small Hydra configs composed from the real conf/, and helpers to run the CLIs."""

from __future__ import annotations

import os
import subprocess
import sys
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
