# The paper's 1280x768 model: as main with 72 x 192 eyes and a 128 x 128 BEV (0.75 m cells).
base: main
grid:
  det_resolution: 0.75    # 128 x 128
model:
  eyes: {rings: 72, rays: 192}

data:
  resize_hw: [768, 1280]
