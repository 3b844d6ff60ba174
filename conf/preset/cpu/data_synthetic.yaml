# @package data
# preset=cpu, data=synthetic: a few minutes on 2 CPU cores.
world:
  image_size: [96, 176]
  lidar_azimuth_steps: 512
train_scenes: 4
val_scenes: 1
frames_per_scene: 8
val_frames_per_scene: 4
batch_size: 2
num_workers: 1
