backend: pyrender
args:
  max_size: [1280, 1024]
  msaa: false    # 4x MSAA halves the speed and resolves depth from sub-pixel samples
