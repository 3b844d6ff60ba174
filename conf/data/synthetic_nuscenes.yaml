# The synthetic world exported once as a nuScenes v1.0-mini data set and read back through nuscenes-devkit,
# so the devkit's evaluators (DetectionEval, LidarSegEval) score runs on synthetic data. The export is
# cached under export_dir, keyed by the world config, seed and scene counts.
defaults:
  - nuscenes

_target_: unipad.data.synthetic.nuscenes_datamodule.SyntheticNuScenesDataModule
root: null                     # set by the export
world:
  _target_: unipad.data.synthetic.world.SyntheticWorld
  image_size: [900, 1600]
  lidar_azimuth_steps: 1088
  lidar_beams: 32
  max_range: 70.0
seed: ${seed}
train_scenes: 4                # exported as the mini_train scene names (at most 8; more: version=v1.0-trainval)
val_scenes: 2                  # the mini_val scene names (both: the devkit scores a split only when all its scenes exist)
frames_per_scene: 8
export_dir: ${paths.cache_dir}/synthetic_nuscenes
splits:                        # every export writes its own scenes as custom splits (<version>/splits.json):
  v1.0-mini: {train: mini_train, val: mini_val}           # the mini names: at most 8 train and 2 val scenes
  v1.0-trainval: {train: synthetic_train, val: synthetic_val}  # more scenes (LidarSegEval needs a whole split)
sweeps: 1                      # the export has keyframes only (world.sweeps must stay 1)
train_transforms:              # the camera / fusion detection recipes' photometric distortion (else dropped); no
  - ${oc.select:augment.photometric,null}   # geometric augmentation: frames equal data=synthetic's
  - ${oc.select:augment.object_paste,null}  # unless set: GT-paste (gt_paste=official)
  - ${oc.select:augment.lidar,null}         # and the global LiDAR augmentation (augment_lidar=official_finetune)
