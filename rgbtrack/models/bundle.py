"""Model bundles: trained weights with everything inference needs to use them, in one checked file.

A bundle holds one entry per network kind ("refiner", "scorer", optionally "segmenter"). A training run writes a
bundle with its own network; ``python -m rgbtrack.export`` joins a refiner run, a scorer run and optionally a
segmenter run into one.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import torch

from rgbtrack.data.io import write_bytes_atomic
from rgbtrack.data.layouts import RUN_PATHS
from rgbtrack.errors import RgbtrackError
from rgbtrack.models.inputs import IN_CHANNELS

BUNDLE_FORMAT = "rgbtrack-bundle"
BUNDLE_VERSION = 1
KINDS = ("refiner", "scorer", "segmenter")


# Network arguments a recorded config may lack, and the value those networks were built with (the refiner's
# and the scorer's; the segmenter came later): bundles saved before ``positions`` existed, and configs that
# leave ``in_channels`` to its one value since the validity channel went (older bundles record it).
LEGACY_NET = {"positions": "1d", "in_channels": IN_CHANNELS}


def with_legacy(kind: str, net: dict) -> dict:
    """A recorded network config completed with ``LEGACY_NET`` where that kind's older bundles lack it."""
    return {**LEGACY_NET, **net} if kind in ("refiner", "scorer") else dict(net)


class BundleError(RgbtrackError):
    """A bundle file is missing, corrupt, truncated or does not match what was asked for."""


@dataclass
class ModelEntry:
    """One trained network.

    Attributes:
        kind: "refiner", "scorer" or "segmenter".
        net: constructor arguments of the network (RefineNet / ScoreNet / SegNet).
        inputs: how crops are made: crop_size, crop_ratio, depth_input, min_depth, and for the
            refiner rot_rep and rot_normalizer (radians); the segmenter's: input_hw, obj_ids, names (one per
            output channel), threshold.
        state_dict: the weights.
        provenance: data folder, steps, samples seen, validation metrics, config.
    """

    kind: str
    net: dict
    inputs: dict
    state_dict: dict[str, torch.Tensor]
    provenance: dict = field(default_factory=dict)

    def build(self, device: str | torch.device = "cpu") -> torch.nn.Module:
        """The network with these weights, in eval mode."""
        model = build_net(self.kind, self.net)
        try:
            model.load_state_dict(self.state_dict, strict=True)
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0]
            raise BundleError(f"{self.kind} weights do not match its network config ({first})") from None
        return model.to(device).eval()


def build_net(kind: str, net: dict) -> torch.nn.Module:
    """A fresh (untrained) network of ``kind`` from its constructor arguments."""
    from rgbtrack.models.refiner import FlowRefineNet, RefineNet
    from rgbtrack.models.scorer import ScoreNet
    from rgbtrack.models.segmenter import SegNet

    if kind == "refiner":
        net = dict(net)
        if net.pop("head", "regression") == "flow":
            return FlowRefineNet(**net)
        return RefineNet(**net)
    if kind == "scorer":
        return ScoreNet(**net)
    if kind == "segmenter":
        return SegNet(**net)
    raise BundleError(f"unknown network kind {kind!r} (use {' or '.join(KINDS)})")


def weights_digest(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 of the weights' names, shapes and bytes: a flipped byte anywhere is caught on load."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _entry_dict(e: ModelEntry) -> dict:
    sd = {k: v.detach().cpu() for k, v in e.state_dict.items()}
    return {"kind": e.kind, "net": e.net, "inputs": e.inputs, "state_dict": sd, "provenance": e.provenance,
            "sha256": weights_digest(sd)}


def save_bundle(path: str | Path, entries: dict[str, ModelEntry]) -> Path:
    """Write ``{kind: entry}`` atomically to ``path``."""
    for kind, e in entries.items():
        if kind != e.kind:
            raise BundleError(f"entry {kind!r} holds a {e.kind} network")
    buf = io.BytesIO()
    torch.save({"format": BUNDLE_FORMAT, "version": BUNDLE_VERSION,
                "models": {k: _entry_dict(e) for k, e in entries.items()}}, buf)
    return write_bytes_atomic(path, buf.getvalue())


def bundle_path(path: str | Path) -> Path:
    """A bundle file, or a training run folder's bundle (``RUN_PATHS["bundle"]``: bundle.pt)."""
    path = Path(path)
    return path / RUN_PATHS["bundle"] if path.is_dir() else path


def load_bundle(path: str | Path, require: tuple[str, ...] = ()) -> dict[str, ModelEntry]:
    """Read and check a bundle (a file, or a training run folder): ``{kind: ModelEntry}``, with every kind in
    ``require`` present.

    Raises BundleError (one line naming the file) for a missing, truncated, corrupt or mismatched file.
    """
    run_dir = Path(path) if Path(path).is_dir() else None
    path = bundle_path(path)
    if not path.is_file():
        raise BundleError(f"{path}: bundle not found" + (" (the run has not finished?)" if run_dir else ""))
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise BundleError(f"{path}: corrupt or truncated bundle ({first[:200]})") from None
    if not isinstance(raw, dict) or raw.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"{path}: not an rgbtrack bundle (a training checkpoint? use RUNDIR/bundle.pt)")
    if raw.get("version") != BUNDLE_VERSION:
        raise BundleError(f"{path}: bundle version {raw.get('version')} is not supported (want {BUNDLE_VERSION})")
    entries = {}
    for kind, e in raw.get("models", {}).items():
        try:
            entry = ModelEntry(kind=e["kind"], net=with_legacy(e["kind"], e["net"]), inputs=e["inputs"],
                               state_dict=e["state_dict"], provenance=e.get("provenance", {}))
            digest = e["sha256"]
        except (KeyError, TypeError) as err:
            raise BundleError(f"{path}: {kind} entry is incomplete (missing {err})") from None
        if kind != entry.kind or kind not in KINDS:
            raise BundleError(f"{path}: entry {kind!r} holds a {entry.kind!r} network")
        if entry.inputs.get("validity") or entry.net.get("fusion", "late") != "late":
            raise BundleError(f"{path}: its {kind} was trained with the validity channel or early fusion, "
                              "which were removed (they measured worse); retrain it")
        if weights_digest(entry.state_dict) != digest:
            raise BundleError(f"{path}: {kind} weights fail their checksum (file corrupt)")
        entries[kind] = entry
    missing = [k for k in require if k not in entries]
    if missing:
        have = ", ".join(entries) or "nothing"
        hint = ("; join a refiner run and a scorer run with python -m rgbtrack.export refiner=RUNDIR scorer=RUNDIR "
                "out=FILE" if run_dir is not None or len(entries) == 1 else "")
        raise BundleError(f"{path}: bundle has no {' and no '.join(missing)} network (it holds {have}){hint}")
    return entries
