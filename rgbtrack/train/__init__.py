"""Training of the refine and score networks: samples and cache, augmentation, losses, the loop (``python -m rgbtrack.train``)."""
