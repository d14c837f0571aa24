# One CUDA GPU with automatic mixed precision
device: cuda
precision: bf16      # bf16 or fp16 (with a gradient scaler) or fp32
distributed: false
threads: null
