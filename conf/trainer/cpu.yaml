# One process on the CPU
device: cpu
precision: bf16      # bf16 autocast (about 1.8x faster on AVX-512 CPUs) or fp32
distributed: false
threads: null        # torch threads; null = all cores
