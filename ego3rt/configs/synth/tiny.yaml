# Tests: 2 scenes x 4 key frames (one scene per split), all 6 cameras at 200x112, in a few seconds.
scenes: 2
samples_per_scene: 4
image_size: [200, 112]
val_scenes: 1
blocks: [3, 3]
