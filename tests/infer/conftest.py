"""Fixtures for inference tests: a short 640x480 tracking sequence of the shipped box, the shipped bundle."""

from __future__ import annotations

import numpy as np
import pytest

from rgbtrack.cli import SHIPPED_BUNDLE
from rgbtrack.data.bop import BopDataset
from rgbtrack.data.demo_layout import DemoSequence
from rgbtrack.data.objects import load_object, symmetries_from_info
from rgbtrack.geometry.se3 import inv_T
from rgbtrack.infer.estimator import PoseEstimator
from rgbtrack.train.perturb import symmetric_rotation_error


@pytest.fixture(scope="session")
def box_data(sequence_data):
    """gen_data's 640x480 box sequence (34 frames: smooth, fast, a full occlusion, smooth): DIR/sequences/000000
    (demo layout) and DIR/test/000000 (BOP); shared with the other test modules (tests/conftest.py)."""
    return sequence_data("box")


@pytest.fixture(scope="session")
def box_seq(box_data):
    return DemoSequence(box_data / "sequences" / "000000")


@pytest.fixture(scope="session")
def box_object(box_seq):
    return load_object(box_seq.mesh_path, units="m")


@pytest.fixture(scope="session")
def estimator(box_object):
    """The shipped bundle's networks with the box (one renderer for the whole session)."""
    return PoseEstimator.from_bundle(SHIPPED_BUNDLE, [box_object])


@pytest.fixture(scope="session")
def untrained_estimator(box_object, estimator):
    """The same networks with random weights, sharing the trained estimator's renderer."""
    return PoseEstimator.from_bundle(SHIPPED_BUNDLE, [box_object], untrained=True, renderer=estimator.renderer)


def gt_centred(seq: DemoSequence, obj, i: int) -> np.ndarray:
    """Ground truth (evaluation only) of frame i as T_cam_obj of the centred mesh."""
    return seq.gt_pose(i) @ inv_T(obj.T_centred_user)


@pytest.fixture(scope="session")
def box_symmetries(box_data):
    """(S, 4, 4) symmetry transforms of the box, from the dataset's models_info."""
    return symmetries_from_info(BopDataset(box_data, "test").models_info()[1])


def rot_err_deg(R: np.ndarray, R_gt: np.ndarray, symmetries: np.ndarray) -> float:
    """Symmetry-aware rotation error in degrees."""
    return float(np.rad2deg(symmetric_rotation_error(R[None], R_gt, symmetries)[0]))
