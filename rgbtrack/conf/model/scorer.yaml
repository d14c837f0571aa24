# ScoreNet: ranks the hypotheses of one observation; pairwise hinge between positives and negatives
kind: scorer
crop_ratio: 1.1
depth_input: false
validity: false
min_depth: 0.1
heads: 4
positions: 2d              # tokens' positional code: 2d (row, column) or 1d (FoundationPose's, over the token index)
fusion: late               # late: crops joined at 1/4 resolution (FoundationPose); early: at the input (CosyPose, MegaPose)
per_instance: 1           # training items rendered per object instance (cache.per_instance overrides)
margin: 0.1
hypotheses:
  group_size: 6           # hypotheses per observation (per group)
  trans_max: [0.005, 0.005, 0.01]
  n_pos: 1                # within pos_rot_max_deg of ground truth
  n_near: 2               # between 1.5 x positive_deg and near_rot_max_deg
  pos_rot_max_deg: 8.0
  near_rot_max_deg: 45.0
  positive_deg: 10.0      # a hypothesis closer than this (symmetry-aware) counts as positive
