# @package data
# preset=paper, data=synthetic: the paper's sizes (GPU).
world:
  image_size: [900, 1600]
  lidar_azimuth_steps: 1088
  sweeps: 10               # the paper's 10 LiDAR sweeps (x, y, z, intensity, time lag for a 5-channel encoder)
train_scenes: 200
val_scenes: 20
frames_per_scene: 20
batch_size: 4
num_workers: 8
