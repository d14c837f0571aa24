"""The SAM2 adapter's plumbing, end to end, with a small randomly initialised model built from sam2's config.

Real SAM2 checkpoints are a user path (nothing is downloaded here). A random model gives meaningless masks,
so the tests check what the adapter owns: streamed one frame at a time, with its pruned memory, it gives
exactly the masks sam2's own offline video propagation gives on the same frames; it builds inside a running Hydra app
and leaves the app's Hydra state as it was; its bad inputs are one-line errors. Needs the optional ``sam2``
extra, which ``scripts/setup.sh`` installs.
"""

from __future__ import annotations

import importlib.util
import re

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from PIL import Image

from rgbtrack.config import CONF_DIR
from rgbtrack.infer.mask_tracker import MaskTrackerError, Sam2MaskTracker, _own_hydra

# not importorskip: importing sam2 initialises Hydra's global state for good
pytestmark = pytest.mark.skipif(importlib.util.find_spec("sam2") is None,
                                reason="the optional sam2 extra (scripts/setup.sh installs it)")

CONFIG = "configs/sam2.1/sam2.1_hiera_t.yaml"  # sam2's smallest
# 256 px input (sam2 runs 1024) and 3 frames of memory (sam2 keeps 7 and 16 object pointers): fast, and a
# 6-frame sequence outlives the memory
SMALL = ["++model.image_size=256", "++model.num_maskmem=3", "++model.max_obj_ptrs_in_encoder=3"]
FRAMES = 6


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A sam2-format checkpoint ({"model": state dict}) of a random model of CONFIG with SMALL."""
    torch.manual_seed(0)
    with _own_hydra("sam2"):  # importing sam2 outside it would initialise Hydra's global state for good
        from sam2.build_sam import build_sam2_video_predictor

        model = build_sam2_video_predictor(CONFIG, None, device="cpu", hydra_overrides_extra=SMALL)
    path = tmp_path_factory.mktemp("sam2") / "sam2_random.pt"
    torch.save({"model": model.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def video(sequence_data, tmp_path_factory):
    """(folder of JPEG frames, the frames as decoded, first mask) from gen_data's small box sequence."""
    from rgbtrack.data.demo_layout import DemoSequence

    seq = DemoSequence(sequence_data("small_box") / "sequences" / "000000")
    folder = tmp_path_factory.mktemp("jpg")
    for i in range(FRAMES):
        Image.fromarray(seq.rgb(i)).save(folder / f"{i:05d}.jpg", quality=95)
    # both paths see the same pixels: sam2 reads the JPEGs with PIL, the adapter is given them decoded
    frames = [np.asarray(Image.open(folder / f"{i:05d}.jpg").convert("RGB")) for i in range(FRAMES)]
    return folder, frames, seq.mask(0)


def test_streamed_masks_are_sam2s_offline_masks(checkpoint, video):
    folder, frames, mask0 = video
    tracker = Sam2MaskTracker(checkpoint, CONFIG, overrides=SMALL)
    tracker.init(frames[0], mask0)
    streamed = [tracker.step(rgb) for rgb in frames[1:]]

    predictor = tracker._predictor
    state = predictor.init_state(video_path=str(folder), offload_video_to_cpu=True)
    predictor.add_new_mask(state, frame_idx=0, obj_id=1, mask=mask0)
    offline = {i: (m[0, 0] > 0).numpy() for i, _, m in predictor.propagate_in_video(state)}

    for i, mask in enumerate(streamed, start=1):
        assert mask.shape == mask0.shape and mask.dtype == bool
        assert 0.02 < offline[i].mean() < 0.98, f"frame {i}: the random model's mask is trivial; reseed"
        # the same input bits and the same memory: the same mask, not merely a close one
        assert np.array_equal(mask, offline[i]), f"frame {i}: {(mask != offline[i]).sum()} pixels differ from sam2's"
    # the state holds two frames and the memory the model attends to, however long the video
    assert len(tracker._state["images"].frames) == 2
    memory = tracker._state["output_dict_per_obj"][0]["non_cond_frame_outputs"]
    assert len(memory) <= tracker._memory < FRAMES - 1


def test_builds_inside_a_hydra_app_and_leaves_its_state(checkpoint):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        Sam2MaskTracker(checkpoint, CONFIG, overrides=SMALL)
        assert compose("track").mask_tracker.kind == "auto"  # the app's config path is still the one used


def test_bad_inputs_are_one_line_errors(checkpoint, tmp_path):
    with pytest.raises(MaskTrackerError, match=re.escape("configs/nope.yaml: not a config of the sam2 package")):
        Sam2MaskTracker(checkpoint, "configs/nope.yaml")
    with pytest.raises(MaskTrackerError, match=re.escape(f"{checkpoint}: not a SAM2 checkpoint of {CONFIG}")):
        Sam2MaskTracker(checkpoint, CONFIG)  # the full-size model: the small one's weights do not fit
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(MaskTrackerError, match=re.escape(f"{corrupt}: not a SAM2 checkpoint")):
        Sam2MaskTracker(corrupt, CONFIG, overrides=SMALL)
