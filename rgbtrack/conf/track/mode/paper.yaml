# @package _global_
# RGBTrack as written (paper sections 4-5): Algorithm 1's binary search, the refiner every frame from the
# last pose, recovery from the filter's rotation and depth, no mask-area depth, a plain constant-velocity
# filter with isotropic noise, one refiner iteration and 20 recovery hypotheses, no rejected masks, the
# symmetric area test. The contour and feature steps stay on unless turned off, with the contour energy's
# earlier threshold (the paper has none).
mode: paper
register:
  method: binary_search
track:
  start: last
  iterations: 1
  recovery_hypotheses: 20
  recovery_iterations: 1
  reject_after: 0
  refiner: always
  area_depth: false
  coast_z_damping: 1.0
  rotation_check_every: 0
thresholds:
  max_energy: 0.55
  occluded_area: false
kalman:
  r_depth_rel: null
