# One CUDA GPU with automatic mixed precision
device: cuda
precision: auto      # auto: bf16 where the GPU has it, else fp16 (with a gradient scaler); or bf16 / fp16 / fp32
distributed: false
threads: null
