"""Training of the refine and score networks: samples and cache, augmentation, losses and the loop.

``python -m rgbtrack.train`` runs it (``rgbtrack/train/__main__.py``).
"""
