# @package data
# preset=test, data=synthetic_nuscenes: tiny and fast, for tests.
world:
  image_size: [32, 56]
  lidar_azimuth_steps: 128
train_scenes: 1
val_scenes: 1
frames_per_scene: 2
batch_size: 1
num_workers: 0
cache_dir: null
progress: false
export_dir: ${paths.output_dir}/synthetic_nuscenes   # a fresh export per test run folder
