# Randomisation of gen_data (rgbtrack.data.synth.scenes.SceneConfig); metres, degrees where named
width: 640
height: 480
focal: [520.0, 680.0]
principal_jitter: 10.0
images_per_scene: 25
targets_per_scene: [1, 3]
distractors_per_scene: [2, 8]
camera_distance: [0.3, 1.5]
camera_elevation_deg: [10.0, 80.0]
look_at_jitter: 0.05
lights: [1, 4]
light_intensity: [0.3, 1.0]
ambient: [0.1, 0.45]
p_floor: 0.85
drop_height: [0.05, 0.35]
spread: 0.15
throw_speed: [0.0, 1.0]
spin: 6.0
sim_seconds: 1.5
fps: 30.0
# tracking sequences (mode=sequence): [kind, frames]; kinds smooth, fast, occlusion, leave
segments: [[smooth, 20], [fast, 12], [smooth, 8], [occlusion, 18], [smooth, 8], [leave, 16], [smooth, 8]]
seq_depth: [0.45, 0.8]
