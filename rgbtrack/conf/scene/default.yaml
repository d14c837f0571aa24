# Randomisation of gen_data (rgbtrack.data.synth.scenes.SceneConfig); metres, degrees, kelvin where named.
# Drawn per scene (per frame for training cameras and backgrounds) from procedural patterns and real
# photographs (scikit-image's, plus backgrounds=DIR), never from one fixed pool per seed.
width: 640
height: 480
focal: [400.0, 1400.0]        # px at 640 px width (scaled with width): webcams to robot cameras
principal_jitter: 10.0
images_per_scene: 25
targets_per_scene: [1, 3]
distractors_per_scene: [2, 8]
camera_distance: [0.3, 1.5]
camera_elevation_deg: [-40.0, 85.0]  # below 0: seen from under the objects (the floor is left out)
camera_roll_deg: 45.0
look_at_jitter: 0.05
p_held: 0.35                  # scenes whose objects are held in the air in any orientation (hand-held poses)
held_height: [0.2, 0.6]
lights: [1, 4]
p_directional: 0.5            # each light: directional (parallel rays) rather than a point
light_temperature_k: [2700.0, 7000.0]
light_intensity: [0.15, 1.6]
ambient: [0.05, 0.5]
p_shadow: 0.5                 # scenes whose lights cast shadows (the renderer is built with shadow maps if > 0)
specular: [0.0, 0.8]          # materials per mesh and scene (MuJoCo: specular/shininess; pyrender: PBR)
shininess: [0.0, 0.9]
metallic: [0.0, 0.6]
color_shift: 0.15             # tint of textured meshes (their texture x U(1 - x, 1 + x) per channel)
p_photo: 0.5                  # backgrounds and distractor/floor/occluder textures from photographs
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
seq_elevation_deg: [-20.0, 45.0]
# the camera's response in sequences (training images get it at training time, the train augment node)
exposure: [0.0, 0.6]          # motion blur along the object's image velocity: shutter open this much of a frame
noise_std: [0.0, 6.0]         # grey levels
white_balance: 0.12           # per-channel gains in 1 +- this
gamma: [0.8, 1.25]
