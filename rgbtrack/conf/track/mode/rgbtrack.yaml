# @package _global_
# RGB only, the default: template registration, the contour step every frame, the refiner on demand,
# recovery from the 2D tracker's mask. The track.yaml values are this mode's.
mode: rgbtrack
