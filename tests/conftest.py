"""Shared fixtures: small Hydra configs composed from the real rgbtrack/conf/, helpers to run the CLIs, and
generated sequences shared by the test modules."""

from __future__ import annotations

import contextlib
import importlib
import io
import logging
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    # pytest -n N (pyproject's default): each worker, and every CLI it starts, computes on one thread. Two
    # OpenMP pools of all the cores spin against each other (a training step 10-40x slower; platform notes).
    os.environ["OMP_NUM_THREADS"] = "1"

from rgbtrack.cli import compose  # noqa: E402
from rgbtrack.data.layouts import USER_CACHE_ENV

REPO = Path(__file__).resolve().parent.parent


compose_config = compose

# Registration on half the default rotation grid (42 views x 3 in-plane, half the time): for the tests of
# what a track run does with its poses, not of how well it registers (tests/infer/test_register.py).
FAST_REGISTER = ("register.inplane=3",)


def run_cli(module: str, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``python -m rgbtrack.<module> args...`` in a fresh process (its own GL context)."""
    proc = subprocess.run([sys.executable, "-m", f"rgbtrack.{module}", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**os.environ, "HYDRA_FULL_ERROR": "0"})
    if check and proc.returncode != 0:
        raise AssertionError(f"rgbtrack.{module} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return proc


def refused(module: str, *args: str) -> str:
    """What ``python -m rgbtrack.<module> args...`` prints to stderr when it refuses its input: asserts it
    exits non-zero without a traceback. Its ``main`` runs in this process: a refusal comes before any work,
    and a fresh process would spend 5-12 s importing torch and the renderers to print one line."""
    mod = importlib.import_module(f"rgbtrack.{module}")
    main = getattr(mod, "main", None) or importlib.import_module(f"rgbtrack.{module}.__main__").main
    root = logging.getLogger()
    handlers, level, cwd, argv = root.handlers[:], root.level, Path.cwd(), sys.argv
    full_error = os.environ.pop("HYDRA_FULL_ERROR", None)  # "1" would make Hydra raise instead of report
    stderr = io.StringIO()
    code = 0
    try:
        os.chdir(REPO)
        sys.argv = [f"rgbtrack.{module}", *args]
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(stderr):
            main()  # Hydra reports its own errors and exits; the entry points exit with one line
    except SystemExit as e:
        code = e.code
        if isinstance(code, str):  # sys.exit("message"): what the interpreter would print
            stderr.write(code + "\n")
    finally:
        os.chdir(cwd)
        sys.argv = argv
        if full_error is not None:
            os.environ["HYDRA_FULL_ERROR"] = full_error
        root.handlers[:] = handlers  # Hydra configured logging for its run
        root.setLevel(level)
    text = stderr.getvalue()
    assert code not in (0, None), f"rgbtrack.{module} {' '.join(args)} ran instead of refusing:\n{text[-2000:]}"
    assert "Traceback" not in text, text[-2000:]
    return text


@pytest.fixture(scope="session", autouse=True)
def _template_cache(tmp_path_factory):
    """Template banks cached in the run's temp folder, not in ~/.cache: shared by its CLI runs and, under
    pytest -n, by all the workers (each bank is built once a run, not once a worker; files are replaced
    atomically, so two workers building one bank at once both read a whole file)."""
    base = tmp_path_factory.getbasetemp()
    cache = base.parent / "template_cache" if os.environ.get("PYTEST_XDIST_WORKER") else base / "template_cache"
    cache.mkdir(exist_ok=True)
    patch = pytest.MonkeyPatch()
    patch.setenv(USER_CACHE_ENV, str(cache))
    yield
    patch.undo()


@pytest.fixture
def small_gen(tmp_path):
    """Overrides for a tiny, fast gen_data run into a temp folder."""
    return ["scene=small", "progress=false", f"out={tmp_path / 'gen'}"]


# The inference tests check mechanisms (registration, tracking, recovery, the 2D tracker) on a controlled
# look: procedural backdrops, no shadows, no camera effects, the camera above the object, focal 520-680 px.
# What the full randomisation does to tracking is measured by scripts/track_results.py instead.
PLAIN = ("scene.p_photo=0", "scene.p_shadow=0", "scene.exposure=[0,0]", "scene.noise_std=[0,0]",
         "scene.white_balance=0", "scene.gamma=[1,1]", "scene.focal=[520,680]", "scene.seq_elevation_deg=[10,35]",
         "scene.color_shift=0", "scene.p_directional=0", "scene.light_temperature_k=[6500,6500]",
         "scene.light_intensity=[0.3,1.0]", "scene.ambient=[0.1,0.45]", "scene.specular=[0.2,0.2]",
         "scene.shininess=[0.3,0.3]", "scene.metallic=[0,0]")
# gen_data's sequence mode (n=1, the shipped box), by name. Each is generated once per session, on first use.
# Seed 2: the box stands out from its backdrop, the colour tracker's working condition (IoU 0.97). With
# seeds 0, 1 and 3 a look-alike floor takes it (IoU 0.30-0.49): a limit of the colour tracker that the
# results report, not something these mechanism tests can pass or fail on.
SEQUENCES = {
    # 640x480, 34 frames: smooth, fast, a full occlusion, smooth (the README's quick path, shortened); the
    # inference tests' sequence
    "box": ("object_set=box", "seed=2", "scene.segments=[[smooth,8],[fast,10],[occlusion,8],[smooth,8]]", *PLAIN),
    # scene=small: 160x120, 44 frames: smooth, fast, a full occlusion, leaving the frame, smooth
    "small_box": ("object_set=box", "seed=2", "scene=small", *PLAIN),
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
