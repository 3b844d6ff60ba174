# @package data
# preset=paper, data=synthetic_nuscenes: the paper's sizes (GPU) (v1.0-mini holds at most 8 train / 2 val scenes).
world:
  image_size: [900, 1600]
  lidar_azimuth_steps: 1088
train_scenes: 8
val_scenes: 2
frames_per_scene: 20
batch_size: 4
num_workers: 8
