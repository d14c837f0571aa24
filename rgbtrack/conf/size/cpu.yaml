# FoundationPose's networks at quarter width on 128 px crops (~1.1M parameters): trains on 2 cores
width: 0.25
crop_size: 128
