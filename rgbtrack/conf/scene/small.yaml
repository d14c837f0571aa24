# Small images and short scenes, for tests and quick looks (focal lengths scale with the width)
defaults:
  - default
  - _self_
width: 160
height: 120
principal_jitter: 3.0
images_per_scene: 5
distractors_per_scene: [1, 3]
segments: [[smooth, 6], [fast, 14], [occlusion, 12], [leave, 9], [smooth, 3]]
