# FoundationPose's published size (~16.8M parameters, 160 px crops): a GPU configuration
width: 1.0
crop_size: 160
