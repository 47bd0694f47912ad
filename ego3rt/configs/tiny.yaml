# Tiny CPU preset: trains on a 2-core machine in minutes (not a paper configuration).
grid:
  half_extent: 48.0
  det_resolution: 3.0     # 32 x 32 BEV
  seg_resolution: 1.5     # 64 x 64 map
model:
  embed_dim: 64
  backbone: {name: resnet18, dcn_stages: [], caffe_stride: false, frozen_stages: -1, norm_eval: false}
  image_encoder: {num_layers: 1, heads: 4, points: 2, ffn_dim: 128, dropout: 0.0}
  eyes: {rings: 8, rays: 16, height: 0.8}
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
  heads: {det_channels: 16, seg_channels: 8}
  det_head: true
  attr_head: false
  seg_head: false
