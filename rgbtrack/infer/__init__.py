"""Inference: crop pairs, the trained networks applied to pose hypotheses (register / track / recover to come)."""
