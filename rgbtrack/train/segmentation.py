"""Training the segmenter on gen_data's frames and visible masks (``python -m rgbtrack.train model=segmenter``).

The frames are read once into a cache at the network's resolution (chunks written atomically; an interrupted
build resumes). Each step then draws frames from it and makes what the segmenter meets at inference:

- the camera and background augmentation of the other networks (``augment_rgb``: photographs behind the
  objects, colour, blur, noise, JPEG), plus occluders pasted over the object, cut out of its target mask;
- frames with the object absent (the whole image a photograph or texture: the detector must say "nothing");
- detection samples (the whole frame, no prior), and tracking samples: a prior that is the object's mask
  shifted, scaled, dilated or eroded, partly dropped, or somewhere else entirely (a prior gone wrong), and
  the tracking window around that prior (``rgbtrack.models.segmenter.track_window``), cut from the frame at
  twice the network's resolution, as inference cuts it from the camera frame.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from rgbtrack.data.bop import BopDataset
from rgbtrack.data.io import write_bytes_atomic, write_json_atomic
from rgbtrack.data.layouts import CACHE_PATHS, train_cache_dir
from rgbtrack.geometry.masks import mask_box, mask_iou
from rgbtrack.models.segmenter import (
    MIN_WINDOW_PX,
    PRIOR_NONE,
    Segmenter,
    network_input,
    track_window,
    warp_window,
    window_affine,
)
from rgbtrack.train.augment import AugmentSpec, augment_rgb, background_banks
from rgbtrack.train.samples import TrainDataError, npz_bytes

SEG_CACHE_VERSION = 3  # 2: the frames at twice input_hw too (tracking windows are cut from them); 3: amodal masks
HI = 2  # the high-resolution copy's scale over input_hw


@dataclass(frozen=True)
class SegCacheSpec:
    """What decides the segmenter cache's content (its hash names the folder): frames of ``scene_ids`` at
    ``input_hw`` and at HI times it, one visible-mask plane per object of ``obj_ids`` (all instances of it
    joined)."""

    scene_ids: tuple[int, ...]
    obj_ids: tuple[int, ...]
    input_hw: tuple[int, int]
    chunk_frames: int = 250

    def key(self) -> str:
        blob = json.dumps({"v": SEG_CACHE_VERSION, "kind": "segmenter", **asdict(self)}, sort_keys=True).encode()
        return "seg_" + hashlib.sha256(blob).hexdigest()[:16]


def frame_masks(frame, obj_ids: tuple[int, ...], visible: bool = True) -> np.ndarray:
    """(C, H, W) bool: per object of obj_ids, the union of its instances' visible masks in a BopFrame (visible
    False: their amodal masks, occluded parts included)."""
    out = np.zeros((len(obj_ids), *frame.rgb.shape[:2]), bool)
    for gt, m in zip(frame.gts, frame.masks_visib if visible else frame.masks, strict=True):
        if gt.obj_id in obj_ids:
            out[obj_ids.index(gt.obj_id)] |= m
    return out


def resize_frame(rgb: np.ndarray, masks: np.ndarray, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """rgb (H, W, 3) uint8, masks (C, H, W) bool -> the same at hw (area-averaged; a pixel is object when most
    of it is)."""
    h, w = hw
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    m = np.stack([cv2.resize(x.astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_AREA) >= 128 for x in masks])
    return small, m


def build_seg_cache(data_dir: Path, spec: SegCacheSpec, progress: bool = True) -> Path:
    """Read the frames of ``spec`` into ``train_cache_dir(data_dir, spec.key())`` (``CACHE_PATHS``:
    DATA/rgbtrack_cache/seg_<hash>/) unless complete; returns it."""
    out = train_cache_dir(data_dir, spec.key())
    if (out / CACHE_PATHS["meta"]).is_file():
        return out
    t0 = time.perf_counter()
    ds = BopDataset(data_dir)
    frames = [(s, im) for s in spec.scene_ids for im in ds.im_ids(s)]
    if not frames:
        raise TrainDataError(f"{data_dir}: no frames in scenes {list(spec.scene_ids)[:5]}...")
    chunks = [frames[i:i + spec.chunk_frames] for i in range(0, len(frames), spec.chunk_frames)]
    out.mkdir(parents=True, exist_ok=True)
    todo = [c for c in range(len(chunks)) if not (out / CACHE_PATHS["chunk"].format(chunk=c)).is_file()]
    bar = tqdm(total=sum(len(chunks[c]) for c in todo), desc="segmenter cache", unit="frame", disable=not progress)
    hi = (spec.input_hw[0] * HI, spec.input_hw[1] * HI)
    for c in todo:
        parts = {k: [] for k in SEG_FIELDS}
        for s, im in chunks[c]:
            f = ds.read_frame(s, im)
            masks = frame_masks(f, spec.obj_ids)
            for suffix, hw in (("", spec.input_hw), ("_hi", hi)):
                rgb, m = resize_frame(f.rgb, masks, hw)
                parts["rgb" + suffix].append(rgb)
                parts["mask" + suffix].append(m)
            parts["amodal_hi"].append(resize_frame(f.rgb, frame_masks(f, spec.obj_ids, visible=False), hi)[1])
            bar.update(1)
        arrays = {k: np.stack(v) for k, v in parts.items()}
        write_bytes_atomic(out / CACHE_PATHS["chunk"].format(chunk=c), npz_bytes(arrays))
    bar.close()
    write_json_atomic(out / CACHE_PATHS["meta"], {"version": SEG_CACHE_VERSION, "spec": asdict(spec),
                                                  "chunks": len(chunks), "frames": len(frames), "data": str(data_dir),
                                                  "build_seconds": round(time.perf_counter() - t0, 1)})
    return out


SEG_FIELDS = ("rgb", "mask", "rgb_hi", "mask_hi", "amodal_hi")


def load_seg_cache(cache_dir: Path) -> dict[str, np.ndarray]:
    """{"rgb": (N, h, w, 3) uint8, "mask": (N, C, h, w) bool, "rgb_hi", "mask_hi": the same at HI times the
    size, "amodal_hi": the amodal masks at that size} of a complete segmenter cache."""
    meta = json.loads((cache_dir / CACHE_PATHS["meta"]).read_text())
    parts: dict[str, list] = {k: [] for k in SEG_FIELDS}
    for c in range(meta["chunks"]):
        path = cache_dir / CACHE_PATHS["chunk"].format(chunk=c)
        try:
            with np.load(path) as z:
                for k in SEG_FIELDS:
                    parts[k].append(z[k])
        except (OSError, ValueError, KeyError) as e:
            raise TrainDataError(f"{path}: unreadable cache chunk ({e}); delete {cache_dir} to rebuild it") from None
    return {k: np.concatenate(v) for k, v in parts.items()}


@dataclass(frozen=True)
class PriorSpec:
    """How training priors are drawn (``model.prior``), per sample: none (a detection sample) with p_none;
    otherwise the target moved by N(0, shift) box sides, scaled by exp(N(0, scale)), dilated or eroded by up
    to ``morph_px`` pixels (of the high-resolution frame); with p_cut a random half-plane of it dropped, with
    p_wrong moved to a random place in the image instead. With p_amodal the prior starts from the amodal mask
    (occluded parts included: where the object was before an occluder came, and where a fully hidden object
    is, which the network must then not report)."""

    p_none: float
    p_amodal: float
    shift: float
    scale: float
    morph_px: int
    p_cut: float
    p_wrong: float


def _perturbed(mask: np.ndarray, spec: PriorSpec, rng: np.random.Generator) -> np.ndarray:
    """One training prior (h, w) float 0/1 from a target (h, w) bool (see PriorSpec)."""
    h, w = mask.shape
    box = mask_box(mask)
    if box is None:  # the object is not visible: the prior is where it was (a random blob)
        side = rng.uniform(0.05, 0.3) * min(h, w)
        box = np.array([0, 0, side, side * rng.uniform(0.6, 1.6)])
        src = np.zeros_like(mask, np.uint8)
        cv2.ellipse(src, (int(side), int(side)), (max(1, int(side / 2)), max(1, int(box[3] / 2))), 0, 0, 360, 1, -1)
        wrong = True
    else:
        src = mask.astype(np.uint8)
        wrong = rng.random() < spec.p_wrong
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    size = max(box[2] - box[0], box[3] - box[1], 2.0)
    s = float(np.exp(rng.normal(0.0, spec.scale)))
    if wrong:
        dx, dy = rng.uniform(0, w) - cx, rng.uniform(0, h) - cy
    else:
        dx, dy = rng.normal(0.0, spec.shift * size, 2)
    A = np.array([[s, 0, (1 - s) * cx + dx], [0, s, (1 - s) * cy + dy]], np.float32)
    out = cv2.warpAffine(src, A, (w, h), flags=cv2.INTER_NEAREST)
    k = int(rng.integers(-spec.morph_px, spec.morph_px + 1))
    if k:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(k) + 1, 2 * abs(k) + 1))
        out = cv2.dilate(out, kernel) if k > 0 else cv2.erode(out, kernel)
    if rng.random() < spec.p_cut:
        a = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[:h, :w]
        off = rng.uniform(-0.3, 0.3) * size
        out[(xx - cx - dx) * np.cos(a) + (yy - cy - dy) * np.sin(a) > off] = 0
    return out.astype(np.float32)


def training_priors(masks: np.ndarray, spec: PriorSpec, rng: np.random.Generator) -> np.ndarray:
    """(N, C, h, w) float priors (PRIOR_NONE planes for "no prior") for targets masks (N, C, h, w) bool."""
    out = np.empty(masks.shape, np.float32)
    for i in range(masks.shape[0]):
        for c in range(masks.shape[1]):
            out[i, c] = PRIOR_NONE if rng.random() < spec.p_none else _perturbed(masks[i, c], spec, rng)
    return out


@dataclass(frozen=True)
class OccluderSpec:
    """Occluders pasted near the objects (``model.occluders``): with p, 1..max_count ellipses or rectangles of
    ``size`` (fraction of the object's box side) filled with a photograph, a texture or a flat colour; what
    they hide leaves the target. With p_absent the whole frame is a photograph or texture, no object."""

    p: float
    max_count: int
    size: tuple[float, float]
    p_absent: float


def _occlude(rgb: torch.Tensor, masks: torch.Tensor, spec: OccluderSpec, rng: np.random.Generator,
             bank: tuple[torch.Tensor, torch.Tensor]) -> None:
    """In place: rgb (N, 3, h, w) float, masks (N, C, h, w) bool."""
    n, _, h, w = rgb.shape
    photos, textures = bank
    for i in range(n):
        if rng.random() < spec.p_absent:
            src = photos if rng.random() < 0.5 else textures
            rgb[i] = src[rng.integers(len(src))].float() / 255.0
            masks[i] = False
            continue
        if rng.random() >= spec.p:
            continue
        union = masks[i].any(0).numpy()
        box = mask_box(union)
        if box is None:
            continue
        side = max(box[2] - box[0], box[3] - box[1], 4)
        for _ in range(int(rng.integers(1, spec.max_count + 1))):
            cx, cy = rng.uniform(box[0], box[2] + 1), rng.uniform(box[1], box[3] + 1)
            ax, ay = (rng.uniform(*spec.size, 2) * side / 2).astype(int) + 1
            occ = np.zeros((h, w), np.uint8)
            if rng.random() < 0.5:
                cv2.ellipse(occ, (int(cx), int(cy)), (int(ax), int(ay)), float(rng.uniform(0, 180)), 0, 360, 1, -1)
            else:
                cv2.rectangle(occ, (int(cx - ax), int(cy - ay)), (int(cx + ax), int(cy + ay)), 1, -1)
            o = torch.from_numpy(occ.astype(bool))
            kind = rng.random()
            if kind < 0.7:
                src = photos if kind < 0.35 else textures
                fill = src[rng.integers(len(src))].float() / 255.0
            else:
                fill = torch.from_numpy(rng.uniform(0, 1, (3, 1, 1)).astype(np.float32)).expand(3, h, w)
            rgb[i] = torch.where(o[None], fill, rgb[i])
            masks[i] &= ~o[None]


@dataclass
class SegBatch:
    """x: (N, 3 + 2 C, h, w) network input; target: (N, C, h, w) float 0/1; rgb (N, 3, h, w) for images."""

    x: torch.Tensor
    target: torch.Tensor
    rgb: torch.Tensor


def soft_iou(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """1 - soft IoU per (sample, object) plane, averaged over the planes with any object; (N, C, h, w)."""
    p = torch.sigmoid(logits)
    inter = (p * target).sum((2, 3))
    union = (p + target - p * target).sum((2, 3))
    has = target.sum((2, 3)) > 0
    loss = 1.0 - (inter + 1.0) / (union + 1.0)
    return loss[has].mean() if has.any() else logits.sum() * 0.0


class SegmenterTask:
    """The segmenter's batches, loss (BCE + soft IoU on the output's resolution) and validation (IoU of the
    thresholded masks on held-out frames, in detection and in tracking, where a perturbed prior is given).

    Args:
        inputs: what inference needs: input_hw, crop_scale (the tracking window), obj_ids, names and diameters
            (one per output channel), threshold.
        prior, occluders: the training draws; augment_overrides: changes to the train config's augment node.
        w_iou: weight of the soft-IoU term beside the BCE.
    """

    kind = "segmenter"

    def __init__(self, inputs: dict, prior: PriorSpec, occluders: OccluderSpec, w_iou: float = 1.0,
                 augment_overrides: dict | None = None):
        self.inputs = inputs
        self.prior, self.occluders, self.w_iou = prior, occluders, float(w_iou)
        self.augment_overrides = dict(augment_overrides or {})

    def n_items(self, cache: dict) -> int:
        return len(cache["rgb"])

    def items_per_step(self, batch_size: int, cache: dict) -> int:
        return batch_size

    def sample(self, cache: dict, i: int, rng: np.random.Generator, spec: PriorSpec | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cache row i as the network meets it -> (rgb (h, w, 3) uint8, targets (C, h, w) bool, priors (C, h, w)
        float): a detection sample (the whole frame, PRIOR_NONE priors) with ``spec.p_none``, else a tracking
        sample of one object (its perturbed prior, the window around that prior; the others' priors none)."""
        spec = spec or self.prior
        if rng.random() < spec.p_none:
            rgb, masks = cache["rgb"][i], cache["mask"][i]
            return rgb, masks, np.full(masks.shape, PRIOR_NONE, np.float32)
        hw = tuple(self.inputs["input_hw"])
        rgb_hi, masks_hi = cache["rgb_hi"][i], cache["mask_hi"][i]
        c = int(rng.integers(len(masks_hi)))
        source = cache["amodal_hi"][i][c] if rng.random() < spec.p_amodal else masks_hi[c]
        prior_hi = _perturbed(source, replace(spec, p_none=0.0), rng)
        box = mask_box(prior_hi)
        if box is None:  # eroded away: the prior says nothing, so this is a detection sample
            return cache["rgb"][i], cache["mask"][i], np.full(cache["mask"][i].shape, PRIOR_NONE, np.float32)
        # the window's minimum width in high-resolution pixels: the frames are about 640 px wide
        A = window_affine(track_window(box, hw, self.inputs["crop_scale"], MIN_WINDOW_PX * rgb_hi.shape[1] / 640.0),
                          hw)
        masks = np.stack([warp_window(m.astype(np.uint8), A, hw, nearest=True) > 0 for m in masks_hi])
        priors = np.full(masks.shape, PRIOR_NONE, np.float32)
        priors[c] = warp_window(prior_hi, A, hw, nearest=True)
        return warp_window(rgb_hi, A, hw), masks, priors

    def make_batch(self, cache: dict, idx: np.ndarray, augment: AugmentSpec | None, g: torch.Generator,
                   device: torch.device) -> SegBatch:
        """Cache rows ``idx`` -> augmented images, priors and targets; every draw from ``g``."""
        rng = np.random.default_rng(int(torch.randint(2**62, (1,), generator=g)))
        rgbs, targets, priors = zip(*(self.sample(cache, int(i), rng) for i in idx), strict=True)
        rgb = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).float() / 255.0
        masks = torch.from_numpy(np.stack(targets))
        h, w = rgb.shape[-2:]
        if augment is not None:
            spec = replace(augment, **self.augment_overrides)
            rgb = augment_rgb(rgb, spec, g, masks.any(1))
            _occlude(rgb, masks, self.occluders, rng, background_banks(h, w, spec.background_bank,
                                                                        spec.background_dir))
        x = network_input(rgb, torch.from_numpy(np.stack(priors)), masks.shape[1])
        return SegBatch(x=x.to(device, memory_format=torch.channels_last), target=masks.float().to(device),
                        rgb=rgb)

    def loss(self, model, batch: SegBatch) -> tuple[torch.Tensor, dict]:
        logits = model(batch.x).float()
        target = F.interpolate(batch.target, size=logits.shape[-2:], mode="area")
        bce = F.binary_cross_entropy_with_logits(logits, target)
        iou = soft_iou(logits, target)
        return bce + self.w_iou * iou, {"bce": bce.detach(), "soft_iou_loss": iou.detach()}

    def val_frames(self, cache: dict, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Up to n held-out (rgb (H, W, 3), masks (C, H, W), priors (C, H, W)) at the high resolution, from a
        cache of validation scenes: the same frames and priors (perturbed as in training) every validation."""
        rng = np.random.default_rng([seed, 31337])
        n_frames = len(cache["rgb_hi"])
        pick = np.unique(np.linspace(0, n_frames - 1, min(n, n_frames)).round().astype(int))
        return [(cache["rgb_hi"][i], cache["mask_hi"][i], training_priors(cache["mask_hi"][i][None],
                                                                          replace(self.prior, p_none=0.0), rng)[0])
                for i in pick]

    def validate(self, model, frames, renderer, seed: int, device) -> dict[str, float]:
        """Mean IoU of the masks (probability >= threshold) against the targets on frames where the object is
        seen, as inference segments them: the whole frame without a prior (detection), and the window
        around a perturbed prior (tracking); how often an absent object is reported."""
        seg = Segmenter(model, self.inputs, device)
        th = seg.threshold
        det, trk, false_pos, absent = [], [], 0, 0
        for rgb, masks, priors in frames:
            found = seg.probabilities(rgb) >= th
            for c in range(len(masks)):
                if masks[c].sum() >= 16:
                    det.append(mask_iou(found[c], masks[c]))
                    if (priors[c] > 0.5).any():
                        trk.append(mask_iou(seg.track(rgb, priors[c] > 0.5, c) >= th, masks[c]))
                elif not masks[c].any():
                    absent += 1
                    false_pos += found[c].sum() >= 16
        out = {"iou_detect": float(np.mean(det)) if det else 0.0, "iou_track": float(np.mean(trk)) if trk else 0.0}
        out["iou"] = 0.5 * (out["iou_detect"] + out["iou_track"])
        if absent:
            out["false_detections"] = false_pos / absent
        return out

    @staticmethod
    def better(new: dict, old: dict | None) -> bool:
        return old is None or new["iou"] > old["iou"]

    def describe(self, model) -> str:
        from rgbtrack.models.info import count_parameters

        h, w = self.inputs["input_hw"]
        return f"SegNet: {count_parameters(model) / 1e6:.2f}M parameters, input {w}x{h}, {model.n_objects} object(s)"

    def log_images(self, tb, batch: SegBatch, step: int) -> None:
        k = min(8, len(batch.rgb))
        tgt = batch.target[:k].any(1, keepdim=True).float().cpu().expand(-1, 3, -1, -1)
        tb.add_images("segmenter/frames_top_targets_bottom", torch.cat([batch.rgb[:k].clamp(0, 1), tgt]), step)
