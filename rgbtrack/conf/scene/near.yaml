# The camera 0.3-1.0 m from the objects: the working range of the tracking sequences (seq_depth 0.45-0.8 m)
# and of YCB-Video; from RGB alone depth is resolvable only where the object covers enough pixels
defaults:
  - default
  - _self_
camera_distance: [0.3, 1.0]
