# @package _global_
# The default without the 2D tracker, the loss tests and recovery: frame-to-frame refinement alone.
mode: no_recovery
track:
  recovery: false
