# Data-parallel over the processes torchrun starts (torchrun --nproc_per_node=N -m rgbtrack.train ...):
# NCCL on CUDA, gloo on the CPU; batch_size is per process
device: auto         # cuda when available, else cpu
precision: auto      # as trainer=cpu / trainer=gpu
distributed: true
threads: null        # per process; null = cores (or OMP_NUM_THREADS) / processes
