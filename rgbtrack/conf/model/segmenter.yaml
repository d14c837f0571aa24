# SegNet: the object's visible mask in a frame, with or without the previous mask as a prior (the 2D tracker
# and detector, rgbtrack/models/segmenter.py); trained on gen_data's frames and mask_visib
kind: segmenter
input_hw: [192, 256]      # the network's resolution (h, w); frames are resized to it, logits upsampled back
widths: [16, 32, 48, 64, 96]  # channels of the 1/2 .. 1/32 stages
crop_scale: 2.0           # tracking: the window around the previous mask, this many times its box
threshold: 0.5            # probability of a mask pixel
w_iou: 1.0                # soft-IoU loss beside the BCE
val_frames: 64            # held-out frames validated on
prior:                    # rgbtrack.train.segmentation.PriorSpec: the previous-mask prior training gives
  p_none: 0.35            # no prior: a detection sample (the whole frame); else a tracking sample (the window)
  shift: 0.15             # std of its shift, in box sides
  scale: 0.1              # std of its log scale
  morph_px: 6             # dilated or eroded by up to this many pixels (of the frame at twice input_hw)
  p_cut: 0.2              # a random half of it dropped
  p_wrong: 0.1            # somewhere else entirely
  p_amodal: 0.3           # from the amodal mask (occluded parts included: a hidden object's prior)
occluders:                # rgbtrack.train.segmentation.OccluderSpec
  p: 0.5
  max_count: 2
  size: [0.2, 0.6]        # half-sides, in the object box's side
  p_absent: 0.08          # the whole frame a photograph or texture, no object
augment_overrides:        # changes to the augment node for this network
  p_patches: 0.0          # its occluders cut the target too (above)
  p_background: 0.3       # gen_data's distractors are not annotated: a swap outside the object removes them
