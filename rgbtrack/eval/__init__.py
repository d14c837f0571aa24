"""Evaluation: pose error functions (bop_toolkit signatures)."""
