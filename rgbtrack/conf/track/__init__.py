"""The track config's own groups (conf/track/mode/*.yaml), on its Hydra search path."""
