# python -m rgbtrack.export refiner=RUNDIR scorer=RUNDIR [segmenter=RUNDIR] out=FILE
defaults:
  - override hydra/job_logging: stderr   # Hydra's default would write export.log into the user's folder
  - _self_

refiner: runs/refiner   # a refiner run folder (or its bundle.pt)
scorer: runs/scorer     # a scorer run folder (or its bundle.pt)
segmenter: null         # a segmenter run folder (or its bundle.pt): the 2D tracker and detector (mask_tracker.kind=learned)
out: bundle.pt

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
