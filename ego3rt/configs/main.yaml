# The paper's main detection model (official main config): 1600x900 -> 1500x900 padded to 1504x928,
# ResNet-101 caffe-style with DCNv2 in stages 3-4, 80 x 256 eyes, 0.6 m BEV, FFN 1024, 8 BEV blocks.
# Ours: the BEV spans [-51, 51] m (170 x 170) instead of [-48, 48] m (160 x 160), so that it covers the
# devkit's 50 m detection range (see GridConfig).
grid:
  half_extent: 51.0
  det_resolution: 0.6     # 170 x 170
  seg_resolution: 0.2     # 510 x 510
model:
  embed_dim: 256
  backbone: {name: resnet101, dcn_stages: [3, 4], caffe_stride: true, frozen_stages: 1, norm_eval: true}
  image_encoder: {num_layers: 6, heads: 8, points: 3, ffn_dim: 1024, dropout: 0.1}
  eyes: {layout: polar, rings: 80, rays: 256, height: 0.8}
  decoder: {num_layers: 6, mvaa_heads: 8, mvaa_points: 3, ffn_dim: 1024, polar_attention: true}
  bev_encoder: {num_blocks: 8}
  det_head: true
  attr_head: false
  seg_head: false

# The authors' input: 1600x900 resized to 1500x900 (fx, cx x 0.9375), padded to 1504x928, caffe BGR
# without a weights file; with one (model.backbone.pretrained), the normalisation its source expects.
data:
  resize_hw: [900, 1500]
  pad_divisor: 32
  normalization: auto
