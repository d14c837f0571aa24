"""gen_data's writing in a process of its own: frames go down a pipe as raw bytes, and the child encodes and
writes them (BOP scene files, the demo layout of sequences) while the parent renders the next ones.

A thread would share the GIL with rendering (MuJoCo's calls wait for it after each return) and a process
pool would pickle every array; a pipe of raw buffers costs the parent one copy per array.
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgbtrack.data.bop import BopSceneWriter, CameraInfo, GTPose


@dataclass
class _Header:
    kind: str  # "bop" (a frame of a BOP scene), "demo" (a frame of a demo-layout sequence), "close", "stop"
    folder: str = ""
    im_id: int = 0
    meta: dict | None = None
    shapes: tuple = ()


def _send(conn, header: _Header, arrays: list[np.ndarray]) -> None:
    header.shapes = tuple((a.shape, a.dtype.str) for a in arrays)
    conn.send(header)
    for a in arrays:
        conn.send_bytes(np.ascontiguousarray(a).reshape(-1).view(np.uint8))  # 1-D: send_bytes counts items


def _recv_arrays(conn, header: _Header) -> list[np.ndarray]:
    return [np.frombuffer(conn.recv_bytes(), np.dtype(dt)).reshape(shape) for shape, dt in header.shapes]


def _child(conn) -> None:
    from rgbtrack.data.demo_layout import write_demo_frame

    writers: dict[str, BopSceneWriter] = {}
    errors: dict[str, str] = {}
    visib: dict[str, list[float]] = {}
    while True:
        h: _Header = conn.recv()
        if h.kind == "stop":
            return
        arrays = _recv_arrays(conn, h) if h.shapes else []
        try:
            if h.kind == "bop":
                if h.folder not in writers:
                    writers[h.folder] = BopSceneWriter(h.folder, **h.meta["writer"])
                rgb, depth, full, vis = arrays
                infos = writers[h.folder].add_frame(h.im_id, rgb, depth, h.meta["camera"], h.meta["gts"], full, vis)
                visib.setdefault(h.folder, []).extend(i.visib_fract for i in infos)
            elif h.kind == "demo":
                rgb, depth, mask = arrays
                write_demo_frame(h.folder, h.im_id, rgb, depth_m=depth, mask=mask if mask.size else None,
                                 T_cam_obj=h.meta["T_cam_obj"])
            elif h.kind == "close":  # every folder of the scene: h.meta["folders"]
                for folder in h.meta["folders"]:
                    w = writers.pop(folder, None)
                    if w is not None and folder not in errors:
                        w.close()
                err = [errors.pop(f) for f in h.meta["folders"] if f in errors]
                conn.send((err[0] if err else None, visib.pop(h.folder, [])))
        except Exception as e:  # reported at the scene's close, inside its atomic folder
            errors.setdefault(h.folder, f"{type(e).__name__}: {e}")


class FrameWriter:
    """Writes gen_data frames from a child process. ``close_scene`` waits for a scene's files and raises
    a failed write there (inside the scene's atomic folder, so nothing half-written is committed)."""

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")  # no GL state or renderer in the child
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child,), daemon=True)
        self._proc.start()
        child.close()

    def bop_frame(self, scene_dir: Path, im_id: int, rgb, depth, camera: CameraInfo, gts: list[GTPose], full, visib,
                  **writer_args) -> None:
        _send(self._conn, _Header("bop", str(scene_dir), im_id, {"camera": camera, "gts": gts, "writer": writer_args}),
              [rgb, depth, full, visib])

    def demo_frame(self, seq_dir: Path, i: int, rgb, depth, mask, T_cam_obj) -> None:
        empty = np.zeros((0,), bool)
        _send(self._conn, _Header("demo", str(seq_dir), i, {"T_cam_obj": T_cam_obj}),
              [rgb, depth, empty if mask is None else mask])

    def close_scene(self, scene_dir: Path, *others: Path) -> list[float]:
        """Write the scene's JSONs once its frames are written; the visible fractions of its instances."""
        _send(self._conn, _Header("close", str(scene_dir), meta={"folders": [str(scene_dir), *map(str, others)]}),
              [])
        error, visib = self._conn.recv()
        if error is not None:
            raise OSError(f"{scene_dir}: writing failed: {error}")
        return visib

    def close(self) -> None:
        if self._proc.is_alive():
            self._conn.send(_Header("stop"))
            self._proc.join(timeout=30)
        self._conn.close()
