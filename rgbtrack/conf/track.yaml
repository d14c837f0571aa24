# python -m rgbtrack.track seq=DIR bundle=FILE out=OUTDIR [units=m|cm|mm|auto] [mode=rgbtrack|paper|no_recovery]
#   seq: a FoundationPose demo folder (rgb/, masks/000000.png, cam_K.txt, mesh/*.obj, optional depth/), a video file
#        (.mp4/.avi/.mov/.mkv: give mask=, cam_K= and mesh=)
#        or a BOP scene folder (DATASET/SPLIT/SCENE; obj_id picks the object, its first-frame mask is used)
defaults:
  - _self_           # first: the mode's file changes these values, the command line changes both
  - renderer: mujoco
  - mode: rgbtrack   # conf/track/mode/NAME.yaml (a group of this config alone: gen_data's mode= is a value)
  - override hydra/job_logging: stderr

seq: ???
bundle: ???
out: ???
overwrite: false    # out must be empty (or new); true empties it first
units: auto         # units of the mesh file (m, cm, mm, auto); poses are written in metres in the mesh's frame
mesh: null          # a mesh file instead of the one in seq; several objects: a list, mesh=[a.obj,b.obj]
mask: null          # the first frame's mask instead of seq's masks/<first>.png; several objects: mask=[a.png,b.png]
                    # (a demo folder's masks/<first>_<name>.png with mesh/<name>.obj are several objects too:
                    # each is tracked into OUT/<name>/)
cam_K: null         # an intrinsics file instead of seq's cam_K.txt
obj_id: 1           # BOP scenes: which object; also the obj_id of the BOP results CSV
device: cpu
batch_size: 64      # hypotheses per network call (registration refines 252 at once)
precision: fp32     # the networks' arithmetic: fp32 | auto (bf16 on AVX-512/AMX CPUs and bf16 GPUs, else fp32) | bf16 | fp16
                    # (bf16 registers 1.6x faster on an AMX Xeon but tracked held-out sequences worse: docs/results.md)
untrained: false    # random weights of the bundle's networks (to show what training buys)
overlay: false      # write OUT/overlay/%06d.png (3D box and axes, coloured by tracker state)
video: false        # also OUT/overlay.mp4
progress: true

register:           # rgbtrack.infer.register.RegisterSettings
  method: templates     # templates (silhouette candidates) | binary_search (paper's Algorithm 1) | area_search
                        # (grid at per-rotation depths)
  z_range: [0.2, 2.0]
  iterations: 2
  first_iterations: 1   # the first round over all hypotheses (templates' candidates, area_search's grid)
  keep: 8
  max_rounds: 8
  tol: 0.01
  views: 1              # rotation grid: icosphere subdivisions (0: 12 views, 1: 42, 2: 162) ...
  inplane: 6            # ... times in-plane rotations; 1 x 6 = FoundationPose's 252 (time is proportional)
  bank_views: 4         # templates: the bank's icosphere subdivisions (4: 2562 views; built in ~8 s, cached on disk
                        # in $RGBTRACK_CACHE or ~/.cache/rgbtrack) ...
  bank_points: 64       # ... contour points per view ...
  bank_inplane: 36      # ... times in-plane steps (10 deg)
  candidates: 24        # the best matches, over distinct rotations, refined and ranked
  min_sep_deg: 10.0     # between two candidates' rotations (up to symmetry)
  iou_weight: 0.5       # the mask IoU's weight in the ranking (the scorer's is 1; both standardised)
track:              # rgbtrack.infer.tracker.TrackSettings (the mode files change some)
  recovery: true        # the 2D tracker, loss tests and re-registration (false: frame-to-frame refinement alone)
  iterations: 2         # the refiner's iterations when it runs (1: the paper, 1.5x faster, tracked worse: docs/results.md)
  start: prediction     # refine from the filter's "prediction" or the "last" pose (the paper)
  refiner: always       # always (every tracked frame, the paper) | on_demand (only when the contour step alone
                        # falls behind: its energy rises or the pose disagrees with the mask; faster, tracked
                        # worse: docs/results.md#the-tracker-rebuilt-one-table)
  energy_rise: 0.2      # on_demand: the contour energy may rise this much (relative) over its running level ...
  energy_rate: 0.1      # ... a moving average over the tracked frames, at this rate
  recovery_hypotheses: 40   # around the filter's prediction (the paper: 20)
  recovery_iterations: 2    # the refiner's iterations on each (the paper: 1) ...
  recovery_keep: 8          # ... all of them the first, the best-scored this many the others (null: all)
  reject_after: 3       # this many recoveries in a row failing the contour-energy test: the 2D tracker is told its
                        # mask is not the object (the learned one then detects elsewhere; 0: never)
  score_frames: false   # also score each tracked pose (one more network pass per frame)
  theta1_ref: estimate  # theta1 from the refined pose's projected centre (the paper) or the filter's "prediction"
  max_coast_frames: 5
  coast_z_damping: 0.5  # the filter's depth velocity is multiplied by this each frame it coasts (1 = the paper's filter)
  area_depth: true      # fuse the mask-area depth into the filter where the mask is the whole silhouette (false = the paper)
  area_std: 0.05        # its std, relative to the distance
  area_jump: 0.06       # log(mask / rendered area) moving faster than this per frame is occlusion: not fused
  rotation_check_every: 0     # every N tracked frames re-score against grid rotations > 30 deg away (0 = off)
  rotation_check_margin: 0.5  # an alternative's score must beat the pose's by this much
thresholds:         # rgbtrack.infer.state.LossThresholds
  min_mask_area: 40
  theta1_px: 50.0
  theta2: 0.5
  max_energy: 0.45      # the contour energy above which a pose fails (tested where the contour step ran; null: not)
  min_confidence: 0.5   # a 2D tracker's mask less confident than this is no mask (the learned tracker reports one)
  occluded_area: true   # a mask smaller than the render is partial occlusion while the contour energy passes (false = the paper)
kalman:             # rgbtrack.infer.kalman.PoseKalman, per frame
  q_trans: 0.005
  q_rot: 0.03
  r_trans: 0.005
  r_rot: 0.05
  p0_vel: 0.01      # initial velocity uncertainty (m / frame), after a reset
  p0_angvel: 0.05   # ... and angular (rad / frame)
  r_depth_rel: 0.04 # std along the viewing ray, relative to the distance (RGB fixes u, v better than z); null = isotropic
scale:              # a mesh of unknown scale (rgbtrack.infer.scale), found on the first frame
  mode: none        # none | depth (the paper: needs depth/) | distance (RGB only: give distance=) | size (diameter=)
  distance: null    # metres from the camera to the object centre in the first frame
  diameter: null    # the object's true diameter, metres
contour:            # rgbtrack.infer.contour.ContourRefiner: the contour step, no training (refine.contour)
  use: true         # after the refiner: on the registered pose, every tracked frame and the recovered pose
  views: 3          # its viewpoint model: icosphere subdivisions (3: 642 views, built in ~2 s per object)
  points: 200       # contour points per view
  scales: [4, 4, 2, 2, 1, 1, 1, 1]  # one Gauss-Newton iteration per entry: its line step, px
  half_length: 8    # samples on each side of the contour along a line
  alpha: 0.36       # the smoothed step's amplitude (SRT3D's)
  lambda_rot: 3.0e4     # Tikhonov weights, per rad^2 ...
  lambda_trans: 1.0e6   # ... and per m^2
  min_sigma: 0.5    # px, floor of a line's standard deviation
  bins: 16          # colour histograms: bins per channel
  band: 12          # px of background around the silhouette they read
  margin: 6         # px on either side of the pose's contour they do not read
  rate: 0.2         # a frame's histograms against the sequence's
  hist_every: 2     # without a confident 2D mask, re-read them at the current pose every N iterations
  backtrack: 3      # halvings of a step that raises the energy before it is dropped
features:           # rgbtrack.infer.features.FeatureRefiner: SIFT matches of the rendered and observed crop, PnP
  use: true         # before the contour step: on the registered pose, every tracked frame and the recovered pose
  crop_size: 256    # px, the crops the features are found in
  crop_ratio: 1.0   # the crop spans the object's radius times this around its centre
  ratio: 0.8        # Lowe's ratio test
  reproj_px: 3.0    # RANSAC inlier threshold, crop px
  min_inliers: 12   # fewer leave the pose as it was
  max_rot_deg: 25.0 # a solve that turns the pose further ...
  max_shift: 1.0    # ... or moves it further than this many object radii is refused
  iterations: 2     # render-and-match rounds
mask_tracker:       # rgbtrack.infer.mask_tracker.make_mask_tracker
  kind: auto        # auto: learned where the bundle holds a segmenter, else color | learned | color | sam2
  learned:          # the learned tracker (LearnedMaskTracker)
    min_area: 40        # px; a smaller mask is no mask
    min_confidence: 0.5 # mean probability under which its mask is not the next frame's prior
    keep_fraction: 0.2  # components near the most confident one, at least this share of its area, are kept
                        # (an object cut by an occluder)
    redetect_every: 5   # also detect in the whole frame every N frames, and whenever the tracked mask is ...
    sure: 0.8           # ... less confident than this; a more confident detection elsewhere replaces it. A detection
                        # with no prior must be this confident to be the object come back; what a detection finds
                        # beside a mask this confident is remembered as a distractor (LearnedMaskTracker)
    reject_frames: 30   # a mask the pose tracker rejected (track.reject_after) is not the object for this many frames
  checkpoint: null  # sam2: the weights file (e.g. sam2.1_hiera_small.pt)
  model_cfg: null   # sam2: its config in the sam2 package (e.g. configs/sam2.1/sam2.1_hiera_s.yaml)
  overrides: []     # sam2: Hydra overrides of that config, faster on a CPU: "mask_tracker.overrides=['++model.image_size=512']"

hydra:
  searchpath:
    - pkg://rgbtrack.conf.track   # the mode group
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
