# The embedded synthetic driving world (Open3D raycasting): 32-beam LiDAR + 6 cameras.
_target_: unipad.data.synthetic.datamodule.SyntheticDataModule
world:
  _target_: unipad.data.synthetic.world.SyntheticWorld
  image_size: [900, 1600]
  lidar_azimuth_steps: 1088
  lidar_beams: 32
  max_range: 70.0
  sweeps: 1              # LiDAR sweeps per frame incl. the keyframe (paper preset: 10), sweep_dt apart
  sweep_dt: 0.05         # s between sweeps (nuScenes' LiDAR: 20 Hz)
  camera_raycaster: raster   # raster (compiled C, ~2.5x faster) | open3d (Embree): who casts the camera and shadow rays
seed: ${seed}
train_scenes: 8
val_scenes: 2
frames_per_scene: 8
val_frames_per_scene: null
label_fraction: 1.0      # fine-tuning: fixed seeded subset of the training frames (0, 1]
point_range: ${grid.pc_range}  # keep the points inside the volume (train and val); null = all
load_images: true        # false = camera calibrations only (no camera rendering): LiDAR pre-training
cbgs: false              # class-balanced grouping and sampling of the train frames (official LiDAR fine-tune)
batch_size: 1
num_workers: 2
cache_dir: ${paths.cache_dir}/synthetic
