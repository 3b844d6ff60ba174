# Single camera images of the synthetic world for the 2D pre-training stages, from their own world seed (1000):
# the 3D pre-trainings, fine-tunes and studies use seeds below 1000, so the stand-in for ImageNet never sees them.
_target_: unipad.data.synthetic.image_pool.ImagePoolDataModule
world:
  _target_: unipad.data.synthetic.world.SyntheticWorld
  image_size: [900, 1600]
  lidar_azimuth_steps: 256   # the LiDAR is not used: the cheapest scan
  lidar_beams: 32
  max_range: 70.0
seed: 1000
train_scenes: 16
val_scenes: 1
frames_per_scene: 8
val_frames_per_scene: 2
batch_size: 8
num_workers: 1
cache_dir: ${paths.cache_dir}/synthetic
