# The main job's embedded dataset: 12 scenes x 10 key frames, 6 cameras at 352x198 (16:9 of 1600x900).
scenes: 12
samples_per_scene: 10
image_size: [352, 198]
val_scenes: 3
blocks: [5, 5]
workers: 2
