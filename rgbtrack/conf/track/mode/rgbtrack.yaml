# @package _global_
# RGB only, the default: template registration, the segmenter as the 2D tracker, the feature and contour
# steps after the refiner every frame, the contour energy as a loss test, recovery from the 2D tracker's
# mask. The track.yaml values are this mode's.
mode: rgbtrack
