# @package data
# preset=test, data=image_pool: tiny and fast, for tests.
world:
  image_size: [64, 96]
  lidar_azimuth_steps: 64
train_scenes: 1
frames_per_scene: 1
val_frames_per_scene: 1
batch_size: 4
num_workers: 0
cache_dir: null
