# RefineNet: one pose update per pair, trained on perturbed ground truth (FoundationPose's recipe)
kind: refiner
rot_rep: axis_angle       # axis_angle (bounded by tanh x rot_normalizer) or 6d
rot_normalizer_deg: 20.0
trans_rep: image          # image: shift + log depth ratio (scale-invariant, RGB-only); radius: FoundationPose's
crop_ratio: 1.2
depth_input: false        # true: the observed crop's xyz comes from depth (the paper's "+ depth" rows)
validity: false           # extra channel marking valid xyz pixels
min_depth: 0.001
heads: 4
positions: 2d              # tokens' positional code: 2d (row, column) or 1d (FoundationPose's, over the token index)
per_instance: 4           # training items rendered per object instance (cache.per_instance overrides)
loss:
  w_trans: 1.0
  w_rot: 1.0
  norm: l2                # l2 (squared, the issue's) or l1
hypotheses:
  group_size: 1
  trans_max: [0.02, 0.02, 0.05]
  rot_max_deg: 20.0
  trans_scale_p: 1.0        # share of samples whose trans_max is scaled by U(0, 1): aligned pairs teach the rotation step
val_iterations: 3
