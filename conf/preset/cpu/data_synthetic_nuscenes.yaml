# @package data
# preset=cpu, data=synthetic_nuscenes: a few minutes on 2 CPU cores.
world:
  image_size: [96, 176]
  lidar_azimuth_steps: 512
train_scenes: 4
val_scenes: 2
frames_per_scene: 8
batch_size: 2
num_workers: 1
