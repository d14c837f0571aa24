"""FoundationPose-style pose networks (refiner and scorer), their inputs and size reports."""

from rgbtrack.models.info import count_parameters, describe, flops_per_pair
from rgbtrack.models.inputs import pair_inputs, xyz_map
from rgbtrack.models.refiner import RefineNet, RefineOutput, apply_refine, decoded_rotation, refine_targets
from rgbtrack.models.scorer import ScoreNet
from rgbtrack.models.trunk import PairEncoder, ResBlock

__all__ = [
    "PairEncoder",
    "RefineNet",
    "RefineOutput",
    "ResBlock",
    "ScoreNet",
    "apply_refine",
    "count_parameters",
    "decoded_rotation",
    "describe",
    "flops_per_pair",
    "pair_inputs",
    "refine_targets",
    "xyz_map",
]
