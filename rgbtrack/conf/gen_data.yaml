# python -m rgbtrack.gen_data n=N out=DIR objects=[MESH,...] units=m|cm|mm|auto seed=S workers=W
#   [shard=i num_shards=k] [mode=train|sequence] [renderer=mujoco|pyrender] [scene=default|small]
defaults:
  - renderer: mujoco
  - scene: default
  - object_set: demo
  - override hydra/job_logging: stderr
  - _self_

n: 100            # images in total (mode=train) or number of sequences (mode=sequence)
out: data/gen
objects: null     # list of mesh files; null = the object_set's meshes
units: auto       # units of `objects` (m, cm, mm, auto); the object_set says its own
seed: 0
workers: 1
shard: 0
num_shards: 1
mode: train       # train: BOP train_pbr scenes; sequence: tracking sequences (BOP test + demo layout)
backgrounds: null # folder of background images; null = procedural backgrounds
rgb_ext: .jpg     # BOP PBR stores JPEG; .png for lossless
progress: true

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
