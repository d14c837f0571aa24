# One process on the CPU
device: cpu
precision: auto      # auto: bf16 autocast on AVX-512 CPUs (1.0-1.8x faster by machine), fp32 elsewhere (bf16 is emulated there, 9x slower); or bf16 / fp32
distributed: false
threads: null        # torch threads; null = all cores (OMP_NUM_THREADS where set)
