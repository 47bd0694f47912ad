# The paper's light model (3.0 FPS row): 1280x768 input, 64 x 128 eyes, FFN 256, 2 BEV blocks.
base: r101_1280
model:
  image_encoder: {ffn_dim: 256}
  eyes: {rings: 64, rays: 128}
  decoder: {ffn_dim: 256}
  bev_encoder: {num_blocks: 2}
