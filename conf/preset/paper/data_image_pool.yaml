# @package data
# preset=paper, data=image_pool: the paper's image size; ImageNet itself (encoder.init=file) is the real thing.
world:
  image_size: [900, 1600]
train_scenes: 200
frames_per_scene: 20
batch_size: 32
num_workers: 8
