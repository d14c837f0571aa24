# MuJoCo's own renderer (default: fastest measured here, scripts/bench_render.py)
backend: mujoco
args:
  max_size: [1280, 1024]
