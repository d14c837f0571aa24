"""The package's layering (pyproject's import-linter contracts): imports point down, train and infer are siblings."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_import_contracts_hold():
    lint = Path(sys.executable).parent / "lint-imports"
    r = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "2 kept, 0 broken" in r.stdout


def test_contracts_catch_an_upward_import(tmp_path):
    """The layers contract is not vacuous: a geometry module importing train breaks it."""
    cfg = (ROOT / "pyproject.toml").read_text()
    pkg = tmp_path / "rgbtrack"
    subprocess.run(["cp", "-r", str(ROOT / "rgbtrack"), str(pkg)], check=True)
    (pkg / "geometry" / "upward.py").write_text("import rgbtrack.train.samples  # noqa: F401\n")
    (tmp_path / "pyproject.toml").write_text(cfg)
    lint = Path(sys.executable).parent / "lint-imports"
    r = subprocess.run([str(lint), "--no-cache"], cwd=tmp_path, capture_output=True, text=True,
                       env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert r.returncode != 0 and "rgbtrack.geometry.upward -> rgbtrack.train.samples" in r.stdout
