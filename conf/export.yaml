# python -m rgbtrack.export refiner=RUNDIR scorer=RUNDIR out=FILE
refiner: runs/refiner   # a refiner run folder (or its bundle.pt)
scorer: runs/scorer     # a scorer run folder (or its bundle.pt)
out: bundle.pt

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
