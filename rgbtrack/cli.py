"""What entry points and scripts share: shipped assets, composing a config, a script's own key=value arguments."""

from __future__ import annotations

from pathlib import Path

from rgbtrack.config import compose  # noqa: F401  (scripts compose configs through the cli)
from rgbtrack.errors import RgbtrackError

ASSET_OBJECTS = Path(__file__).resolve().parent / "assets" / "objects"
# The shipped box bundle (docs/training.md#the-shipped-bundle says how it was trained), for the demo and the tests.
SHIPPED_BUNDLE = Path(__file__).resolve().parent / "assets" / "bundles" / "box_cpu.pt"


def builtin_object(name: str) -> Path:
    """Mesh file of a shipped demo object."""
    path = ASSET_OBJECTS / name / f"{name}.obj"
    if not path.is_file():
        known = sorted(p.name for p in ASSET_OBJECTS.iterdir() if p.is_dir()) if ASSET_OBJECTS.is_dir() else []
        raise RgbtrackError(f"no shipped object {name!r} (have: {', '.join(known)})")
    return path


def split_keys(argv: list[str], defaults: dict[str, str]) -> tuple[dict[str, str], list[str]]:
    """A script's own ``key=value`` arguments (over ``defaults``), and the rest (e.g. config overrides)."""
    args, rest = dict(defaults), []
    for a in argv:
        k, _, v = a.partition("=")
        if k in args:
            args[k] = v
        else:
            rest.append(a)
    return args, rest


def script_keys(argv: list[str], defaults: dict[str, str], prog: str, usage: str) -> dict[str, str]:
    """``split_keys`` for a script that takes no config overrides: an unknown argument exits with one line
    naming it, then ``usage``."""
    args, rest = split_keys(argv, defaults)
    if rest:
        raise SystemExit(f"{prog}: unknown argument {rest[0]!r}\n{usage}")
    return args
