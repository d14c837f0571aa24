# python -m rgbtrack.train model=refiner|scorer data=DIR out=RUNDIR size=cpu|full trainer=cpu|gpu|ddp renderer=mujoco|pyrender
#   train.max_steps=N [init=BUNDLE_OR_RUNDIR] [any other key below]; a RUNDIR that holds a checkpoint is resumed.
defaults:
  - renderer: mujoco  # renders the crop cache and validation crops (part of the cache's key)
  - model: refiner
  - size: cpu
  - trainer: cpu
  - override hydra/job_logging: stderr
  - _self_

data: data/gen        # a gen_data BOP folder (train_pbr/)
out: runs/${model.kind}
seed: 0
obj_ids: null         # objects to train on (BOP obj_id list); null = all in data
init: null            # a bundle or run folder of the same network to start from (fine-tuning); a resumed run ignores it
progress: true

train:
  max_steps: 3000
  batch_size: 16        # crop pairs per step and process (the scorer's groups: batch_size / group_size)
  lr: 3.0e-4            # measured at 3000 steps: 3e-4 beat 1e-3 and 1.5e-4
  min_lr_frac: 0.05     # cosine decay to lr * min_lr_frac at max_steps
  warmup_steps: 100
  weight_decay: 0.0
  grad_clip: 1.0
  log_every: 20
  val_every: 500
  ckpt_every: 500
  ckpt_minutes: 5.0     # also checkpoint when this much wall time has passed since the last one (0: steps only)
  image_every: 500
  keep_checkpoints: 3   # step_*.pt files kept besides last.pt and best.pt

cache:
  per_instance: null    # hypotheses (refiner) or groups (scorer) rendered per object instance; null = model's
  min_visib: 0.3        # instances less visible than this are skipped
  val_fraction: 0.1     # scenes held out for validation
  val_instances: 64
  refresh_every: 0      # steps between fresh caches (the same instances at new hypotheses), so that each pair is
                        # seen about refresh_every * batch_size / items times; 0: one cache for the whole run

augment:               # the observed crop only (rgbtrack/train/augment.py), in this order
  p_background: 0.5     # swap what is outside the object's visible mask (the cache's mask_B) for...
  background_photo_frac: 0.7  # ...a real photo crop (scikit-image's bundled photos), else a procedural texture
  background_bank: 128  # photo crops and textures each, made once per process at the crop size
  background_dir: null  # a folder of your own photos, added to the bundled ones
  p_patches: 0.4        # flat-coloured occluding rectangles
  max_patches: 3
  patch_frac: [0.1, 0.35]
  p_color: 0.8          # brightness, contrast, saturation factors in [1 - x, 1 + x]
  brightness: 0.3
  contrast: 0.3
  saturation: 0.3
  p_white_balance: 0.5  # per-channel gains in [1 - x, 1 + x]
  white_balance: 0.2
  p_gamma: 0.3
  gamma: [0.7, 1.5]
  p_blur: 0.3           # defocus: Gaussian blur
  blur_sigma: [0.3, 1.5]
  p_motion_blur: 0.2    # a streak at a random angle, odd kernel sizes
  motion_kernel: [3, 9]
  p_noise: 0.5          # Gaussian, std up to noise_std
  noise_std: 0.03
  p_shot_noise: 0.3     # signal-dependent, std up to shot_noise * sqrt(intensity)
  shot_noise: 0.05
  p_jpeg: 0.3           # JPEG artefacts (OpenCV's codec)
  jpeg_quality: [30, 95]
  p_rendered_color: 0.0 # the rendered crop too: the colour jitter above (brightness ... gamma), its own draws

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
