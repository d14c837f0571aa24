# ScoreNet: ranks the hypotheses of one observation; pairwise hinge between positives and negatives
kind: scorer
crop_ratio: 1.1
depth_input: false
min_depth: 0.1
heads: 4
positions: 2d              # tokens' positional code: 2d (row, column) or 1d (FoundationPose's, over the token index)
per_instance: 1           # training items rendered per object instance (cache.per_instance overrides)
margin: 0.1
refiner: null             # bundle or run folder whose refiner refines grid hypotheses (hypotheses.source=grid)
hypotheses:
  source: random          # random: drawn around the truth (below); grid: registration's, grid rotations at a trial
                          # depth refined by model.refiner (use group_size 16); templates: registration's, the
                          # template matcher's candidates and n_depth depth negatives refined by model.refiner
  group_size: 6           # hypotheses per observation (per group)
  trans_max: [0.005, 0.005, 0.01]
  n_pos: 1                # within pos_rot_max_deg of ground truth
  n_near: 2               # between 1.5 x positive_deg and near_rot_max_deg
  pos_rot_max_deg: 8.0
  near_rot_max_deg: 45.0
  positive_deg: 10.0      # a hypothesis closer than this (symmetry-aware) counts as positive
  pos_trans_frac: 0.25    # ... and its translation within this fraction of the object's diameter
  depth_std: 0.1          # grid: trial depth = true z x exp(N(0, depth_std))
  refine_iterations: 1    # grid, templates: refiner steps (registration's first round takes 1)
  n_depth: 3              # templates: the candidate nearest the truth at depths x exp(+-U(2, 4) x depth_std)
