# Tiny CPU preset: trains on a 2-core machine in minutes (not a paper configuration).
grid:
  half_extent: 51.0
  det_resolution: 1.5     # 68 x 68 BEV
  seg_resolution: 0.75    # 136 x 136 map
model:
  embed_dim: 64
  backbone: {name: resnet18, dcn_stages: [], caffe_stride: false, frozen_stages: -1, norm_eval: false}
  image_encoder: {num_layers: 1, heads: 4, points: 2, ffn_dim: 128, dropout: 0.0}
  # ours, not the paper's 0.8 m: eyes on the ground. At 352x198 an eye's projection then moves twice as
  # far down the image per metre of distance (the front camera stands 1.5 m up), and a ground eye in front
  # of a far car sees road, so the car's ground-contact row tells its distance (README "Eyes on the ground").
  eyes: {rings: 20, rays: 64, height: 0.0}
  decoder:
    num_layers: 2
    self_heads: 2
    self_points: 2
    polar_heads: 2
    polar_qk_dim: 8
    polar_v_dim: 16
    mvaa_heads: 4
    mvaa_points: 2
    ffn_dim: 128
  bev_encoder: {num_blocks: 1}
  # ours: each task group its own first conv, 32 channels wide (was one shared 16-channel conv, through which the
  # car and pedestrian heads learned no heading even on their training samples; README "The detection head's
  # shared channels"). The demo's 15 epochs, seed 0, bf16: mAP 0.253 -> 0.302 on synth_val, 0.230 -> 0.286 on a
  # second world's synth_train; the training loop as fast (2 threads: 2.04 against 2.03 samples/s).
  heads: {det_channels: 32, det_shared: false, seg_channels: 8}
  det_head: true
  attr_head: false
  seg_head: true
  # ours, not the paper's: an auxiliary depth classifier on the stride-8 image features, trained from the
  # lidar key frames (training only; README "Depth supervision"). The demo's 15 epochs, one seed, fp32, eyes at 0.8 m:
  # mAP / NDS 0.211 / 0.317 -> 0.227 / 0.321 on synth_val, 0.240 / 0.329 -> 0.269 / 0.351 on a second world.
  depth_head: {enabled: true}
  # ours, not the paper's: per-class heatmaps of the boxes' centres projected into each camera, and their log
  # depth, on the stride-8 features (training only; README "Perspective supervision"). The demo's 15 epochs,
  # seeds 0 / 1, bf16: mAP 0.220 / 0.256 -> 0.253 / 0.265 on synth_val, 0.208 / 0.226 -> 0.230 / 0.237 on a
  # second world's synth_train; better on all six (seed, split) pairs, cars unchanged.
  perspective_head: {enabled: true}

# ours: every camera resized to 352x192 (H 192, W 352: a multiple of 32, nothing padded), whatever the source
# size. The authors' pipeline (x 0.9375 across, then padding) made the demo's 352x198 images a 352x224 input with
# 17 % zeros. The demo's 15 epochs, seeds 0 / 1, bf16: a training step 1.09-1.13x as fast, mAP -0.007 / NDS -0.005
# on the mean of six (seed, split) pairs (README "Barely visible boxes out of the training targets").
# ours: boxes under 40 % visible in the cameras (nuScenes visibility level 1) are left out of the training targets
# only; evaluation scores every box the devkit keeps. At 352x192, seeds 0 / 1: mAP +0.017, NDS +0.014, mATE -0.04
# on the mean of six pairs, better on five; pedestrians +0.03 AP.
data:
  resize_hw: [192, 352]
  min_train_visibility: 2
  version: v1.0-synth
  train_split: synth_train
  val_split: synth_val

# From scratch on the CPU: a short warm-up, a higher lr, and the backbone at the full lr
# (the paper's x0.1 is for an ImageNet/FCOS3D-initialised backbone). 4 epochs of the demo world's 360
# training samples: 720 steps of 2. The comments above measured 3.75 epochs (675 steps, the same steps as
# the 15 epochs of the world's earlier 90). The 45 more steps take about the time that the fused AdamW,
# the kept samples of MVAA's backward pass and the demo's reuse of the training's own evaluation save
# (2026-12-25; README "What the main job reaches"). One sample a step (1350 steps of 1, warm-up 80) reads mAP
# +0.012 and NDS +0.011 at the same samples but costs 1.1-1.2x the time: at the demo's 20 minutes it
# does not fit (README "One sample a step").
train:
  mode: joint
  epochs: 4.0
  batch_size: 2
  workers: 1
  lr: 1.0e-3
  min_lr: 1.0e-4
  backbone_lr_mult: 1.0
  warmup_steps: 40
  eval_every: 8
  log_every: 5
  # ours: the BCE weight of each map class's positive pixels (drivable, ped crossing, walkway, carpark, divider),
  # so that the IoU's fixed 0.5 threshold falls where each class's IoU peaks: a weight w puts the 0.5 probability
  # at a positive rate of 1 / (1 + w). Read on a second world, never the demo's split; how, and what it costs:
  # README "The map at the 0.5 threshold". Plain BCE: [1, 1, 1, 1, 1]. Drivable, walkway and divider read again
  # at 4 epochs (were 4.3, 3.0, 4.6; seeds 0 / 1: drivable IoU +0.026 on the mean of six (seed, split) pairs,
  # mAP +0.008); crossings and carparks keep theirs, which fall under 0.5 when lowered (README "At 4 epochs").
  loss: {seg_pos_weights: [2.1, 11.6, 3.7, 31.0, 3.1]}
  # ours: the BEV rotation and scale as the authors draw them, but no BEV mirror (theirs: x or y, p 0.5). The
  # images are not mirrored with the BEV, so a mirrored sample pairs a car's unmirrored look with a mirrored
  # heading; the heads do not learn to tell the two apart (a mirror-in-x pass of the trained model reads
  # construction vehicles turned by 180 degrees). 36 training drives, 675 steps, seeds 0 / 1, bf16: mAOE
  # 0.46 / 0.45 -> 0.35 / 0.35 and NDS 0.431 / 0.436 -> 0.450 / 0.452 on the demo's synth_val, NDS higher on
  # all six (seed, split) pairs, mAP unchanged (README "The BEV mirror costs heading").
  augment: {flip_prob: 0.0}

# 1.5 m cells. A learned car peak spreads over its neighbour cells (1.5 m away, diagonals 2.1 m), which
# the authors' car radius (2.0 squared metres = 1.4 m, tuned for 0.6 m cells) does not reach: circle
# NMS in metres, the car's radius 2.2 m (parked cars stand 2.7 m apart), the others the square roots of
# the authors' values (the same suppression). The 3x3 local maximum only for trucks and construction
# vehicles: cones in a row, barriers end to end, pedestrians in groups, cycles in racks and cars in
# neighbouring slots stand in neighbouring cells and would lose their peaks (tests/test_decode_ceiling.py).
eval:
  decode:
    nms_distance: metres
    nms_radii: [[2.2], [1.58, 2.35], [1.22, 2.24], [0.84], [1.22, 0.89], [1.1, 0.89]]
    local_maximum: [truck+construction_vehicle]
