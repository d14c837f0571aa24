# The "other renderer" of the held-out protocol: pyrender with 4x MSAA, shadows from its directional
# lights and its own PBR (metallic-roughness) shading, for observations the networks' crops (MuJoCo) never
# look like. Slower (~2-3x); meant for evaluation sequences:
#   python -m rgbtrack.gen_data mode=sequence renderer=pyrender_hq seed=1000 n=2 out=DIR
backend: pyrender
args:
  max_size: [1280, 1024]
  msaa: true
  shadows: true
