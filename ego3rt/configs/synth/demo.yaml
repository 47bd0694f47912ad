# The main job's embedded dataset: 42 scenes x 10 key frames, 6 cameras at 352x198 (16:9 of 1600x900):
# 36 training drives (360 samples) and 6 validation drives (60 samples), all through one town.
# ours: 36 training drives instead of 9 (README "More drives at the same steps"). At the same 675 training
# steps, seeds 0 / 1, bf16: mAP +0.038 / +0.063 and NDS +0.014 / +0.037 on a second world's synth_val,
# +0.044 / +0.072 and +0.015 / +0.046 on its synth_train; the world takes 67 s instead of 33 on 2 cores.
scenes: 42
samples_per_scene: 10
image_size: [352, 198]
val_scenes: 6
blocks: [5, 5]
workers: 2
