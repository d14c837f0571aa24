# RefineNet: one pose update per pair, trained on perturbed ground truth (FoundationPose's recipe)
kind: refiner
head: flow                # flow: a flow field and its confidence at 1/4 of the crop, trained per pixel, the pose
                          # solved by Gauss-Newton (GenFlow, PFA); regression: the pose update regressed
                          # (FoundationPose's, the paper's rows; measured worse, docs/training.md)
corr_radius: 4            # flow head: local correlation of the two crops' 1/4 features, this many map pixels around
rot_rep: axis_angle       # axis_angle (bounded by tanh x rot_normalizer) or 6d
rot_normalizer_deg: 20.0
trans_rep: image          # image: shift + log depth ratio (scale-invariant, RGB-only); radius: FoundationPose's
crop_ratio: 1.2
depth_input: false        # true: the observed crop's xyz comes from depth (the paper's "+ depth" rows)
min_depth: 0.001
heads: 4
positions: 2d              # tokens' positional code: 2d (row, column) or 1d (FoundationPose's, over the token index)
per_instance: 4           # training items rendered per object instance (cache.per_instance overrides)
loss:                     # the regression head's: weighted L2/L1 on the update (the flow head's is per pixel)
  w_trans: 1.0
  w_rot: 1.0
  norm: l2                # l2 (squared) or l1
hypotheses:
  group_size: 1
  distribution: uniform     # uniform: up to trans_max, rot_max_deg (trans_scale_p); gaussian: MegaPose's trans_std,
                            # rot_std_deg (trained on it, the box refiner did not learn: docs/training.md).
                            # Validation starts from the same distribution.
  trans_max: [0.02, 0.02, 0.05]
  rot_max_deg: 20.0
  trans_scale_p: 1.0        # share of samples whose trans_max is scaled by U(0, 1): aligned pairs teach the rotation step
  trans_std: [0.01, 0.01, 0.05]
  rot_std_deg: 15.0         # per Euler angle
val_iterations: 3
