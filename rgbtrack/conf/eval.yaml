# python -m rgbtrack.eval pred=DIR gt=DIR out=DIR [mesh=FILE] [units=auto] [plots=true]
#   pred: one tracker output (ob_in_cam/), pred/SEQ/ob_in_cam/ (one method) or pred/METHOD/SEQ/ob_in_cam/
#   gt:   one demo sequence (annotated_poses/, mesh/), a folder of them, or gen_data's sequence output
#         (sequences/SEQ/ + the BOP copy test/SEQ/, which adds the recovery table and occlusion marks)
#   or pred=RESULTS.csv gt=BOP_DATASET [split=test]: BOP19 AR (VSD with the renderer, MSSD, MSPD)
defaults:
  - renderer: mujoco
  - override hydra/job_logging: stderr
  - _self_

pred: data/box_sequences/tracks
gt: data/box_sequences
out: data/box_sequences/eval
mesh: null          # one mesh file for every sequence instead of gt/SEQ/mesh/*.obj
units: auto         # units of the mesh file (m, cm, mm, auto); poses are metres
split: test         # BOP mode: the dataset split the results are for
plots: true         # out/plots/METHOD_SEQ.png: ADD-S per frame (tracker states, occlusions marked)

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
