# The paper's BEV map segmentation model: EfficientNet-B0 (no DCN), 5 map classes at 480 x 480 (0.2 m).
base: main
model:
  backbone: {name: efficientnet_b0, dcn_stages: [], caffe_stride: false, frozen_stages: 0, norm_eval: true}
  det_head: false
  seg_head: true

# torchvision's EfficientNet expects ImageNet-normalised RGB. Single-task segmentation, and, as in
# the paper, no 3D feature augmentation for segmentation training.
data:
  normalization: imagenet
train:
  mode: seg
  augment: {enabled: false}
